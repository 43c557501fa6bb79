"""The hybrid's search window: an uncertain prior (a network's pose) restricts lost in space's search.

On real 256 px reference renders, a prior off by a realistic network error (tens of 1e6 km,
several degrees: outside the first association gate, so refining it as a single start fails)
must give lost in space's pose from the window alone, with no fallback; a prior whose yaw lies
outside its window must fall back to the full search and still give that pose; an exact prior
(no sigma) must keep the single-start path.
"""

from __future__ import annotations

import csv
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import starnav.solve.solver as solve_module
from starnav.geometry.frames import CAMERAS
from starnav.io.imaging import linear_from_png_pixels
from starnav.options import resolve
from starnav.probe.poses import sample_pose
from starnav.render.reference import ReferenceRenderer
from starnav.sky.stars import load_sky
from starnav.solve.dataset import parse_prior_sigma
from starnav.solve.identify import GRID_STEP_RAD, _position_grid, _reach, window_grid
from starnav.solve.solver import PoseSolver

RES = 256
NETWORK_ERROR = np.array([22.0, -17.0, 0.0, 6.5])
"""A prior's offset (x, z in 1e6 km, y, yaw deg) like the README's ResNet-18's: 28e6 km and 6.5 deg (its p95 is 7 deg)."""
NETWORK_SIGMA = (17.5, 3.1)
"""That network's validation 1-sigma: 24.7e6 km RMSE over two axes, 2.45 deg MAE as a normal sigma."""


def _yaw_err(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


def _render(renderer, pose) -> dict[str, np.ndarray]:
    return {cam: linear_from_png_pixels(renderer.encode(renderer.render_planes(pose, cam))) for cam in CAMERAS}


@pytest.fixture(scope="module", params=["default", "physical"])
def preset(request):
    config = resolve({"n": 1, "out": "unused", "resolution": RES, "preset": request.param})
    sky = load_sky(config)
    renderer, solver = ReferenceRenderer(config, sky), PoseSolver(config, sky)
    poses = [sample_pose(config.seed, 300 + i, config.sampler, config.position_range) for i in range(3)]
    return config, solver, [(p, _render(renderer, p)) for p in poses]


def _truth(pose) -> np.ndarray:
    return np.array([pose.x, pose.z, pose.y, pose.yaw_deg])


def _same_pose(solver, a, b) -> bool:
    position = not solver.position_free or math.hypot(a.x - b.x, a.z - b.z) * 1e6 < 50.0  # km
    return a.solved and b.solved and position and _yaw_err(a.yaw_deg, b.yaw_deg) * 3600 < 0.05


def test_a_network_sized_prior_error_gives_lost_in_space_pose_from_the_window(preset):
    _, solver, rendered = preset
    single_start_failed = 0
    for pose, images in rendered:
        prior = _truth(pose) + NETWORK_ERROR
        lost = solver.solve(images)
        window = solver.solve(images, prior, prior_sigma=NETWORK_SIGMA)
        single = solver.solve(images, prior)  # the former hybrid: the prior as one start, then lost in space
        assert lost.solved and lost.mode == "lost-in-space", lost.status
        assert window.mode == "prior" and "rejected" not in window.note, (window.status, window.note)
        assert _same_pose(solver, lost, window), (lost.x, window.x, lost.yaw_deg, window.yaw_deg)
        assert _same_pose(solver, lost, single)
        single_start_failed += single.mode == "lost-in-space after prior"
        if not solver.position_free:  # the real sky: the position stays the prior's, as with any prior
            assert (window.x, window.z) == (prior[0], prior[1])
    # the offset is large enough that a single start from it fails (the case the window is for)
    assert single_start_failed >= 1


def test_a_prior_outside_its_window_falls_back_to_lost_in_space(preset):
    _, solver, rendered = preset
    pose, images = rendered[0]
    prior = _truth(pose) + np.array([0.0, 0.0, 0.0, 40.0])  # 40 deg off, the window is +-9.3 deg
    r = solver.solve(images, prior, prior_sigma=NETWORK_SIGMA)
    assert r.mode == "lost-in-space after prior" and "prior window rejected" in r.note, (r.mode, r.note)
    assert _same_pose(solver, solver.solve(images), r)


def test_an_exact_prior_keeps_the_single_start(preset, monkeypatch):
    _, solver, rendered = preset
    pose, images = rendered[1]

    def no_window(*args, **kwargs):
        raise AssertionError("an exact prior (no sigma) must not search a window")

    monkeypatch.setattr(solve_module, "window_search", no_window)
    r = solver.solve(images, _truth(pose))
    assert r.solved and r.mode == "prior"


def test_window_grid_is_lost_in_space_grid_spacing_around_the_prior():
    config = resolve({"n": 1, "out": "unused", "resolution": RES})
    sky = load_sky(config)
    bounds = PoseSolver(config, sky).bounds
    reach = _reach(bounds)
    shift = float(np.max(np.arcsin(np.minimum(1.0, reach / sky.distance))))
    full = _position_grid(bounds, shift, reach)
    step = GRID_STEP_RAD * reach / shift
    grid = window_grid(bounds, shift, reach, np.array([10.0, -20.0]), 3 * 17.5)
    assert np.allclose(grid[0], [10.0, -20.0])  # the prior's own position first
    assert len(grid) == (2 * int(3 * 17.5 // step) + 1) ** 2 < len(full) / 3
    assert np.allclose(np.diff(np.unique(grid[:, 0])), step)
    edge = window_grid(bounds, shift, reach, np.array([130.0, 99.0]), 3 * 17.5)  # a prior beyond the range: clipped
    assert edge[:, 0].max() <= bounds["x"][1] and edge[:, 1].max() <= bounds["z"][1] and np.allclose(edge[0], [100.0, 99.0])
    assert len(window_grid(bounds, 0.0, reach, np.array([10.0, -20.0]), 50.0)) == 1  # unobservable position: one point


def test_prior_sigma_from_the_command_line_and_the_validation_metrics(tmp_path: Path):
    from starnav.errors import ConfigError
    from trainer.refine import prior_sigma, run_prior_sigma

    assert parse_prior_sigma("none") is None
    assert parse_prior_sigma("2.5e7,3") == pytest.approx((25.0, 3.0))
    for bad in ("3", "a,b", "-1,3", "1e7,0"):
        with pytest.raises(ConfigError, match="--prior-sigma"):
            parse_prior_sigma(bad)
    pos, yaw = prior_sigma({"val_position_rmse_km": 24746751.7, "val_yaw_mae_deg": 2.45})
    assert pos == pytest.approx(24.7467517 / math.sqrt(2)) and yaw == pytest.approx(2.45 * math.sqrt(math.pi / 2))
    assert prior_sigma({"val_position_rmse_km": "nan", "val_yaw_mae_deg": 2.0}) is None and prior_sigma(None) is None
    run = tmp_path / "run"
    run.mkdir()
    with open(run / "metrics.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["epoch", "train_loss", "val_loss", "val_position_rmse_km", "val_yaw_mae_deg"])
        w.writerows([[1, 0.2, 0.07, 4e7, 12.0], [2, 0.1, 0.02, 2e7, 2.0], [3, 0.05, 0.03, 3e7, 3.0]])
    assert run_prior_sigma(run) == pytest.approx((20.0 / math.sqrt(2), 2.0 * math.sqrt(math.pi / 2)))  # best epoch: 2
    assert run_prior_sigma(tmp_path / "nowhere") is None
    from trainer.refine import checkpoint_prior_sigma

    history = [{"epoch": 1, "val_position_rmse_km": 4e7, "val_yaw_mae_deg": 12.0},
               {"epoch": 2, "val_position_rmse_km": 2e7, "val_yaw_mae_deg": 2.0}]
    assert checkpoint_prior_sigma({"epoch": 1, "history": history}) == pytest.approx(prior_sigma(history[0]))
    assert checkpoint_prior_sigma({"epoch": 2, "history": history})[0] == pytest.approx(20.0 / math.sqrt(2))
    assert checkpoint_prior_sigma({"epoch": 3}) is None  # no history: the prior is refined as exact


def test_solve_command_with_a_prior_sigma(tmp_path: Path):
    from starnav.generate import main as generate

    data = tmp_path / "d"
    assert generate(["--n", "3", "--resolution", str(RES), "--out", str(data), "--quiet"]) == 0
    rows = []
    for f in sorted((data / "labels").glob("*.csv")):
        with open(f, newline="") as fh:
            rows += list(csv.DictReader(fh))
    prior = tmp_path / "prior.csv"
    prior.write_text("index,x,z,yaw_deg\n" + "\n".join(
        f"{r['index']},{float(r['x']) + 20},{float(r['z']) - 15},{float(r['yaw_deg']) + 5}" for r in rows) + "\n")
    out = tmp_path / "s.json"
    proc = subprocess.run([sys.executable, "-m", "starnav", "solve", str(data), "--prior", str(prior), "--prior-sigma",
                           "2.5e7,3", "--json", str(out), "--out", str(tmp_path / "s.csv")],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    import json

    summary = json.loads(out.read_text())
    assert summary["solved"] == 3 and summary["prior_sigma_km"] == pytest.approx(2.5e7) and summary["prior_sigma_yaw_deg"] == 3
    assert "prior window" in proc.stdout
    bad = subprocess.run([sys.executable, "-m", "starnav", "solve", str(data), "--prior-sigma", "x"],
                         capture_output=True, text=True, timeout=120)
    lines = [ln for ln in bad.stderr.splitlines() if ln.strip()]
    assert bad.returncode == 2 and len(lines) == 1 and "--prior-sigma" in lines[0], bad.stderr
