"""Camera geometry checked against independent formulations (spherical trigonometry, astropy)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from astropy import units as u
from astropy.coordinates import BarycentricMeanEcliptic, SkyCoord

from starnav.geometry import frames

W, FOV = 512, 60.0
F = (W / 2) / math.tan(math.radians(FOV / 2))


def _ecliptic_lonlat_astropy(ra_deg: float, dec_deg: float) -> tuple[float, float]:
    c = SkyCoord(ra=ra_deg * u.deg, dec=dec_deg * u.deg, frame="icrs").transform_to(BarycentricMeanEcliptic(equinox="J2000"))
    return float(c.lon.deg), float(c.lat.deg)


# Stars within 30 deg of an ecliptic pole (ICRS J2000 from SIMBAD): lands in a 60 deg camera.
NEAR_NEP = {"Eltanin (gamma Dra)": (269.151541, 51.488896), "Polaris": (37.954561, 89.264109), "Vega": (279.234735, 38.783689)}
NEAR_SEP = {"Canopus": (95.987958, -52.695661), "Achernar": (24.428523, -57.236753), "beta Hyi": (6.438, -77.254)}


@pytest.mark.parametrize("yaw", [0.0, 37.0, 211.5])
def test_top_camera_pixels_match_spherical_trigonometry(yaw: float) -> None:
    """Top camera at the origin looks at the NEP; up points to ecliptic longitude = yaw, right to yaw + 90."""
    for name, (ra, dec) in NEAR_NEP.items():
        lon, lat = _ecliptic_lonlat_astropy(ra, dec)
        rho = math.radians(90.0 - lat)
        if rho >= math.radians(FOV / 2):
            continue
        exp_col = W / 2 + F * math.tan(rho) * math.sin(math.radians(lon - yaw))
        exp_row = W / 2 - F * math.tan(rho) * math.cos(math.radians(lon - yaw))
        unit = frames.star_unit_vectors(np.radians([ra]), np.radians([dec]), "ecliptic")
        col, row, inside = frames.project(unit, yaw, "top", W, FOV)
        if not (0 <= exp_col < W and 0 <= exp_row < W):
            assert not inside[0], name
            continue
        assert inside[0], name
        assert col[0] == pytest.approx(exp_col, abs=0.01), name
        assert row[0] == pytest.approx(exp_row, abs=0.01), name


@pytest.mark.parametrize("yaw", [0.0, 90.0, 300.0])
def test_bottom_camera_pixels_match_spherical_trigonometry(yaw: float) -> None:
    """Bottom camera looks at the SEP; up points to longitude = yaw, right to longitude yaw - 90."""
    for name, (ra, dec) in NEAR_SEP.items():
        lon, lat = _ecliptic_lonlat_astropy(ra, dec)
        rho = math.radians(90.0 + lat)
        exp_col = W / 2 - F * math.tan(rho) * math.sin(math.radians(lon - yaw))
        exp_row = W / 2 - F * math.tan(rho) * math.cos(math.radians(lon - yaw))
        unit = frames.star_unit_vectors(np.radians([ra]), np.radians([dec]), "ecliptic")
        col, row, inside = frames.project(unit, yaw, "bottom", W, FOV)
        assert col[0] == pytest.approx(exp_col, abs=0.01), name
        assert row[0] == pytest.approx(exp_row, abs=0.01), name
        assert bool(inside[0]) == (0 <= exp_col < W and 0 <= exp_row < W), name


def test_displacement_moves_an_axial_star_by_f_d_over_D() -> None:
    """A star on the top camera's axis at distance D shifts by f d / D px (hand-solved) for a probe step d."""
    D, d = 1000.0, 2.0
    star = np.array([[0.0, 0.0, 1.0]])
    for yaw, step, exp in [
        (0.0, [d, 0, 0], (W / 2, W / 2 + F * d / D)),  # probe moves along up (+X): star goes down
        (0.0, [0, d, 0], (W / 2 - F * d / D, W / 2)),  # probe moves along right (+Y): star goes left
        (90.0, [0, d, 0], (W / 2, W / 2 + F * d / D)),  # yaw 90: up is +Y
    ]:
        dirs = frames.apparent_directions(star, D, np.array(step, dtype=float))
        col, row, _ = frames.project(dirs, yaw, "top", W, FOV)
        assert col[0] == pytest.approx(exp[0], abs=1e-6)
        assert row[0] == pytest.approx(exp[1], abs=1e-6)


def test_label_mapping_and_body_axes() -> None:
    """Label (x, z, y) -> world (X, Y, Z) = (x, z, y); b1 at yaw 90 points along +Y; b2 = b3 x b1."""
    assert frames.label_to_world(1.0, 2.0, 3.0).tolist() == [1.0, 2.0, 3.0]
    b1, b2, b3 = frames.body_axes(90.0)
    assert np.allclose(b1, [0, 1, 0]) and np.allclose(b2, [-1, 0, 0]) and np.allclose(b3, [0, 0, 1])


@pytest.mark.parametrize("camera", ["top", "bottom"])
def test_cameras_are_proper_rotations(camera: str) -> None:
    """Each camera basis is orthonormal with right x up = -forward (no mirror)."""
    for yaw in (0.0, 123.0):
        r = np.stack(frames.camera_axes(yaw, camera))  # rows: right, up, forward (world to camera)
        assert np.allclose(r @ r.T, np.eye(3))
        assert np.linalg.det(r) == pytest.approx(-1.0)  # rows (right, up, fwd): right x up = -fwd
        right, up, fwd = r
        assert np.allclose(np.cross(right, up), -fwd)


def _triple(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    return float(np.dot(a, np.cross(b, c)))


@pytest.mark.parametrize("camera,names", [("top", ["Eltanin (gamma Dra)", "Polaris", "Vega"]),
                                          ("bottom", ["Canopus", "Achernar", "beta Hyi"])])
def test_star_triangles_keep_their_handedness(camera: str, names: list[str]) -> None:
    """Seen from inside the sky, an unmirrored image (x right, y up) has orientation -sign(u1 . (u2 x u3)).

    The triple product is computed by astropy in ICRS Cartesian axes, independent of starnav.geometry.frames.
    """
    icrs = [SkyCoord(ra=NEAR_NEP.get(n, NEAR_SEP.get(n))[0] * u.deg, dec=NEAR_NEP.get(n, NEAR_SEP.get(n))[1] * u.deg).cartesian.xyz.value
            for n in names]
    expected = -np.sign(_triple(*icrs))
    radec = np.radians([NEAR_NEP.get(n, NEAR_SEP.get(n)) for n in names])
    unit = frames.star_unit_vectors(radec[:, 0], radec[:, 1], "ecliptic")
    for yaw in (0.0, 100.0, 250.0):
        col, row, _ = frames.project(unit, yaw, camera, 2048, 120.0)
        x, y = col, -row
        det = (x[1] - x[0]) * (y[2] - y[0]) - (x[2] - x[0]) * (y[1] - y[0])
        assert np.sign(det) == expected


def test_unproject_inverts_project() -> None:
    rng = np.random.default_rng(1)
    cols, rows = rng.uniform(0, W, 50), rng.uniform(0, W, 50)
    for camera in ("top", "bottom"):
        dirs = frames.unproject(cols, rows, 42.0, camera, W, FOV)
        c2, r2, inside = frames.project(dirs, 42.0, camera, W, FOV)
        assert inside.all()
        assert np.allclose(c2, cols) and np.allclose(r2, rows)


def test_equatorial_frame_is_the_seed_formula() -> None:
    """Seed: x = cos d cos a, y = sin d, z = cos d sin a; our world (X, Y, Z) = label (x, z, y)."""
    a, d = math.radians(123.0), math.radians(-33.0)
    v = frames.star_unit_vectors(np.array([a]), np.array([d]), "equatorial")[0]
    seed_x, seed_y, seed_z = math.cos(d) * math.cos(a), math.sin(d), math.cos(d) * math.sin(a)
    assert np.allclose(v, frames.label_to_world(seed_x, seed_z, seed_y))
