"""`starnav data check`: each planted defect is named, a sound dataset passes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from starnav.io.png import write_png

REPO = Path(__file__).resolve().parents[1]


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "starnav", *args], capture_output=True, text=True, cwd=REPO)


@pytest.fixture()
def dataset(tmp_path: Path) -> Path:
    d = tmp_path / "d"
    for offset in ("0", "4"):
        proc = run("gen", "--n", "4", "--offset", offset, "--out", str(d), "--resolution", "32", "--quiet")
        assert proc.returncode == 0, proc.stderr
    return d


def edit_csv(path: Path, fn) -> None:
    lines = path.read_text().splitlines()
    path.write_text("\n".join(fn(lines)) + "\n")


def test_sound_dataset_passes(dataset: Path, tmp_path: Path) -> None:
    proc = run("data", "check", str(dataset), "--expect", "8", "--json", str(tmp_path / "s.json"))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "8 good pairs in 2 shards; 0 gaps, 0 duplicates, 0 bad files, 0 problems -> OK" in proc.stdout
    assert json.loads((tmp_path / "s.json").read_text())["ok"] is True


def test_gap_and_expect(dataset: Path) -> None:
    edit_csv(dataset / "labels" / "0000004.csv", lambda ls: [ls[0]] + ls[2:])  # drop index 4
    proc = run("data", "check", str(dataset))
    assert proc.returncode == 1 and "1 missing index(es): 4" in proc.stdout
    proc = run("data", "check", str(dataset), "--expect", "10")
    assert proc.returncode == 1 and "missing index(es): 4, 8..9" in proc.stdout


def test_duplicate_row(dataset: Path) -> None:
    edit_csv(dataset / "labels" / "0000000.csv", lambda ls: ls + [ls[2]])
    proc = run("data", "check", str(dataset))
    assert proc.returncode == 1 and "duplicate index 1" in proc.stdout and "1 duplicates" in proc.stdout


@pytest.mark.parametrize("defect,needle", [("truncate", "truncated PNG"), ("delete", "missing image file"),
                                           ("resize", "64x64 px, the manifest says 32x32"), ("garbage", "not a PNG")])
def test_bad_image_is_named(dataset: Path, defect: str, needle: str) -> None:
    img = dataset / "images" / "0000005_bottom.png"
    if defect == "truncate":
        img.write_bytes(img.read_bytes()[:60])
    elif defect == "delete":
        img.unlink()
    elif defect == "resize":
        write_png(img, np.zeros((64, 64, 3), np.uint8))
    else:
        img.write_bytes(b"hello, not an image")
    proc = run("data", "check", str(dataset))
    assert proc.returncode == 1
    line = next(ln for ln in proc.stdout.splitlines() if "0000005_bottom.png" in ln)
    assert needle in line and "labels/0000004.csv line 3" in line
    assert "1 bad files" in proc.stdout


def test_nan_label_and_config_mismatch(dataset: Path) -> None:
    edit_csv(dataset / "labels" / "0000000.csv", lambda ls: [ls[0], ls[1].replace(ls[1].split(",")[1], "nan", 1)] + ls[2:])
    manifest = dataset / "shards" / "0000004.json"
    m = json.loads(manifest.read_text())
    m["config"]["fov_deg"] = 45.0
    manifest.write_text(json.dumps(m))
    proc = run("data", "check", str(dataset))
    assert proc.returncode == 1
    assert "x=nan is not finite" in proc.stdout or "x=nan" in proc.stdout
    assert "0000004.json: config differs" in proc.stdout and "fov_deg" in proc.stdout


def test_not_a_dataset_is_one_line(tmp_path: Path) -> None:
    proc = run("data", "check", str(tmp_path / "nothing"))
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1 and "nothing" in proc.stderr
