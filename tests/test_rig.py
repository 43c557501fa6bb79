"""The general probe: camera rigs, attitudes, velocity and aberration, the general labels, and the seed kept as it was."""

from __future__ import annotations

import hashlib
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from starnav.data.check import check_dataset
from starnav.errors import ConfigError
from starnav.generate import main as generate
from starnav.geometry.frames import CameraModel, aberrate, mount_from, project, quaternion_to_matrix, yaw_rotation
from starnav.geometry.rigs import BUILTIN_RIGS, builtin_rig, load_rig_file
from starnav.io.png import read_png
from starnav.options import resolve
from starnav.probe.poses import sample_pose
from starnav.render.reference import ReferenceRenderer
from starnav.sky.stars import load_sky
from starnav.solve.compare import match, triangle_orientation
from starnav.solve.detect import detect_stars

REPO = Path(__file__).resolve().parents[1]
GOLDEN = json.loads((REPO / "tests" / "fixtures" / "golden_v0_1.json").read_text())


@pytest.mark.parametrize("preset", ["default", "seed", "physical"])
def test_presets_render_as_version_0_1(tmp_path, preset):
    """Same labels byte for byte and the same decoded pixels as version 0.1 (fixture written by commit f7d39ff)."""
    out = tmp_path / preset
    assert generate(["--n", "4", "--offset", "2", "--resolution", "64", "--preset", preset, "--out", str(out), "--quiet"]) == 0
    assert (out / "labels" / "0000002.csv").read_text() == GOLDEN[preset]["labels"]
    for name, digest in GOLDEN[preset]["pixels_sha256"].items():
        assert hashlib.sha256(read_png(out / "images" / name).tobytes()).hexdigest() == digest, name


def test_seed_rig_camera_model_is_the_seed_projection_exactly():
    rng = np.random.default_rng(0)
    d = rng.normal(size=(500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    rig = builtin_rig("seed", 512, 60.0)
    for yaw in (0.0, 37.25, 301.0):
        for cam in rig.cameras:
            a = cam.project(d, yaw_rotation(yaw))
            b = project(d, yaw, cam.name, 512, 60.0)
            for x, y in zip(a, b):
                assert np.array_equal(x, y)


def test_aberration_matches_erfa_and_the_first_order_shift():
    """At 30 km/s the largest shift is v/c = 20.6 arcsec; directions agree with ERFA's ab() (no light deflection)."""
    import erfa

    rng = np.random.default_rng(1)
    u = rng.normal(size=(2000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.array([30.0, 0.0, 0.0])
    out = aberrate(u, v)
    beta = v / 299792.458
    bm1 = math.sqrt(1 - beta @ beta)
    ref = np.array([erfa.ab(p, beta, 1e12, bm1) for p in u])  # s = 1e12 au: no gravitational term
    assert np.max(np.linalg.norm(out - ref, axis=1)) < 1e-12
    shift = np.degrees(np.arccos(np.clip((out * u).sum(1), -1, 1))) * 3600
    sin_theta = np.linalg.norm(np.cross(u, [1.0, 0.0, 0.0]), axis=1)
    first_order = np.degrees(np.linalg.norm(beta) * sin_theta) * 3600
    assert np.max(np.abs(shift - first_order)) < 1e-3
    assert abs(shift.max() - 20.64) < 0.01 and aberrate(u, None) is u


def test_distorted_non_square_camera_round_trips():
    cam = CameraModel("c", mount_from([0.3, -0.5, 0.8], [0, 0, 1]), 640, 400, 40.0, 26.0, k1=-0.05, k2=0.01, p1=1e-3, p2=-5e-4)
    att = quaternion_to_matrix(np.array([0.9, 0.1, -0.3, 0.2]) / np.linalg.norm([0.9, 0.1, -0.3, 0.2]))
    rng = np.random.default_rng(2)
    col, row = rng.uniform(0, 640, 300), rng.uniform(0, 400, 300)
    d = cam.unproject(col, row, att)
    c2, r2, inside = cam.project(d, att)
    assert inside.all() and np.max(np.hypot(c2 - col, r2 - row)) < 1e-6


@pytest.mark.parametrize("name", BUILTIN_RIGS)
def test_every_camera_keeps_the_skys_handedness(name):
    """A star triangle's orientation in the image has the sign of its real triple product: never mirrored."""
    rig = builtin_rig(name, 256, 50.0)
    rng = np.random.default_rng(3)
    att = quaternion_to_matrix(rng.normal(size=4) / np.linalg.norm(rng.normal(size=4)))
    for cam in rig.cameras:
        assert abs(np.linalg.det(cam.mount) + 1) < 1e-12
        fwd = cam.axes(att)[2]
        for _ in range(20):
            d = fwd + 0.1 * rng.normal(size=(3, 3))
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            col, row, inside = cam.project(d, att)
            if not inside.all():
                continue
            assert np.sign(triangle_orientation(col, row)) == np.sign(np.linalg.det(d))


def test_uniform_and_cone_attitudes():
    b3 = np.array([sample_pose(0, i, attitude="uniform").attitude[:, 2] for i in range(3000)])
    assert np.all(np.abs(b3.mean(axis=0)) < 0.04) and np.all(np.abs((b3**2).mean(axis=0) - 1 / 3) < 0.03)
    for i in range(200):
        p = sample_pose(0, i, attitude="cone:270,66.56,10")  # the north ecliptic pole
        assert np.degrees(np.arccos(p.attitude[2, 2])) <= 10.0 + 0.01
        assert math.isnan(p.yaw_deg) and not p.yaw_only
    base = sample_pose(4, 9)
    more = sample_pose(4, 9, attitude="uniform", velocity="orbital", y_range=2.0)
    assert (base.x, base.z) == (more.x, more.z) and abs(more.y) <= 2.0


def test_orbital_velocity_is_circular_and_prograde():
    p = sample_pose(0, 5, velocity="orbital")
    r_km = np.linalg.norm(p.position) * 1e6
    v = p.velocity_kms
    circular = math.sqrt(1.32712440018e11 / r_km)
    assert abs(np.linalg.norm(v) - circular) < 5.0 and np.cross(p.position, v)[2] > 0


def test_tracker3_dataset_labels_and_check(tmp_path):
    out = tmp_path / "t3"
    assert generate(["--rig", "tracker3", "--attitude", "uniform", "--velocity", "orbital", "--preset", "physical",
                     "--n", "2", "--out", str(out), "--quiet"]) == 0
    header = (out / "labels" / "0000000.csv").read_text().splitlines()[0]
    assert header == "index,x,z,y,qw,qx,qy,qz,vx,vy,vz,cam_x,cam_y,cam_z"
    check = check_dataset(out)
    assert check.ok and len(check.samples) == 2
    s = check.samples[0]
    assert set(s.image_paths) == {"cam_x", "cam_y", "cam_z"} and abs(np.linalg.norm(s.quat) - 1) < 1e-9
    assert read_png(s.image_paths["cam_x"]).shape == (1024, 1024, 3)
    manifest = json.loads((out / "shards" / "0000000.json").read_text())
    assert [c["name"] for c in manifest["run"]["rig"]] == ["cam_x", "cam_y", "cam_z"]


def test_distorted_camera_renders_where_the_model_says(tmp_path):
    """A non-square, distorted camera at an arbitrary mount: detected centroids sit on the camera model's pixels."""
    rig = tmp_path / "rig.toml"
    rig.write_text('name = "odd"\n[[camera]]\nname = "nav"\nforward = [0.3, -0.4, 0.87]\nup = [0, 1, 0.2]\n'
                   'width = 320\nheight = 200\nhfov_deg = 40.0\nk1 = -0.06\np1 = 0.002\n')
    config = resolve({"n": 1, "out": str(tmp_path / "d"), "rig": str(rig), "attitude": "uniform"})
    sky = load_sky(config)
    renderer = ReferenceRenderer(config, sky)
    pose = sample_pose(0, 11, attitude="uniform")
    image = renderer.render_linear(pose, "nav")
    assert image.shape == (200, 320, 3)
    det = detect_stars(image)
    col, row, inside = renderer.project(pose, "nav", np.arange(len(sky)))
    m = match(det.col, det.row, col[inside], row[inside], 1.0)
    assert len(m) >= 10 and np.median(m.distance) < 0.25


@pytest.mark.parametrize("text, field", [
    ("[[camera]]\nname='a'\nforward=[0,0,1]\nup=[1,0,0]\nwidth=64\nheight=64\n", "hfov_deg"),
    ("[[camera]]\nname='a'\nforward=[0,0,1]\nup=[1,0,0]\nwidth=64\nheight=64\nhfov_deg=0\n", "hfov_deg"),
    ("[[camera]]\nname='a'\nforward=[0,0,1]\nup=[1,0,0]\nwidth=64\nheight=64\nhfov_deg=-10\n", "hfov_deg"),
    ("[[camera]]\nname='a'\nforward=[0,0,1]\nup=[0,0,2]\nwidth=64\nheight=64\nhfov_deg=10\n", "up"),
    ("[[camera]]\nname='x'\nforward=[0,0,1]\nup=[1,0,0]\nwidth=64\nheight=64\nhfov_deg=10\n", "name"),
    ("[[camera]]\nname='a'\nforward=[0,0,1]\nup=[1,0,0]\nwidth=64\nheight=64\nhfov_deg=10\nzoom=2\n", "zoom"),
])
def test_bad_rig_files_are_one_line_naming_the_field(tmp_path, text, field):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=field):
        load_rig_file(path)
    proc = subprocess.run([sys.executable, "-m", "starnav", "gen", "--rig", str(path), "--n", "1", "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=120)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and str(path) in lines[0] and field in lines[0], proc.stderr


@pytest.mark.parametrize("args, names", [
    (["--attitude", "tumble"], "--attitude"), (["--attitude", "cone:1,2"], "--attitude"),
    (["--velocity", "uniform:-3"], "--velocity"), (["--rig", "nine"], "--rig"), (["--y-range", "-1"], "--y-range"),
    (["--sensor", "startracker", "--rig", "tracker3", "--engine", "cycles"], "--sensor"),
    (["--aberration"], "--aberration"),
])
def test_bad_probe_options_are_one_line(tmp_path, args, names):
    proc = subprocess.run([sys.executable, "-m", "starnav", "gen", *args, "--n", "1", "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=120)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and names in lines[0], proc.stderr


def test_label_problems_are_reported(tmp_path):
    out = tmp_path / "e4"
    assert generate(["--rig", "ecliptic4", "--velocity", "uniform:30", "--n", "2", "--resolution", "32", "--out", str(out), "--quiet"]) == 0
    csv_path = out / "labels" / "0000000.csv"
    lines = csv_path.read_text().splitlines()
    head = lines[0].split(",")
    row = lines[1].split(",")
    row[head.index("qw")] = "0.5"  # no longer a unit quaternion
    lines[1] = ",".join(row)
    lines[0] = lines[0].replace(",aft", ",rear")  # a camera the rig does not have
    csv_path.write_text("\n".join(lines) + "\n")
    problems = [str(p) for p in check_dataset(out).problems]
    assert any("norm" in p and "line 2" in p for p in problems)
    assert any("unknown camera 'rear'" in p for p in problems)


def test_solver_fits_the_full_pose_and_velocity_on_tracker3(tmp_path):
    """Lost in space on three star trackers at a uniform attitude: attitude near its bound, velocity from aberration."""
    from starnav.solve.dataset import attitude_error_arcsec, solve_samples, solver_for

    out = tmp_path / "t3"
    assert generate(["--rig", "tracker3", "--attitude", "uniform", "--velocity", "orbital", "--preset", "physical",
                     "--n", "3", "--out", str(out), "--quiet"]) == 0
    check = check_dataset(out)
    _, solver = solver_for(check.config, out)
    assert solver.fit_velocity and not solver.position_free
    results = solve_samples(solver, check.samples)
    for s in check.samples:
        r = results[s.index]
        assert r.solved and r.mode == "lost-in-space", r.status
        err = attitude_error_arcsec(r.quat, s.quat)
        sigma = math.sqrt(sum(a * a for a in r.sigma_attitude_arcsec))
        assert err < 1.0 and err < 5 * sigma
        assert np.linalg.norm(np.subtract(r.velocity, s.velocity)) < 1.5  # km/s; the bound is ~0.1 km/s at 0.008 px
        assert r.sigma_x * 1e6 > 1e7  # position stays unobservable on the real sky



def test_ecliptic6_is_ecliptic4s_fore_camera_turned_about_b3_and_sees_the_whole_ecliptic():
    rig6, rig4 = builtin_rig("ecliptic6", 128, 60.0), builtin_rig("ecliptic4", 128, 60.0)
    fore = next(c for c in rig4.cameras if c.name == "fore")
    assert [c.name for c in rig6.cameras] == ["az000", "az060", "az120", "az180", "az240", "az300"]
    for k, cam in enumerate(rig6.cameras):
        a = np.radians(60.0 * k)
        turn = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])  # about b3
        assert np.allclose(cam.mount, fore.mount @ turn.T, atol=1e-12)
        assert (cam.width, cam.height, cam.hfov_deg) == (128, 128, 60.0)
    az = np.radians(np.arange(0.0, 360.0, 0.25))
    ring = np.stack([np.cos(az), np.sin(az), np.zeros_like(az)], axis=1)  # the body's b1-b2 plane
    seen = np.zeros(len(az), dtype=bool)
    for cam in rig6.cameras:
        seen |= cam.project(ring, np.eye(3), 0.5)[2]  # 60 deg cameras tile it: the seams are their edges
    assert seen.all()
    assert abs(np.mean(fore.project(ring, np.eye(3), 0.5)[2]) - 1 / 6) < 0.01  # one camera: a sixth of the ring
