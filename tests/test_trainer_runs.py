"""Real training runs on tiny reference-renderer datasets, CPU: learning, exact resume, 2-process gloo DDP, eval/predict."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner

from starnav.cli.main import cli
from starnav.generate import main as generate

REPO = Path(__file__).resolve().parents[1]
REPORT_KEYS = {"position_rmse_km", "position_median_km", "position_p95_km", "x_rmse_km", "z_rmse_km", "yaw_mae_deg",
               "yaw_median_deg", "yaw_p95_deg", "seed_mse", "baseline_position_rmse_km", "baseline_yaw_mae_deg", "n",
               "split", "distance_model"}


def make_dataset(out: Path, n: int, resolution: int, offset: int = 0, *extra: str) -> Path:
    assert generate(["--engine", "reference", "--n", str(n), "--offset", str(offset), "--out", str(out),
                     "--resolution", str(resolution), "--quiet", *extra]) == 0
    return out


def starnav(*args: str) -> "CliRunner.Result":
    res = CliRunner().invoke(cli, [str(a) for a in args], prog_name="starnav")
    assert res.exit_code == 0, (res.output, res.stderr, res.exception)
    return res


@pytest.fixture(scope="module")
def data200(tmp_path_factory) -> Path:
    """200 samples at 64 px, two shards."""
    d = tmp_path_factory.mktemp("d200") / "data"
    make_dataset(d, 120, 64, 0)
    make_dataset(d, 80, 64, 120)
    return d


@pytest.fixture(scope="module")
def data40(tmp_path_factory) -> Path:
    return make_dataset(tmp_path_factory.mktemp("d40") / "data", 40, 32)


@pytest.fixture(scope="module")
def learned(data200, tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("runs") / "r18"
    starnav("train", data200, "--out", run, "--arch", "resnet18", "--epochs", "5", "--batch-size", "16",
            "--image-size", "32", "--workers", "0", "--device", "cpu", "--seed", "0")
    return run


def test_resnet18_beats_the_mean_baseline_on_yaw(learned, data200):
    for name in ("config.json", "metrics.csv", "loss.png", "last.pt", "best.pt"):
        assert (learned / name).is_file(), name
    with open(learned / "metrics.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3, 4, 5]
    best_epoch = 1 + min(range(5), key=lambda k: float(rows[k]["val_loss"]))
    assert torch.load(learned / "best.pt", weights_only=False)["epoch"] == best_epoch
    res = starnav("eval", learned, data200, "--split", "test", "--device", "cpu")
    report = json.loads((learned / "report.json").read_text())
    assert REPORT_KEYS <= set(report)
    assert report["split"] == "test" and report["n"] > 15 and report["distance_model"] == "sphere"
    assert report["radius"] == 1000.0
    assert 60 < report["baseline_yaw_mae_deg"] < 120  # uniform yaw: about 90 deg for the mean
    assert report["yaw_mae_deg"] < 0.5 * report["baseline_yaw_mae_deg"], report
    assert (learned / "scatter_test.png").stat().st_size > 1000
    assert "yaw MAE" in res.output
    print(f"\ntiny resnet18: yaw MAE {report['yaw_mae_deg']:.1f} deg vs baseline {report['baseline_yaw_mae_deg']:.1f}; "
          f"position RMSE {report['position_rmse_km']:.3g} km vs {report['baseline_position_rmse_km']:.3g}")


def test_eval_and_predict_agree(learned, data200, data40):
    starnav("eval", learned, data200, "--split", "test", "--device", "cpu")
    with open(learned / "predictions_test.csv", newline="") as fh:
        rows = {int(r["index"]): r for r in csv.DictReader(fh)}
    index = sorted(rows)[3]
    top, bottom = data200 / f"images/{index:07d}_top.png", data200 / f"images/{index:07d}_bottom.png"
    one = json.loads(starnav("predict", learned, top, bottom, "--json", "--device", "cpu").stdout)
    many = json.loads(starnav("predict", learned, data200, "--split", "test", "--json", "--device", "cpu").stdout)
    many = {p["index"]: p for p in many}
    assert set(many) == set(rows)
    for got in (one, many[index]):
        assert got["x"] == pytest.approx(float(rows[index]["x_pred"]), abs=1e-3)
        assert got["z"] == pytest.approx(float(rows[index]["z_pred"]), abs=1e-3)
        assert got["yaw_deg"] == pytest.approx(float(rows[index]["yaw_pred_deg"]), abs=1e-3)
    assert one["x_km"] == pytest.approx(one["x"] * 1e6)
    # an image of another size is refused, naming the file
    small_top = data40 / "images/0000001_top.png"
    res = CliRunner().invoke(cli, ["predict", str(learned), str(small_top), str(bottom)], prog_name="starnav")
    assert res.exit_code == 2 and str(small_top) in res.stderr and "32x32" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def _state(run: Path) -> dict:
    return torch.load(run / "last.pt", weights_only=False)


def test_resume_continues_exactly(data40, tmp_path):
    common = ["--arch", "resnet18", "--batch-size", "6", "--workers", "0", "--device", "cpu", "--lr-schedule", "cosine",
              "--seed", "3"]
    starnav("train", data40, "--out", tmp_path / "straight", "--epochs", "2", *common)
    starnav("train", data40, "--out", tmp_path / "cut", "--epochs", "1", *common)
    assert _state(tmp_path / "cut")["epoch"] == 1
    res = starnav("train", data40, "--resume", tmp_path / "cut", "--epochs", "2", "--device", "cpu")
    assert "epoch 2/2" in res.output and "epoch 1/2" not in res.output
    a, b = _state(tmp_path / "straight"), _state(tmp_path / "cut")
    assert a["epoch"] == b["epoch"] == 2
    assert a["model"].keys() == b["model"].keys()
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    for pa, pb in zip(a["optimizer"]["state"].values(), b["optimizer"]["state"].values()):
        assert torch.equal(pa["exp_avg"], pb["exp_avg"])
    assert a["history"][1]["train_loss"] == b["history"][1]["train_loss"]
    assert a["history"][1]["lr"] == b["history"][1]["lr"] == pytest.approx(0.5e-3)
    metrics = (tmp_path / "cut" / "metrics.csv").read_text().splitlines()
    assert len(metrics) == 3  # header + two epochs, none repeated
    # a resumed run refuses a changed setting instead of silently mixing two configurations
    res = CliRunner().invoke(cli, ["train", str(data40), "--resume", str(tmp_path / "cut"), "--lr", "0.01"], prog_name="starnav")
    assert res.exit_code == 2 and "--lr" in res.stderr and "config.json" in res.stderr
    # and a fresh run will not overwrite an old one
    res = CliRunner().invoke(cli, ["train", str(data40), "--out", str(tmp_path / "cut"), "--device", "cpu"], prog_name="starnav")
    assert res.exit_code == 2 and "--resume" in res.stderr


def test_six_channels_theta_target_max_pool_and_skip_bad(data40, tmp_path):
    d = tmp_path / "data"
    shutil.copytree(data40, d)
    (d / "images/0000002_top.png").write_bytes(b"broken")
    run = tmp_path / "run6"
    res = starnav("train", d, "--out", run, "--arch", "resnet18", "--epochs", "1", "--channels", "6", "--target", "theta",
                  "--downsample", "max", "--lr-schedule", "step", "--batch-size", "8", "--workers", "1",
                  "--device", "cpu", "--skip-bad")
    assert "dropped 1 of 40 label rows" in res.output
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["skipped_bad_rows"] == 1 and cfg["meta"]["input"]["channels"] == 6
    assert sum(cfg["samples"].values()) == 39
    state = _state(run)
    assert state["model"]["conv1.weight"].shape[1] == 6 and state["model"]["fc.weight"].shape[0] == 3
    starnav("eval", run, d, "--split", "all", "--skip-bad", "--device", "cpu")
    report = json.loads((run / "report.json").read_text())
    assert report["n"] == 39 and report["target"] == "theta"
    # a run's checkpoint (loaded with weights_only=True) starts another run
    res = starnav("train", d, "--out", tmp_path / "again", "--weights", run / "best.pt", "--arch", "resnet18", "--epochs", "1",
                  "--channels", "6", "--target", "theta", "--batch-size", "8", "--workers", "0", "--device", "cpu", "--skip-bad")
    assert (tmp_path / "again" / "best.pt").is_file()
    assert all(0 <= p["yaw_deg"] <= 180 for p in json.loads(
        starnav("predict", run, d, "--skip-bad", "--json", "--device", "cpu").stdout))


def test_two_process_gloo_run_writes_one_run_folder(data40, tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2", "-m", "trainer",
           str(data40), "--arch", "resnet18", "--epochs", "2", "--batch-size", "4", "--workers", "0", "--device", "cpu"]
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    runs = list((tmp_path / "runs").iterdir())
    assert len(runs) == 1, runs  # both ranks agreed on rank 0's timestamped folder
    run = runs[0]
    assert p.stdout.count("run folder:") == 1 and p.stdout.count("epoch 2/2") == 1
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["world_size"] == 2 and cfg["effective_batch_size"] == 8
    assert len((run / "metrics.csv").read_text().splitlines()) == 3
    assert _state(run)["epoch"] == 2 and (run / "best.pt").is_file()
    assert not [f for f in run.iterdir() if ".tmp" in f.name]


def test_patience_stops_when_validation_stops_improving(data40, tmp_path, monkeypatch):
    import numpy as np

    import trainer.train as tt

    def constant_outputs(model, dataset, device, batch_size, workers=0, amp=False):  # a model that never improves
        idx = np.array([s.index for s in dataset.samples], dtype=np.int64)
        return idx, np.zeros((len(idx), 4), dtype=np.float32)

    monkeypatch.setattr(tt, "outputs_for", constant_outputs)
    run = tmp_path / "pat"
    res = starnav("train", data40, "--out", run, "--arch", "resnet18", "--epochs", "6", "--patience", "2",
                  "--batch-size", "8", "--workers", "0", "--device", "cpu", "--max-samples", "30")
    assert "early stop" in res.output
    assert len((run / "metrics.csv").read_text().splitlines()) == 1 + 3  # epoch 1 best, 2 and 3 not: stop
    assert torch.load(run / "best.pt", weights_only=False)["epoch"] == 1
    assert sum(json.loads((run / "config.json").read_text())["samples"].values()) == 30


def test_exr_input_trains_and_predicts(tmp_path):
    d = make_dataset(tmp_path / "exr", 40, 32, 0, "--exr")
    run = tmp_path / "rexr"
    starnav("train", d, "--out", run, "--input", "exr", "--arch", "resnet18", "--epochs", "1", "--batch-size", "8",
            "--workers", "0", "--device", "cpu")
    assert json.loads((run / "config.json").read_text())["meta"]["input"]["kind"] == "exr"
    pose = json.loads(starnav("predict", run, d / "images/0000001_top.exr", d / "images/0000001_bottom.exr",
                              "--json", "--device", "cpu").stdout)
    assert set(pose) >= {"x", "z", "yaw_deg"} and 0 <= pose["yaw_deg"] < 360
