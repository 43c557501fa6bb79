"""The trainer's --time-input: each sample's epoch reaches the network beside the image features (real tiny runs, CPU)."""

from __future__ import annotations

import csv
import datetime as dt
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from starnav.cli.main import cli
from starnav.config import PRESET_VALUES
from starnav.generate import main as generate
from starnav.geometry.rigs import builtin_rig
from trainer.timeinput import TimeModel, TimeScaling, build_time_model, scaling_for, scaling_from_meta

REPO = Path(__file__).resolve().parents[1]
SOLAR_RIG = PRESET_VALUES["solar"].rig
CAMERAS = tuple(c.name for c in builtin_rig(SOLAR_RIG, 32, 60.0).cameras)  # the solar preset's cameras
TRAIN = ("--arch", "resnet18", "--batch-size", "8", "--image-size", "32", "--workers", "0", "--device", "cpu")
J2000 = dt.datetime(2000, 1, 1, 12)


def _years(iso: str) -> float:
    """Julian years since J2000 by the standard library (independent of trainer.timeinput)."""
    return (dt.datetime.fromisoformat(iso) - J2000).total_seconds() / 86400.0 / 365.25


def _starnav(*args: object, code: int = 0):
    res = CliRunner().invoke(cli, [str(a) for a in args], prog_name="starnav")
    assert res.exit_code == code, (res.output, res.stderr, res.exception)
    return res


def _one_line(res, *words: str) -> None:
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    for w in words:
        assert w in lines[0], lines[0]


def _labels(data: Path) -> dict[int, dict[str, str]]:
    with open(next((data / "labels").glob("*.csv")), newline="") as fh:
        return {int(r["index"]): r for r in csv.DictReader(fh)}


def _images(data: Path, index: int) -> list[Path]:
    return [data / f"images/{index:07d}_{c}.png" for c in CAMERAS]


@pytest.fixture(scope="module")
def solar(tmp_path_factory) -> Path:
    """24 samples of the solar preset (ecliptic6 rig, bodies, epochs 2025-2035) at 32 px."""
    out = tmp_path_factory.mktemp("solar") / "data"
    assert generate(["--preset", "solar", "--resolution", "32", "--n", "24", "--out", str(out), "--quiet"]) == 0
    return out


@pytest.fixture(scope="module")
def time_run(solar, tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("runs") / "t"
    _starnav("train", solar, "--out", run, "--epochs", "2", "--time-input", *TRAIN)
    return run


def test_features_are_scaled_years_and_the_earths_phase():
    config = {"epoch_range": "2025-01-01/2035-01-01"}

    class S:
        epoch_tdb = "2030-01-01"
        index = 0

    s = scaling_for(config, [S()], "d")
    a, b = _years("2025-01-01T00:00:00"), _years("2035-01-01T00:00:00")
    assert s.center_years == pytest.approx(0.5 * (a + b), abs=1e-9)
    assert s.half_span_years == pytest.approx(0.5 * (b - a), abs=1e-9)
    f = s.features(["2025-01-01", "2035-01-01", "2000-01-01T12:00:00", "2000-12-31T18:00:00"])
    assert f.dtype == np.float32 and f.shape == (4, 3)
    assert f[0, 0] == pytest.approx(-1.0, abs=1e-6) and f[1, 0] == pytest.approx(1.0, abs=1e-6)
    assert f[2, 1] == pytest.approx(0.0, abs=1e-6) and f[2, 2] == pytest.approx(1.0, abs=1e-6)  # J2000: phase 0
    # one Julian year (365.25 d) later the Earth's phase is back where it was
    assert f[3, 1:] == pytest.approx(f[2, 1:], abs=1e-5)
    quarter = s.features(["2000-04-01T19:30:00"])[0]  # 91.3125 d = a quarter of a Julian year after J2000
    assert quarter[1] == pytest.approx(1.0, abs=1e-5) and quarter[2] == pytest.approx(0.0, abs=1e-5)
    assert TimeScaling(**{**s.__dict__}).meta() == s.meta()
    assert scaling_from_meta({"time": s.meta()}) == s and scaling_from_meta({}) is None


def test_the_run_records_the_scaling_and_the_time_reaches_the_model(time_run, solar):
    cfg = json.loads((time_run / "config.json").read_text())
    assert cfg["train"]["time_input"] is True
    ckpt = torch.load(time_run / "last.pt", weights_only=True)
    t = ckpt["meta"]["time"]
    assert t == cfg["meta"]["time"]
    assert t["features"] == ["t", "sin_year", "cos_year"] and t["range_tdb"] == ["2025-01-01", "2035-01-01"]
    assert t["center_years"] == pytest.approx(0.5 * (_years("2025-01-01T00:00:00") + _years("2035-01-01T00:00:00")))
    assert t["half_span_years"] == pytest.approx(0.5 * (_years("2035-01-01T00:00:00") - _years("2025-01-01T00:00:00")))
    assert ckpt["model"]["head.0.weight"].shape[1] == 512 + 3  # resnet18's pooled features and the 3 time features
    # after training, the same images at two epochs give two poses
    from trainer.data import load_input
    from trainer.infer import model_from_checkpoint, spec_of

    model = model_from_checkpoint(ckpt)
    assert isinstance(model, TimeModel)
    x = load_input(spec_of(ckpt), *_images(solar, 3))[None]
    s = scaling_from_meta(ckpt["meta"])
    with torch.no_grad():
        a = model(x, torch.from_numpy(s.features(["2026-03-01"])))
        b = model(x, torch.from_numpy(s.features(["2033-09-01"])))
    assert (a - b).abs().max() > 1e-4
    # and the loss reaches the time features: the time columns of the head get a gradient
    batch = torch.cat([x, load_input(spec_of(ckpt), *_images(solar, 5))[None]])
    times = torch.from_numpy(s.features(["2026-03-01", "2031-07-15"])).requires_grad_(True)
    model.train()
    model(batch, times).pow(2).sum().backward()
    assert model.head[0].weight.grad[:, -3:].abs().max() > 0 and times.grad.abs().max() > 0


def test_eval_and_predict_agree_and_read_each_samples_epoch(time_run, solar):
    _starnav("eval", time_run, solar, "--split", "all", "--device", "cpu")
    report = json.loads((time_run / "report.json").read_text())
    assert report["time_input"] == ["t", "sin_year", "cos_year"] and report["n"] == 24
    with open(time_run / "predictions_all.csv", newline="") as fh:
        evald = {int(r["index"]): r for r in csv.DictReader(fh)}
    folder = {p["index"]: p for p in json.loads(_starnav("predict", time_run, solar, "--json", "--device", "cpu").stdout)}
    labels = _labels(solar)
    for index in (2, 11):
        epoch = labels[index]["epoch_tdb"]
        one = json.loads(_starnav("predict", time_run, *_images(solar, index), "--epoch", epoch, "--json",
                                  "--device", "cpu").stdout)
        assert one["epoch_tdb"] == epoch
        for key in ("x", "z", "y", "qw", "qx", "qy", "qz", "vx", "vy", "vz"):
            assert one[key] == pytest.approx(folder[index][key], rel=1e-5, abs=1e-5), key
            assert float(evald[index][f"{key}_pred"]) == pytest.approx(folder[index][key], rel=1e-5, abs=1e-5), key
        other = json.loads(_starnav("predict", time_run, *_images(solar, index), "--epoch", "2000-06-01", "--json",
                                    "--device", "cpu").stdout)
        assert max(abs(other[k] - one[k]) for k in ("x", "z", "vx", "vz")) > 1e-5


def test_another_datasets_epochs_use_the_runs_scaling(time_run, tmp_path):
    late = tmp_path / "late"
    assert generate(["--preset", "solar", "--resolution", "32", "--n", "6", "--epoch-range", "2040-01-01", "2041-01-01",
                     "--out", str(late), "--quiet"]) == 0
    res = _starnav("predict", time_run, late, "--json", "--device", "cpu")
    assert "outside the training range 2025-01-01 .. 2035-01-01" in res.stderr
    pred = {p["index"]: p for p in json.loads(res.stdout)}
    from trainer.data import load_input
    from trainer.infer import model_from_checkpoint, spec_of

    ckpt = torch.load(time_run / "best.pt", weights_only=True)
    model, spec = model_from_checkpoint(ckpt), spec_of(ckpt)
    own = scaling_from_meta(ckpt["meta"])
    theirs = scaling_for(json.loads(next((late / "shards").glob("*.json")).read_text())["config"], [], "late")
    index = min(pred)
    epoch = _labels(late)[index]["epoch_tdb"]
    x = load_input(spec, *_images(late, index))[None]
    with torch.no_grad():
        mine = model(x, torch.from_numpy(own.features([epoch])))[0, 0].item()
        other = model(x, torch.from_numpy(theirs.features([epoch])))[0, 0].item()
    r = ckpt["meta"]["codec"]["position_range"]
    assert pred[index]["x"] == pytest.approx(mine * r, rel=1e-5, abs=1e-6)
    assert abs(mine - other) * r > 1e-4  # the dataset's own scaling would have given another pose
    assert own.features([epoch])[0, 0] > 1.0


def test_resume_continues_a_time_run_exactly(time_run, solar, tmp_path):
    run = tmp_path / "half"
    _starnav("train", solar, "--out", run, "--epochs", "1", "--time-input", *TRAIN)
    _starnav("train", solar, "--resume", run, "--epochs", "2")
    a = torch.load(run / "last.pt", weights_only=True)
    b = torch.load(time_run / "last.pt", weights_only=True)
    assert a["epoch"] == 2 and a["meta"]["time"] == b["meta"]["time"]
    assert all(torch.equal(a["model"][k], b["model"][k]) for k in b["model"])
    res = _starnav("train", solar, "--resume", run, "--epochs", "3", "--no-time-input", code=2)
    _one_line(res, "--time-input")


def test_weights_from_time_and_plain_checkpoints(time_run, tmp_path):
    ckpt = torch.load(time_run / "best.pt", weights_only=True)
    outputs = ckpt["meta"]["codec"]["outputs"]
    whole = build_time_model("resnet18", 3, outputs, str(time_run / "best.pt")).state_dict()
    assert all(torch.equal(whole[k], v) for k, v in ckpt["model"].items())
    from trainer.model import build_model

    plain = build_model("resnet18", 3, outputs)
    torch.save(plain.state_dict(), tmp_path / "plain.pt")
    m = build_time_model("resnet18", 3, outputs, str(tmp_path / "plain.pt"))
    assert torch.equal(m.backbone.conv1.weight, plain.conv1.weight)


def test_old_checkpoints_without_time_predict_as_before_and_refuse_an_epoch(time_run, solar, tmp_path):
    """A checkpoint without meta['time'] (any run before --time-input) builds the plain model."""
    from trainer import checkpoint
    from trainer.model import build_model

    old = tmp_path / "old"
    old.mkdir()
    ckpt = torch.load(time_run / "best.pt", weights_only=True)
    meta = {k: v for k, v in ckpt["meta"].items() if k != "time"}
    plain = build_model("resnet18", 3, meta["codec"]["outputs"])
    checkpoint.save({**{k: v for k, v in ckpt.items() if k != "format"}, "model": plain.state_dict(), "meta": meta},
                    old / "best.pt")
    images = _images(solar, 4)
    p = json.loads(_starnav("predict", old, *images, "--json", "--device", "cpu").stdout)
    from trainer.data import load_input
    from trainer.infer import spec_of

    with torch.no_grad():
        out = plain.eval()(load_input(spec_of(ckpt), *images)[None])[0, 0].item()
    assert p["x"] == pytest.approx(out * meta["codec"]["position_range"], rel=1e-5) and "epoch_tdb" not in p
    _one_line(_starnav("predict", old, *images, "--epoch", "2030-01-01", "--device", "cpu", code=2),
              "--epoch", "without --time-input")


def test_predict_refusals_are_one_line(time_run, solar):
    images = _images(solar, 1)
    _one_line(_starnav("predict", time_run, *images, "--device", "cpu", code=2), "--epoch", "--time-input")
    _one_line(_starnav("predict", time_run, *images, "--epoch", "2030-13-45", "--device", "cpu", code=2), "--epoch")
    _one_line(_starnav("predict", time_run, solar, "--epoch", "2030-01-01", "--device", "cpu", code=2), "--epoch")


def test_eval_of_a_time_run_on_a_dataset_without_epochs_is_one_line(time_run, tmp_path):
    plain = tmp_path / "plain"
    assert generate(["--rig", SOLAR_RIG, "--velocity", "orbital", "--aberration", "--resolution", "32", "--n", "4",
                     "--out", str(plain), "--quiet"]) == 0
    _one_line(_starnav("eval", time_run, plain, "--split", "all", "--device", "cpu", code=2), str(plain), "no epochs")


@pytest.fixture(scope="module")
def fixed_epoch(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("fixed") / "data"
    assert generate(["--rig", SOLAR_RIG, "--bodies", "planets", "--epoch", "2030-01-01", "--resolution", "32", "--n", "4",
                     "--out", str(out), "--quiet"]) == 0
    return out


@pytest.fixture(scope="module")
def seed_data(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("seed") / "data"
    assert generate(["--n", "8", "--resolution", "32", "--out", str(out), "--quiet"]) == 0
    return out


@pytest.mark.parametrize("which, extra, words", [
    ("fixed", (), ("--time-input", "fixed --epoch 2030-01-01", "constant time carries nothing")),
    ("seed", (), ("--time-input", "no epochs")),
    ("solar", ("--arch", "stars_fourier"), ("--time-input", "--arch stars_fourier")),
    ("solar", ("--online", "--preset seed"), ("--time-input", "--online")),
])
def test_training_refusals_are_one_line(which, extra, words, request, tmp_path):
    data = request.getfixturevalue({"fixed": "fixed_epoch", "seed": "seed_data", "solar": "solar"}[which])
    res = _starnav("train", data, "--out", tmp_path / "r", "--epochs", "1", "--device", "cpu", "--time-input", *extra, code=2)
    _one_line(res, *words)
    assert not (tmp_path / "r" / "config.json").exists()


def test_a_fixed_epoch_dataset_trains_as_before_without_time_input(fixed_epoch, tmp_path):
    run = tmp_path / "f"
    _starnav("train", fixed_epoch, "--out", run, "--epochs", "1", *TRAIN)
    ckpt = torch.load(run / "last.pt", weights_only=True)
    assert "time" not in ckpt["meta"] and "fc.weight" in ckpt["model"]


def test_two_process_gloo_run_with_time_input(solar, tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2", "-m", "trainer",
           str(solar), "--out", str(tmp_path / "ddp"), "--epochs", "1", "--time-input", *TRAIN[:2], "--batch-size", "4",
           "--image-size", "32", "--workers", "0", "--device", "cpu"]
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert p.stdout.count("epoch 1/1") == 1 and "+ time (t, sin_year, cos_year)" in p.stdout
    ckpt = torch.load(tmp_path / "ddp" / "last.pt", weights_only=True)
    assert ckpt["meta"]["time"]["features"] == ["t", "sin_year", "cos_year"] and "head.0.weight" in ckpt["model"]
    assert not any(k.startswith("module.") for k in ckpt["model"])
    shutil.rmtree(tmp_path / "ddp")
    assert math.isfinite(ckpt["best_val_loss"])


def test_own_loop_dataset_gives_the_time_features(solar, seed_data):
    from trainer.data import StarnavDataset
    from trainer.errors import TrainerError

    ds = StarnavDataset(solar, split="all", time_input=True)
    labels = _labels(solar)
    _, first = ds[0]
    index = int(first["index"])
    assert first["time"].shape == (3,)
    a, b = _years("2025-01-01T00:00:00"), _years("2035-01-01T00:00:00")
    t = _years(labels[index]["epoch_tdb"])
    assert float(first["time"][0]) == pytest.approx((t - 0.5 * (a + b)) / (0.5 * (b - a)), abs=1e-5)
    assert float(first["time"][1]) == pytest.approx(math.sin(2 * math.pi * t), abs=1e-5)
    assert "time" not in StarnavDataset(solar, split="all")[0][1]
    with pytest.raises(TrainerError, match="no epochs"):
        StarnavDataset(seed_data, time_input=True)
