"""The pose solver with the Moon and planets as beacons (issue 12, item 7), on real `solar` reference renders.

The renders are the generator's own (8-bit sRGB PNG pixels, 512 px, four ecliptic cameras, DE421 bodies
at each sample's epoch); the bound is `starnav observe`'s for the same pose at the solver's measured
centroid noise.  Poses are the solar preset's (seed 0): 4 sees Venus and Jupiter, 7 Jupiter (fore) and
Mars (aft), 26 Mercury, Jupiter and Earth; 12 sees no body, 0 only Saturn.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from starnav.generate import main as generate
from starnav.io.imaging import linear_from_png_pixels
from starnav.observe import general_observability
from starnav.options import resolve
from starnav.probe.poses import pose_of
from starnav.render.reference import ReferenceRenderer
from starnav.sky.ephemeris import format_epoch, parse_epoch
from starnav.sky.stars import load_sky
from starnav.solve.identify import body_position_hypotheses
from starnav.solve.solver import PoseSolver


@pytest.fixture(scope="module")
def solar():
    """The solar preset on the ecliptic4 rig (four cameras, two along the ecliptic), where poses with no body, one
    body and two bodies in view are all common: the poses below were chosen on it."""
    config = resolve({"preset": "solar", "rig": "ecliptic4", "resolution": 512, "n": 1, "out": "unused"})
    sky = load_sky(config)
    return config, sky, ReferenceRenderer(config, sky), PoseSolver(config, sky)


def _images(renderer, pose) -> dict[str, np.ndarray]:
    """Every camera's 8-bit sRGB PNG pixels decoded to linear light (what a dataset holds)."""
    return {cam: linear_from_png_pixels(renderer.encode(renderer.render_planes(pose, cam))) for cam in renderer.cameras}


def _error_km(r, pose) -> float:
    return math.hypot(r.x - pose.x, r.z - pose.z) * 1e6


@pytest.mark.parametrize("index", [4, 7, 26])
def test_two_or_more_bodies_fix_the_position_within_a_few_times_its_bound(solar, index):
    config, sky, renderer, solver = solar
    pose = pose_of(config, index)
    r = solver.solve(_images(renderer, pose), None, pose.epoch_tdb)
    assert r.solved and r.position_observable, (r.status, r.note)
    bound = general_observability(sky, pose, config, r.sigma_px)
    crb = math.hypot(bound["crb_x_km"], bound["crb_z_km"])
    assert len({b.split(":")[1] for b in bound["bodies_in_view"]}) >= 2
    err, sigma = _error_km(r, pose), math.hypot(r.sigma_x, r.sigma_z) * 1e6
    assert crb < 1e5  # the bound itself: tens of thousands of km, not the stars' 1e9
    assert err < 3.0 * crb, (err, crb)
    # its own 1-sigma is honest, and not vacuous (it is wider than the bound where Earth and Moon blend into one blob
    # or a saturated disc is clipped flat: the bound has every body at the stars' centroid noise)
    assert err < 4.0 * sigma and sigma < 3e5, (err, sigma, crb)
    assert len([b for b in r.note.split("bodies: ")[-1].split() if ":" in b]) >= 2
    # attitude and velocity (from aberration) stay at the stars' accuracy
    assert abs((r.yaw_deg - pose.yaw_deg + 180.0) % 360.0 - 180.0) * 3600.0 < 1.0
    assert np.linalg.norm(np.subtract(r.velocity, pose.velocity)) < 2.0


@pytest.mark.parametrize("index, seen", [(12, 0), (0, 1)])
def test_fewer_than_two_bodies_leave_the_position_held_and_unobservable(solar, index, seen):
    config, sky, renderer, solver = solar
    pose = pose_of(config, index)
    bound = general_observability(sky, pose, config, 0.01)
    assert len(bound["bodies_in_view"]) == seen
    r = solver.solve(_images(renderer, pose), None, pose.epoch_tdb)
    assert r.solved and not r.position_observable, (r.status, r.note)
    assert (r.x, r.z, r.y) == tuple(solver.centre)  # held at the range centre
    assert r.sigma_x * 1e6 > 1e8 and r.sigma_z * 1e6 > 1e8  # km: says it is unobservable
    assert "position held" in r.note


def test_a_blinded_camera_is_left_out_and_a_wrong_epoch_never_gives_a_confident_position(solar):
    config, _, renderer, solver = solar
    pose = pose_of(config, 18)  # fore is blinded by the Sun (a saturated frame); aft sees Mars and Jupiter (and Earth)
    images = _images(renderer, pose)
    r = solver.solve(images, None, pose.epoch_tdb)
    assert r.solved and r.position_observable and "camera fore: saturated frame" in r.note
    assert _error_km(r, pose) < 4.0 * math.hypot(r.sigma_x, r.sigma_z) * 1e6
    for days in (-200.0, 365.0):  # the bodies elsewhere: the images are not explained, position held
        wrong = solver.solve(images, None, format_epoch(parse_epoch(pose.epoch_tdb) + days))
        assert wrong.solved and not wrong.position_observable, wrong.note
    assert not solver.solve(images).position_observable  # no epoch, no beacons
    # pose 2: aft blinded, fore sees Jupiter and the Earth 0.67 px from the Moon: one blob, left out, so one body remains
    pose = pose_of(config, 2)
    r = solver.solve(_images(renderer, pose), None, pose.epoch_tdb)
    assert r.solved and not r.position_observable and "camera aft: saturated frame" in r.note, r.note
    assert "fore:earth left out" in r.note and "fore:moon left out (blend" in r.note, r.note


def test_line_of_sight_crossings_recover_a_position():
    probe = np.array([10.0, -20.0, 0.0])
    bodies = np.array([[100.0, 50.0, 1.0], [-30.0, 80.0, -2.0], [0.0, -150.0, 0.5]])
    dirs = (bodies - probe) / np.linalg.norm(bodies - probe, axis=1, keepdims=True)
    hyps = body_position_hypotheses(dirs, bodies, {"x": (-100.0, 100.0), "z": (-100.0, 100.0)}, 0.0)
    assert len(hyps) >= 3
    assert np.sum(np.linalg.norm(hyps - probe, axis=1) < 1e-9) == 3  # each pair of true lines of sight
    assert np.all(hyps[:, 2] == 0.0) and np.all(np.abs(hyps[:, :2]) <= 110.0)


def test_solve_command_reports_the_position_from_the_bodies(tmp_path: Path):
    data = tmp_path / "solar"
    assert generate(["--preset", "solar", "--n", "8", "--resolution", "512", "--out", str(data), "--quiet"]) == 0
    proc = subprocess.run([sys.executable, "-m", "starnav", "solve", str(data), "--quiet"], check=False,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    s = json.loads((data / "solve_all.json").read_text())
    assert s["solved"] == 8 and s["position_fitted"] >= 3  # poses 2, 3, 4 and 7 see two bodies or more
    assert s["position_confident_wrong"] == 0
    assert s["position_error_over_bound_median"] < 2.0
    assert "position from the bodies: fitted for" in proc.stdout
    rows = (data / "solve_all.csv").read_text().splitlines()
    header = rows[0].split(",")
    observable = [int(row.split(",")[header.index("position_observable")]) for row in rows[1:]]
    assert sum(observable) == s["position_fitted"]


@pytest.mark.parametrize("index, body, sigma", [(0, "saturn", 40.0), (1, "mars", 40.0), (25, "venus", 40.0),
                                                (8, "uranus", 30.0), (58, "uranus", 30.0)])
def test_one_body_and_an_uncertain_prior_fix_the_position_across_its_line_of_sight(solar, index, body, sigma):
    """A pose that sees one body: with a prior off by 36e6 km, the position moves to the line's point nearest the prior.

    Saturn, Mars and Venus are told from stars by their flux; Uranus (mag 5.7) by its place, the only candidate in
    the window a 3 x 30e6 km prior allows at 19 AU.
    """
    from starnav.sky.bodies import body_view

    config, _, renderer, solver = solar
    pose = pose_of(config, index)
    truth = np.array([pose.x, pose.z])
    prior_xz = truth + np.array([30.0, -20.0])  # 1e6 km
    prior = np.array([prior_xz[0], prior_xz[1], pose.y, pose.yaw_deg, *pose.velocity])
    images = _images(renderer, pose)
    r = solver.solve(images, prior, pose.epoch_tdb, prior_sigma=(sigma, 5.0))
    assert r.solved and r.position_observable and r.position_fix == "body+prior", (r.status, r.note)
    assert f"{body} and the prior" in r.note
    view = body_view(config, pose)  # the label pose's line of sight to the body (geometry checked against ERFA)
    u = view.unit[view.index(body)][:2]
    u = u / np.linalg.norm(u)
    expected = truth + float((prior_xz - truth) @ u) * u  # the true line's point nearest the prior
    got = np.array([r.x, r.z])
    assert np.linalg.norm(got - expected) * 1e6 < 1e6, (got, expected)  # km; the prior was 3.6e7 km off
    assert np.linalg.norm(got - truth) < np.linalg.norm(prior_xz - truth)
    # its 1-sigma: the prior's along the line, the image's (far smaller) across it
    assert 0.75 * sigma < math.hypot(r.sigma_x, r.sigma_z) < 1.5 * sigma
    if body == "uranus":  # a prior too wide to place a faint body (a 28 px window at 60e6 km) does not use it
        assert not solver.solve(images, prior, pose.epoch_tdb, prior_sigma=(60.0, 5.0)).position_observable
    # an exact prior (no sigma) and no prior keep the position held: one body alone fixes nothing
    assert not solver.solve(images, None, pose.epoch_tdb).position_observable
    assert not solver.solve(images, prior, pose.epoch_tdb).position_observable


def test_a_prior_csv_gives_the_attitude_as_a_yaw_or_a_quaternion(solar, tmp_path):
    from starnav.errors import DatasetError
    from starnav.geometry.frames import matrix_to_quaternion, nearest_yaw_deg, quaternion_to_matrix, yaw_rotation
    from starnav.solve.dataset import read_prior_csv

    _, _, _, solver = solar
    assert solver.yaw_only
    q = matrix_to_quaternion(yaw_rotation(37.5))
    tilted = matrix_to_quaternion(yaw_rotation(200.0) @ quaternion_to_matrix([math.cos(0.05), math.sin(0.05), 0.0, 0.0]))
    path = tmp_path / "prior.csv"
    path.write_text("index,x,z,y,qw,qx,qy,qz,vx,vy,vz\n"
                    f"3,1.5,-2.0,0.0,{q[0]},{q[1]},{q[2]},{q[3]},1.0,2.0,3.0\n"
                    f"4,0.0,0.0,0.0,{tilted[0]},{tilted[1]},{tilted[2]},{tilted[3]},,,\n")
    table = read_prior_csv(path, solver)
    assert table[3][:4] == pytest.approx([1.5, -2.0, 0.0, 37.5])
    assert table[3][4:] == pytest.approx([1.0, 2.0, 3.0])  # the velocity goes on to a solver that fits it
    assert table[4][3] == pytest.approx(200.0) and len(table[4]) == 4  # a small tilt about b1: its nearest yaw
    assert nearest_yaw_deg(yaw_rotation(359.25)) == pytest.approx(359.25)
    path.write_text("index,x,z,yaw_deg\n5,1.0,2.0,12.0\n")
    assert read_prior_csv(path, solver)[5] == pytest.approx([1.0, 2.0, 0.5 * sum(solver.bounds["y"]), 12.0])
    path.write_text("index,x,z,qw,qx,qy,qz\n6,1.0,2.0,0.9,0.1,0.0,0.0\n")
    with pytest.raises(DatasetError, match="line 2.*unit quaternion"):
        read_prior_csv(path, solver)
    path.write_text("index,x,z\n6,1.0,2.0\n")
    with pytest.raises(DatasetError, match="yaw_deg or qw,qx,qy,qz"):
        read_prior_csv(path, solver)


def test_the_whole_ecliptic_in_view_fixes_most_positions_lost_in_space():
    """ecliptic6 (six 60 deg cameras around the ecliptic): most poses show two or more bodies, and the solver fixes them."""
    config = resolve({"preset": "solar", "rig": "ecliptic6", "resolution": 256, "n": 1, "out": "unused"})
    sky = load_sky(config)
    renderer, solver = ReferenceRenderer(config, sky), PoseSolver(config, sky)
    fixed = 0
    for index in range(6):
        pose = pose_of(config, index)
        r = solver.solve(_images(renderer, pose), None, pose.epoch_tdb)
        assert r.solved, r.status
        if r.position_observable:
            fixed += 1
            assert r.position_fix == "bodies"
            err, sigma = _error_km(r, pose), math.hypot(r.sigma_x, r.sigma_z) * 1e6
            assert err < 5.0 * sigma and err < 2e6, (index, err, sigma, r.note)  # km; the range is 2e8 km across
        else:
            assert math.hypot(r.sigma_x, r.sigma_z) * 1e6 > 1e8  # held, and says so
    assert fixed >= 4


@pytest.mark.parametrize("index", [1, 2, 3])
def test_lost_in_space_at_2048_px_starts_from_the_median_vote_and_ignores_a_washed_out_camera(index):
    """At 2048 px a 2 deg yaw bin is 62 px, beyond the first 16 px gate: lost in space starts from the cell's median
    yaw (these poses failed with 2-5 stars matched from the bin's centre).  Pose 2's az060 is washed out by the Sun's
    glare (0 detections, not a saturated frame): a bright planet predicted there is not demanded."""
    config = resolve({"preset": "solar", "resolution": 2048, "seed": 31, "n": 1, "out": "unused"})
    sky = load_sky(config)
    renderer, solver = ReferenceRenderer(config, sky), PoseSolver(config, sky)
    pose = pose_of(config, index)
    r = solver.solve(_images(renderer, pose), None, pose.epoch_tdb)
    assert r.solved, (r.status, r.note)
    assert abs((r.yaw_deg - pose.yaw_deg + 180.0) % 360.0 - 180.0) * 3600.0 < 1.0
    assert r.position_observable, r.note
    assert _error_km(r, pose) < 5.0 * math.hypot(r.sigma_x, r.sigma_z) * 1e6, r.note


@pytest.mark.parametrize("index", [0, 1, 2, 3])
def test_the_solar_preset_fixes_the_position_at_its_own_honest_sigma(index):
    """The solar preset (ecliptic6) at 512 px: the bodies' centres of figure fitted in the images (phase, saturated cores,
    neighbours; solve/body_measure.py) fix the position within a few of the fit's own 1-sigma, which is below the bound
    at the stars' centroid noise (bright bodies are measured better than stars), and the note says how each was centred."""
    config = resolve({"preset": "solar", "resolution": 512, "n": 1, "out": "unused"})
    sky = load_sky(config)
    renderer, solver = ReferenceRenderer(config, sky), PoseSolver(config, sky)
    pose = pose_of(config, index)
    r = solver.solve(_images(renderer, pose), None, pose.epoch_tdb)
    assert r.solved and r.position_observable, (r.status, r.note)
    err, sigma = _error_km(r, pose), math.hypot(r.sigma_x, r.sigma_z) * 1e6
    bound = general_observability(sky, pose, config, r.sigma_px)
    assert err < 4.0 * sigma, (err, sigma, r.note)
    assert sigma < math.hypot(bound["crb_x_km"], bound["crb_z_km"]), (sigma, r.note)
    used = [t for t in r.note.split("bodies: ")[-1].split() if "[" in t]
    assert len(used) >= 2 and all(t.split("[")[1].split(",")[0] in ("psf", "limb", "saturated") for t in used), r.note
