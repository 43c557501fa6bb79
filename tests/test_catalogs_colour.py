"""B-V -> temperature -> linear RGB, and magnitudes -> flux."""

from __future__ import annotations

import numpy as np
import pytest

from catalogs.colour import bv_to_linear_rgb, bv_to_temperature, cie1931_cmf, temperature_to_linear_rgb

LUMA = np.array([0.2126, 0.7152, 0.0722])


def test_sun_like_star() -> None:
    t = float(bv_to_temperature(0.65))
    assert 5600 <= t <= 6000
    r, g, b = temperature_to_linear_rgb(t)
    # Yellowish white: red >= green >= blue, but blue not far below (no strong tint).
    assert r > g > b > 0.75 * r


def test_vega() -> None:
    # Ballesteros's formula gives 10,125 K at B-V = 0 (Vega's measured Teff is ~9,600 K).
    t = float(bv_to_temperature(0.0))
    assert 10_000 <= t <= 10_300
    r, g, b = temperature_to_linear_rgb(t)
    assert b > r


def test_betelgeuse() -> None:
    t = float(bv_to_temperature(1.85))
    assert 3300 <= t <= 3700
    r, g, b = temperature_to_linear_rgb(t)
    assert r > g > b


def test_unit_luminance_and_vectorised() -> None:
    bv = np.linspace(-0.4, 2.5, 50).reshape(5, 10)
    rgb = bv_to_linear_rgb(bv)
    assert rgb.shape == (5, 10, 3)
    assert np.all(rgb >= 0)
    np.testing.assert_allclose(rgb @ LUMA, 1.0, atol=1e-12)
    # Hotter is bluer: the blue/red ratio falls monotonically with B-V.
    ratio = (rgb[..., 2] / rgb[..., 0]).ravel()
    assert np.all(np.diff(ratio) < 0)


def test_colour_matching_functions_peak_where_cie_does() -> None:
    lam = np.arange(360.0, 831.0, 1.0)
    cmf = cie1931_cmf(lam)
    assert lam[np.argmax(cmf[:, 0])] == pytest.approx(599, abs=3)
    assert lam[np.argmax(cmf[:, 1])] == pytest.approx(555, abs=3)
    assert lam[np.argmax(cmf[:, 2])] == pytest.approx(446, abs=3)


def test_d65_like_blackbody_is_near_white() -> None:
    r, g, b = temperature_to_linear_rgb(6504.0)
    assert max(abs(r - 1), abs(g - 1), abs(b - 1)) < 0.06


def test_bad_temperature_raises() -> None:
    with pytest.raises(ValueError):
        temperature_to_linear_rgb(-5.0)
