"""The pose solver on exact centroids, noisy centroids, real reference renders and bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from starnav.generate import main as generate
from starnav.geometry.frames import CAMERAS
from starnav.io.imaging import linear_from_png_pixels
from starnav.observe import pose_observability
from starnav.options import resolve
from starnav.probe.poses import sample_pose
from starnav.render.reference import ReferenceRenderer
from starnav.sky.stars import load_sky
from starnav.solve.components import _label_components_numpy, label_components
from starnav.solve.detect import Detections
from starnav.solve.solver import MIN_STARS, PoseSolver

RES = 256


@pytest.fixture(scope="module")
def setup():
    config = resolve({"n": 1, "out": "unused", "resolution": RES})
    sky = load_sky(config)
    return config, sky, ReferenceRenderer(config, sky)


def _truth(pose) -> np.ndarray:
    return np.array([pose.x, pose.z, pose.y, pose.yaw_deg])


def _yaw_err(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


class ExactSolver(PoseSolver):
    """A solver whose detections are given (projected catalogue positions, optionally with noise)."""

    given: dict[str, Detections] = {}

    def detect(self, image):  # the camera is recovered from the fake image's marker value
        return self.given[CAMERAS[int(round(image[0, 0, 0] * 100))]]


def _exact_detections(solver, pose, noise: float = 0.0, rng=None) -> dict[str, Detections]:
    out = {}
    for cam in CAMERAS:
        col, row, inside = solver.model.pixels(_truth(pose), cam, np.arange(len(solver.sky)))
        idx = np.flatnonzero(inside)
        c, r = col[idx], row[idx]
        if noise:
            c, r = c + rng.normal(0, noise, c.size), r + rng.normal(0, noise, r.size)
        f = solver.sky.flux[idx]
        out[cam] = Detections(c, r, f, f, np.ones(idx.size, dtype=np.int64), np.zeros(idx.size, dtype=bool))
    return out


def _marked_images() -> dict[str, np.ndarray]:
    """Blank frames whose pixel value (0.01 x camera number) tells ExactSolver which camera it sees."""
    return {cam: np.full((RES, RES, 3), 0.01 * k) for k, cam in enumerate(CAMERAS)}


def test_exact_centroids_give_the_exact_pose(setup):
    config, sky, _ = setup
    solver = ExactSolver(config, sky)
    for i in range(3):
        pose = sample_pose(config.seed, i, config.sampler, config.position_range)
        solver.given = _exact_detections(solver, pose)
        images = _marked_images()
        for prior in (None, _truth(pose) + np.array([3.0, -2.0, 0.0, 0.5])):
            r = solver.solve(images, prior)
            assert r.solved, r.status
            assert abs(r.x - pose.x) * 1e6 < 1.0 and abs(r.z - pose.z) * 1e6 < 1.0  # km
            assert _yaw_err(r.yaw_deg, pose.yaw_deg) * 3600 < 1e-3


def test_noisy_centroids_land_within_the_bounds_spread(setup):
    """White centroid noise of 0.05 px: errors scatter as the Cramer-Rao bound of starnav observe says."""
    config, sky, _ = setup
    solver = ExactSolver(config, sky)
    rng = np.random.default_rng(7)
    z = []
    for i in range(12):
        pose = sample_pose(config.seed, 100 + i, config.sampler, config.position_range)
        solver.given = _exact_detections(solver, pose, 0.05, rng)
        r = solver.solve(_marked_images(), _truth(pose))
        assert r.solved, r.status
        bound = pose_observability(sky, pose, config, 0.05)
        # the fit's own 1-sigma is the bound (same stars up to the crowding cut, same noise)
        assert 0.7 < r.sigma_x * 1e6 / bound.crb_x_km < 2.0
        z += [(r.x - pose.x) / r.sigma_x, (r.z - pose.z) / r.sigma_z, ((r.yaw_deg - pose.yaw_deg + 180) % 360 - 180) / r.sigma_yaw_deg]
    z = np.array(z)
    assert np.all(np.abs(z) < 4.5)
    assert 0.5 < np.sqrt(np.mean(z**2)) < 1.6


def _render(renderer, pose) -> dict[str, np.ndarray]:
    """8-bit sRGB PNG pixels of both cameras, decoded to linear light (what a dataset holds)."""
    return {cam: linear_from_png_pixels(renderer.encode(renderer.render_planes(pose, cam))) for cam in CAMERAS}


def test_real_renders_lost_in_space_and_with_prior_agree(setup):
    config, sky, renderer = setup
    solver = PoseSolver(config, sky)
    for i in range(2):
        pose = sample_pose(config.seed, 200 + i, config.sampler, config.position_range)
        images = _render(renderer, pose)
        lost = solver.solve(images)
        prior = solver.solve(images, _truth(pose) + np.array([4.0, 4.0, 0.0, 1.0]))
        assert lost.solved and prior.solved, (lost.status, prior.status)
        assert lost.mode == "lost-in-space" and prior.mode == "prior"
        for r in (lost, prior):
            bound = pose_observability(sky, pose, config, max(r.sigma_px, 0.01))
            assert np.hypot(r.x - pose.x, r.z - pose.z) * 1e6 < 6 * np.hypot(bound.crb_x_km, bound.crb_z_km)
            assert _yaw_err(r.yaw_deg, pose.yaw_deg) * 3600 < 6 * bound.crb_yaw_arcsec + 0.5
        assert abs(lost.x - prior.x) * 1e6 < 50 and _yaw_err(lost.yaw_deg, prior.yaw_deg) * 3600 < 0.05
        assert lost.position_fix == prior.position_fix == "stars"  # the sphere's stars fix the position


def test_physical_sky_solves_yaw_and_calls_position_unobservable():
    config = resolve({"n": 1, "out": "unused", "resolution": RES, "preset": "physical"})
    sky = load_sky(config)
    renderer, solver = ReferenceRenderer(config, sky), PoseSolver(config, sky)
    pose = sample_pose(config.seed, 3, config.sampler, config.position_range)
    r = solver.solve(_render(renderer, pose))
    assert r.solved and not r.position_observable and r.position_fix == ""
    assert _yaw_err(r.yaw_deg, pose.yaw_deg) * 3600 < 5.0
    assert r.sigma_x * 1e6 >= 1e7 and r.sigma_z * 1e6 >= 1e7  # km: never a confident position


def test_bad_frames_get_a_status_never_a_wrong_pose(setup):
    config, sky, renderer = setup
    solver = PoseSolver(config, sky)
    pose = sample_pose(config.seed, 5, config.sampler, config.position_range)
    good = _render(renderer, pose)
    blank = {c: np.zeros((RES, RES, 3)) for c in CAMERAS}
    assert solver.solve(blank).status == f"failed: 0 stars detected, {MIN_STARS} needed"
    white = {c: np.ones((RES, RES, 3)) for c in CAMERAS}
    assert solver.solve(white).status.startswith("failed: camera top: saturated frame")
    small = {c: good[c][:128, :128] for c in CAMERAS}
    assert "image is 128x128 px" in solver.solve(small).status
    # mirrored sky (columns flipped): rejected, with and without a prior
    mirrored = {c: good[c][:, ::-1] for c in CAMERAS}
    for prior in (None, _truth(pose)):
        r = solver.solve(mirrored, prior)
        assert not r.solved and r.status.startswith("failed: no consistent pose"), r.status
    # a frame of another field of view (40 deg rendered, 60 deg assumed)
    narrow = resolve({"n": 1, "out": "unused", "resolution": RES, "fov_deg": 40.0})
    other = ReferenceRenderer(narrow, load_sky(narrow))
    r = solver.solve(_render(other, pose))
    assert not r.solved, r.status
    # one camera black: the other camera alone still solves, and the note says so
    one = {"top": good["top"], "bottom": np.zeros((RES, RES, 3))}
    r = solver.solve(one)
    assert r.solved and r.matched["bottom"] == 0 and "camera bottom: 0 stars detected" in r.note
    assert abs(r.x - pose.x) * 1e6 < 50_000
    # too few stars: only the two brightest of each image
    sparse = {}
    for c in CAMERAS:
        img = good[c].copy()
        det = solver.detect(img)
        keep = np.zeros(img.shape[:2], dtype=bool)
        for k in det.order()[:2]:
            r0, c0 = int(det.row[k]), int(det.col[k])
            keep[max(r0 - 2, 0):r0 + 3, max(c0 - 2, 0):c0 + 3] = True
        img[~keep] = 0.0
        sparse[c] = img
    r = solver.solve(sparse)
    found = sum(r.detected.values())
    assert found < MIN_STARS and r.status == f"failed: {found} stars detected, {MIN_STARS} needed", r.status


def test_label_components_scipy_equals_numpy_fallback():
    rng = np.random.default_rng(3)
    for density in (0.05, 0.3, 0.6):
        m = rng.random((40, 50)) < density
        for conn in (4, 8):
            a, na = label_components(m, conn)
            b, nb = _label_components_numpy(m, conn)
            assert na == nb and np.array_equal(a, b)


def test_solve_command_on_a_generated_dataset(tmp_path: Path):
    data = tmp_path / "d"
    assert generate(["--n", "4", "--resolution", str(RES), "--out", str(data), "--quiet"]) == 0
    proc = subprocess.run([sys.executable, "-m", "starnav", "solve", str(data), "--workers", "2"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((data / "solve_all.json").read_text())
    assert summary["n"] == 4 and summary["solved"] == 4 and summary["success_rate"] == 1.0
    assert summary["distance_model"] == "sphere" and summary["position_observable"] is True
    for key in ("position_rmse_km", "position_median_km", "yaw_rmse_arcsec", "yaw_median_arcsec", "seconds_per_pair",
                "crb_x_km", "crb_z_km", "crb_yaw_arcsec"):
        assert summary[key] is not None and summary[key] > 0, key
    assert summary["position_rmse_km"] < 6 * summary["crb_position_km"]
    rows = (data / "solve_all.csv").read_text().splitlines()
    assert len(rows) == 5 and rows[0].startswith("index,x,z,y,yaw_deg,sigma_x_km")
    # a labels prior and a predictions CSV prior
    prior = tmp_path / "prior.csv"
    prior.write_text("index,x,z,yaw_deg\n" + "\n".join(f"{i},0,0,0" for i in range(4)) + "\n")
    proc = subprocess.run([sys.executable, "-m", "starnav", "solve", str(data), "--prior", str(prior), "--quiet"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert json.loads((data / "solve_all.json").read_text())["solved"] == 4


@pytest.mark.parametrize("args, names", [
    (["nowhere"], "nowhere"),
    (["{data}", "--workers", "0"], "--workers"),
    (["{data}", "--prior", "{bad}"], "line 2"),
    (["{data}", "--split", "bogus"], "--split"),
    (["{data}", "--limit", "-1"], "--limit"),
])
def test_solve_usage_errors_are_one_line(tmp_path: Path, args, names):
    data = tmp_path / "d"
    assert generate(["--n", "1", "--resolution", "32", "--out", str(data), "--quiet"]) == 0
    bad = tmp_path / "bad.csv"
    bad.write_text("index,x,z,yaw_deg\n0,abc,0,0\n")
    argv = [a.format(data=data, bad=bad) for a in args]
    proc = subprocess.run([sys.executable, "-m", "starnav", "solve", *argv], capture_output=True, text=True, timeout=120)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and names in lines[0] and "Traceback" not in proc.stderr, proc.stderr


def test_png_with_paeth_rows_decodes_the_same_through_pillow(tmp_path: Path):
    """Blender writes Average/Paeth rows; the fast (Pillow) path must give exactly the numpy decoder's pixels."""
    import io
    import zlib

    from PIL import Image

    from starnav.io import png as pngio

    rng = np.random.default_rng(5)
    img = (np.cumsum(rng.integers(0, 3, size=(64, 80, 3)), axis=1) % 256).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    blob = buf.getvalue()
    at = blob.index(b"IDAT") + 4
    raw = zlib.decompress(blob[at:at + int.from_bytes(blob[at - 8:at - 4], "big")])
    filters = np.frombuffer(raw, dtype=np.uint8)[:: 80 * 3 + 1]
    assert np.any(filters >= 3)  # the file really has Average or Paeth rows
    fast = pngio.decode_png(blob)
    slow = pngio._unfilter(np.frombuffer(raw, dtype=np.uint8).reshape(64, -1), 64, 80 * 3, 3, "x").reshape(64, 80, 3)
    assert np.array_equal(fast, img) and np.array_equal(slow, img)


def test_analytic_jacobian_matches_central_differences(setup):
    """The seed geometry's analytic derivatives equal central differences of the camera model's projection."""
    from starnav.solve.fit import CameraMatches, PoseModel

    config, sky, _ = setup
    model = PoseModel(sky, config.resolution, config.fov_deg)
    pose = sample_pose(config.seed, 7, config.sampler, config.position_range)
    theta = _truth(pose)
    matches = {}
    for cam in CAMERAS:
        col, row, inside = model.pixels(theta, cam, np.arange(len(sky)))
        idx = np.flatnonzero(inside)
        matches[cam] = CameraMatches(col[idx], row[idx], idx)
    analytic = model.jacobian(theta, matches)
    model.seed_geometry = False  # the same cameras through CameraModel.project, differentiated numerically
    numeric = model.jacobian(theta, matches)
    scale = np.max(np.abs(numeric), axis=0)
    assert analytic.shape == numeric.shape and np.all(np.max(np.abs(analytic - numeric), axis=0) < 1e-5 * scale)
