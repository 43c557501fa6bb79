"""Trainer pieces that need no training: split, pooling, targets, model adaptation, dataset validation, CLI errors."""

from __future__ import annotations

import csv
import json
import os
import random
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from click.testing import CliRunner

from starnav.cli.main import cli
from starnav.data.check import check_dataset
from starnav.data.split import assign, parse_fractions, split_of
from starnav.errors import ConfigError, DatasetError
from starnav.generate import main as generate
from starnav.io.png import png_integrity, write_png
from trainer import targets
from trainer.errors import TrainerError
from trainer.images import downsample, read_image
from trainer.model import build_model, imagenet_file

REPO = Path(__file__).resolve().parents[1]


def make_dataset(out: Path, n: int, resolution: int, offset: int = 0, *extra: str) -> Path:
    rc = generate(["--engine", "reference", "--n", str(n), "--offset", str(offset), "--out", str(out),
                   "--resolution", str(resolution), "--quiet", *extra])
    assert rc == 0
    return out


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> Path:
    """40 samples at 32 px in two shards (0..19, 20..39)."""
    d = tmp_path_factory.mktemp("small") / "data"
    make_dataset(d, 20, 32, 0)
    make_dataset(d, 20, 32, 20)
    return d


@pytest.fixture()
def broken(small, tmp_path) -> Path:
    d = tmp_path / "data"
    shutil.copytree(small, d)
    return d


# ---------------------------------------------------------------- split


def test_split_is_a_fixed_function_of_the_index():
    # Hard-coded: the same on every machine and every release; a changed hash breaks it.
    expected = ["train", "train", "val", "train", "train", "test", "test", "train", "train", "train",
                "train", "train", "train", "train", "train", "test", "train", "train", "train", "train"]
    assert [split_of(i) for i in range(20)] == expected
    idx = list(range(5000))
    shuffled = idx[:]
    random.Random(3).shuffle(shuffled)
    assert assign(shuffled) == assign(idx)
    parts = assign(range(20000))
    for name, frac in zip(("train", "val", "test"), (0.7, 0.15, 0.15)):
        assert abs(len(parts[name]) / 20000 - frac) < 0.015
    # growing a split only moves indices out of the neighbouring one
    wider = assign(range(2000), (0.8, 0.1, 0.1))
    assert set(assign(range(2000))["train"]) <= set(wider["train"])


@pytest.mark.parametrize("text", ["0.7,0.3", "0.5,0.5,0.5", "a,b,c", "0.9,0,0.1", "-0.1,0.6,0.5"])
def test_bad_split_fractions(text):
    with pytest.raises(ConfigError, match="--split"):
        parse_fractions(text)


# ---------------------------------------------------------------- pooling, targets


def test_downsampling_keeps_point_sources():
    img = torch.zeros(3, 64, 64)
    img[:, 21, 37] = 1.0  # one sub-pixel star, off the pooling grid centre
    s = downsample(img, 8, "sum")
    m = downsample(img, 8, "max")
    assert s.shape == (3, 8, 8) and m.shape == (3, 8, 8)
    assert torch.allclose(s.sum(), img.sum())  # area sum keeps the flux
    assert m.max() == 1.0 and s.max() == 1.0  # and here the peak too
    bilinear = F.interpolate(img[None], size=(8, 8), mode="bilinear", align_corners=False)[0]
    assert bilinear.max() < 0.1  # what the methods avoid: plain bilinear taps miss the star


def test_targets_round_trip_and_yaw_wraps():
    rng = np.random.default_rng(1)
    x, z, yaw = rng.uniform(-100, 100, 50), rng.uniform(-100, 100, 50), rng.uniform(0, 360, 50)
    enc = targets.encode(x, z, yaw, "yaw", 100.0)
    assert enc.shape == (50, 4)
    dx, dz, dyaw = targets.decode(enc, "yaw", 100.0)
    assert np.allclose(dx, x, atol=1e-4) and np.allclose(dz, z, atol=1e-4)
    assert targets.yaw_error_deg(dyaw, yaw).max() < 1e-3
    t = targets.encode(x, z, yaw, "theta", 100.0)
    assert t.shape == (50, 3) and np.allclose(t[:, 2], np.sin(np.radians(yaw) / 2), atol=1e-6)
    _, _, tyaw = targets.decode(t, "theta", 100.0)
    assert np.allclose(tyaw, np.where(yaw <= 180, yaw, 360 - yaw), atol=0.05)  # float32 theta; it folds yaw onto [0, 180]
    assert targets.yaw_error_deg(np.array([359.0]), np.array([1.0]))[0] == pytest.approx(2.0)
    assert targets.circular_mean_deg(np.array([350.0, 10.0])) == pytest.approx(0.0, abs=1e-9) or \
        targets.circular_mean_deg(np.array([350.0, 10.0])) == pytest.approx(360.0, abs=1e-9)


# ---------------------------------------------------------------- model


def test_resnet_gets_the_seed_layers_and_other_families_adapt():
    m = build_model("resnet50", 3, 3)
    c = m.conv1
    assert (c.in_channels, c.out_channels, c.kernel_size, c.stride, c.padding) == (3, 64, (7, 7), (2, 2), (3, 3))
    assert c.bias is not None and m.fc.out_features == 3 and m.fc.in_features == 2048
    assert m(torch.zeros(2, 3, 128, 64)).shape == (2, 3)
    e = build_model("efficientnet_b0", 6, 4)
    assert e(torch.zeros(2, 6, 64, 64)).shape == (2, 4)
    with pytest.raises(TrainerError, match="--arch"):
        build_model("resnet5000", 3, 4)


def test_imagenet_weights_only_from_the_local_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    path = imagenet_file("resnet18")
    assert str(path).startswith(str(tmp_path))
    with pytest.raises(TrainerError, match="not in the local torch hub cache") as err:
        build_model("resnet18", 3, 4, "imagenet")
    assert str(path) in str(err.value)
    assert not path.exists()  # nothing was downloaded
    import torchvision

    torch.manual_seed(5)
    reference = torchvision.models.resnet18()
    path.parent.mkdir(parents=True)
    torch.save(reference.state_dict(), path)
    m = build_model("resnet18", 6, 4, "imagenet")
    assert torch.equal(m.layer1[0].conv1.weight, reference.layer1[0].conv1.weight)
    assert torch.allclose(m.conv1.weight[:, :3] * 2, reference.conv1.weight)  # 6 channels: repeated and halved


# ---------------------------------------------------------------- validation


def test_a_good_dataset_merges_every_shard(small):
    check = check_dataset(small)
    assert check.ok, check.problem_lines()
    assert [s.index for s in check.samples] == list(range(40))
    assert check.config["resolution"] == 32
    assert check.samples[25].top == small / "images" / "0000025_top.png"


def _rewrite_csv(path: Path, edit) -> None:
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    edit(rows)
    with open(path, "w", newline="") as fh:
        csv.writer(fh, lineterminator="\n").writerows(rows)


def _set(row_no: int, col: str, value: str):
    def edit(rows):
        rows[row_no][rows[0].index(col)] = value
    return edit


def _corrupt_middle(p: Path) -> None:
    b = bytearray(p.read_bytes())
    b[len(b) // 2] ^= 0xFF
    p.write_bytes(bytes(b))


# name -> (damage(dataset), file that must be named, label rows lost)
CORRUPTIONS = {
    "missing image": (lambda d: (d / "images/0000003_top.png").unlink(), "images/0000003_top.png", 1),
    "truncated image": (lambda d: (d / "images/0000004_bottom.png").write_bytes((d / "images/0000004_bottom.png").read_bytes()[:300]),
                        "images/0000004_bottom.png", 1),
    "corrupt image": (lambda d: _corrupt_middle(d / "images/0000005_top.png"), "images/0000005_top.png", 1),
    "not a png": (lambda d: (d / "images/0000006_top.png").write_text("hello"), "images/0000006_top.png", 1),
    "wrong size": (lambda d: write_png(d / "images/0000007_top.png", np.zeros((48, 48, 3), np.uint8)), "images/0000007_top.png", 1),
    "wrong depth": (lambda d: write_png(d / "images/0000008_top.png", np.zeros((32, 32, 3), np.uint16)), "images/0000008_top.png", 1),
    "nan label": (lambda d: _rewrite_csv(d / "labels/0000000.csv", _set(3, "x", "nan")), "labels/0000000.csv", 1),
    "out of range": (lambda d: _rewrite_csv(d / "labels/0000000.csv", _set(4, "z", "150.0")), "labels/0000000.csv", 1),
    "theta mismatch": (lambda d: _rewrite_csv(d / "labels/0000020.csv", _set(2, "theta", "0.5")), "labels/0000020.csv", 1),
    "not a number": (lambda d: _rewrite_csv(d / "labels/0000000.csv", _set(2, "yaw_deg", "abc")), "labels/0000000.csv", 1),
    "duplicate index": (lambda d: _rewrite_csv(d / "labels/0000020.csv", lambda rows: rows.append(rows[5])), "labels/0000020.csv", 2),
    "bad header": (lambda d: _rewrite_csv(d / "labels/0000020.csv", _set(0, "x", "X")), "labels/0000020.csv", 0),
    "config differs": (lambda d: (d / "shards/0000020.json").write_text(json.dumps(
        {**json.loads((d / "shards/0000020.json").read_text()),
         "config": {**json.loads((d / "shards/0000020.json").read_text())["config"], "psf_sigma": 1.5}})),
        "shards/0000020.json", 20),
    "no manifest": (lambda d: (d / "shards/0000020.json").unlink(), "labels/0000020.csv", 20),
    "bad manifest": (lambda d: (d / "shards/0000020.json").write_text("{not json"), "shards/0000020.json", 20),
}


@pytest.mark.parametrize("name", sorted(CORRUPTIONS))
def test_each_bad_input_is_found_and_named(broken, name):
    damage, named, lost = CORRUPTIONS[name]
    damage(broken)
    check = check_dataset(broken)
    assert check.problems, name
    assert any(str(broken / named) == p.path for p in check.problems), [str(p) for p in check.problems]
    total = 40 + (1 if name == "duplicate index" else 0) - (20 if name == "bad header" else 0)
    assert len(check.samples) == total - lost
    runner = CliRunner()
    res = runner.invoke(cli, ["train", str(broken), "--epochs", "1", "--device", "cpu"], prog_name="starnav")
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert lines and all(line.startswith("starnav train: error: ") for line in lines), res.stderr
    assert str(broken / named) in res.stderr
    assert "Traceback" not in res.stderr + res.stdout
    assert "--skip-bad" in lines[-1]


def test_png_integrity_catches_every_single_bit_flip(small):
    blob = (small / "images/0000000_top.png").read_bytes()
    assert png_integrity(blob)[:2] == (32, 32)
    rng = random.Random(0)
    for _ in range(200):
        b = bytearray(blob)
        b[rng.randrange(8, len(b))] ^= 1 << rng.randrange(8)
        with pytest.raises(ValueError):
            png_integrity(bytes(b))


def test_png16_and_exr_datasets_read(tmp_path):
    d16 = make_dataset(tmp_path / "d16", 4, 32, 0, "--png16", "--exr")
    check = check_dataset(d16)
    assert check.ok and len(check.samples) == 4
    img = read_image(check.samples[0].top)
    assert img.shape == (3, 32, 32) and 0 < float(img.max()) <= 1.0
    exr = check_dataset(d16, "exr")
    assert exr.ok and exr.samples[0].top.suffix == ".exr"
    lin = read_image(exr.samples[0].top, "exr")
    assert lin.shape == (3, 32, 32) and float(lin.max()) > 0
    with pytest.raises(DatasetError, match="--exr"):
        check_dataset(make_dataset(tmp_path / "d8", 4, 32), "exr")


# ---------------------------------------------------------------- CLI errors


def _one_line_error(args, must_name):
    res = CliRunner().invoke(cli, args, prog_name="starnav")
    assert res.exit_code == 2, (res.exit_code, res.output, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith(f"starnav {args[0]}: error: ")
    assert must_name in lines[0], lines[0]
    assert res.exception is None or isinstance(res.exception, SystemExit)
    return lines[0]


def test_user_mistakes_give_one_line(small, tmp_path):
    s = str(small)
    empty = tmp_path / "empty"
    (empty / "labels").mkdir(parents=True)
    nolab = tmp_path / "nolabels"
    nolab.mkdir()
    noshard = tmp_path / "noshard"
    shutil.copytree(small / "labels", noshard / "labels")
    _one_line_error(["train", str(tmp_path / "nope")], str(tmp_path / "nope"))
    _one_line_error(["train", str(nolab)], str(nolab / "labels"))
    _one_line_error(["train", str(empty)], str(empty / "labels"))
    _one_line_error(["train", str(noshard)], str(noshard / "shards"))
    _one_line_error(["train", s, "--epochs", "0"], "--epochs")
    _one_line_error(["train", s, "--epochs", "many"], "--epochs")
    _one_line_error(["train", s, "--batch-size", "0"], "--batch-size")
    _one_line_error(["train", s, "--split", "0.5,0.6,0.1"], "--split")
    _one_line_error(["train", s, "--channels", "4"], "--channels")
    _one_line_error(["train", s, "--patience", "0"], "--patience")
    _one_line_error(["train", s, "--lr", "-1"], "--lr")
    _one_line_error(["train", s, "--image-size", "24", "--device", "cpu"], "--image-size")
    _one_line_error(["train", s, "--arch", "resnet5000", "--device", "cpu", "--out", str(tmp_path / "r0")], "--arch")
    _one_line_error(["train", s, "--weights", str(tmp_path / "w.pt"), "--device", "cpu", "--out", str(tmp_path / "r1")],
                    str(tmp_path / "w.pt"))
    _one_line_error(["train", s, "--resume", str(tmp_path / "norun")], str(tmp_path / "norun"))
    _one_line_error(["eval", str(tmp_path / "norun"), s], str(tmp_path / "norun"))
    (tmp_path / "run").mkdir()
    _one_line_error(["eval", str(tmp_path / "run"), s], str(tmp_path / "run" / "best.pt"))
    _one_line_error(["predict", str(tmp_path / "run"), "a.png", "b.png"], str(tmp_path / "run" / "best.pt"))
    (tmp_path / "run" / "best.pt").write_text("garbage")
    _one_line_error(["eval", str(tmp_path / "run"), s], str(tmp_path / "run" / "best.pt"))


def test_real_console_entry_has_no_traceback(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    for cmd, named in (([sys.executable, "-m", "trainer", str(tmp_path / "missing")], str(tmp_path / "missing")),
                       ([sys.executable, "-m", "starnav", "eval", str(tmp_path / "run"), str(tmp_path)], str(tmp_path / "run"))):
        p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
        assert p.returncode == 2, p.stderr
        assert len(p.stderr.strip().splitlines()) == 1 and named in p.stderr, p.stderr
        assert "Traceback" not in p.stderr


def test_starnav_cli_imports_no_torch():
    code = "import sys, starnav.cli.main; assert 'torch' not in sys.modules, 'torch imported'; print('ok')"
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO,
                       env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=60)
    assert p.returncode == 0 and p.stdout.strip() == "ok", p.stderr


def test_weights_from_a_file(tmp_path):
    torch.manual_seed(1)
    a = build_model("resnet18", 3, 4)
    torch.save(a.state_dict(), tmp_path / "w.pt")
    b = build_model("resnet18", 3, 4, str(tmp_path / "w.pt"))
    assert all(torch.equal(a.state_dict()[k], b.state_dict()[k]) for k in a.state_dict())
    with pytest.raises(TrainerError, match="6 channels"):
        build_model("resnet18", 6, 4, str(tmp_path / "w.pt"))
