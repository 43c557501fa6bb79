"""Body centres (starnav.solve.body_centre) against independent synthetic images (tests/body_images.py).

The images are Lambert spheres sampled finely and drawn with scipy's erf, or points at the
centre of light found by summing those samples; the true centre of figure is known at sub-pixel
positions.  Goals from issue 29: unresolved and unsaturated, bias <= 0.02 px; resolved discs at
least 5 px across, centre of figure within 0.1 px; saturated cores within 0.2 px; normalised
errors' RMS within 0.7-1.5 (the covariance neither over- nor underconfident).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from starnav.sky.phase import centre_of_light_offset
from starnav.solve.body_centre import Neighbour, measure_body
from tests.body_images import disc_image, numeric_light_offset, point_at_light, point_image

SIGMA = 0.8
PHASES = (0, 30, 60, 90, 120, 150)
EXACT = dict(radius_sigma_frac=0.0, phase_sigma_rad=0.0, limb_sigma_rad=0.0)
"""The images have the exact radius and phase: only the fit's own covariance is checked against the scatter."""
FWHM = 2.0 * math.sqrt(2.0 * math.log(2.0)) * SIGMA


def _measure(img, col, row, radius, phase_deg, angle, noise, saturation=1.0, **kw):
    a = math.radians(phase_deg)
    return measure_body(img, col, row, radius, a, (math.cos(angle), math.sin(angle)), SIGMA, saturation, noise, **kw)


def _case(rng, size, radius, phase_deg, peak, draw=disc_image):
    angle = rng.uniform(0.0, 2.0 * math.pi)
    col, row = size / 2 + rng.uniform(-0.5, 0.5), size / 2 + rng.uniform(-0.5, 0.5)
    img = draw(size, col, row, radius, math.radians(phase_deg), angle, 1.0, SIGMA)
    return img * (peak / img.max()), col, row, angle


def _norm2(m, col, row) -> float:
    e = np.array([m.col - col, m.row - row])
    return float(e @ np.linalg.solve(m.cov, e)) / 2.0


@pytest.mark.parametrize("phase_deg", PHASES)
def test_the_independent_centre_of_light_matches_the_closed_form(phase_deg):
    """The tests' own numerical centre of light (summed samples) agrees with starnav.sky.phase's closed form."""
    a = math.radians(phase_deg)
    assert numeric_light_offset(a) == pytest.approx(centre_of_light_offset(a), abs=2e-4)


def test_the_pixel_convention_is_the_renderers():
    """A point at (10.5, 7.5) is the centre of pixel (10, 7) ([c, c + 1) x [r, r + 1)) and is measured there."""
    img = point_image(24, 10.5, 7.5, 2.0, SIGMA)
    assert np.unravel_index(np.argmax(img), img.shape) == (7, 10)
    m = _measure(img, 11.2, 7.1, 0.0, 0, 0.0, 0.01)
    assert m.kind == "psf" and abs(m.col - 10.5) < 1e-4 and abs(m.row - 7.5) < 1e-4


@pytest.mark.parametrize("phase_deg", PHASES)
@pytest.mark.parametrize("radius", [0.2, 0.5, 1.0, 2.0])
def test_unresolved_bodies_have_no_bias(radius, phase_deg):
    """Noise-free unresolved discs (and, below 0.5 px, points at the centre of light) at sub-pixel positions: error <= 0.02 px."""
    rng = np.random.default_rng(int(radius * 10) + phase_deg)
    draws = [disc_image, point_at_light] if radius < 0.5 else [disc_image]
    for draw in draws:
        for _ in range(3):
            img, col, row, angle = _case(rng, 28, radius, phase_deg, 0.5, draw)
            m = _measure(img, col + rng.normal(0, 0.7), row + rng.normal(0, 0.7), radius, phase_deg, angle, 0.01)
            assert m.kind == "psf", m.note
            assert math.hypot(m.col - col, m.row - row) <= 0.02, (draw.__name__, m.col - col, m.row - row)
    # the centre of light is not the centre of figure: the correction is what makes the error small
    shift = centre_of_light_offset(math.radians(phase_deg)) * radius
    if shift > 0.05:
        m0 = _measure(img, col, row, 0.0, 0, angle, 0.01)  # fitted as a point, no phase known: the centre of light
        assert math.hypot(m0.col - col, m0.row - row) > 0.6 * shift


@pytest.mark.parametrize("phase_deg", PHASES)
def test_unresolved_bias_and_covariance_with_noise(phase_deg):
    """Over noise realisations and positions: the mean error <= 0.02 px and the normalised RMS within 0.7-1.5."""
    rng = np.random.default_rng(100 + phase_deg)
    errs, norms = [], []
    for radius in (0.3, 1.0, 2.0):
        for _ in range(3):
            img0, col, row, angle = _case(rng, 28, radius, phase_deg, 0.5)
            for _ in range(8):
                img = img0 + rng.normal(0.0, 0.01, img0.shape)
                m = _measure(img, col + 0.4, row - 0.3, radius, phase_deg, angle, 0.01, **EXACT)
                assert m.kind == "psf", m.note
                errs.append((m.col - col, m.row - row))
                norms.append(_norm2(m, col, row))
    assert float(np.hypot(*np.mean(errs, axis=0))) <= 0.02
    assert 0.7 <= math.sqrt(np.mean(norms)) <= 1.5


@pytest.mark.parametrize("phase_deg", PHASES)
@pytest.mark.parametrize("radius", [2.5, 6.0, 20.0])
def test_resolved_discs_are_centred_on_their_figure(radius, phase_deg):
    """Discs 5-40 px across with their terminator, noisy, with the default assumed errors: within 0.1 px, kind limb."""
    rng = np.random.default_rng(int(radius * 10) + 7 * phase_deg)
    size = int(2 * radius + 16)
    for _ in range(2):
        img, col, row, angle = _case(rng, size, radius, phase_deg, 0.5)
        img = img + rng.normal(0.0, 0.01, img.shape)
        m = _measure(img, col + rng.normal(0, 1.0), row + rng.normal(0, 1.0), radius, phase_deg, angle, 0.01)
        assert m.kind == "limb", m.note
        assert math.hypot(m.col - col, m.row - row) <= 0.1
        # its centre of light lies far from its figure: a centroid would miss by that much
        assert np.isfinite(m.cov).all() and m.sigma < 0.2


def test_resolved_disc_covariance_matches_the_scatter():
    """R = 6 px at three phases, 12 noise realisations each: the normalised errors' RMS within 0.7-1.5."""
    rng = np.random.default_rng(6)
    norms = []
    for phase_deg in (0, 90, 140):
        img0, col, row, angle = _case(rng, 32, 6.0, phase_deg, 0.5)
        for _ in range(12):
            m = _measure(img0 + rng.normal(0.0, 0.01, img0.shape), col - 0.5, row + 0.5, 6.0, phase_deg, angle, 0.01, **EXACT)
            norms.append(_norm2(m, col, row))
    assert 0.7 <= math.sqrt(np.mean(norms)) <= 1.5


@pytest.mark.parametrize("radius", [0.3, 1.0, 2.0, 6.0])
def test_saturated_cores_are_centred_from_their_wings(radius):
    """Peaks 10-1000x the clip level, clipped at 1.0 with noise: within 0.2 px, kind saturated, not overconfident."""
    rng = np.random.default_rng(int(radius * 10) + 1)
    size = int(2 * radius + 28)
    norms = []
    for peak in (10.0, 100.0, 1000.0):
        for phase_deg in (0, 60, 120, 150):
            img, col, row, angle = _case(rng, size, radius, phase_deg, peak)
            img = np.minimum(img + rng.normal(0.0, 0.003, img.shape), 1.0)
            m = _measure(img, col + 0.6, row - 0.6, radius, phase_deg, angle, 0.003, **EXACT)
            assert m.kind == "saturated" and m.saturated > 0, m.note
            assert math.hypot(m.col - col, m.row - row) <= 0.2
            norms.append(_norm2(m, col, row))
    assert math.sqrt(np.mean(norms)) <= 1.5


def test_clipped_pixels_left_in_would_pull_the_centre():
    """The same saturated crescent with its clip level unknown (saturation above the data): the fit is far worse."""
    rng = np.random.default_rng(3)
    img, col, row, angle = _case(rng, 40, 2.0, 120, 300.0)
    img = np.minimum(img, 1.0)
    good = _measure(img, col, row, 2.0, 120, angle, 0.003)
    bad = _measure(img, col, row, 2.0, 120, angle, 0.003, saturation=2.0)
    assert math.hypot(good.col - col, good.row - row) < 0.02
    assert math.hypot(bad.col - col, bad.row - row) > 5 * math.hypot(good.col - col, good.row - row)


def _pair(gap_fwhm, rng, r1=2.0, r2=0.6, ratio=0.1, phase_deg=60, angle=0.7):
    a = math.radians(phase_deg)
    c1 = np.array([32.0, 32.0]) + rng.uniform(-0.5, 0.5, 2)
    d = rng.uniform(0.0, 2.0 * math.pi)
    c2 = c1 + (r1 + r2 + gap_fwhm * FWHM) * np.array([math.cos(d), math.sin(d)])
    img = disc_image(64, c1[0], c1[1], r1, a, angle, 1.0) + disc_image(64, c2[0], c2[1], r2, a, angle, ratio)
    return img * (0.6 / img.max()), c1, c2


@pytest.mark.parametrize("radii", [(2.0, 0.6, 0.1), (6.0, 1.5, 0.05), (0.3, 0.3, 0.3)])
def test_two_bodies_well_apart_are_separated(radii):
    """Two bodies 3 FWHM apart edge to edge, each measured with the other as neighbour: within the goals, errors within 4 sigma."""
    r1, r2, ratio = radii
    rng = np.random.default_rng(int(10 * r1))
    a, limb = math.radians(60), (math.cos(0.7), math.sin(0.7))
    for _ in range(3):
        clean, c1, c2 = _pair(3.0, rng, r1, r2, ratio)
        noisy = clean + rng.normal(0.0, 0.005, clean.shape)
        for (c, r), (o, ro) in (((c1, r1), (c2, r2)), ((c2, r2), (c1, r1))):
            near = [Neighbour(o[0] - 0.2, o[1] + 0.2, ro, a, limb)]
            m = measure_body(clean, c[0] + 0.3, c[1] - 0.3, r, a, limb, SIGMA, 1.0, 0.005, others=near, **EXACT)
            assert m.usable and m.neighbours, m.note
            assert math.hypot(m.col - c[0], m.row - c[1]) <= (0.02 if r < 2.5 else 0.1)
            m = measure_body(noisy, c[0] + 0.3, c[1] - 0.3, r, a, limb, SIGMA, 1.0, 0.005, others=near, **EXACT)
            assert m.usable and _norm2(m, c[0], c[1]) < 4.0 ** 2
    # alone (no neighbour known) the fainter one is pulled by its bright companion's light
    m_alone = measure_body(clean, c2[0], c2[1], r2, a, limb, SIGMA, 1.0, 0.005, **EXACT)
    m_joint = measure_body(clean, c2[0], c2[1], r2, a, limb, SIGMA, 1.0, 0.005, others=[Neighbour(c1[0], c1[1], r1, a, limb)], **EXACT)
    assert math.hypot(m_alone.col - c2[0], m_alone.row - c2[1]) > 2 * math.hypot(m_joint.col - c2[0], m_joint.row - c2[1])


def test_two_bodies_too_close_are_flagged_as_a_blend():
    """Discs 0.3 FWHM apart edge to edge: kind blend, not usable, an infinite covariance."""
    rng = np.random.default_rng(4)
    limb = (math.cos(0.7), math.sin(0.7))
    for _ in range(3):
        img, c1, c2 = _pair(0.3, rng)
        m = measure_body(img + rng.normal(0.0, 0.005, img.shape), c1[0], c1[1], 2.0, math.radians(60), limb, SIGMA, 1.0, 0.005,
                         others=[Neighbour(c2[0], c2[1], 0.6, math.radians(60), limb)])
        assert m.kind == "blend" and not m.usable and "blend" in m.note
        assert not np.isfinite(m.cov).all()


def test_failures_are_rejected_with_a_note_not_raised():
    """No signal, a guess off the image, a fully clipped window, NaN pixels: rejected (or fitted around the NaNs)."""
    rng = np.random.default_rng(9)
    noise = rng.normal(0.0, 0.01, (40, 40))
    m = _measure(noise, 20.0, 20.0, 1.0, 30, 0.0, 0.01)
    assert m.kind == "rejected" and "signal" in m.note and not m.usable
    assert _measure(noise, -30.0, 20.0, 1.0, 30, 0.0, 0.01).kind == "rejected"
    assert "off the image" in _measure(noise, 20.0, 95.0, 1.0, 30, 0.0, 0.01).note
    m = _measure(np.ones((40, 40)), 20.0, 20.0, 3.0, 0, 0.0, 0.01)
    assert m.kind == "rejected" and "unclipped" in m.note
    img, col, row, angle = _case(rng, 30, 1.0, 60, 0.5)
    img[14, 10] = np.nan
    m = _measure(img, col, row, 1.0, 60, angle, 0.01)
    assert m.kind == "psf" and math.hypot(m.col - col, m.row - row) < 0.02


def test_bad_arguments_are_one_line_errors():
    with pytest.raises(ValueError, match="image must be one 2-D plane"):
        measure_body(np.zeros((3, 4, 4)), 1, 1, 1, 0, (1, 0), SIGMA, 1.0, 0.01)
    with pytest.raises(ValueError, match="noise_sigma"):
        measure_body(np.zeros((8, 8)), 1, 1, 1, 0, (1, 0), SIGMA, 1.0, 0.0)
    with pytest.raises(ValueError, match="radius_px"):
        measure_body(np.zeros((8, 8)), 1, 1, float("nan"), 0, (1, 0), SIGMA, 1.0, 0.01)


def test_the_assumed_radius_error_enters_the_covariance():
    """A disc drawn 2% larger than the radius given: outside 3 sigma with no radius error assumed, inside with 2% assumed."""
    rng = np.random.default_rng(12)
    img, col, row, angle = _case(rng, 40, 6.0 * 1.02, 90, 0.5)
    tight = _measure(img, col, row, 6.0, 90, angle, 0.01, **EXACT)
    loose = _measure(img, col, row, 6.0, 90, angle, 0.01, radius_sigma_frac=0.02, phase_sigma_rad=0.0, limb_sigma_rad=0.0)
    assert _norm2(tight, col, row) > 3.0 ** 2
    assert _norm2(loose, col, row) < 3.0 ** 2


def _off_axis(cam, off_deg, radius_px, phase_deg):
    att = np.eye(3)
    right, up, fwd = cam.axes(att)
    th = math.radians(off_deg)
    unit = math.cos(th) * fwd + math.sin(th) * (0.8 * right + 0.6 * up)
    across = np.cross(unit, up)
    across /= np.linalg.norm(across)
    a = math.radians(phase_deg)
    to_sun = -math.cos(a) * unit + math.sin(a) * across
    return att, unit, radius_px / max(cam.fx, cam.fy), to_sun


@pytest.mark.parametrize("lens", ["pinhole", "distorted"])
@pytest.mark.parametrize(("off_deg", "radius", "phase_deg"), [(25, 10.0, 90), (25, 20.0, 60), (25, 20.0, 120), (28, 1.5, 90),
                                                          (25, 6.0, 150)])
def test_off_axis_bodies_are_centred_through_the_camera_model(lens, off_deg, radius, phase_deg):
    """Near the edge of a 60 deg camera (stretched, tilted by cos^3, through a lens): the image of the centre within the goals.

    With the camera's shape (project_body) the error is within 0.02 px (measured <= 0.005; the goal is
    0.1 px resolved, a dropped cos^3 or lens-area factor gives 0.03-0.1 px); drawn as a circle of the
    renderer's radius the same fit misses by far more (the reason the shape exists).
    """
    from starnav.geometry.frames import CameraModel, mount_from
    from starnav.solve.body_geometry import project_body
    from tests.body_images import camera_body_image

    dist = dict(k1=-0.08, k2=0.01) if lens == "distorted" else {}
    cam = CameraModel("c", mount_from([0, 0, 1], [0, 1, 0]), 160, 160, 60.0, 60.0, **dist)
    att, unit, rho, to_sun = _off_axis(cam, off_deg, radius, phase_deg)
    img = camera_body_image(cam, att, unit, rho, to_sun, 1.0, SIGMA)
    img *= 0.5 / img.max()
    pb = project_body(cam, att, unit, rho, to_sun)
    col, row = (float(x[0]) for x in cam.project(unit[None, :], att)[:2])
    assert (pb.col, pb.row) == (col, row) and pb.phase_rad == pytest.approx(math.radians(phase_deg), abs=1e-9)
    m = measure_body(img, col + 0.4, row - 0.3, pb.radius_px, pb.phase_rad, pb.limb_dir, SIGMA, 1.0, 0.01, shape=pb.shape)
    assert m.usable, m.note
    assert math.hypot(m.col - col, m.row - row) <= 0.02
    circle = measure_body(img, col + 0.4, row - 0.3, pb.radius_px, pb.phase_rad, pb.limb_dir, SIGMA, 1.0, 0.01)
    assert math.hypot(circle.col - col, circle.row - row) > 0.15


def test_shot_noise_weights_keep_the_covariance_honest():
    """A bright body in Poisson noise (gain 20 e-/unit) plus read noise: with ``gain`` the normalised RMS is within 0.7-1.5."""
    rng = np.random.default_rng(21)
    gain, read = 20.0, 0.01
    norms = []
    for radius, phase_deg in ((1.0, 60), (6.0, 120)):
        img0, col, row, angle = _case(rng, 32, radius, phase_deg, 0.9)
        for _ in range(15):
            img = rng.poisson(img0 * gain) / gain + rng.normal(0.0, read, img0.shape)
            m = _measure(img, col + 0.3, row + 0.3, radius, phase_deg, angle, read, gain=gain, **EXACT)
            norms.append(_norm2(m, col, row))
    assert 0.7 <= math.sqrt(np.mean(norms)) <= 1.5


def test_a_saturated_neighbour_leaves_the_body_its_own_kind():
    """A clipped companion 3 FWHM away: its pixels are left out, the faint body stays kind psf and within 0.02 px."""
    a, limb = math.radians(60), (math.cos(0.7), math.sin(0.7))
    c1, c2 = np.array([30.3, 31.6]), np.array([30.3, 31.6]) + (1.0 + 0.5 + 3 * FWHM) * np.array([0.6, 0.8])
    img = disc_image(64, c1[0], c1[1], 1.0, a, 0.7, 1.0) * 0.5 / 0.35 + disc_image(64, c2[0], c2[1], 0.5, a, 0.7, 60.0)
    img = np.minimum(img, 1.0)
    assert (img >= 1.0).sum() > 5 and img[int(c1[1]), int(c1[0])] < 1.0
    m = measure_body(img, c1[0] + 0.2, c1[1], 1.0, a, limb, SIGMA, 1.0, 0.003, others=[Neighbour(c2[0], c2[1], 0.5, a, limb)])
    assert m.kind == "psf" and m.saturated > 5, m.note
    assert math.hypot(m.col - c1[0], m.row - c1[1]) <= 0.02


def test_project_body_agrees_with_the_ephemeris_phase():
    """For every body of a real BodyView (DE421), project_body's phase equals sky.bodies' own phase_deg, centred on axis."""
    from starnav.geometry.frames import CameraModel, mount_from
    from starnav.options import resolve
    from starnav.probe.poses import Pose
    from starnav.sky.bodies import body_view
    from starnav.solve.body_geometry import project_body

    epoch = "2030-03-01T00:00:00"
    view = body_view(resolve({"bodies": "all", "epoch": epoch}), Pose(index=0, x=40.0, z=-150.0, y=2.0, yaw_deg=0.0, epoch_tdb=epoch))
    for k, name in enumerate(view.names):
        cam = CameraModel("c", mount_from(view.unit[k], [0, 0, 1]), 100, 100, 20.0, 20.0)
        pb = project_body(cam, np.eye(3), view.unit[k], float(view.angular_radius[k]), view.to_sun[k])
        assert (pb.col, pb.row) == pytest.approx((50.0, 50.0), abs=1e-9)
        assert math.degrees(pb.phase_rad) == pytest.approx(0.0 if name == "sun" else float(view.phase_deg[k]), abs=1e-6), name
        assert math.hypot(*pb.limb_dir) == pytest.approx(1.0)
