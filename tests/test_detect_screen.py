"""detect_stars_robust's 2x2-binned screen against the whole-frame matched filter it stands in for."""

from __future__ import annotations

import numpy as np
import pytest

from starnav.render.synthframe import FrameSpec, render_frame
from starnav.solve import background, robust
from starnav.solve.detect import detect_stars_robust

FIELDS = np.array(["col", "row", "flux", "peak", "npix", "saturated"])


@pytest.fixture(scope="module")
def stars():
    from catalogs import load_catalog

    return load_catalog()


def whole_frame(monkeypatch, pixels, **kw):
    """Detections with the screen switched off (every frame filtered whole)."""
    with monkeypatch.context() as m:
        m.setattr(robust, "SCREEN_MIN_SIZE", 10 ** 9)
        return detect_stars_robust(pixels, **kw)


def same(a, b) -> bool:
    return len(a) == len(b) and all(np.array_equal(getattr(a, f), getattr(b, f)) for f in FIELDS)


@pytest.mark.parametrize("over", [{"bits": 12, "fov_deg": 20.0}, {"bits": 8, "fov_deg": 40.0},
                                  {"bits": 16, "fov_deg": 10.0, "k1": 0.03},
                                  {"bits": 14, "fov_deg": 20.0, "width": 640, "height": 481}])
def test_screen_finds_the_whole_frame_peaks(monkeypatch, stars, over) -> None:
    """The brightest 60 detections (all that identification uses) are those of the whole frame; of all, 98% or more."""
    spec = FrameSpec(ra_deg=201.3, dec_deg=-11.2, roll_deg=33.0, seed=over["bits"], **over)
    frame = render_frame(spec, stars)
    fast = detect_stars_robust(frame.pixels, max_code=frame.max_code)
    full = whole_frame(monkeypatch, frame.pixels, max_code=frame.max_code)
    assert len(full) > 20
    d = np.hypot(fast.col[None, :] - full.col[:, None], fast.row[None, :] - full.row[:, None]).min(axis=1)
    top = min(60, len(full))
    assert d[:top].max() < 1e-3
    assert np.array_equal(fast.saturated[:top], full.saturated[:top])
    assert np.mean(d < 0.05) >= 0.98
    assert abs(len(fast) - len(full)) <= max(2, 0.02 * len(full))


def test_screen_gives_way_to_the_whole_frame_on_texture(monkeypatch) -> None:
    """Correlated noise lets most blocks through the screen: the whole frame is filtered, with its exact results."""
    rng = np.random.default_rng(1)
    base = rng.normal(0.0, 1.0, (256, 256))
    k = np.exp(-0.5 * (np.arange(-6, 7) / 2.0) ** 2)
    k /= k.sum()
    base = np.apply_along_axis(np.convolve, 0, base, k, mode="same")
    base = np.apply_along_axis(np.convolve, 1, base, k, mode="same")
    pixels = np.clip(np.rint(500.0 + 400.0 * base), 0, 4095).astype(np.uint16)
    calls = []
    real = robust._screened_peaks

    def spy(*a, **kw):
        calls.append(real(*a, **kw))
        return calls[-1]

    monkeypatch.setattr(robust, "_screened_peaks", spy)
    fast = detect_stars_robust(pixels, max_code=4095)
    assert len(calls) == 1 and calls[0] is None
    assert same(fast, whole_frame(monkeypatch, pixels, max_code=4095))


@pytest.mark.parametrize("kw", [{"psf_sigma": 0.8}, {"psf_fit": True}, {"columns": True}])
def test_whole_frame_where_the_screen_does_not_apply(monkeypatch, stars, kw) -> None:
    """A narrow filter, the PSF fit and column removal filter the whole frame (identical to the screen switched off)."""
    frame = render_frame(FrameSpec(ra_deg=83.8, dec_deg=-1.2, fov_deg=20.0, width=384, height=384, seed=7), stars)
    a = detect_stars_robust(frame.pixels, max_code=frame.max_code, **kw)
    b = whole_frame(monkeypatch, frame.pixels, max_code=frame.max_code, **kw)
    assert len(a) > 5 and same(a, b)


def test_bilinear_matches_the_background_map() -> None:
    """The sparse interpolation of the cell grids is the map's, at float32 rounding."""
    rng = np.random.default_rng(2)
    for shape in [(1024, 1024), (1000, 777), (64, 90), (20, 33)]:
        yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
        codes = np.rint(rng.normal(100.0 + 0.05 * xx - 0.03 * yy, 5.0)).astype(np.uint16)
        lum = codes.astype(np.float32)
        bg, noise = background.background_map(lum, 32, 1.0)
        bg2, noise2 = background.background_map(lum, 32, 1.0, codes=codes)  # radix-sorted percentiles: the same maps
        assert np.array_equal(bg, bg2) and np.array_equal(noise, noise2)
        med, sig, mesh = background.background_grids(lum, 32, 1.0, codes)
        r, c = rng.integers(0, shape[0], 400), rng.integers(0, shape[1], 400)
        assert np.abs(background._Bilinear(med, mesh).at(r, c) - bg[r, c]).max() < 1e-5 * np.abs(bg).max()
        assert np.abs(background._Bilinear(sig, mesh).at(r, c) - noise[r, c]).max() < 1e-5 * noise.max()
        grid = background._Bilinear(med, mesh).rows_cols(np.arange(shape[0]), np.arange(shape[1]))
        assert np.abs(grid - bg).max() < 1e-5 * np.abs(bg).max()
