"""`starnav solve-image`: lost-in-space attitude of synthetic real-camera frames (pure numpy + astropy checks).

Geometry is checked against astropy (separations and position angles on the sky),
never against the code under test.  Frames come from :mod:`starnav.render.synthframe`
with vignetting, a background gradient, photon + read noise, hot pixels, 8- to
16-bit ADCs, radial distortion and random field stars the catalogue lacks.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import astropy.units as u
import numpy as np
import pytest
from astropy.coordinates import SkyCoord
from click.testing import CliRunner

from catalogs import DEFAULT_TABLE, at_epoch, load_catalog
from starnav.cli.main import cli
from starnav.geometry.frames import radec_to_equatorial
from starnav.io.png import write_png
from starnav.render.synthframe import FrameSpec, camera_matrix, project_pixels, render_frame
from starnav.solve.image import read_image, solve_pixels

JSON_KEYS = {"status", "ra_deg", "dec_deg", "roll_deg", "fov_deg", "matched", "rmse_arcsec", "rotation", "seconds"}


@pytest.fixture(scope="module", autouse=True)
def private_cache(tmp_path_factory):
    """Databases go to a private cache directory, built once for the module."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("XDG_CACHE_HOME", str(tmp_path_factory.mktemp("cache")))
        yield


@pytest.fixture(scope="module")
def stars():
    return load_catalog()


def boresight_error_arcsec(ra1, dec1, ra2, dec2) -> float:
    a = SkyCoord(ra1 * u.deg, dec1 * u.deg, frame="icrs")
    b = SkyCoord(ra2 * u.deg, dec2 * u.deg, frame="icrs")
    return float(a.separation(b).arcsec)


def angle_diff_deg(a: float, b: float) -> float:
    return (a - b + 180.0) % 360.0 - 180.0


# ---------------------------------------------------------------- conventions, checked independently


def test_synthframe_geometry_matches_astropy_position_angles(stars) -> None:
    """A star at position angle PA (east of north) from the boresight appears at roll + PA counter-clockwise
    from image up, at tan(separation) * f px from the centre (the gnomonic projection is azimuthal)."""
    ra0, dec0, roll, fov, w = 140.0, 35.0, 37.0, 30.0, 800
    rot = camera_matrix(ra0, dec0, roll)
    assert np.linalg.det(rot) == pytest.approx(1.0)
    unit = radec_to_equatorial(stars.ra_rad, stars.dec_rad)
    col, row, front = project_pixels(unit, rot, w, w, fov)
    inside = front & (col > 0) & (col < w) & (row > 0) & (row < w)
    assert inside.sum() > 50
    centre = SkyCoord(ra0 * u.deg, dec0 * u.deg)
    sc = SkyCoord(np.asarray(stars.ra_rad)[inside] * u.rad, np.asarray(stars.dec_rad)[inside] * u.rad)
    pa = centre.position_angle(sc).deg
    sep = centre.separation(sc).rad
    dcol, drow = col[inside] - w / 2, row[inside] - w / 2
    ccw_from_up = np.degrees(np.arctan2(-dcol, -drow))
    assert np.abs(angle_diff_deg_arr(ccw_from_up, roll + pa)).max() < 1e-6
    f = (w / 2) / math.tan(math.radians(fov / 2))
    assert np.allclose(np.hypot(dcol, drow), f * np.tan(sep), atol=1e-6)


def angle_diff_deg_arr(a, b):
    return (np.asarray(a) - np.asarray(b) + 180.0) % 360.0 - 180.0


def test_orion_rigel_is_south_west_of_betelgeuse(stars) -> None:
    """North up (roll 0), unmirrored: east is LEFT; Rigel (south-west of Betelgeuse) is below and right of it."""
    ids = list(np.asarray(stars.ident))
    b, r = ids.index(27989), ids.index(24436)  # HIP numbers of Betelgeuse and Rigel
    unit = radec_to_equatorial(stars.ra_rad, stars.dec_rad)
    col, row, front = project_pixels(unit[[b, r]], camera_matrix(83.8, -1.2, 0.0), 1024, 1024, 30.0)
    assert front.all()
    assert col[1] > col[0] and row[1] > row[0]
    # rolled by 90 deg: north points left, so Rigel (south) is right... of Betelgeuse and west (down) below it
    col, row, _ = project_pixels(unit[[b, r]], camera_matrix(83.8, -1.2, 90.0), 1024, 1024, 30.0)
    assert col[1] > col[0] and row[1] < row[0]


# ---------------------------------------------------------------- lost in space

CASES = [
    # fov, given fov factor, spec overrides
    (10.0, 1.04, dict(ra_deg=201.3, dec_deg=-11.2, roll_deg=250.0, bits=16, k1=0.04)),
    (20.0, 0.96, dict(ra_deg=83.8, dec_deg=-1.2, roll_deg=33.0, bits=12, k1=-0.03)),
    (20.0, 1.04, dict(ra_deg=10.0, dec_deg=75.0, roll_deg=300.0, bits=8, k1=0.02, rgb=True)),
    (40.0, 1.04, dict(ra_deg=290.0, dec_deg=20.0, roll_deg=120.0, bits=14, k1=-0.04, width=1280, height=960)),
    (60.0, 0.96, dict(ra_deg=120.0, dec_deg=-60.0, roll_deg=200.0, bits=12, k1=0.05)),
]


@pytest.mark.parametrize("fov,factor,over", CASES, ids=[f"{c[0]:g}deg-{c[2]['bits']}bit" for c in CASES])
def test_lost_in_space_defective_frames(stars, fov, factor, over) -> None:
    spec = FrameSpec(fov_deg=fov, seed=int(fov) + over["bits"], **over)
    frame = render_frame(spec, stars)
    sol, ndet = solve_pixels(frame.pixels, fov * factor, frame.max_code, stars)
    assert sol.status == "solved", sol.status
    # tolerance: a quarter of a pixel at the boresight (70" px at 20 deg / 1024 px -> 18"); centroids are good to
    # ~0.1 px and dozens of stars average that down, so a correct solve is far inside it.
    pixel_arcsec = 3600.0 * fov / spec.width
    err = boresight_error_arcsec(sol.ra_deg, sol.dec_deg, spec.ra_deg, spec.dec_deg)
    assert err < 0.25 * pixel_arcsec, (err, pixel_arcsec)
    # roll: half a pixel of motion at the image's side edge
    roll_tol = math.degrees(0.5 / (spec.width / 2))
    assert abs(angle_diff_deg(sol.roll_deg, spec.roll_deg)) < roll_tol
    assert abs(sol.fov_deg - fov) / fov < 1e-3
    assert sol.matched >= 8 and 0 < sol.rmse_arcsec < 0.5 * pixel_arcsec
    rot = sol.rotation
    assert np.allclose(rot.T @ rot, np.eye(3), atol=1e-9) and np.linalg.det(rot) == pytest.approx(1.0)
    # the rotation's boresight column is the reported RA/Dec (astropy's unit vector)
    bore = SkyCoord(sol.ra_deg * u.deg, sol.dec_deg * u.deg).cartesian.xyz.value
    assert np.allclose(rot[:, 2], bore, atol=1e-9)
    if abs(spec.k1) >= 0.04 and fov >= 40:
        assert abs(sol.k1 - spec.k1) < 0.01


# ---------------------------------------------------------------- bad input: a status, never a confident wrong pose


def test_mirrored_image_is_rejected(stars) -> None:
    frame = render_frame(FrameSpec(ra_deg=83.8, dec_deg=-1.2, roll_deg=10.0, fov_deg=20.0, mirror=True, seed=5), stars)
    sol, _ = solve_pixels(frame.pixels, 20.0, frame.max_code, stars)
    assert not sol.solved
    assert "mirror" in sol.status and sol.status.startswith("failed: ")


def test_blank_frame() -> None:
    sol, n = solve_pixels(np.zeros((600, 800), dtype=np.uint16), 20.0, 4095)
    assert sol.status == "failed: 0 stars detected, 6 needed" and n == 0
    sol, _ = solve_pixels(np.full((600, 800), 37, dtype=np.uint8), 20.0)
    assert sol.status == "failed: 0 stars detected, 6 needed"


def test_saturated_frame() -> None:
    rng = np.random.default_rng(0)
    img = np.full((512, 512), 65535, dtype=np.uint16)
    img[rng.integers(0, 512, 2000), rng.integers(0, 512, 2000)] = 60000
    sol, _ = solve_pixels(img, 20.0)
    assert sol.status.startswith("failed: saturated frame")


def test_too_few_stars(stars) -> None:
    """Four catalogue stars in the field (and hot pixels, which must not count as stars)."""
    spec = FrameSpec(ra_deg=83.8, dec_deg=-1.2, fov_deg=20.0, faint_per_deg2=0.0, hot_pixels=60, seed=2)
    unit = radec_to_equatorial(stars.ra_rad, stars.dec_rad)
    col, row, front = project_pixels(unit, camera_matrix(83.8, -1.2, 0.0), 1024, 1024, 20.0)
    inside = front & (col > 20) & (col < 1004) & (row > 20) & (row < 1004)
    few = np.flatnonzero(inside)[:4]
    frame = render_frame(spec, stars.select(np.isin(np.arange(len(stars)), few)))
    sol, n = solve_pixels(frame.pixels, 20.0, frame.max_code, stars)
    assert sol.status == "failed: 4 stars detected, 6 needed"


def test_wrong_field_of_view_fails(stars) -> None:
    frame = render_frame(FrameSpec(ra_deg=250.0, dec_deg=-30.0, roll_deg=70.0, fov_deg=40.0, seed=9), stars)
    sol, _ = solve_pixels(frame.pixels, 20.0, frame.max_code, stars)
    assert not sol.solved and sol.status.startswith("failed: ")


# ---------------------------------------------------------------- files and the command line


@pytest.fixture(scope="module")
def frame16(stars):
    return render_frame(FrameSpec(ra_deg=310.0, dec_deg=45.0, roll_deg=15.0, fov_deg=20.0, bits=16, k1=0.02, seed=4),
                        stars)


def _check_json(path: Path, spec: FrameSpec) -> dict:
    rec = json.loads(path.read_text())
    assert JSON_KEYS <= set(rec)
    assert rec["status"] == "solved"
    assert boresight_error_arcsec(rec["ra_deg"], rec["dec_deg"], spec.ra_deg, spec.dec_deg) < 20.0
    assert abs(angle_diff_deg(rec["roll_deg"], spec.roll_deg)) < 0.05
    assert np.asarray(rec["rotation"]).shape == (3, 3) and rec["matched"] >= 8 and rec["seconds"] > 0
    return rec


def _solve_image(*args: object):
    """`starnav solve-image ARGS` through the click group, as the console script runs it."""
    return CliRunner().invoke(cli, ["solve-image", *(str(a) for a in args)], prog_name="starnav")


def test_cli_16bit_png_json(tmp_path, frame16) -> None:
    img, js = tmp_path / "f16.png", tmp_path / "out.json"
    write_png(img, frame16.pixels)
    pixels, code = read_image(img)
    assert pixels.dtype == np.uint16 and code == 65535
    res = CliRunner().invoke(cli, ["solve-image", str(img), "--fov", "20.8", "--json", str(js)])
    assert res.exit_code == 0, res.output
    assert res.output.startswith("solved: ") and len(res.output.strip().splitlines()) == 1
    _check_json(js, frame16.spec)


def test_cli_tiff_and_fits(tmp_path, frame16) -> None:
    from astropy.io import fits
    from PIL import Image

    tif, fit = tmp_path / "f.tif", tmp_path / "f.fits"
    Image.fromarray(frame16.pixels).save(tif)
    fits.PrimaryHDU(frame16.pixels).writeto(fit)
    for path in (tif, fit):
        arr, code = read_image(path)
        assert np.array_equal(arr, frame16.pixels) and code == 65535
        js = tmp_path / (path.name + ".json")
        assert _solve_image(path, "--fov", "19.5", "--json", js).exit_code == 0
        _check_json(js, frame16.spec)
    # a FITS frame in the bottom-up display convention is flipped back
    hdu = fits.PrimaryHDU(frame16.pixels[::-1])
    hdu.header["ROWORDER"] = "BOTTOM-UP"
    hdu.writeto(tmp_path / "bu.fits")
    assert np.array_equal(read_image(tmp_path / "bu.fits")[0], frame16.pixels)


def test_cli_failed_solve_exit_1_with_json(tmp_path) -> None:
    img, js = tmp_path / "blank.png", tmp_path / "b.json"
    write_png(img, np.zeros((64, 80, 3), dtype=np.uint8))
    res = CliRunner().invoke(cli, ["solve-image", str(img), "--fov", "20", "--json", str(js)])
    assert res.exit_code == 1 and res.output.startswith("failed: 0 stars detected, 6 needed")
    rec = json.loads(js.read_text())
    assert JSON_KEYS <= set(rec) and rec["ra_deg"] is None and rec["rotation"] is None


@pytest.mark.parametrize("args,needle", [
    (["{img}", "--fov", "5"], "--fov must be between 10 and 70"),
    (["{img}", "--fov", "nan"], "--fov must be between"),
    (["{img}"], "--fov"),
    (["--fov", "20"], "image"),
    (["{tmp}/missing.png", "--fov", "20"], "missing.png"),
    (["{tmp}/corrupt.png", "--fov", "20"], "corrupt.png"),
    (["{tmp}/text.tif", "--fov", "20"], "text.tif"),
    (["{img}", "--fov", "20", "--max-stars", "3"], "--max-stars"),
    (["{img}", "--fov", "20", "--catalog", "{tmp}/nocat.csv"], "nocat.csv"),
    (["{img}", "--fov", "20", "--bogus"], "--bogus"),
    (["{img}", "--fov", "20", "--epoch", "3000"], "--epoch must be a year between 1800 and 2200"),
    (["{img}", "--fov", "11.4", "--mag-limit", "9"], "hip2_hp8.csv: table was built to magnitude 8, fainter limit 9"),
    (["{img}", "--fov", "11.4", "--mag-limit", "nan"], "--mag-limit must be a number"),
    (["{img}", "--fov", "20", "--epoch", "2024", "--catalog", "{tmp}/nopm.csv"], "nopm_pm.csv not found"),
])
def test_usage_errors_one_line_exit_2(tmp_path, args, needle) -> None:
    img = tmp_path / "ok.png"
    write_png(img, np.zeros((32, 32), dtype=np.uint8))
    (tmp_path / "corrupt.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"garbage")
    (tmp_path / "text.tif").write_bytes(b"II*\x00 this is not a tiff")
    (tmp_path / "nopm.csv").write_bytes(DEFAULT_TABLE.read_bytes())  # a star table without proper motions
    argv = [a.format(img=img, tmp=tmp_path) for a in args]
    res = _solve_image(*argv)
    err = res.stderr
    assert res.exit_code == 2, (res.output, res.exception)
    assert len(err.strip().splitlines()) == 1 and needle in err and "Traceback" not in err
    assert err.startswith("starnav solve-image: error: ")


def test_help_is_quick_and_states_the_trackers_fov_range() -> None:
    """`--help` of solve-image and solve imports neither numpy nor the trainer; --fov's range is the tracker's."""
    import subprocess
    import sys

    from starnav.cli.solve_image import FOV_RANGE_HELP
    from starnav.solve.tracker import FOV_MAX, FOV_MIN

    assert FOV_RANGE_HELP == f"{FOV_MIN:g} to {FOV_MAX:g}"
    code = ("import sys\nfrom starnav.cli.main import cli\n"
            "for name in ('solve-image', 'solve'):\n"
            "    cli([name, '--help'], prog_name='starnav', standalone_mode=False)\n"
            "heavy = sorted(m for m in ('numpy', 'scipy', 'torch', 'trainer') if m in sys.modules)\n"
            "assert not heavy, heavy\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert f"field of view in degrees, {FOV_RANGE_HELP}, known to 5%" in " ".join(proc.stdout.split())


# ---------------------------------------------------------------- the frame's epoch

def test_epoch_moves_the_catalogue_to_the_frame_date(stars) -> None:
    # The Hyades in 2200: the cluster's common motion (about 0.1"/yr) and the field's other stars
    # have moved 200 years' worth; solved at the frame's epoch the boresight is right, at J2000 it is not.
    spec = FrameSpec(ra_deg=66.75, dec_deg=15.87, roll_deg=30.0, fov_deg=12.0, bits=16, seed=3)
    frame = render_frame(spec, at_epoch(stars, 2200.0))
    now, _ = solve_pixels(frame.pixels, 12.2, frame.max_code, stars, epoch=2200.0)
    old, _ = solve_pixels(frame.pixels, 12.2, frame.max_code, stars)
    assert now.solved and old.solved
    err_now = boresight_error_arcsec(now.ra_deg, now.dec_deg, spec.ra_deg, spec.dec_deg)
    err_old = boresight_error_arcsec(old.ra_deg, old.dec_deg, spec.ra_deg, spec.dec_deg)
    assert err_now < 2.0 and err_old > 8.0, (err_now, err_old)
    assert now.rmse_arcsec < 0.6 * old.rmse_arcsec


def test_cli_epoch_in_json(tmp_path, stars) -> None:
    spec = FrameSpec(ra_deg=213.9, dec_deg=19.2, roll_deg=-40.0, fov_deg=12.0, bits=16, seed=5)  # Arcturus
    frame = render_frame(spec, at_epoch(stars, 2024.0))
    img, js = tmp_path / "arcturus.png", tmp_path / "a.json"
    write_png(img, frame.pixels)
    assert _solve_image(img, "--fov", "12", "--epoch", "2024", "--json", js).exit_code == 0
    rec = _check_json(js, spec)
    assert rec["epoch"] == 2024.0
    assert boresight_error_arcsec(rec["ra_deg"], rec["dec_deg"], spec.ra_deg, spec.dec_deg) < 2.0
    assert _solve_image(img, "--fov", "12", "--json", js).exit_code == 0
    assert json.loads(js.read_text())["epoch"] == 2000.0
