"""What can be checked of the container and cluster files without a Docker engine or a cluster."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import yaml

from starnav.io.png import read_png
from starnav.options import parse_config

REPO = Path(__file__).resolve().parents[1]


def dockerfile() -> str:
    return (REPO / "Dockerfile").read_text()


def readme_install_steps() -> list[str]:
    """The commands in the README's Install section code block."""
    text = (REPO / "README.md").read_text()
    section = text.split("## Install", 1)[1].split("\n## ", 1)[0]
    block = section.split("```sh", 1)[1].split("```", 1)[0]
    return [ln.strip() for ln in block.splitlines() if ln.strip() and not ln.strip().startswith("#")]


def test_dockerfile_installs_exactly_the_readme_steps() -> None:
    runs = [ln[4:].strip() for ln in dockerfile().splitlines() if ln.startswith("RUN ")]
    steps = readme_install_steps()
    assert len(steps) == 2
    apt, pip = steps
    assert "apt-get install" in apt and "apt-packages.txt" in apt
    assert any(r.startswith("apt-get update && ") and "apt-packages.txt" in r for r in runs)
    assert pip in runs, (pip, runs)


def test_image_runs_as_non_root_with_a_data_volume() -> None:
    text = dockerfile()
    assert re.search(r"^USER starnav$", text, re.M) and 'VOLUME ["/data"]' in text


def test_default_command_renders_a_shard_when_run_directly(tmp_path: Path) -> None:
    cmd = json.loads(re.search(r"^CMD (\[.*\])$", dockerfile(), re.M).group(1))
    assert cmd[:3] == ["python", "blender_gen/make.py", "--"]
    args = [tmp_path.as_posix() if a == "/data" else "1" if a == "500" else a for a in cmd[3:]]
    env = {"JOB_COMPLETION_INDEX": "2", "PATH": "/usr/bin:/bin"}
    proc = subprocess.run([sys.executable, str(REPO / cmd[1]), "--", *args, "--resolution", "32", "--samples", "1"],
                          capture_output=True, text=True, cwd=REPO, env={**env, "HOME": str(tmp_path)}, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert read_png(tmp_path / "images" / "0000002_top.png").shape == (32, 32, 3)  # shard 2 of size 1


def test_indexed_job_shards_cover_the_dataset_once() -> None:
    job = yaml.safe_load((REPO / "k8s" / "generate-job.yaml").read_text())
    spec = job["spec"]
    assert job["kind"] == "Job" and spec["completionMode"] == "Indexed"
    container = spec["template"]["spec"]["containers"][0]
    argv = container["command"]
    assert argv[:3] == ["python", "blender_gen/make.py", "--"]
    covered: list[int] = []
    for index in range(spec["completions"]):
        config = parse_config(argv[3:], environ={"JOB_COMPLETION_INDEX": str(index)}, default_engine="cycles")
        assert config is not None and config.engine == "cycles" and config.out == "/data"
        covered.extend(range(config.offset, config.offset + config.n))
    total = int(argv[argv.index("--total") + 1])
    assert sorted(covered) == list(range(total))
    assert spec["template"]["spec"]["securityContext"]["runAsUser"] != 0


def test_train_job_runs_the_trainer_under_torchrun() -> None:
    job = yaml.safe_load((REPO / "k8s" / "train-job.yaml").read_text())
    argv = job["spec"]["template"]["spec"]["containers"][0]["command"]
    assert argv[0] == "torchrun" and argv[argv.index("-m") + 1] == "trainer"
    gpus = job["spec"]["template"]["spec"]["containers"][0]["resources"]["limits"]["nvidia.com/gpu"]
    assert int(argv[argv.index("--nproc-per-node") + 1]) == gpus


def test_the_images_kernel_warm_up_step_runs() -> None:
    """The Dockerfile's RUN that compiles the sensor kernels into the image's cache succeeds (numba is in the install)."""
    runs = [ln[4:].strip() for ln in dockerfile().splitlines() if ln.startswith("RUN ") and "warm" in ln]
    assert len(runs) == 1
    proc = subprocess.run(["bash", "-c", runs[0].replace("python ", f"{sys.executable} ", 1)], capture_output=True,
                          text=True, cwd=REPO, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
