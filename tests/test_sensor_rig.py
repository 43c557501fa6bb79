"""The sensor model on rigs other than the seed's: per-camera size, field of view, lens and PSF (reference engine).

A small rig file keeps it fast: ``wide`` and ``twin`` (160 x 96 px, 40 deg, Brown-Conrady lens,
their own PSF sigma, looking along +b3 and -b3) and ``tall`` (96 x 128 px, 24 deg, pinhole,
along +b1).  The seed rig's sensor output is guarded by tests/test_sensor.py.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from starnav.errors import ConfigError
from starnav.generate import main as gen_main
from starnav.generate import run
from starnav.geometry.frames import rotation_vector_matrix
from starnav.geometry.rigs import load_rig
from starnav.io.png import read_png
from starnav.options import resolve
from starnav.probe.poses import pose_of
from starnav.sensor.model import BUILTIN
from starnav.sensor.optics import camera_smear_displacements, stray_light_for, vignetting_for
from starnav.sensor.render import frame_camera, sensor_frame, star_sigma_for, sun_in_image
from starnav.sensor.rng import fixed_patterns
from starnav.solve.sensor_detect import detect_for_config

QUIET = lambda *_: None  # noqa: E731

RIG = """
name = "trio"
[[camera]]
name = "wide"
forward = [0, 0, 1]
up = [1, 0, 0]
width = 160
height = 96
hfov_deg = 40.0
psf_sigma = 0.9
k1 = 0.04
k2 = -0.01
p1 = 0.001
[[camera]]
name = "twin"
forward = [0, 0, -1]
up = [1, 0, 0]
width = 160
height = 96
hfov_deg = 40.0
psf_sigma = 0.9
k1 = 0.04
k2 = -0.01
p1 = 0.001
[[camera]]
name = "tall"
forward = [1, 0, 0]
up = [0, 0, 1]
width = 96
height = 128
hfov_deg = 24.0
"""

DARK = """
base = "startracker"
aperture_mm = 1e-4
exposure_s = 1.0
dark_e_s = 50.0
read_noise_e = 5.0
gain_e_per_adu = 2.0
bias_adu = 500.0
bits = 16
full_well_e = 1e9
prnu = 0.0
dsnu = 0.0
column_offset_adu = 0.0
hot_fraction = 0.0
cosmic_rate_cm2_s = 0.0
vignetting = "none"
"""


@pytest.fixture(scope="module")
def rig_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("rig") / "trio.toml"
    path.write_text(RIG)
    return str(path)


def _gen(out, rig_file, **kw):
    opts = {"n": 2, "out": str(out), "quiet": True, "rig": rig_file, "attitude": "uniform", "preset": "physical",
            "sensor": "startracker"}
    opts.update(kw)
    config = resolve(opts)
    run(config, log=QUIET)
    return config


def test_dark_frame_per_camera_matches_theory(tmp_path, rig_file):
    """Each camera's raw dark frame, in its own size: mean bias + dark x t, variance read^2 + dark x t (e-) within 3%."""
    sensor = tmp_path / "dark.toml"
    sensor.write_text(DARK)
    _gen(tmp_path / "d", rig_file, sensor=str(sensor), raw=True)
    rig = load_rig(rig_file, 512, 60.0)
    means = {}
    for cam in rig.cameras:
        frames = [read_png(tmp_path / "d" / "images" / f"{i:07d}_{cam.name}.png").astype(np.float64) for i in range(2)]
        assert frames[0].shape[:2] == (cam.height, cam.width)
        adu = np.concatenate([f.reshape(-1) for f in frames])
        mean = float(adu.mean())
        assert abs(mean - (500.0 + 50.0 / 2.0)) / 525.0 < 0.03
        dark_e = (mean - 500.0) * 2.0
        assert abs(dark_e - 50.0) / 50.0 < 0.03
        var_e = (float(adu.var()) - 1.0 / 12.0) * 4.0
        assert abs(var_e - (25.0 + 50.0)) / 75.0 < 0.03, (cam.name, var_e)
        means[cam.name] = mean
    assert len(means) == 3


def test_cameras_draw_their_own_noise_and_patterns(tmp_path, rig_file):
    """wide and twin have the same size and lens: different noise (uncorrelated residuals) and different hot pixels."""
    sensor = tmp_path / "dark.toml"
    sensor.write_text(DARK)
    _gen(tmp_path / "d", rig_file, sensor=str(sensor), raw=True, n=1)
    a = read_png(tmp_path / "d" / "images" / "0000000_wide.png").astype(np.float64).reshape(96, 160)
    b = read_png(tmp_path / "d" / "images" / "0000000_twin.png").astype(np.float64).reshape(96, 160)
    ra, rb = a - a.mean(), b - b.mean()
    corr = float((ra * rb).sum() / math.sqrt((ra * ra).sum() * (rb * rb).sum()))
    assert abs(corr) < 0.05, corr
    assert not np.array_equal(a, b)
    # the hot-pixel maps (keyed by seed and camera) differ, and follow the camera's own size
    pw, pt = fixed_patterns(0, "wide", 160, 96), fixed_patterns(0, "twin", 160, 96)
    assert pw["hot"].shape == (96, 160) and pw["column"].shape == (160,)
    hot_w, hot_t = pw["hot"] < 1e-2, pt["hot"] < 1e-2
    assert hot_w.sum() > 50 and (hot_w & hot_t).sum() < 0.1 * hot_w.sum()
    # a sensor with hot pixels puts them where that camera's map says
    config = resolve({"n": 1, "rig": rig_file, "attitude": "uniform", "sensor": "startracker"})
    s = dataclasses.replace(BUILTIN["startracker"], hot_fraction=1e-2, cosmic_rate_cm2_s=0.0)
    pose = pose_of(config, 0)
    frame = sensor_frame(np.zeros((96, 160), np.float32), config, s, pose, "twin").astype(np.float64)
    assert frame[hot_t].mean() > frame[~hot_t].mean() + 80  # 2e4 e-/s x 0.1 s / 20 e-/ADU = 100 ADU above the rest
    assert frame[hot_w & ~hot_t].mean() < frame[~hot_t].mean() + 10


def test_shards_and_offsets_render_the_same_frames(tmp_path, rig_file):
    cfg = {"sensor": "cheap", "png16": True}
    _gen(tmp_path / "all", rig_file, n=3, **cfg)
    _gen(tmp_path / "late", rig_file, n=1, offset=2, **cfg)
    for cam in ("wide", "twin", "tall"):
        whole = (tmp_path / "all" / "images" / f"0000002_{cam}.png").read_bytes()
        assert whole == (tmp_path / "late" / "images" / f"0000002_{cam}.png").read_bytes()
    images = tmp_path / "all" / "images"
    assert (images / "0000001_wide.png").read_bytes() != (images / "0000002_wide.png").read_bytes()
    manifest = json.loads((tmp_path / "late" / "shards" / "0000002.json").read_text())
    assert manifest["config"]["sensor"] == "cheap"


def test_vignetting_follows_the_camera_model(rig_file):
    """cos^4 of each pixel's true off-axis angle, by the camera model's unproject (distortion, fx != fy)."""
    rig = load_rig(rig_file, 512, 60.0)
    s = BUILTIN["startracker"]
    for cam in rig.cameras:
        v = vignetting_for(s, cam)
        assert v.shape == (cam.height, cam.width)
        rows, cols = np.mgrid[0:cam.height, 0:cam.width] + 0.5
        dirs = cam.unproject(cols.ravel(), rows.ravel(), np.eye(3))
        cos = dirs @ cam.axes(np.eye(3))[2]
        assert np.allclose(v.ravel(), cos ** 4, atol=2e-6)
    # the lens matters: the pincushion (k1 > 0) corner pixel is nearer the axis than the pinhole of the same fx, fy says
    wide = rig.camera("wide")
    x = (0.5 - wide.width / 2) / wide.fx
    y = (0.5 - wide.height / 2) / wide.fy
    assert vignetting_for(s, wide)[0, 0] > (1.0 / (1.0 + x * x + y * y)) ** 2 + 1e-3


@pytest.mark.parametrize("rate", [(0.0, 0.0, 20.0), (3.0, -2.0, 0.0)])
def test_motion_smear_follows_the_camera_model(rig_file, rate):
    """The smear field of the distorted, non-square camera against re-projecting pixel centres at the turned attitude."""
    cam = load_rig(rig_file, 512, 60.0).camera("wide")
    t, frac = 0.5, 0.5
    dc, dr = camera_smear_displacements(rate, t, cam, frac)
    assert dc.shape == (96, 160)
    right, up, fwd = cam.axes(np.eye(3))
    axis = np.radians(rate) * t * frac  # camera axes: x right, y down, z forward
    turn = rotation_vector_matrix(axis[0] * right - axis[1] * up + axis[2] * fwd)
    rows, cols = np.mgrid[0:96:7, 0:160:9]
    dirs = cam.unproject(cols.ravel() + 0.5, rows.ravel() + 0.5, np.eye(3))
    c1, r1, _ = cam.project(dirs, turn)
    assert np.allclose(dc[rows, cols].ravel(), c1 - (cols.ravel() + 0.5), atol=2e-3)
    assert np.allclose(dr[rows, cols].ravel(), r1 - (rows.ravel() + 0.5), atol=2e-3)
    assert np.abs(dc).max() + np.abs(dr).max() > 1.0  # a real motion


def test_stray_light_and_the_sun_side_follow_the_camera(rig_file):
    config = resolve({"n": 1, "rig": rig_file, "attitude": "uniform", "sensor": "cheap"})
    rig = load_rig(rig_file, 512, 60.0)
    pose = pose_of(config, 3)
    s = BUILTIN["cheap"]
    p = np.asarray(pose.position)
    sun = -p / np.linalg.norm(p)
    for cam in rig.cameras:
        direction, off = sun_in_image(pose, cam.name, cam)
        right, up, fwd = cam.axes(pose.attitude)
        assert off == pytest.approx(math.degrees(math.acos(sun @ fwd)), abs=1e-9)
        # the image direction toward the Sun is where the camera model puts a direction just off the boresight toward it
        toward_sun = sun - (sun @ fwd) * fwd
        col, row, _ = cam.project((fwd + 1e-3 * toward_sun / np.linalg.norm(toward_sun))[None, :], pose.attitude)
        step = np.array([col[0] - cam.width / 2, row[0] - cam.height / 2])
        assert direction is not None and np.allclose(np.array(direction), step / np.linalg.norm(step), atol=1e-2)
        stray = stray_light_for(s, cam, direction, off)
        assert stray.shape == (cam.height, cam.width)
        # brighter on the Sun's side: the pixel farthest toward the Sun is the brightest, the far one the faintest
        rows, cols = np.mgrid[0:cam.height, 0:cam.width] + 0.5
        toward = (cols - cam.width / 2) * direction[0] + (rows - cam.height / 2) * direction[1]
        assert stray.flat[np.argmax(toward)] == stray.max() and stray.flat[np.argmin(toward)] == stray.min()
        assert stray.min() >= 0.0 and stray.max() > 0.5 * s.stray_gradient_e_s * s.exposure_s


def test_detector_calibrates_each_camera_and_refuses_ambiguity(tmp_path, rig_file):
    config = resolve({"n": 1, "rig": rig_file, "attitude": "uniform", "sensor": "startracker"})
    assert frame_camera(config, (96, 160)).name in ("wide", "twin")
    assert frame_camera(config, (128, 96)).name == "tall"
    # two cameras of one size but different fields of view: the frame's camera cannot be told from its size
    bad = tmp_path / "bad.toml"
    bad.write_text(RIG.replace('name = "twin"\nforward = [0, 0, -1]\nup = [1, 0, 0]\nwidth = 160\nheight = 96\nhfov_deg = 40.0',
                               'name = "twin"\nforward = [0, 0, -1]\nup = [1, 0, 0]\nwidth = 160\nheight = 96\nhfov_deg = 30.0'))
    other = resolve({"n": 1, "rig": str(bad), "attitude": "uniform", "sensor": "startracker"})
    with pytest.raises(ConfigError, match="different fields of view"):
        detect_for_config(other, np.zeros((96, 160)))
    assert len(detect_for_config(other, np.zeros((96, 160)) + 64 / 4095, camera="twin")) == 0


def test_observe_bound_follows_each_camera(rig_file):
    """star_sigma_for per camera: the camera's own PSF sigma; vignetting at the star's pixel; the full-pose bound uses it."""
    from starnav.observe import general_observability
    from starnav.sky.stars import load_sky

    config = resolve({"n": 1, "rig": rig_file, "attitude": "uniform", "sensor": "startracker", "preset": "physical"})
    sky = load_sky(config)
    sig = star_sigma_for(config, sky)
    star = np.argsort(sky.mag)[len(sky) // 2]  # a star of the median magnitude
    wide, tall = sig.for_camera("wide"), sig.for_camera("tall")
    assert wide.psf_sigma > tall.psf_sigma  # 0.9 px against the default 0.8 px
    assert wide[star] > tall[star]  # a wider PSF, a noisier centroid
    centre = wide.at(np.array([[80.0, 48.0]]), np.array([star]))
    corner = wide.at(np.array([[0.0, 0.0]]), np.array([star]))
    assert corner[0] > centre[0]  # vignetting cuts the corner's signal
    pose = pose_of(config, 0)
    ideal = resolve({"n": 1, "rig": rig_file, "attitude": "uniform", "preset": "physical"})
    plain = general_observability(sky, pose, ideal, 0.05)
    noisy = general_observability(sky, pose, config, 0.05, sig)
    cheap = general_observability(sky, pose, config, 0.05, star_sigma_for(resolve({"n": 1, "rig": rig_file, "attitude": "uniform",
                                                                                   "sensor": "cheap", "preset": "physical"}), sky))
    a, b, c = (math.hypot(*r["crb_attitude_arcsec"]) for r in (plain, noisy, cheap))
    assert a != b and 0 < b < c < math.inf  # the sensor's sigma, not --sigma; the cheap camera is noisier


def test_solve_a_rig_sensor_dataset_near_its_bound(tmp_path, rig_file):
    """`starnav solve` on the rig with the star-tracker sensor: every pair solved, attitude within 3x the noise-aware bound."""
    from starnav.observe import general_observability
    from starnav.sky.stars import load_sky
    from starnav.solve.dataset import run as solve_run

    config = _gen(tmp_path / "s", rig_file, n=4, png16=True)  # 8-bit development steps ~7 ADU on the dark sky: not the bound's
    summary = solve_run({"data_dir": tmp_path / "s", "split": "all", "fractions": "0.7,0.15,0.15", "prior": "none",
                         "out": None, "json_path": None, "workers": 1, "limit": None, "bound_poses": 4, "quiet": True},
                        log=QUIET)
    assert summary["success_rate"] == 1.0, summary["statuses"]
    sky = load_sky(config)
    sig = star_sigma_for(config, sky)
    rows = [general_observability(sky, pose_of(config, i), config, 0.05, sig) for i in range(4)]
    bound = math.sqrt(sum(np.mean([r["crb_attitude_arcsec"][k] ** 2 for r in rows]) for k in range(3)))
    # measured 2.1x (crowded 0.25 deg px)
    assert 0 < summary["attitude_rmse_arcsec"] < 3.0 * bound, (summary["attitude_rmse_arcsec"], bound)


def test_raw_frames_of_a_rig_solve_too(tmp_path, rig_file):
    """--raw on a rig: uint16 ADU in each camera's size, and the detector reads them back."""
    config = _gen(tmp_path / "r", rig_file, n=1, raw=True)
    from starnav.solve.solver import load_linear

    for name, shape in (("wide", (96, 160)), ("tall", (128, 96))):
        png = read_png(tmp_path / "r" / "images" / f"0000000_{name}.png")
        assert png.dtype == np.uint16 and png.shape[:2] == shape
        det = detect_for_config(config, load_linear(tmp_path / "r" / "images" / f"0000000_{name}.png"), camera=name)
        assert len(det) >= 8


def test_blender_engines_with_a_sensor_on_a_rig_are_refused(tmp_path, capsys, rig_file):
    code = gen_main(["--n", "1", "--out", str(tmp_path / "b"), "--rig", "tracker3", "--engine", "cycles", "--sensor", "startracker"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "--engine reference" in err


def test_seed_rig_under_any_attitude_takes_the_camera_model():
    """The seed rig with a uniform attitude: the Sun's side comes from the camera's axes under the attitude (a yaw of NaN gave none)."""
    config = resolve({"n": 1, "attitude": "uniform", "sensor": "cheap", "resolution": 64})
    s = dataclasses.replace(BUILTIN["cheap"], stray_gradient_e_s=5000.0, stray_glow_e_s=0.0, hot_fraction=0.0, dsnu=0.0,
                            cosmic_rate_cm2_s=0.0, false_stars=0.0)
    pose = pose_of(config, 1)
    from starnav.sensor.render import camera_model

    direction, _ = sun_in_image(pose, "top", camera_model(config, "top"))
    assert direction is not None
    frame = sensor_frame(np.zeros((64, 64), np.float32), config, s, pose, "top").astype(np.float64)
    rows, cols = np.mgrid[0:64, 0:64] + 0.5
    toward = (cols - 32) * direction[0] + (rows - 32) * direction[1]
    # 5000 e-/s x 0.2 s across the image = 1000 e- = 470 ADU from the far edge to the Sun's
    assert frame[toward > 20].mean() - frame[toward < -20].mean() > 200
