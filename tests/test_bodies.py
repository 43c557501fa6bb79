"""The solar system in view (issue 12): DE421 geometry against an independent ephemeris, magnitudes,
rendering of point and disc bodies, the Sun's flag and glare, epochs in labels, the bound with bodies."""

from __future__ import annotations

import csv
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from astropy import units as u
from astropy.coordinates import get_body_barycentric
from astropy.time import Time

from starnav.config import GenConfig
from starnav.errors import ConfigError
from starnav.geometry.frames import SPEED_OF_LIGHT_KMS, equatorial_to_ecliptic_matrix, matrix_to_quaternion
from starnav.options import resolve
from starnav.probe.poses import Pose, pose_of
from starnav.render.bodies import camera_bodies, disc_points, ideal_body_floor
from starnav.render.psf import splat_sparse
from starnav.render.reference import ReferenceRenderer
from starnav.sky.bodies import (
    _SATURN_POLE_RADEC,
    _URANUS_POLE_RADEC,
    PHASE_VALIDITY_DEG,
    RADIUS_KM,
    _pole,
    _sub_lats,
    body_view,
    magnitude,
    sun_in_view,
)
from starnav.sky.bodies import _angle_deg as _angle
from starnav.sky.ephemeris import apparent_body_vectors, format_epoch, julian_year, load_ephemeris, parse_epoch
from starnav.sky.stars import load_sky

NAMES = ("sun", "moon", "mercury", "venus", "earth", "mars", "jupiter", "saturn", "uranus", "neptune")
# ERFA plan94's own accuracy against DE405 over 1800-2050 (its documentation): L, B in arcsec, R in km.
PLAN94_ERROR = {"mercury": (7, 1, 500), "venus": (7, 1, 1100), "mars": (26, 1, 9000), "jupiter": (78, 6, 82000),
                "saturn": (87, 14, 263000), "uranus": (86, 7, 661000), "neptune": (11, 2, 248000)}
ARCSEC = math.pi / 180 / 3600


def _astropy_vector(name: str, jd: float, probe_bary_km: np.ndarray) -> tuple[np.ndarray, float]:
    """Light-time corrected vector (km, ICRS) from a barycentric probe position, with astropy's built-in ERFA ephemeris."""
    tau = 0.0
    for _ in range(4):
        t = Time(jd - tau / 86400.0, format="jd", scale="tdb")
        body = get_body_barycentric(name, t, ephemeris="builtin").xyz.to_value(u.km)
        tau = float(np.linalg.norm(body - probe_bary_km)) / SPEED_OF_LIGHT_KMS
    helio_r = float(np.linalg.norm(body - get_body_barycentric("sun", t, ephemeris="builtin").xyz.to_value(u.km)))
    return body - probe_bary_km, helio_r


def test_directions_agree_with_astropy_builtin_ephemeris_within_its_accuracy():
    eph = load_ephemeris()
    rot = equatorial_to_ecliptic_matrix()
    rng = np.random.default_rng(12)
    worst = {}
    for date in ("2025-03-01", "2028-07-15T06:00", "2031-11-20T18:30", "2035-01-01"):
        jd = parse_epoch(date)
        sun = get_body_barycentric("sun", Time(jd, format="jd", scale="tdb"), ephemeris="builtin").xyz.to_value(u.km)
        for _ in range(2):
            probe = np.array([*rng.uniform(-100.0, 100.0, 2), rng.uniform(-5.0, 5.0)])
            vec, _, light = apparent_body_vectors(eph, NAMES, jd, probe)
            for k, name in enumerate(NAMES):
                ref, helio_r = _astropy_vector(name, jd, rot.T @ (probe * 1e6) + sun)
                delta = float(np.linalg.norm(ref))
                angle = math.acos(min(1.0, float((rot @ ref / delta) @ (vec[k] / np.linalg.norm(vec[k])))))
                if name in PLAN94_ERROR:  # heliocentric L, B and R errors seen from the probe
                    lerr, berr, rerr = PLAN94_ERROR[name]
                    tol = (math.hypot(lerr, berr) * ARCSEC * helio_r + rerr) / delta
                else:  # epv00 (Sun, Earth) and moon98: tens of km at most
                    tol = 30.0 / delta
                assert angle <= tol, f"{name} at {date}: {angle / ARCSEC:.3f} arcsec > {tol / ARCSEC:.3f}"
                assert abs(light[k] - delta / SPEED_OF_LIGHT_KMS) < 1e-3 * light[k] + 0.01
                worst[name] = max(worst.get(name, 0.0), angle / ARCSEC)
    # Light time matters: the Earth moves ~20" in its ~8 minutes from 1 au; the check above holds it to < 0.1".
    assert worst["earth"] < 0.1 and worst["sun"] < 0.1


def test_light_time_and_aberration_move_the_earth_as_expected():
    config = resolve({"preset": "physical", "bodies": "all", "epoch": "2030-06-01", "velocity": "uniform:30", "n": 1})
    pose = Pose(index=0, x=100.0, z=-50.0, y=0.0, yaw_deg=0.0, velocity=(0.0, 30.0, 0.0), epoch_tdb=format_epoch(parse_epoch("2030-06-01")))
    eph = load_ephemeris()
    jd = parse_epoch(pose.epoch_tdb)
    geometric = (equatorial_to_ecliptic_matrix() @ (eph.barycentric_km("earth", jd) - eph.barycentric_km("sun", jd))) / 1e6 - pose.position
    apparent = body_view(config, pose, aberration=False).unit[config_index(config, "earth")]
    shift = math.acos(min(1.0, float(apparent @ geometric / np.linalg.norm(geometric)))) / ARCSEC
    tau = np.linalg.norm(geometric) * 1e6 / SPEED_OF_LIGHT_KMS
    assert (0.5 * 29.0 * tau / (np.linalg.norm(geometric) * 1e6) / ARCSEC < shift
            < 1.5 * 30.5 * tau / (np.linalg.norm(geometric) * 1e6) / ARCSEC)
    aberrated = body_view(config, pose).unit[config_index(config, "earth")]
    theta = math.acos(float(apparent @ np.array([0.0, 1.0, 0.0])))
    moved = math.acos(min(1.0, float(aberrated @ apparent))) / ARCSEC
    assert moved == pytest.approx(30.0 / SPEED_OF_LIGHT_KMS * math.sin(theta) / ARCSEC, rel=1e-3)


def config_index(config: GenConfig, name: str) -> int:
    from starnav.sky.bodies import body_names

    return body_names(config.bodies).index(name)


def test_planet_magnitudes_match_skyfield_magnitudelib_where_it_is_defined():
    from skyfield.api import load as sf_load
    from skyfield.api import load_file
    from skyfield.magnitudelib import planetary_magnitude

    from starnav.sky.ephemeris import kernel_path

    planets = load_file(str(kernel_path()))
    ts = sf_load.timescale(builtin=True)
    eph = load_ephemeris()
    rot = equatorial_to_ecliptic_matrix()
    sf_names = {"mercury": "mercury", "venus": "venus", "mars": "mars", "jupiter": "jupiter barycenter",
                "saturn": "saturn barycenter", "uranus": "uranus barycenter", "neptune": "neptune barycenter"}
    compared = 0
    for date in ("2025-02-01", "2027-05-10", "2029-09-30", "2032-12-24", "2034-08-15"):
        jd = parse_epoch(date)
        earth_helio = rot @ (eph.barycentric_km("earth", jd) - eph.barycentric_km("sun", jd)) / 1e6
        pose = Pose(index=0, x=earth_helio[0], z=earth_helio[1], y=earth_helio[2], yaw_deg=0.0, epoch_tdb=format_epoch(jd))
        config = resolve({"preset": "physical", "bodies": "planets", "epoch": date})
        view = body_view(config, pose)
        t = ts.tdb_jd(jd)
        for name, sf in sf_names.items():
            ours = float(view.mag[view.index(name)])
            assert math.isfinite(ours)
            theirs = float(planetary_magnitude(planets["earth"].at(t).observe(planets[sf])))
            # skyfield puts the Sun at the barycentre (its note); fed that same geometry, our formulae must agree
            astrometric = planets["earth"].at(t).observe(planets[sf])
            sun_to_planet = astrometric.center_barycentric.xyz.au + astrometric.xyz.au
            r, delta = float(np.linalg.norm(sun_to_planet)), float(np.linalg.norm(astrometric.xyz.au))
            ph = _angle(sun_to_planet, astrometric.xyz.au)
            lats = (0.0, 0.0)
            if name in ("saturn", "uranus"):
                pole = _pole(_SATURN_POLE_RADEC if name == "saturn" else _URANUS_POLE_RADEC, "equatorial")
                lats = _sub_lats(pole, sun_to_planet, astrometric.xyz.au)
            lo, hi = PHASE_VALIDITY_DEG[name]
            if math.isfinite(theirs) and lo <= ph <= hi:  # else our fallback, by design
                assert magnitude(name, r, delta, ph, julian_year(jd), *lats) == pytest.approx(theirs, abs=1e-3), (name, date)
                assert ours == pytest.approx(theirs, abs=0.1), (name, date)  # our Sun is the Sun: r differs by ~0.005 au
                compared += 1
    assert compared >= 30


def test_magnitudes_are_finite_and_dim_with_phase_outside_every_formula():
    for name, (_lo, hi) in PHASE_VALIDITY_DEG.items():
        mags = [magnitude(name, 1.0, 1.0, ph, 1990.0, 30.0, 30.0) for ph in np.linspace(0.0, 180.0, 361)]
        assert all(math.isfinite(m) for m in mags), name
        if name != "sun":
            assert magnitude(name, 1.0, 1.0, 180.0) > magnitude(name, 1.0, 1.0, hi), name
    assert magnitude("sun", 1.0, 1.0, 0.0) == pytest.approx(-26.74)
    assert magnitude("moon", 1.0, 384400 / 149597870.7, 0.0) == pytest.approx(-12.74, abs=0.02)  # full Moon from Earth


def _pointing_at(direction: np.ndarray, offset_rad: tuple[float, float] = (0.0, 0.0)) -> tuple[float, ...]:
    """A body-to-world quaternion whose +b3 (the seed rig's top camera) looks near ``direction``."""
    b3 = direction / np.linalg.norm(direction)
    a = np.cross(b3, [0.0, 0.0, 1.0])
    a /= np.linalg.norm(a)
    b = np.cross(b3, a)
    b3 = b3 + offset_rad[0] * a + offset_rad[1] * b
    b3 /= np.linalg.norm(b3)
    b1 = np.cross(b, b3)
    b1 /= np.linalg.norm(b1)
    m = np.stack([b1, np.cross(b3, b1), b3], axis=1)
    return tuple(float(v) for v in matrix_to_quaternion(m))


def test_reference_renders_an_unresolved_planet_at_the_independent_ephemeris_pixel():
    date = "2030-03-21T00:00"
    config = resolve({"preset": "physical", "bodies": "planets", "epoch": date, "attitude": "uniform",
                      "resolution": 128, "mag_limit": -1.0, "n": 1})
    probe = np.array([40.0, -30.0, 2.0])
    jd = parse_epoch(date)
    rot = equatorial_to_ecliptic_matrix()
    sun = get_body_barycentric("sun", Time(jd, format="jd", scale="tdb"), ephemeris="builtin").xyz.to_value(u.km)
    ref, _ = _astropy_vector("jupiter", jd, rot.T @ (probe * 1e6) + sun)
    direction = rot @ ref
    quat = _pointing_at(direction, (0.07, -0.05))
    pose = Pose(index=0, x=probe[0], z=probe[1], y=probe[2], yaw_deg=math.nan, quat=quat, epoch_tdb=format_epoch(jd))
    renderer = ReferenceRenderer(config, load_sky(config))
    planes = renderer.render_planes(pose, "top").sum(axis=0).reshape(128, 128)
    col, row, inside = renderer.rig.camera("top").project(direction[None, :] / np.linalg.norm(direction), pose.attitude)
    assert inside[0]
    c0, r0 = int(col[0]), int(row[0])
    win = planes[r0 - 5:r0 + 6, c0 - 5:c0 + 6]
    rr, cc = np.mgrid[r0 - 5:r0 + 6, c0 - 5:c0 + 6] + 0.5
    assert np.hypot((win * cc).sum() / win.sum() - col[0], (win * rr).sum() / win.sum() - row[0]) < 0.05
    view = body_view(config, pose)
    jupiter = view.index("jupiter")
    assert win.sum() / float(view.rgb[jupiter].sum()) == pytest.approx(view.flux[jupiter], rel=1e-3)
    assert 2.0 * 69911.0 / np.linalg.norm(ref) * renderer.rig.camera("top").fx < 1.0  # unresolved at 128 px


def test_a_resolved_disc_has_its_angular_radius_and_its_flux():
    from starnav.geometry.frames import SEED_MOUNTS, CameraModel

    cam = CameraModel("top", SEED_MOUNTS["top"], 200, 200, 20.0, 20.0)
    att = np.eye(3)
    radius_px = 12.3
    radius = math.atan(radius_px / cam.fx)
    direction = np.array([0.01, -0.02, 1.0])
    direction /= np.linalg.norm(direction)
    flux = 0.5 * math.pi * radius_px**2  # a surface brightness of 0.5 per pixel: unsaturated
    c, r, f = disc_points(cam, att, direction, radius, flux, margin=4.0)
    lit, values = splat_sparse(c, r, f, np.ones((len(c), 3)) / 3.0, 200, 0.8)
    image = np.zeros(200 * 200)
    image[lit] = values.sum(axis=0)
    assert image.sum() == pytest.approx(flux, rel=1e-3)  # the PSF stamp keeps >99.9% of the flux, as for stars
    peak = np.median(image[image > 0.9 * image.max()])
    measured = math.sqrt((image > 0.5 * peak).sum() / math.pi)
    assert abs(measured - radius_px) < 0.5
    assert peak == pytest.approx(0.5, rel=0.02)


def test_the_sun_flags_its_camera_saturates_it_and_leaves_the_opposite_camera_alone():
    date = "2026-10-01"
    config = resolve({"preset": "physical", "bodies": "all", "epoch": date, "attitude": "uniform", "resolution": 64,
                      "mag_limit": 3.0, "n": 1})
    probe = np.array([60.0, 70.0, 0.0])
    quat = _pointing_at(-probe, (0.2, 0.1))  # top about 13 deg from the Sun, bottom away from it
    pose = Pose(index=0, x=probe[0], z=probe[1], y=probe[2], yaw_deg=math.nan, quat=quat, epoch_tdb=format_epoch(parse_epoch(date)))
    renderer = ReferenceRenderer(config, load_sky(config))
    assert sun_in_view(config, pose, renderer.rig.cameras) == [True, False]
    top = renderer.render_linear(pose, "top")
    assert (top.max(axis=2) >= 1.0).mean() > 0.5  # blinded: the disc and its glare saturate most of the frame
    bottom_with = renderer.render_linear(pose, "bottom")
    stars_only = ReferenceRenderer(resolve({**config.to_dict(), "bodies": "none", "epoch": None, "extra": {}}), renderer.sky)
    differ = np.argwhere(np.abs(bottom_with - stars_only.render_linear(pose, "bottom")).max(axis=2) > 0)
    cam = renderer.rig.camera("bottom")
    drawn = camera_bodies(body_view(config, pose), cam, pose.attitude, renderer.sigma("bottom"),
                          ideal_body_floor(config.png16, config.exr))
    assert drawn and not any(b.name == "sun" for b in drawn)
    col, row, _ = cam.project(np.array([b.light for b in drawn]), pose.attitude, 100.0)
    reach = np.array([b.stamp + 1.0 for b in drawn])
    near = ((np.abs(differ[:, 1, None] + 0.5 - col[None, :]) <= reach) & (np.abs(differ[:, 0, None] + 0.5 - row[None, :]) <= reach))
    assert np.all(near.any(axis=1))  # no glare away from the Sun: only the planets' own (grown) stamps differ


def test_luminance_rendering_with_bodies_is_the_luminance_of_the_rgb_render():
    """render_lit(luminance=True) with the Sun and planets in view: Rec.709 of the RGB render's values, at the same pixels."""
    date = "2026-10-01"
    config = resolve({"preset": "physical", "bodies": "all", "epoch": date, "attitude": "uniform", "resolution": 64,
                      "mag_limit": 3.0, "n": 1})
    probe = np.array([60.0, 70.0, 0.0])
    pose = Pose(index=0, x=probe[0], z=probe[1], y=probe[2], yaw_deg=math.nan, quat=_pointing_at(-probe, (0.2, 0.1)),
                epoch_tdb=format_epoch(parse_epoch(date)))
    renderer = ReferenceRenderer(config, load_sky(config))
    stars_only = ReferenceRenderer(resolve({**config.to_dict(), "bodies": "none", "epoch": None, "extra": {}}), renderer.sky)
    for camera in ("top", "bottom"):
        lit, lum = renderer.render_lit(pose, camera, luminance=True)
        rgb_lit, rgb = renderer.render_lit(pose, camera)
        assert np.array_equal(lit, rgb_lit) and lum.shape == (1, lit.size)
        np.testing.assert_allclose(lum[0], np.array([0.2126, 0.7152, 0.0722]) @ rgb, rtol=1e-12, atol=0.0)
    top_lit = renderer.render_lit(pose, "top", luminance=True)[0]
    assert top_lit.size > 2 * stars_only.render_lit(pose, "top")[0].size  # the bodies are in the comparison (the Sun's glare)


def test_solar_preset_writes_epochs_and_sun_flags_and_checks_clean(tmp_path: Path):
    from starnav.data.check import check_dataset
    from starnav.generate import main

    out = tmp_path / "solar"
    assert main(["--preset", "solar", "--n", "3", "--resolution", "32", "--mag-limit", "3", "--out", str(out), "--quiet"]) == 0
    rows = list(csv.DictReader(open(out / "labels" / "0000000.csv")))
    header = list(rows[0])
    assert header[header.index("vz") + 1] == "epoch_tdb"
    cams = [f"az{a:03d}" for a in range(0, 360, 60)]  # ecliptic6: six 60 deg cameras around the ecliptic band
    assert header[-6:] == [f"sun_in_view_{c}" for c in cams]
    for row in rows:
        jd = parse_epoch(row["epoch_tdb"])
        assert parse_epoch("2025-01-01") <= jd <= parse_epoch("2035-01-01")
        assert format_epoch(jd) == row["epoch_tdb"]
        flags = [row[f"sun_in_view_{c}"] for c in cams]
        # the Sun lies in the ecliptic band, within 30 deg of some boresight (flagged) and 150 deg or more from another
        assert "1" in flags and "0" in flags, flags
        assert row["epoch_tdb"] == pose_of(resolve({"preset": "solar"}), int(row["index"])).epoch_tdb
    check = check_dataset(out, decode=True)
    assert check.ok, check.problem_lines()
    assert check.samples[0].epoch_tdb == rows[0]["epoch_tdb"]
    manifest = (out / "shards" / "0000000.json").read_text()
    assert '"epoch_range": "2025-01-01/2035-01-01"' in manifest and "DE421" in manifest


def test_solar_renders_the_same_with_forked_workers(tmp_path: Path):
    """Forked workers share the kernel's file offset: every segment header is read before any fork, and two workers
    write the same labels and images as one."""
    from starnav.generate import main

    eph = load_ephemeris()
    assert all("_data" in vars(seg) for seg in eph.kernel.segments)  # nothing left to seek + read after a fork
    outs = {}
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        assert main(["--preset", "solar", "--n", "48", "--resolution", "32", "--mag-limit", "3", "--workers", str(workers),
                     "--out", str(out), "--quiet"]) == 0
        outs[workers] = out
    assert (outs[1] / "labels" / "0000000.csv").read_bytes() == (outs[2] / "labels" / "0000000.csv").read_bytes()
    for png in sorted((outs[1] / "images").glob("*.png")):
        assert png.read_bytes() == (outs[2] / "images" / png.name).read_bytes(), png.name


def test_default_and_seed_identities_do_not_change():
    for preset in ("default", "seed"):
        ident = resolve({"preset": preset}).identity()
        assert not {"bodies", "epoch", "epoch_range", "sun_exclusion_deg"} & set(ident)
        assert resolve({"preset": preset}).general_labels is False


@pytest.mark.parametrize("argv, words", [
    (["--bodies", "all", "--epoch", "1850-01-01"], "--epoch: 1850-01-01T00:00:00 is outside the valid range 1899-07-30 .. 2053-10-08"),
    # DE421's first day: a body seen at that epoch is evaluated at the epoch less its light time, before the kernel starts
    (["--bodies", "planets", "--epoch", "1899-07-29"], "--epoch: 1899-07-29T00:00:00 is outside the valid range 1899-07-30 .. 2053-10-08"),
    (["--bodies", "planets", "--epoch-range", "1899-07-29T12:00", "1900-01-01"], "--epoch-range: 1899-07-29T12:00:00 is outside"),
    (["--bodies", "planets", "--epoch", "next tuesday"], "is not an ISO 8601 date"),
    (["--bodies", "planets", "--epoch", "2030-02-30"], "is not a valid date"),
    (["--epoch-range", "2030-01-01", "2060-01-01"], "--epoch-range: 2060-01-01T00:00:00 is outside the valid range"),
    (["--bodies", "all"], "need a time"),
    (["--preset", "solar", "--sun-exclusion", "-3"], "--sun-exclusion"),
])
def test_bad_epochs_are_one_line_and_exit_2(argv, words, tmp_path: Path):
    proc = subprocess.run([sys.executable, "-m", "starnav", "gen", *argv, "--n", "1", "--out", str(tmp_path / "x")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], proc.stderr


def test_bodies_tighten_the_position_bound_where_two_are_in_view():
    from starnav.observe import observability

    config = resolve({"preset": "solar", "resolution": 256, "mag_limit": 4.0})
    result = observability(load_sky(config), config, 0.05, poses=4)
    per_pose = result["per_pose"]
    assert result["bodies_in_view_mean"] == pytest.approx(np.mean([len(p["bodies_in_view"]) for p in per_pose]))
    assert result["crb_x_km_stars_only"] > 1e9  # the stars alone: unobservable on the real sky
    best = min(per_pose, key=lambda p: p["crb_x_km"])
    assert len(best["bodies_in_view"]) >= 2 and best["crb_x_km"] < 1e6
    with pytest.raises(ConfigError):
        resolve({"preset": "solar", "epoch": "2030-01-01", "epoch_range": "2030-01-01/2031-01-01"})


def test_radii_and_disc_threshold_make_the_sun_a_disc_at_1_au():
    config = resolve({"preset": "physical", "bodies": "all", "epoch": "2030-01-01", "resolution": 512})
    pose = Pose(index=0, x=149.6, z=0.0, y=0.0, yaw_deg=0.0, epoch_tdb="2030-01-01T00:00:00.000000")
    view = body_view(config, pose)
    sun = view.index("sun")
    assert 2 * math.degrees(view.angular_radius[sun]) == pytest.approx(0.533, abs=0.003)
    assert RADIUS_KM["sun"] == 695700.0
