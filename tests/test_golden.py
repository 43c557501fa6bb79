"""Golden outputs: 30 pairs of each built-in sensor and of the solar and tracker3 configurations, pixel for pixel.

The fixture ``tests/fixtures/golden_pipeline.json`` was written by ``python tests/test_golden.py``
on commit b51167e, before the house was rebuilt; every later version must render the same
labels byte for byte and the same decoded pixels.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FIXTURE = REPO / "tests" / "fixtures" / "golden_pipeline.json"

CASES: dict[str, list[str]] = {
    "ideal": ["--n", "30", "--resolution", "64", "--seed", "3"],
    "startracker": ["--n", "30", "--resolution", "64", "--sensor", "startracker", "--seed", "4"],
    "cheap": ["--n", "30", "--resolution", "64", "--sensor", "cheap", "--seed", "5"],
    "solar": ["--n", "30", "--resolution", "64", "--preset", "solar", "--seed", "6"],
    "tracker3": ["--n", "30", "--preset", "physical", "--rig", "tracker3", "--attitude", "uniform", "--seed", "7"],
}


def capture(case: str, out: Path) -> dict:
    """Generate one case into ``out``; the labels CSV's text and each image's decoded-pixel SHA-256."""
    from starnav.generate import main as generate
    from starnav.io.png import read_png

    assert generate(CASES[case] + ["--out", str(out), "--quiet"]) == 0
    labels = "".join(p.read_text() for p in sorted((out / "labels").glob("*.csv")))
    pixels = {p.name: hashlib.sha256(read_png(p).tobytes()).hexdigest() for p in sorted((out / "images").glob("*.png"))}
    return {"labels_sha256": hashlib.sha256(labels.encode()).hexdigest(), "pixels_sha256": pixels}


@pytest.mark.parametrize("case", sorted(CASES))
def test_outputs_are_the_golden_ones(tmp_path, case):
    golden = json.loads(FIXTURE.read_text())[case]
    got = capture(case, tmp_path / case)
    assert got["labels_sha256"] == golden["labels_sha256"]
    assert len(got["pixels_sha256"]) == len(golden["pixels_sha256"]) >= 60
    differing = [name for name, digest in golden["pixels_sha256"].items() if got["pixels_sha256"].get(name) != digest]
    assert not differing, differing


if __name__ == "__main__":  # python tests/test_golden.py: rewrite the fixture from this checkout
    import tempfile

    sys.path.insert(0, str(REPO))
    with tempfile.TemporaryDirectory() as tmp:
        FIXTURE.write_text(json.dumps({c: capture(c, Path(tmp) / c) for c in CASES}, indent=1, sort_keys=True) + "\n")
    print(f"wrote {FIXTURE}")
