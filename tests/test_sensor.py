"""The sensor model: noise statistics against theory, photometry, defects, options, outputs, solver and bound."""

from __future__ import annotations

import csv
import dataclasses
import json
import math

import numpy as np
import pytest

from starnav.errors import ConfigError
from starnav.generate import main as gen_main
from starnav.generate import run
from starnav.geometry.frames import apparent_directions, project
from starnav.io.png import read_png
from starnav.options import resolve
from starnav.probe.poses import sample_pose
from starnav.render.psf import splat
from starnav.render.reference import ReferenceRenderer
from starnav.sensor.calibration import calibrated_linear
from starnav.sensor.detector import cosmic_rays
from starnav.sensor.model import BUILTIN, Sensor, load_sensor, make_sensor
from starnav.sensor.optics import motion_smear, smear_displacements
from starnav.sensor.pipeline import apply_sensor
from starnav.sensor.render import sensor_frame, star_sigma_for
from starnav.sensor.rng import fixed_patterns, frame_rng
from starnav.sky.stars import load_sky
from starnav.solve.detect import detect_stars_robust
from starnav.solve.sensor_detect import detect_for_config

QUIET = lambda *_: None  # noqa: E731


def _plain(**kw) -> Sensor:
    """A sensor with no fixed pattern, no optics and no defects, for statistics against theory."""
    base = dict(prnu=0.0, dsnu=0.0, hot_fraction=0.0, column_offset_adu=0.0, vignetting="none", psf="none",
                cosmic_rate_cm2_s=0.0, bits=16, full_well_e=1e9, blooming=False)
    base.update(kw)
    return dataclasses.replace(Sensor(), **base)


def test_dark_frame_mean_and_variance_match_theory():
    s = _plain(exposure_s=1.0, dark_e_s=50.0, read_noise_e=5.0, gain_e_per_adu=2.0, bias_adu=500.0)
    adu = apply_sensor(np.zeros((400, 400), np.float32), s, 3.0, 60.0, np.random.default_rng(1))
    mean_adu = float(adu.mean())
    expected_mean = s.bias_adu + s.dark_e_s * s.exposure_s / s.gain_e_per_adu
    assert abs(mean_adu - expected_mean) / expected_mean < 0.03
    # variance in e-: ADU variance times gain^2, less the ADC's rounding (1/12 ADU^2)
    var_e = (float(adu.astype(np.float64).var()) - 1.0 / 12.0) * s.gain_e_per_adu ** 2
    expected_var = s.read_noise_e ** 2 + s.dark_e_s * s.exposure_s
    assert abs(var_e - expected_var) / expected_var < 0.03
    # the dark signal alone in e- (bias removed) also matches dark x t within 3%
    dark_e = (mean_adu - s.bias_adu) * s.gain_e_per_adu
    assert abs(dark_e - 50.0) / 50.0 < 0.03


@pytest.mark.parametrize("w", [64, 256])  # 256 x 256 frames draw their read noise through the table (sensor.normal_field)
def test_star_total_counts_match_the_photometric_zero_point(w):
    s = _plain(exposure_s=0.1, aperture_mm=25.0, transmission=0.8, qe=0.6, read_noise_e=2.0, dark_e_s=0.0,
               gain_e_per_adu=1.5, bias_adu=100.0)
    mag, zp = 4.0, 3.0
    # by hand: 1000 photons s^-1 cm^-2 A^-1 x 880 A (V = 0), x 10^(-0.4 m), x pi (1.25 cm)^2, x 0.8 x 0.6 x 0.1 s
    expected = 1000.0 * 880.0 * 10 ** (-0.4 * mag) * math.pi * 1.25 ** 2 * 0.8 * 0.6 * 0.1
    assert s.star_electrons(mag) == pytest.approx(expected, rel=1e-12)
    flux = 10 ** (-0.4 * (mag - zp))
    col, row = w / 2 + 0.3, w / 2 - 0.3
    lum = splat(np.array([col]), np.array([row]), np.array([flux]), np.ones((1, 3)), w, 0.8)[0].reshape(w, w)
    yy, xx = np.mgrid[0:w, 0:w]
    aperture = np.hypot(xx + 0.5 - col, yy + 0.5 - row) < 6.0  # 7.5 PSF sigmas: all of the star, 113 px of read noise
    totals = []
    for k in range(40):
        adu = apply_sensor(lum, s, zp, 60.0, np.random.default_rng(k))
        totals.append(float(((adu.astype(np.float64) - s.bias_adu) * s.gain_e_per_adu)[aperture].sum()))
    # the mean of 40 sums has a 1-sigma of about 0.25% (shot ~72 e-, read ~21 e- per sum): 2% is 8 sigma
    assert abs(np.mean(totals) - expected) / expected < 0.02
    assert np.std(totals) / expected < 0.03  # the sums scatter by their shot and read noise, not more
    assert expected > 5000


def test_cosmic_ray_hit_is_not_detected_as_a_star():
    s = dataclasses.replace(BUILTIN["startracker"], cosmic_rate_cm2_s=1000.0, hot_fraction=0.0)
    w, zp = 128, 3.0
    flux = 10 ** (-0.4 * (5.0 - zp))
    lum = splat(np.array([40.5]), np.array([90.2]), np.array([flux]), np.ones((1, 3)), w, 0.8)[0].reshape(w, w)
    hits = cosmic_rays(np.random.default_rng(3), s, w)  # about 5 tracks; drawn here so the test knows where they are
    assert hits is not None and (hits > 0).sum() >= 6
    adu = apply_sensor(lum.astype(np.float32), s, zp, 60.0, np.random.default_rng(7), fixed_patterns(0, "top", w), cosmic=hits)
    cfg = resolve({"n": 1, "resolution": w, "sensor": "startracker"})
    det = detect_for_config(cfg, adu.astype(np.float64) / s.adc_max)  # what the pose solver runs on a sensor's frame
    d = np.hypot(det.col - 40.5, det.row - 90.2)
    assert d.min() < 0.3  # the star is found
    hr, hc = np.nonzero(hits > 0)
    near_hit = np.hypot(det.col[:, None] - (hc + 0.5)[None, :], det.row[:, None] - (hr + 0.5)[None, :]).min(axis=1) < 2.0
    assert not near_hit.any(), f"cosmic rays detected as stars at {list(zip(det.col[near_hit], det.row[near_hit]))}"
    # without the shape tests the same tracks are found: the test can fail
    plain = detect_stars_robust(calibrated_linear(adu, s, zp, 60.0), nsigma=5.0, psf_sigma=0.8, max_code=1.0)
    plain_near = np.hypot(plain.col[:, None] - (hc + 0.5)[None, :], plain.row[:, None] - (hr + 0.5)[None, :]).min(axis=1) < 2.0
    assert plain_near.any()


def test_ideal_reproduces_todays_images_pixel_for_pixel(tmp_path):
    config = resolve({"n": 2, "out": str(tmp_path / "d"), "resolution": 64, "quiet": True, "sensor": "ideal"})
    assert "sensor" not in config.identity() and "raw" not in config.identity()
    run(config, log=QUIET)
    renderer = ReferenceRenderer(config, load_sky(config))
    for index in range(2):
        pose = sample_pose(config.seed, index, config.sampler, config.position_range)
        for camera in ("top", "bottom"):
            lit, values = renderer.render_lit(pose, camera)
            today = renderer.png_from_lit(lit, values)
            assert (tmp_path / "d" / "images" / f"{index:07d}_{camera}.png").read_bytes() == today


def test_frames_are_seeded_by_seed_index_and_camera(tmp_path):
    a = resolve({"n": 1, "out": str(tmp_path / "a"), "resolution": 64, "quiet": True, "sensor": "cheap", "png16": True})
    b = resolve({"n": 1, "out": str(tmp_path / "b"), "resolution": 64, "quiet": True, "sensor": "cheap", "png16": True})
    run(a, log=QUIET)
    run(b, log=QUIET)
    top_a = read_png(tmp_path / "a" / "images" / "0000000_top.png")
    assert np.array_equal(top_a, read_png(tmp_path / "b" / "images" / "0000000_top.png"))
    assert not np.array_equal(top_a, read_png(tmp_path / "a" / "images" / "0000000_bottom.png"))
    assert frame_rng(0, 1, "top").random() != frame_rng(0, 2, "top").random() != frame_rng(1, 1, "top").random()
    manifest = json.loads((tmp_path / "a" / "shards" / "0000000.json").read_text())
    assert manifest["config"]["sensor"] == "cheap"
    assert manifest["run"]["sensor"]["parameters"]["full_well_e"] == 8180.0


def test_raw_mode_writes_the_adu(tmp_path):
    config = resolve({"n": 1, "out": str(tmp_path / "r"), "resolution": 64, "quiet": True, "sensor": "startracker", "raw": True})
    run(config, log=QUIET)
    png = read_png(tmp_path / "r" / "images" / "0000000_top.png")
    assert png.dtype == np.uint16 and (png.ndim == 2 or png.shape[2] == 1)
    renderer = ReferenceRenderer(config, load_sky(config))
    pose = sample_pose(0, 0)
    lum = (np.array([0.2126, 0.7152, 0.0722]) @ renderer.render_planes(pose, "top")).reshape(64, 64)
    adu = sensor_frame(lum, config, BUILTIN["startracker"], pose, "top", renderer.sky)
    assert np.array_equal(png.reshape(64, 64), adu)
    assert 55 < np.percentile(adu, 10) < 75  # the dark sky: the bias (64 ADU) plus a little dark signal, read noise 1.5 ADU


def test_developed_pngs_are_the_raw_frames_developed(tmp_path, kernel_mode):
    """The default 8-bit PNGs equal the --raw dataset's ADU through the development table, frame for frame.

    256 px frames draw through the normal table.  With numpy, every camera's frames after
    its first develop the background straight from the bins (sensor._code_steps); with the
    compiled kernels (starnav.sensor.kernels) the background is coded in one pass and the bisection
    tables are never built.  This checks each path end to end, through the generator and
    the files, against the ADU path.
    """
    from starnav.sensor.background import _PLANS
    from starnav.sensor.render import _encode_table

    _PLANS.clear()
    frames = {}
    for raw in (False, True):
        out = tmp_path / ("raw" if raw else "dev")
        run(resolve({"n": 4, "out": str(out), "resolution": 256, "quiet": True, "sensor": "startracker", "raw": raw}), log=QUIET)
        frames[raw] = {p.name: read_png(p) for p in sorted((out / "images").glob("*.png"))}
    assert len(frames[False]) == 8 and frames[False].keys() == frames[True].keys()
    table = _encode_table(BUILTIN["startracker"].adc_max, 8)
    for name, dev in frames[False].items():
        adu = frames[True][name]
        assert dev.dtype == np.uint8 and adu.dtype == np.uint16
        assert np.array_equal(dev.reshape(256, 256), table[adu.reshape(256, 256)]), name
    built = any(v[1] is not None for plan in _PLANS.values() for v in plan.get("code_steps", {}).values())
    assert built is not kernel_mode


def test_motion_smear_follows_the_pinhole_model():
    w, fov = 128, 40.0
    rate, t = (0.0, 0.0, 20.0), 0.5  # 10 deg about the boresight over the exposure
    lum = np.zeros((w, w), np.float32)
    col0, row0 = 100.5, 64.5  # 36 px right of the centre: a roll moves it along the row axis
    lum[int(row0), int(col0)] = 1.0
    out = motion_smear(lum, rate, t, fov)
    assert abs(out.sum() - 1.0) < 0.02
    # the path of a fixed star, by the module's Rodrigues rotation and independently by a 2-D rotation about the centre
    dc, dr = smear_displacements(rate, t, w, fov, 0.5)
    ang = math.radians(5.0)
    x, y = col0 - 64.0, row0 - 64.0
    # the camera turns +5 deg about its boresight (x right, y down, z forward): a fixed star turns -5 deg in (x, y)
    x2, y2 = x * math.cos(ang) + y * math.sin(ang), -x * math.sin(ang) + y * math.cos(ang)
    assert dc[int(row0), int(col0)] == pytest.approx(x2 - x, abs=0.02)
    assert dr[int(row0), int(col0)] == pytest.approx(y2 - y, abs=0.02)
    rr, cc = np.mgrid[0:w, 0:w] + 0.5
    m = out / out.sum()
    mr, mc = (m * rr).sum(), (m * cc).sum()
    vrr, vcc = (m * (rr - mr) ** 2).sum(), (m * (cc - mc) ** 2).sum()
    length = 2 * math.hypot(x2 - x, y2 - y)
    assert vrr == pytest.approx(length ** 2 / 12.0, rel=0.15)  # a uniform streak along the rows ...
    assert vcc < 0.3  # ... not across


def test_motion_smear_matches_frames_yaw_for_the_top_camera():
    """The top camera's boresight is +Z, so a roll about it is a yaw change: compare with starnav.geometry.frames.project."""
    config = resolve({"n": 1, "resolution": 128})
    sky = load_sky(config)
    pose = sample_pose(0, 3)
    dirs = apparent_directions(sky.unit, sky.distance, pose.position)
    c0, r0, ins = project(dirs, pose.yaw_deg, "top", 128, 60.0)
    c1, r1, _ = project(dirs, pose.yaw_deg + 2.0, "top", 128, 60.0)
    dc, dr = smear_displacements((0.0, 0.0, 2.0), 1.0, 128, 60.0, 1.0)
    sel = np.flatnonzero(ins & (np.hypot(c0 - 64, r0 - 64) > 20))[:20]
    ci, ri = c0[sel].astype(int), r0[sel].astype(int)
    # displacement field at pixel centres vs the exact displacement of stars at sub-pixel positions: 0.15 px apart
    assert np.allclose(dc[ri, ci], (c1 - c0)[sel], atol=0.15)
    assert np.allclose(dr[ri, ci], (r1 - r0)[sel], atol=0.15)


@pytest.mark.parametrize("body,key", [
    ("sensor_bogus = 3\n", "sensor_bogus"),
    ("read_noise_e = -1.0\n", "read_noise_e"),
    ("bits = 17\n", "bits"),
    ("bits = 0\n", "bits"),
    ("exposure_s = 0\n", "exposure_s"),
    ("exposure_s = -0.1\n", "exposure_s"),
])
def test_bad_sensor_file_is_one_line_naming_the_key(tmp_path, capsys, body, key):
    path = tmp_path / "bad.toml"
    path.write_text('base = "startracker"\n' + body)
    code = gen_main(["--n", "1", "--out", str(tmp_path / "d"), "--sensor", str(path)])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and key in err


def test_bad_randomize_file_and_ideal_raw_are_refused(tmp_path, capsys):
    path = tmp_path / "r.toml"
    path.write_text('gain = {uniform = [1, 2]}\n')
    assert gen_main(["--n", "1", "--out", str(tmp_path / "d"), "--sensor", "startracker", "--randomize", str(path)]) == 2
    assert "gain" in capsys.readouterr().err
    path.write_text('read_noise_e = {uniform = [-1, 2]}\n')
    assert gen_main(["--n", "1", "--out", str(tmp_path / "d"), "--sensor", "startracker", "--randomize", str(path)]) == 2
    assert "read_noise_e" in capsys.readouterr().err
    assert gen_main(["--n", "1", "--out", str(tmp_path / "d"), "--raw"]) == 2
    assert "--raw" in capsys.readouterr().err


def test_sensor_list_prints_one_a_line_name_first(capsys):
    assert gen_main(["--sensor", "list"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert [line.split()[0] for line in lines] == list(BUILTIN)


def test_sensor_file_over_a_builtin(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('base = "startracker"\nexposure_s = 0.05\nrate_deg_s = [0.0, 0.5, 0.0]\n')
    s = load_sensor(str(path))
    assert s.exposure_s == 0.05 and s.rate_deg_s == (0.0, 0.5, 0.0) and s.full_well_e == BUILTIN["startracker"].full_well_e
    with pytest.raises(ConfigError, match="rate_deg_s"):
        make_sensor({"rate_deg_s": [1.0, 2.0]})


def test_randomize_draws_per_sample_into_a_sidecar(tmp_path):
    path = tmp_path / "r.toml"
    path.write_text('exposure_s = {uniform = [0.05, 0.2]}\nread_noise_e = {loguniform = [5, 50]}\npsf = {choice = ["none", "gaussian"]}\n')
    config = resolve({"n": 4, "out": str(tmp_path / "d"), "resolution": 32, "quiet": True, "sensor": "startracker",
                      "randomize": str(path)})
    run(config, log=QUIET)
    rows = list(csv.DictReader(open(tmp_path / "d" / "labels" / "sensor_0000000.csv")))
    assert [int(r["index"]) for r in rows] == [0, 1, 2, 3]
    exposures = [float(r["exposure_s"]) for r in rows]
    assert all(0.05 <= e <= 0.2 for e in exposures) and len(set(exposures)) == 4
    assert all(5 <= float(r["read_noise_e"]) <= 50 for r in rows)
    manifest = json.loads((tmp_path / "d" / "shards" / "0000000.json").read_text())
    assert manifest["run"]["sensor"]["randomize"]["ranges"]["exposure_s"] == {"uniform": [0.05, 0.2]}
    from starnav.data.check import check_dataset

    check_dataset(tmp_path / "d")  # the sidecar is not mistaken for a label CSV


def test_observe_bound_follows_the_sensor():
    config = resolve({"n": 1, "resolution": 256, "sensor": "startracker"})
    sky = load_sky(config)
    sigma = star_sigma_for(config, sky)
    order = np.argsort(sky.mag)
    assert sigma[order[-1]] > sigma[order[len(order) // 2]] > sigma[order[0]] > 0  # fainter stars, noisier centroids
    from starnav.observe import observability

    cheap = resolve({"n": 1, "resolution": 256, "sensor": "cheap"})
    a = observability(sky, config, 0.05, 3, sigma)
    b = observability(sky, cheap, 0.05, 3, star_sigma_for(cheap, sky))
    assert 0 < a["crb_yaw_arcsec"] < b["crb_yaw_arcsec"] < math.inf  # the cheap camera's stars are noisier


def test_solver_uses_the_robust_detector_and_solves_star_tracker_frames(tmp_path):
    config = resolve({"n": 3, "out": str(tmp_path / "s"), "resolution": 256, "quiet": True, "sensor": "startracker",
                      "preset": "physical"})
    run(config, log=QUIET)
    from starnav.solve.dataset import run as solve_run

    summary = solve_run({"data_dir": tmp_path / "s", "split": "all", "fractions": "0.7,0.15,0.15", "prior": "none",
                         "out": None, "json_path": None, "workers": 1, "limit": None, "bound_poses": 3, "quiet": True},
                        log=QUIET)
    assert summary["success_rate"] == 1.0
    # the detector in use is the robust one: hot pixels are not among the detections
    img = np.zeros((64, 64))
    adu = np.full((64, 64), BUILTIN["startracker"].bias_adu)
    adu[30, 30] = 4000  # one hot pixel, saturated
    img[...] = adu / BUILTIN["startracker"].adc_max
    assert len(detect_for_config(config, img)) == 0


def test_full_well_blooms_along_the_column_and_keeps_the_charge():
    from starnav.sensor.detector import bloom

    e = np.zeros((40, 9), np.float32)
    e[20, 4] = 10_500.0  # ten and a half full wells in one pixel
    out = bloom(e.copy(), 1000.0)
    assert out.max() <= 1000.0 and out.sum() == pytest.approx(10_500.0)
    assert np.count_nonzero(out[:, 4]) == 11 and np.count_nonzero(out[:, [3, 5]]) == 0  # a vertical trail, nothing sideways


def test_the_sun_side_of_seed_images_is_where_the_seed_projection_puts_it():
    """sun_in_image on the seed rig: the Sun's angle from the boresight, and its image direction where starnav.geometry.frames'
    projection puts a direction just off the boresight toward the Sun, on 40 frames."""
    from starnav.geometry.frames import camera_axes
    from starnav.sensor.render import sun_in_image

    config = resolve({"n": 1, "sensor": "cheap"})
    for index in range(20):
        pose = sample_pose(config.seed, index)
        sun = -np.asarray(pose.position) / np.linalg.norm(pose.position)
        for camera in ("top", "bottom"):
            direction, off = sun_in_image(pose, camera)
            right, up, fwd = camera_axes(pose.yaw_deg, camera)
            assert off == pytest.approx(math.degrees(math.acos(sun @ fwd)), abs=1e-9)
            toward = sun - (sun @ fwd) * fwd
            col, row, _ = project((fwd + 1e-3 * toward / np.linalg.norm(toward))[None, :], pose.yaw_deg, camera, 512,
                                  config.fov_deg)
            step = np.array([col[0] - 256.0, row[0] - 256.0])
            assert direction is not None and np.allclose(direction, step / np.linalg.norm(step), atol=1e-3)


def test_stray_light_is_never_negative_for_a_sun_off_the_image_axes():
    """The seed rig's stray gradient (t + 0.5) falls below 0 in the far corner when the Sun is off the image's axes: the map
    is floored at 0 there and equals the factors' formula elsewhere, from its factors (dense, at, the compiled passes' rows)
    and numpy alike, and the bound stays above it; a low-noise sensor's frame then has no NaN (it had, from a negative
    variance)."""
    import warnings

    from starnav import jit
    from starnav.sensor.optics import stray_factors

    cheap = BUILTIN["cheap"]
    factors = stray_factors(cheap, 64, (-0.6, 0.8), 35.0, 60.0)
    raw = np.multiply.outer(factors.glow_y, factors.glow_x) + factors.grad_x[None, :] + factors.grad_y[:, None]
    assert raw.min() < -1.0  # the formula itself goes negative here
    maps = []
    for on in (False, True):
        assert jit.set_enabled(on) is on
        try:
            maps.append(factors.dense())
        finally:
            jit.set_enabled(None)
    for m in maps:
        assert m.min() == 0.0 and np.array_equal(m[raw > 0], raw.astype(np.float32)[raw > 0])
    assert np.array_equal(maps[0], maps[1]) and np.array_equal(factors.at(np.arange(64 * 64)), maps[0].reshape(-1))
    assert factors.bound() >= maps[0].max()
    quiet = dataclasses.replace(cheap, read_noise_e=0.5, dark_e_s=0.0, dsnu=0.0, hot_fraction=0.0, psf="none",
                                false_stars=0.0, missing_star_fraction=0.0, cosmic_rate_cm2_s=0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an invalid sqrt or cast would raise
        adu = apply_sensor(np.zeros((64, 64), np.float32), quiet, 3.0, 60.0, np.random.default_rng(1), None, factors)
    assert adu.dtype == np.uint16 and adu.max() < quiet.adc_max


def test_sorted_distinct_is_numpys_unique():
    """sensor.sorted_distinct (a frame's exact pixels, by a set when few) is np.unique of the parts concatenated: int64,
    sorted, distinct, for a few values with repeats across parts, none, and more than its set path takes."""
    from starnav.sensor.detector import sorted_distinct

    rng = np.random.default_rng(2)
    for sizes in ([10, 8, 3], [0, 0], [0], [200, 200], [5, 40]):
        parts = [rng.integers(0, 300, size).astype(np.int64) for size in sizes]
        got = sorted_distinct(parts)
        assert got.dtype == np.int64 and np.array_equal(got, np.unique(np.concatenate(parts)))


def test_blooming_on_windows_gives_the_whole_columns_bloomed():
    """bloom_windows (the over-full columns' rows around their over-full pixels, grown x 4 while the spill reaches a window's
    end) gives every pixel that whole-column blooming changes, with its value, and keeps the other exact pixels as they
    are: short and long spills (windows grown once and twice), two runs in a column, a run at the top row, a pixel at
    exactly the full well where a window ends."""
    from starnav.sensor import kernels_exact
    from starnav.sensor.detector import bloom, bloom_windows

    h, w, fw = 700, 12, 1000.0
    rng = np.random.default_rng(8)
    img = (rng.random((h, w)) * 600).astype(np.float32)
    var = (rng.random((h, w)) * 50 + 1).astype(np.float32)
    margin = kernels_exact.BLOOM_WINDOW_MARGIN
    img[100, 1] = 5_000.0  # a short spill: inside the first window
    img[150, 3] = fw * (2 * margin + 8)  # spills past 16 rows each way: the window grows once
    img[350, 5] = fw * 2 * (4 * margin + 20)  # past 64 rows: it grows twice
    img[40, 7], img[60:63, 7] = 3_000.0, 9_000.0  # two runs in one column
    img[0, 9] = 4_000.0  # a run at the top row
    img[200, 11] = 2_500.0
    img[200 + margin, 11] = fw  # exactly full where the first window ends: it grows, the spill passing through
    over = np.flatnonzero(img.reshape(-1) > fw)
    others = rng.choice(h * w, 60, replace=False)  # other exact pixels (outer bins, cosmic rays), some inside windows
    idx = np.unique(np.concatenate([over, others])).astype(np.int64)
    calls = []

    def charge(at: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        calls.append(at.copy())
        assert np.all(np.diff(at) > 0)  # sorted, distinct
        return img.reshape(-1)[at].copy(), var.reshape(-1)[at].copy()

    pixels, e, v = bloom_windows(idx, img.reshape(-1)[idx].copy(), var.reshape(-1)[idx].copy(), charge, h, w, fw)
    whole = bloom(img.copy(), fw).reshape(-1)
    assert np.unique(pixels).size == pixels.size and set(idx.tolist()) <= set(pixels.tolist())
    assert np.array_equal(e, whole[pixels]) and np.array_equal(v, var.reshape(-1)[pixels])
    changed = np.flatnonzero(whole != img.reshape(-1))
    assert set(changed.tolist()) <= set(pixels.tolist())  # every pixel the spill reaches is an exact pixel
    assert changed.size > 300 and len(calls) == 3  # the windows grew twice
    rows = pixels[pixels % w == 5] // w
    assert rows.min() > 0 and rows.max() < h - 1 and np.isin(np.flatnonzero(whole.reshape(h, w)[:, 5] != img[:, 5]), rows).all()
    assert pixels.size < h * 6  # not whole columns


def test_psf_fit_centroids_reach_the_bound_on_star_tracker_frames():
    """Issue 13: the solver path's centroids (detect_for_config: calibrated frame, PSF fit) on synthetic star-tracker
    frames err by what their own sigma and the observability bound (centroid_crb_px, vignetting included) say."""
    from scipy.spatial import cKDTree

    from starnav.probe.poses import pose_of
    from starnav.render.reference import ReferenceRenderer
    from starnav.sensor.calibration import centroid_crb_px
    from starnav.sensor.optics import vignetting_map
    from starnav.sensor.render import linear_luminance
    from starnav.sky.stars import load_sky

    config = resolve({"n": 1, "resolution": 256, "sensor": "startracker"})
    sky = load_sky(config)
    renderer = ReferenceRenderer(config, sky)
    sensor = BUILTIN["startracker"]
    vig = vignetting_map(sensor, 256, config.fov_deg)
    err, own, bound, bright = [], [], [], []
    for i in range(3):
        pose = pose_of(config, i)
        for camera in renderer.cameras:
            adu = sensor_frame(linear_luminance(renderer, pose, camera, config, None), config, sensor, pose, camera, sky)
            det = detect_for_config(config, adu.astype(np.float64) / sensor.adc_max)
            assert det.sigma is not None and len(det) > 20
            stars = np.arange(len(sky))
            col, row, inside = renderer.project(pose, camera, stars)
            idx, col, row = stars[inside], col[inside], row[inside]
            tree = cKDTree(np.c_[col, row])
            d, j = tree.query(np.c_[det.col, det.row])
            near = [len(n) for n in tree.query_ball_point(np.c_[col[j], row[j]], 5.0)]
            ok = (d < 1.0) & (np.array(near) == 1) & ~det.saturated  # isolated, unsaturated
            e = np.hypot(det.col[ok] - col[j[ok]], det.row[ok] - row[j[ok]]) / np.sqrt(2.0)
            crb = centroid_crb_px(sensor, sensor.star_electrons(sky.mag[idx[j[ok]]])
                                  * vig[row[j[ok]].astype(int), col[j[ok]].astype(int)], config.psf_sigma)
            err.append(e), own.append(det.sigma[ok]), bound.append(crb), bright.append(sky.mag[idx[j[ok]]] < 4.5)
    err, own, bound, bright = (np.concatenate(a) for a in (err, own, bound, bright))
    assert len(err) > 100
    clean = err < 6 * own  # a hot pixel or cosmic ray on a star is an outlier, for the solver's Huber weights
    assert clean.mean() > 0.95
    z = np.sqrt(np.mean((err[clean] / own[clean]) ** 2))
    assert 0.7 < z < 1.4, z  # the detector's own sigma is honest
    ratio = np.sqrt(np.mean(err[clean] ** 2) / np.mean(bound[clean] ** 2))
    assert 0.7 < ratio < 1.5, ratio  # and the fit is within a factor 1.5 of the bound, faint and bright stars alike
    rb = np.sqrt(np.mean(err[clean & bright] ** 2) / np.mean(bound[clean & bright] ** 2))
    assert rb < 2.0, rb  # no pixel-phase bias floor on bright stars (the windowed centroid's was ~0.01 px)


def test_fit_weights_stars_by_their_sigma_only_when_given():
    """posefit: matches without sigma fit as before (uniform Huber); with per-star sigma each star counts 1/sigma^2."""
    from starnav.sky.stars import load_sky
    from starnav.solve.fit import CameraMatches, PoseModel, fit_pose, star_scales

    config = resolve({"n": 1, "resolution": 256})
    sky = load_sky(config)
    model = PoseModel(sky, 256, config.fov_deg)
    theta = np.array([3.0, -2.0, 0.0, 40.0])
    rng = np.random.default_rng(5)
    free = (False, False, False, True)
    errs = {"uniform": [], "weighted": []}
    for _ in range(20):
        parts = {}
        for camera in ("top", "bottom"):
            stars = np.arange(len(sky))
            col, row, inside = model.pixels(theta, camera, stars)
            n = int(inside.sum())
            sigma = np.where(rng.random(n) < 0.2, 0.005, 0.2)  # a few sharp stars among many poor ones
            parts[camera] = (col[inside] + sigma * rng.standard_normal(n), row[inside] + sigma * rng.standard_normal(n),
                             stars[inside], sigma)
        plain = {c: CameraMatches(col=a, row=b, star=s) for c, (a, b, s, _) in parts.items()}
        assert star_scales(plain) is None
        weighted = {c: CameraMatches(col=a, row=b, star=s, sigma=g) for c, (a, b, s, g) in parts.items()}
        start = theta + np.array([0, 0, 0, 0.01])
        errs["uniform"].append(fit_pose(model, plain, start, free).theta[3] - theta[3])
        errs["weighted"].append(fit_pose(model, weighted, start, free).theta[3] - theta[3])
    rms = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in errs.items()}
    assert rms["weighted"] < 0.5 * rms["uniform"], rms
