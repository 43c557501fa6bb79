"""Bodies drawn with their whole light and their phase (issue 29, item 2).

* Grown stamps: a body's PSF is splatted over a stamp that grows with its flux
  (:func:`starnav.render.psf.body_stamp_radius`) until the light it leaves out per pixel is below the output's
  floor.  Checked on real DE421 views (Jupiter, Venus, Mars, Neptune and the Moon as a point, from near the Earth)
  against an independent dense rendering: the exact pixel-integrated Gaussian over the whole image
  (``scipy.special.erf``, not the code's own erf), every pixel within the floor, the sum within 1% of ``flux``.
* Phase: a resolved disc's light centroid lies ``centre_of_light_offset(a) R`` px from its projected centre towards
  the Sun's projected direction (the camera's own projection of a step towards the Sun, so a mirrored disc fails),
  against the test's own supersampled Lambert integral; the dark side is black; the whole disc matches an
  independent supersampled, blurred Lambert disc.  An unresolved body's centroid is offset by the same law.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from starnav.geometry.frames import SEED_MOUNTS, CameraModel
from starnav.geometry.rigs import load_rig
from starnav.io.imaging import LUMA
from starnav.options import resolve
from starnav.probe.poses import Pose
from starnav.render.bodies import camera_bodies, draw_bodies, ideal_body_floor
from starnav.render.psf import body_stamp_radius, stamp_radius
from starnav.sky.bodies import RESOLVED_RADIUS_PX, BodyView, body_view, heliocentric_positions
from starnav.sky.ephemeris import format_epoch, parse_epoch
from tests.body_images import numeric_light_offset

SIGMA = 0.8
_ERFC = np.frompyfunc(math.erfc, 1, 1)
FLOOR = ideal_body_floor()  # the default 8-bit PNG's


def _pixel_fractions(centre: np.ndarray, n: int, sigma: float) -> np.ndarray:
    """(N, n) fraction of a 1-D Gaussian at each ``centre`` falling in pixels [i, i + 1]: differences of the upper tail
    ``erfc / 2`` left of the centre's pixel, of the lower tail right of it (``math.erfc``, accurate in the far wings)."""
    x = (np.arange(n + 1, dtype=np.float64)[None, :] - centre[:, None]) / (math.sqrt(2.0) * sigma)
    upper = 0.5 * _ERFC(x).astype(np.float64)  # mass above each edge
    lower = 0.5 * _ERFC(-x).astype(np.float64)  # mass below each edge
    return np.where(x[:, 1:] <= 0.0, lower[:, 1:] - lower[:, :-1], upper[:, :-1] - upper[:, 1:])


def _dense(col: np.ndarray, row: np.ndarray, flux: np.ndarray, w: int, h: int, sigma: float) -> np.ndarray:
    """(H, W) image of point sources as exact pixel-integrated Gaussians over the whole image (nothing cut)."""
    return (_pixel_fractions(row, h, sigma) * flux[:, None]).T @ _pixel_fractions(col, w, sigma)


def _image(lit: np.ndarray, values: np.ndarray, w: int, h: int) -> np.ndarray:
    img = np.zeros(w * h)
    img[lit] = LUMA @ values
    return img.reshape(h, w)


def _attitude_towards(direction: np.ndarray, cam: CameraModel) -> np.ndarray:
    """A body-to-world rotation under which ``cam`` (whose boresight is the body's +b3) looks along ``direction``."""
    assert np.allclose(cam.mount[2], [0.0, 0.0, 1.0])
    d = direction / np.linalg.norm(direction)
    a = np.cross(d, [0.0, 0.0, 1.0])
    a /= np.linalg.norm(a)
    att = np.stack([a, np.cross(d, a), d], axis=1)
    assert np.isclose(np.linalg.det(att), 1.0) and np.allclose(cam.axes(att)[2], d)
    return att


# ------------------------------------------------------------------------------------------------ grown stamps


def test_body_stamp_radius_is_the_smallest_that_leaves_out_less_than_the_floor():
    assert body_stamp_radius(SIGMA, 1e-3, FLOOR) == stamp_radius(SIGMA)  # faint: the stars' stamp, never smaller
    last = stamp_radius(SIGMA)
    for flux in (1.0, 10.0, 1e3, 1e5, 1e8):
        r = body_stamp_radius(SIGMA, flux, FLOOR)
        assert r >= last
        assert flux * 0.5 * math.erfc(r / (math.sqrt(2.0) * SIGMA)) <= FLOOR
        if r > stamp_radius(SIGMA):
            assert flux * 0.5 * math.erfc((r - 1) / (math.sqrt(2.0) * SIGMA)) > FLOOR
        last = r
    assert body_stamp_radius(SIGMA, 1e3, FLOOR) > stamp_radius(SIGMA)
    with pytest.raises(ValueError):
        body_stamp_radius(SIGMA, 1.0, 0.0)


def test_floors_follow_the_outputs():
    assert ideal_body_floor() == pytest.approx(0.1 / (12.92 * 255) / math.sqrt(12.0))
    assert ideal_body_floor(png16=True) == pytest.approx(0.1 / (12.92 * 65535) / math.sqrt(12.0))
    assert ideal_body_floor(exr=True) < ideal_body_floor(png16=True) < ideal_body_floor()


@pytest.fixture(scope="module")
def near_earth() -> tuple:
    """The physical preset's rig at 256 px and a probe 3e6 km from the Earth on 2030-01-01 (DE421)."""
    config = resolve({"preset": "physical", "bodies": "all", "epoch": "2030-01-01", "attitude": "uniform", "resolution": 256,
                      "n": 1})
    epoch = format_epoch(parse_epoch("2030-01-01"))
    earth = heliocentric_positions(config, epoch, ("earth",))[0]
    probe = earth + np.array([2.0, -2.2, 0.3])
    rig = load_rig(config.rig, config.resolution, config.fov_deg)
    return config, epoch, probe, rig


@pytest.mark.parametrize("name", ["jupiter", "venus", "mars", "neptune", "moon"])
def test_an_unresolved_planet_carries_its_whole_flux_and_no_pixel_is_cut(near_earth: tuple, name: str):
    config, epoch, probe, rig = near_earth
    cam = rig.camera(rig.names[0])
    pose0 = Pose(index=0, x=probe[0], z=probe[1], y=probe[2], yaw_deg=math.nan, quat=(1.0, 0.0, 0.0, 0.0), epoch_tdb=epoch)
    view = body_view(config, pose0, (name,))
    assert view.angular_radius[0] * max(cam.fx, cam.fy) < RESOLVED_RADIUS_PX  # a point source (the Moon too, from 3e6 km)
    att = _attitude_towards(view.unit[0], cam)
    [drawn] = camera_bodies(view, cam, att, SIGMA, FLOOR)
    lit, values = draw_bodies(view, cam, att, SIGMA, FLOOR, config.sun_exclusion_deg)
    w, h = cam.width, cam.height
    got = _image(lit, values, w, h)
    flux = float(view.flux[0])
    assert got.sum() == pytest.approx(flux, rel=0.01)
    col, row, inside = cam.project(drawn.light[None, :], att)
    assert inside[0]
    want = _dense(col, row, np.array([flux]), w, h, SIGMA)
    assert np.abs(got - want).max() <= FLOOR  # every pixel of the PSF down to the floor: nothing cut
    if name in ("jupiter", "venus"):  # bright: the stars' 7x7 stamp would have cut wings far above the floor
        c0, r0 = int(math.floor(col[0])), int(math.floor(row[0]))
        beyond = want.copy()
        beyond[r0 - stamp_radius(SIGMA):r0 + stamp_radius(SIGMA) + 1, c0 - stamp_radius(SIGMA):c0 + stamp_radius(SIGMA) + 1] = 0.0
        assert beyond.max() > 100 * FLOOR and drawn.stamp > stamp_radius(SIGMA)


def test_a_bright_resolved_disc_is_splatted_with_its_own_grown_stamp():
    """A saturated disc (R = 6 px, 1e4 linear units a pixel: Venus close by): its wings beyond the stars' reach are drawn."""
    cam, att, unit, to_sun, radius, across = _disc_setup(6.0, 1e4, 0.0)
    view = _view("venus", unit, radius, 1e4 * math.pi * 36.0, 0.0, to_sun)
    [drawn] = camera_bodies(view, cam, att, SIGMA, FLOOR)
    assert drawn.resolved and drawn.stamp > stamp_radius(SIGMA)
    lit, values = draw_bodies(view, cam, att, SIGMA, FLOOR, 45.0)
    got = _image(lit, values, cam.width, cam.height)
    assert got.sum() == pytest.approx(float(view.flux[0]), rel=0.01)
    want = _own_disc(cam, att, unit, across, 6.0, 0.0, float(view.flux[0]))
    assert np.abs(got - want).max() <= 0.01 * want.max()
    far = _distance_map(cam, att, unit) > 6.0 + stamp_radius(SIGMA) + 1.5  # beyond any 7x7 stamp of the disc's points
    assert want[far].max() > 5 * FLOOR
    assert np.abs(got - want)[far].max() <= 3 * FLOOR


# ------------------------------------------------------------------------------------------------ phase


def _disc_setup(radius_px: float, brightness: float, phase_rad: float, image_angle_deg: float = 35.0):
    """A 64 x 64 camera looking along +Z of the world, a body near the centre and its Sun direction at ``phase_rad``.

    The Sun lies across the line of sight at ``image_angle_deg`` from the camera's +x axis (world), so a mirrored or
    rotated disc shows.
    """
    cam = CameraModel("top", SEED_MOUNTS["top"], 64, 64, 20.0, 20.0)
    att = np.eye(3)
    unit = cam.axes(att)[2] + 0.02 * cam.axes(att)[0] - 0.015 * cam.axes(att)[1]
    unit /= np.linalg.norm(unit)
    radius = math.atan(radius_px / cam.fx)
    across = math.cos(math.radians(image_angle_deg)) * cam.axes(att)[0] + math.sin(math.radians(image_angle_deg)) * cam.axes(att)[1]
    across -= (across @ unit) * unit
    across /= np.linalg.norm(across)
    to_sun = -math.cos(phase_rad) * unit + math.sin(phase_rad) * across  # Sun-body-probe angle = phase
    return cam, att, unit, to_sun, radius, across


def _view(name: str, unit: np.ndarray, radius: float, flux: float, phase_rad: float, to_sun: np.ndarray) -> BodyView:
    return BodyView(names=(name,), unit=unit[None, :], distance=np.array([1e3]), angular_radius=np.array([radius]),
                    mag=np.array([0.0]), phase_deg=np.array([math.degrees(phase_rad)]), flux=np.array([flux]),
                    rgb=np.ones((1, 3)), to_sun=to_sun[None, :])


def _sun_image_direction(cam: CameraModel, att: np.ndarray, unit: np.ndarray, across: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The body's projected centre (col, row) and the unit image-plane direction of a small step towards the Sun's side
    (``across``: the Sun's direction from the body less its part along the line of sight)."""
    step = unit + 1e-5 * across
    col, row, _ = cam.project(np.stack([unit, step / np.linalg.norm(step)]), att)
    d = np.array([col[1] - col[0], row[1] - row[0]])
    return np.array([col[0], row[0]]), d / np.linalg.norm(d)


def _distance_map(cam: CameraModel, att: np.ndarray, unit: np.ndarray) -> np.ndarray:
    col, row, _ = cam.project(unit[None, :], att)
    cc, rr = np.meshgrid(np.arange(cam.width) + 0.5, np.arange(cam.height) + 0.5)
    return np.hypot(cc - col[0], rr - row[0])


def _own_disc(cam: CameraModel, att: np.ndarray, unit: np.ndarray, across: np.ndarray, radius_px: float, phase_rad: float,
              flux: float, step: float = 0.02) -> np.ndarray:
    """An independent blurred Lambert disc: a grid every ``step`` px in the image plane around the projected centre,
    weighted by the test's own Lambert law (u towards the projected Sun), blurred by the exact pixel-integrated Gaussian
    (separable: the grid's columns and rows each get their pixel fractions once)."""
    centre, d = _sun_image_direction(cam, att, unit, across)
    k = int(math.ceil(radius_px / step))
    g = (np.arange(-k, k + 1) + 0.0) * step
    x, y = np.meshgrid(g, g)
    u = (x * d[0] + y * d[1]) / radius_px
    v = (-x * d[1] + y * d[0]) / radius_px
    inside = u * u + v * v <= 1.0
    z = np.sqrt(np.clip(1.0 - u * u - v * v, 0.0, None))
    b = np.where(inside, np.maximum(u * math.sin(phase_rad) + z * math.cos(phase_rad), 0.0), 0.0)
    b *= flux / b.sum()
    return _pixel_fractions(centre[1] + g, cam.height, SIGMA).T @ b @ _pixel_fractions(centre[0] + g, cam.width, SIGMA)


def _centroid(img: np.ndarray) -> np.ndarray:
    rr, cc = np.mgrid[0:img.shape[0], 0:img.shape[1]] + 0.5
    return np.array([(cc * img).sum(), (rr * img).sum()]) / img.sum()


@pytest.mark.parametrize("phase_deg", [0, 30, 60, 90, 120, 150])
def test_a_resolved_disc_is_lit_on_the_suns_side_with_its_centre_of_light_offset(phase_deg: int):
    a = math.radians(phase_deg)
    radius_px = 6.0
    cam, att, unit, to_sun, radius, across = _disc_setup(radius_px, 0.3, a)
    view = _view("mars", unit, radius, 0.3 * math.pi * radius_px**2, a, to_sun)
    lit, values = draw_bodies(view, cam, att, SIGMA, FLOOR, 45.0)
    got = _image(lit, values, cam.width, cam.height)
    assert got.sum() == pytest.approx(float(view.flux[0]), rel=0.01)  # the magnitude holds the phase: the total is the flux
    centre, d = _sun_image_direction(cam, att, unit, across)
    offset = numeric_light_offset(a)
    expected = centre + offset * radius_px * d
    assert np.linalg.norm(_centroid(got) - expected) <= 0.02 * radius_px
    want = _own_disc(cam, att, unit, across, radius_px, a, float(view.flux[0]))
    assert np.abs(got - want).max() <= 0.03 * want.max()  # the terminator where the test's own Lambert disc has it
    if phase_deg >= 90:  # the lit part lies on the Sun's side of the centre line: the other half is black
        cc, rr = np.meshgrid(np.arange(cam.width) + 0.5, np.arange(cam.height) + 0.5)
        along = (cc - centre[0]) * d[0] + (rr - centre[1]) * d[1]
        assert got[along < -2.5].sum() <= 1e-3 * got.sum()


@pytest.mark.parametrize("phase_deg", [60, 90, 150])
def test_an_unresolved_body_is_drawn_at_its_centre_of_light(phase_deg: int):
    a = math.radians(phase_deg)
    radius_px = 0.45
    cam, att, unit, to_sun, radius, across = _disc_setup(radius_px, 1.0, a, image_angle_deg=-120.0)
    view = _view("mercury", unit, radius, 2.0, a, to_sun)
    [drawn] = camera_bodies(view, cam, att, SIGMA, FLOOR)
    assert not drawn.resolved
    got = _image(*draw_bodies(view, cam, att, SIGMA, FLOOR, 45.0), cam.width, cam.height)
    centre, d = _sun_image_direction(cam, att, unit, across)
    expected = centre + numeric_light_offset(a) * radius_px * d
    assert np.linalg.norm(_centroid(got) - expected) <= 0.005


def test_the_suns_saturated_disc_keeps_its_flux_and_reaches_as_far_as_its_grown_stamp():
    """The Sun (uniform, 1e9 a pixel) is drawn on a coarser grid with its interior over the stars' stamp: its total is its flux,
    and its light reaches past the limb as far as a planet's grown stamp would (no 7x7 edge)."""
    cam, att, unit, _, radius, _ = _disc_setup(8.0, 1.0, 0.0)
    flux = 1e9 * math.pi * 64.0
    view = BodyView(names=("sun",), unit=unit[None, :], distance=np.array([150.0]), angular_radius=np.array([radius]),
                    mag=np.array([-26.7]), phase_deg=np.array([0.0]), flux=np.array([flux]), rgb=np.ones((1, 3)), to_sun=None)
    [drawn] = camera_bodies(view, cam, att, SIGMA, FLOOR)
    assert drawn.resolved and drawn.stamp >= 7
    lit, values = draw_bodies(view, cam, att, SIGMA, FLOOR, -180.0)  # no glare (no exclusion angle flags it): the disc alone
    got = _image(lit, values, cam.width, cam.height)
    assert got.sum() == pytest.approx(flux, rel=0.01)
    dist = _distance_map(cam, att, unit)
    assert got[dist > 8.0 + 4.5].max() > 1.0  # lit beyond any 7x7 stamp of its points (which end 3.5-4 px past the limb)
    assert got[dist > 8.0 + drawn.stamp + 2.0].max() < FLOOR  # and ends where its stamp ends, under the floor


def test_the_numpy_erfc_has_relative_precision_against_math_erfc():
    """The grown stamps' tails (starnav.render.psf.erfc: numpy only, for Blender's Python) to math.erfc's precision."""
    from starnav.render.psf import erfc

    x = np.concatenate([np.linspace(0.0, 25.0, 50001), -np.linspace(0.0, 6.0, 601), [1.999999, 2.0, 2.000001]])
    want = np.array([math.erfc(v) for v in x])
    assert np.max(np.abs(erfc(x) - want) / want) < 1e-12
    assert erfc(np.zeros((2, 3))).shape == (2, 3)


@pytest.mark.parametrize("level", [0.002, 0.02, 0.3, 0.8])  # 0.002: code 6.6, linear sRGB below code 10
def test_the_rounding_noise_is_the_scatter_of_real_rounding(level):
    """io.imaging.rounding_sigma (the floors' and the body fit's noise): the RMS error of encoding, rounding to 8 bits and
    decoding values spread over a few codes around ``level`` (the linear scale of one code there, over sqrt 12)."""
    from starnav.io.imaging import linear_from_png_pixels, quantise, rounding_sigma, srgb_decode, srgb_encode

    rng = np.random.default_rng(5)
    x = srgb_decode(float(srgb_encode(np.array(level))) + rng.uniform(-3.0, 3.0, 200000) / 255.0)  # six codes around it
    got = linear_from_png_pixels(quantise(srgb_encode(x), 8).reshape(-1, 1, 1).repeat(3, axis=2))[:, 0, 0]
    assert np.sqrt(np.mean((got - x) ** 2)) == pytest.approx(float(np.median(rounding_sigma(x, 8))), rel=0.05)
