"""Body centres end to end (issue 29, item 3): the product's renderer, an 8-bit sRGB PNG, the solver's centre finder.

A body is drawn by :func:`starnav.render.bodies.draw_bodies` (its whole light, its phase) in a 96 x 96 px, 30 deg camera,
encoded and decoded as a dataset holds it, and measured by :class:`starnav.solve.body_measure.BodyMeasurer`.  The truth is
the label geometry: ``cam.project`` of the body's direction.  At phase angles 0-150 deg, and at sub-pixel positions:

* unresolved, not saturated: bias <= 0.02 px (the centre of light drawn up to 0.88 R from the centre, corrected);
* resolved discs (>= 5 px across): the centre of figure within 0.1 px;
* saturated (clipped cores): within 0.2 px;
* Earth and Moon one blob: flagged and left out; well apart: both measured.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from starnav.geometry.frames import SEED_MOUNTS, CameraModel
from starnav.io.imaging import linear_from_png_pixels
from starnav.io.png import decode_png, encode_png
from starnav.render.bodies import draw_bodies, ideal_body_floor
from starnav.sky.bodies import BodyView
from starnav.solve.body_measure import BodyMeasurer, PredictedBody, centre_sigma

SIGMA = 0.8
SIZE = 96


def _camera() -> CameraModel:
    return CameraModel("top", SEED_MOUNTS["top"], SIZE, SIZE, 30.0, 30.0)


def _body(cam: CameraModel, offset_px: tuple[float, float], phase_deg: float, limb_angle_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """(unit direction, unit vector from the body to the Sun): the body ``offset_px`` from the image centre, its Sun
    across the line of sight at ``limb_angle_deg`` from the camera's right axis, at phase ``phase_deg``."""
    att = np.eye(3)
    right, up, fwd = cam.axes(att)
    unit = fwd + (offset_px[0] * right - offset_px[1] * up) / cam.fx
    unit /= np.linalg.norm(unit)
    a = math.radians(limb_angle_deg)
    across = math.cos(a) * right + math.sin(a) * up
    across -= (across @ unit) * unit
    across /= np.linalg.norm(across)
    ph = math.radians(phase_deg)
    return unit, -math.cos(ph) * unit + math.sin(ph) * across


def _view(names, units, to_suns, radii_px, fluxes, cam) -> BodyView:
    phases = [math.degrees(math.acos(float(np.clip(-(u @ s), -1.0, 1.0)))) for u, s in zip(units, to_suns)]
    return BodyView(names=tuple(names), unit=np.array(units), distance=np.full(len(names), 1e3),
                    angular_radius=np.array([math.atan(r / cam.fx) for r in radii_px]), mag=np.zeros(len(names)),
                    phase_deg=np.array(phases), flux=np.array(fluxes, dtype=np.float64), rgb=np.ones((len(names), 3)),
                    to_sun=np.array(to_suns))


def _png_image(view: BodyView, cam: CameraModel) -> np.ndarray:
    """The bodies drawn by the product's renderer, clipped, as an 8-bit sRGB PNG decoded to linear light (H, W, 3)."""
    from starnav.io.imaging import quantise, srgb_encode

    lit, values = draw_bodies(view, cam, np.eye(3), SIGMA, ideal_body_floor(), 45.0)
    planes = np.zeros((3, cam.width * cam.height))
    planes[:, lit] = values
    linear = np.clip(planes.T.reshape(cam.height, cam.width, 3), 0.0, 1.0)
    pixels = quantise(srgb_encode(linear), 8)
    return linear_from_png_pixels(decode_png(encode_png(pixels)))


def _measure(view: BodyView, cam: CameraModel, image: np.ndarray, which: int = 0):
    col, row, _ = cam.project(view.unit, np.eye(3), 1e9)
    preds = [PredictedBody(k, float(col[k]), float(row[k]), math.tan(float(view.angular_radius[k])) * cam.fx)
             for k in range(len(view.names))]
    got = BodyMeasurer({"top": image}, 8).measure("top", cam, np.eye(3), view, preds[which], (preds[which].col, preds[which].row),
                                                  SIGMA, preds)
    return got, np.array([got.col - col[which], got.row - row[which]])


@pytest.mark.parametrize("phase_deg", [0, 30, 60, 90, 120, 150])
def test_an_unresolved_body_is_centred_on_its_figure_without_bias(phase_deg: float):
    cam = _camera()
    errors, sigmas = [], []
    for k, (dx, dy) in enumerate([(0.0, 0.0), (0.25, -0.4), (-0.37, 0.13), (0.5, 0.5), (10.3, -7.6), (-12.2, 9.45)]):
        unit, to_sun = _body(cam, (dx, dy), phase_deg, 40.0 + 73.0 * k)
        view = _view(["mars"], [unit], [to_sun], [0.45], [0.6], cam)  # 0.9 px across, peak ~0.14: not saturated
        got, err = _measure(view, cam, _png_image(view, cam))
        assert got.kind == "psf", got.note
        errors.append(err)
        sigmas.append(centre_sigma(got))
    errors = np.array(errors)
    assert np.all(np.abs(errors.mean(axis=0)) <= 0.02), errors  # the bias (the phase offset, up to 0.38 px here, removed)
    assert np.all(np.abs(errors) <= 0.03), errors
    assert np.median(sigmas) < 0.02


@pytest.mark.parametrize("phase_deg", [0, 30, 60, 90, 120, 149])
@pytest.mark.parametrize("radius_px", [2.6, 6.0, 14.0])
def test_a_resolved_disc_is_centred_on_its_figure_by_its_lit_limb(phase_deg: float, radius_px: float):
    cam = _camera()
    unit, to_sun = _body(cam, (3.3, -2.7), phase_deg, 205.0)
    view = _view(["moon"], [unit], [to_sun], [radius_px], [0.05 * math.pi * radius_px**2], cam)  # surface 0.05: unsaturated
    got, err = _measure(view, cam, _png_image(view, cam))
    assert got.kind == "limb", got.note
    assert np.hypot(*err) <= 0.1, (err, got.note)
    assert np.all(np.abs(err) <= 5.0 * np.sqrt(np.diag(got.cov)) + 0.01), (err, got.cov)  # its covariance is not overconfident


@pytest.mark.parametrize("phase_deg", [0, 60, 120, 150])
@pytest.mark.parametrize("flux", [20.0, 500.0])
def test_a_saturated_body_is_centred_from_its_wings(phase_deg: float, flux: float):
    cam = _camera()
    unit, to_sun = _body(cam, (-4.2, 6.7), phase_deg, 120.0)
    view = _view(["jupiter"], [unit], [to_sun], [0.4], [flux], cam)
    image = _png_image(view, cam)
    assert (image.max(axis=2) >= 0.999).sum() >= 4  # a clipped core
    got, err = _measure(view, cam, image)
    assert got.kind == "saturated", got.note
    assert np.hypot(*err) <= 0.2, (err, got.note)


def test_earth_and_moon_in_one_blob_are_flagged_and_well_apart_both_are_measured():
    cam = _camera()
    e_unit, e_sun = _body(cam, (0.0, 0.0), 40.0, 10.0)
    for sep, resolvable in ((1.2, False), (9.0, True)):
        m_unit, m_sun = _body(cam, (sep, 0.6), 40.0, 10.0)
        view = _view(["earth", "moon"], [e_unit, m_unit], [e_sun, m_sun], [0.4, 0.2], [8.0, 0.3], cam)
        image = _png_image(view, cam)
        for which in (0, 1):
            got, err = _measure(view, cam, image, which)
            if resolvable:
                assert got.kind in ("psf", "saturated"), got.note
                assert np.hypot(*err) <= 0.2, (which, err, got.note)
            else:
                assert got.kind in ("blend", "rejected"), got.note  # no usable centre: the solver leaves it out


def test_a_deeply_clipped_planet_is_centred_although_its_faintest_wings_round_to_zero():
    """Venus at mag -8 (flux 27,458, ~40 clipped px): the 8-bit PNG rounds its faintest wing pixels to code 0; taken
    as measurements of 0 they pulled the fit 0.003 px off with a claimed 0.0003-0.001 px; left out, it is unbiased."""
    cam = _camera()
    errors, sigmas = [], []
    for off in ((3.3, -2.1), (0.25, 0.4), (-7.1, 5.55), (11.6, 8.3)):
        unit, to_sun = _body(cam, off, 9.0, 30.0)
        view = _view(["venus"], [unit], [to_sun], [0.07], [27458.0], cam)
        got, err = _measure(view, cam, _png_image(view, cam))
        assert got.kind == "saturated", got.note
        errors.append(np.hypot(*err))
        sigmas.append(centre_sigma(got))
    assert max(errors) < 0.0015, errors
    assert all(e < 5.0 * s for e, s in zip(errors, sigmas)), (errors, sigmas)
