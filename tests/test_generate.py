"""The reference generator end to end: shards, resume after a kill, bad arguments, the dataset contract."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from starnav.data.layout import LABEL_COLUMNS
from starnav.io.png import read_png

REPO = Path(__file__).resolve().parents[1]


def gen(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    """Run the real `starnav gen` command line in a subprocess."""
    proc = subprocess.run([sys.executable, "-m", "starnav", "gen", *args], capture_output=True, text=True, cwd=REPO)
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def rows(data: Path) -> list[dict[str, str]]:
    out = []
    for p in sorted((data / "labels").glob("*.csv")):
        with open(p, newline="") as fh:
            out.extend(csv.DictReader(fh))
    return out


def test_dataset_layout_and_labels(tmp_path: Path) -> None:
    d = tmp_path / "d"
    gen("--n", "3", "--offset", "7", "--out", str(d), "--resolution", "64", "--quiet")
    with open(d / "labels" / "0000007.csv", newline="") as fh:
        header = next(csv.reader(fh))
    assert tuple(header) == LABEL_COLUMNS
    got = rows(d)
    assert [int(r["index"]) for r in got] == [7, 8, 9]
    for r in got:
        assert float(r["theta"]) == pytest.approx(np.sin(np.radians(float(r["yaw_deg"])) / 2))
        assert -100 <= float(r["x"]) <= 100 and -100 <= float(r["z"]) <= 100 and float(r["y"]) == 0.0
        for cam in ("top", "bottom"):
            img = read_png(d / r[cam])
            assert img.shape == (64, 64, 3) and img.dtype == np.uint8 and img.max() > 0
    manifest = json.loads((d / "shards" / "0000007.json").read_text())
    assert manifest["status"] == "complete" and manifest["n"] == 3
    assert manifest["config"]["resolution"] == 64 and manifest["run"]["stars"] == 7982
    assert manifest["config"]["distance_model"] == "sphere" and manifest["config"]["radius"] == 1000.0


def test_shards_equal_a_single_run_file_by_file(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    gen("--n", "10", "--offset", "0", "--out", str(a), "--resolution", "96", "--quiet")
    gen("--n", "5", "--offset", "0", "--out", str(b), "--resolution", "96", "--quiet")
    gen("--n", "5", "--offset", "5", "--out", str(b), "--resolution", "96", "--quiet", "--workers", "2")
    files_a = sorted(p.name for p in (a / "images").iterdir())
    assert files_a == sorted(p.name for p in (b / "images").iterdir()) and len(files_a) == 20
    for name in files_a:
        assert (a / "images" / name).read_bytes() == (b / "images" / name).read_bytes(), name
    assert rows(a) == rows(b)


def test_killed_run_resumes_without_duplicates_or_truncated_files(tmp_path: Path) -> None:
    d, ref = tmp_path / "d", tmp_path / "ref"
    args = ["--n", "400", "--out", str(d), "--resolution", "256", "--quiet"]
    proc = subprocess.Popen([sys.executable, "-m", "starnav", "gen", *args], cwd=REPO, stderr=subprocess.PIPE)
    csv_path = d / "labels" / "0000000.csv"
    deadline = time.time() + 60
    while time.time() < deadline and proc.poll() is None:
        if csv_path.exists() and csv_path.read_text().count("\n") > 20:
            break
        time.sleep(0.01)
    assert proc.poll() is None, "the run finished before it could be interrupted"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    before = rows(d)
    assert 0 < len(before) < 400
    for r in before:  # everything a reader can see is whole
        read_png(d / r["top"]), read_png(d / r["bottom"])
    gen(*args)
    after = rows(d)
    assert [int(r["index"]) for r in after] == list(range(400))
    assert not [p for p in (d / "images").iterdir() if p.name.startswith(".")], "temporary files left behind"
    assert json.loads((d / "shards" / "0000000.json").read_text())["status"] == "complete"
    gen("--n", "400", "--out", str(ref), "--resolution", "256", "--quiet")
    assert after == rows(ref)
    for name in sorted(p.name for p in (ref / "images").iterdir())[::37]:
        assert (d / "images" / name).read_bytes() == (ref / "images" / name).read_bytes(), name


def test_rerunning_a_complete_shard_renders_nothing(tmp_path: Path) -> None:
    d = tmp_path / "d"
    gen("--n", "4", "--out", str(d), "--resolution", "64", "--quiet")
    proc = gen("--n", "4", "--out", str(d), "--resolution", "64")
    assert "0 rendered now" in proc.stdout
    assert len(rows(d)) == 4


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--n", "0"], "--n"),
        (["--n", "-3"], "--n"),
        (["--offset", "-1"], "--offset"),
        (["--fov", "180"], "--fov"),
        (["--fov", "0"], "--fov"),
        (["--fov", "nan"], "--fov"),
        (["--resolution", "8"], "--resolution"),
        (["--preset", "bogus"], "--preset"),
        (["--n", "many"], "--n"),
        (["--radius", "-5"], "--radius"),
        (["--workers", "0"], "--workers"),
        (["--frobnicate"], "--frobnicate"),
    ],
)
def test_bad_arguments_give_one_line_and_exit_2(tmp_path: Path, args: list[str], needle: str) -> None:
    proc = gen("--out", str(tmp_path / "d"), *args, check=False)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in proc.stderr, proc.stderr
    assert not (tmp_path / "d" / "labels").exists() or not list((tmp_path / "d" / "labels").iterdir())


def test_unreadable_catalogue_is_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "stars.dat"
    bad.write_bytes(b"\x00\x01garbage" * 10)
    for path in (bad, tmp_path / "missing.dat"):
        proc = gen("--n", "1", "--out", str(tmp_path / "d"), "--catalog", str(path), check=False)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1 and path.name in lines[0], proc.stderr


def test_a_shard_with_another_configuration_is_refused(tmp_path: Path) -> None:
    d = tmp_path / "d"
    gen("--n", "2", "--out", str(d), "--resolution", "64", "--quiet")
    proc = gen("--n", "2", "--offset", "2", "--out", str(d), "--resolution", "128", check=False)
    assert proc.returncode == 2 and "resolution" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    proc = gen("--n", "2", "--offset", "1", "--out", str(d), "--resolution", "64", check=False)
    assert proc.returncode == 2 and "overlaps" in proc.stderr
    assert len(rows(d)) == 2


def test_unwritable_output_is_one_line(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    proc = gen("--n", "1", "--out", str(blocker / "d"), check=False)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1 and "file" in proc.stderr


def test_png16_and_exr_outputs_agree(tmp_path: Path) -> None:
    from starnav.io.imaging import linear_from_png_pixels, read_exr

    d = tmp_path / "d"
    gen("--n", "1", "--out", str(d), "--resolution", "64", "--png16", "--exr", "--quiet")
    png = read_png(d / "images" / "0000000_top.png")
    exr = read_exr(d / "images" / "0000000_top.exr")
    assert png.dtype == np.uint16 and exr.shape == (64, 64, 3) and exr.max() > 0
    assert np.allclose(linear_from_png_pixels(png), exr, atol=2e-4)


def test_four_concurrent_shards_equal_one_process(tmp_path: Path) -> None:
    """Indexed-Job style: 4 processes write one folder at once; the result equals a single run."""
    one, many = tmp_path / "one", tmp_path / "many"
    gen("--n", "14", "--out", str(one), "--resolution", "64", "--quiet")
    common = ["--shard-index-from-env", "JOB_COMPLETION_INDEX", "--shard-size", "4", "--total", "14",
              "--out", str(many), "--resolution", "64", "--quiet"]
    procs = [
        subprocess.Popen([sys.executable, "-m", "starnav", "gen", *common], cwd=REPO, env={**os.environ, "JOB_COMPLETION_INDEX": str(i)},
                         stderr=subprocess.PIPE, text=True)
        for i in range(4)
    ]
    for p in procs:
        assert p.wait() == 0, p.stderr.read()
    assert sorted(p.name for p in (many / "labels").iterdir()) == ["0000000.csv", "0000004.csv", "0000008.csv", "0000012.csv"]
    assert rows(many) == rows(one)
    names = sorted(p.name for p in (one / "images").iterdir())
    assert names == sorted(p.name for p in (many / "images").iterdir())
    for name in names:
        assert (one / "images" / name).read_bytes() == (many / "images" / name).read_bytes(), name


def test_shard_past_total_renders_nothing_and_bad_shard_options_fail(tmp_path: Path) -> None:
    proc = gen("--shard-index", "5", "--shard-size", "4", "--total", "14", "--out", str(tmp_path / "d"))
    assert "nothing to render" in proc.stdout and not (tmp_path / "d").exists()
    for bad, needle in [
        (["--shard-index-from-env", "STARNAV_NO_SUCH_VAR"], "STARNAV_NO_SUCH_VAR"),
        (["--shard-index", "1", "--offset", "3"], "--offset"),
        (["--shard-index", "-1"], "--shard-index"),
        (["--shard-size", "4"], "--shard-size"),
        (["--shard-index", "0", "--shard-size", "0"], "--shard-size"),
    ]:
        proc = gen("--out", str(tmp_path / "d"), *bad, check=False)
        assert proc.returncode == 2 and needle in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
