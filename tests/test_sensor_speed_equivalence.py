"""The fast sensor path (cached background maps, exact model on the scene's pixels, table-driven normal draw)
against the pass-by-pass model (:func:`starnav.sensor.dense.apply_sensor_dense`) and against the normal distribution."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from starnav.render.psf import splat
from starnav.sensor.dense import apply_sensor_dense
from starnav.sensor.model import BUILTIN
from starnav.sensor.optics import convolve, psf_kernel, stray_light
from starnav.sensor.pipeline import apply_sensor
from starnav.sensor.rng import NORMAL_BINS, NORMAL_TABLE_MIN, fixed_patterns, normal_field, normal_table


def test_normal_field_is_a_standard_normal():
    z, tail = normal_field(np.random.default_rng(11), 1 << 21)
    z = z.astype(np.float64)
    assert abs(z.mean()) < 0.003  # sd of the mean: 0.0007
    assert abs(z.var() - 1.0) < 0.004  # sd: 0.001
    assert abs((z ** 4).mean() - 3.0) < 0.03  # kurtosis, sd ~0.006
    # the empirical CDF against Phi at a grid of points, body and tails
    for x in (-4.5, -3.0, -1.0, 0.0, 0.5, 2.0, 3.5, 4.5):
        phi = 0.5 * (1.0 + math.erf(x / math.sqrt(2.0)))
        sd = math.sqrt(phi * (1 - phi) / z.size)
        assert abs(float((z <= x).mean()) - phi) < 5 * sd + 1.0 / NORMAL_BINS, x
    # the outer bins are drawn exactly: beyond the innermost edge of the last bin, about 2 / N of the draws
    edge = float(np.abs(normal_table()[1:-1]).max())
    assert tail.size == pytest.approx(2 * z.size / NORMAL_BINS, rel=0.25)
    assert np.all(np.abs(z[tail]) > edge)
    assert np.abs(z).max() > 4.6  # not cut at the table's last value (4.39)


def test_small_frames_draw_exactly_as_before():
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    z, tail = normal_field(rng_a, NORMAL_TABLE_MIN - 1)
    assert tail.size == 0
    assert np.array_equal(z, rng_b.standard_normal(NORMAL_TABLE_MIN - 1, dtype=np.float32))


def _scene(w: int, zp: float) -> np.ndarray:
    """A 512-px star field: faint to saturating stars (blooming), float32 linear luminance."""
    rng = np.random.default_rng(2)
    n = 400
    col, row = rng.uniform(5, w - 5, n), rng.uniform(5, w - 5, n)
    mag = rng.uniform(-1.0, 9.0, n)
    flux = 10 ** (-0.4 * (mag - zp))
    return splat(col, row, flux, np.ones((n, 3)), w, 0.8)[0].reshape(w, w).astype(np.float32)


@pytest.mark.parametrize("name", ["startracker", "cheap"])
def test_fast_path_equals_the_dense_model(name):
    """Same random stream consumed in the same order: the two paths agree pixel for pixel up to float rounding."""
    w, zp = 512, 3.0
    s = dataclasses.replace(BUILTIN[name], vignetting="none", prnu=0.0, dead_columns=2, dead_pixel_fraction=1e-3,
                            cosmic_rate_cm2_s=200.0, missing_star_fraction=0.0, false_stars=0.0)
    lum = _scene(w, zp)
    patterns = fixed_patterns(0, "top", w)
    stray = stray_light(s, w, (0.6, 0.8), 30.0, 60.0)
    for seed in range(3):
        fast = apply_sensor(lum, s, zp, 60.0, np.random.default_rng(seed), patterns, stray)
        dense = apply_sensor_dense(lum, s, zp, 60.0, np.random.default_rng(seed), patterns, stray)
        diff = np.abs(fast.astype(np.int64) - dense.astype(np.int64))
        assert diff.max() <= 1
        assert (diff > 0).mean() < 1e-3
        full = min(s.adc_max, s.full_well_e / s.gain_e_per_adu + s.bias_adu) - 5  # a full well's ADU (or the top code)
        assert (fast >= full).sum() > 20  # saturated, blooming stars were in the test
        assert (fast >= full).sum() == pytest.approx((dense >= full).sum(), abs=3)


def test_small_psf_is_convolved_as_by_fft():
    k = psf_kernel(BUILTIN["cheap"])
    img = _scene(128, 3.0)
    direct = convolve(img, k)
    kh, kw = k.shape
    sh, sw = img.shape[0] + kh - 1, img.shape[1] + kw - 1
    fft = np.fft.irfft2(np.fft.rfft2(img, s=(sh, sw)) * np.fft.rfft2(k, s=(sh, sw)), s=(sh, sw))
    fft = fft[kh // 2:kh // 2 + img.shape[0], kw // 2:kw // 2 + img.shape[1]]
    assert np.allclose(direct, fft, atol=1e-6 * img.max())
    assert direct.sum() == pytest.approx(img.sum(), rel=1e-5)  # stars well inside: no flux lost
    assert (direct == 0).mean() > 0.2  # the dark sky stays exactly dark


def test_fast_dark_frame_matches_theory_at_512px():
    """The 3% dark-frame goal on a frame large enough for the table draw (the cached maps and one dense pass)."""
    s = dataclasses.replace(BUILTIN["startracker"], prnu=0.0, dsnu=0.0, hot_fraction=0.0, column_offset_adu=0.0,
                            vignetting="none", cosmic_rate_cm2_s=0.0, bits=16, gain_e_per_adu=2.0, read_noise_e=5.0,
                            dark_e_s=50.0, exposure_s=1.0, bias_adu=500.0)
    adu = apply_sensor(np.zeros((512, 512), np.float32), s, 3.0, 60.0, np.random.default_rng(1))
    mean = float(adu.mean())
    assert abs(mean - (500.0 + 25.0)) / 525.0 < 0.03
    assert abs((mean - 500.0) * 2.0 - 50.0) / 50.0 < 0.03
    var_e = (float(adu.astype(np.float64).var()) - 1.0 / 12.0) * 4.0
    assert abs(var_e - 75.0) / 75.0 < 0.03


def test_shot_noise_is_poisson_where_skewed_and_gaussian_from_the_threshold():
    """SKEW_MAX: with no other noise, 5 e- pixels are exact Poisson counts and 50.5 e- pixels (just past the threshold, 50 e-)
    the Gaussian of the same mean and variance, within the documented CDF distance of Poisson(50.5); both paths alike."""
    from scipy import stats

    from starnav.sensor.detector import SHOT_EXACT_MIN_VAR, SKEW_MAX, shot_exact

    assert SKEW_MAX == pytest.approx(1 / math.sqrt(50)) and SHOT_EXACT_MIN_VAR == pytest.approx(7.407, abs=1e-3)
    lam = np.array([0.5, 5.0, 49.5, 50.5, 500.0], np.float32)
    assert shot_exact(lam, np.zeros(5, np.float32), 0.0).tolist() == [0, 1, 2]
    assert shot_exact(lam, np.full(5, 8.0, np.float32), 8.0).size == 0  # read^2 >= 7.41 e^2: never skewed past SKEW_MAX
    s = dataclasses.replace(BUILTIN["startracker"], read_noise_e=0.0, dark_e_s=0.0, dsnu=0.0, prnu=0.0, hot_fraction=0.0,
                            column_offset_adu=0.0, vignetting="none", cosmic_rate_cm2_s=0.0, bits=16, full_well_e=1e9,
                            blooming=False, gain_e_per_adu=1.0, bias_adu=100.0)
    epu = s.electrons_per_unit(3.0)
    w = 64
    img = np.zeros((w, w), np.float32)
    img[:16] = 5.0 / epu
    img[16:32] = 50.5 / epu  # half the frame lit: still the sparse path
    low, high = [], []
    for seed in range(40):
        fast = apply_sensor(img, s, 3.0, 60.0, np.random.default_rng(seed)).astype(np.int64) - 100
        dense = apply_sensor_dense(img, s, 3.0, 60.0, np.random.default_rng(seed)).astype(np.int64) - 100
        assert np.array_equal(fast, dense)
        assert np.all(fast[32:] == 0)
        low.append(fast[:16].ravel())
        high.append(fast[16:32].ravel())
    low, high = np.concatenate(low), np.concatenate(high)
    # exact Poisson(5): never below 0 (the Gaussian would go below 0.5 for 0.7% of pixels), P(0) = e^-5 (Gaussian: 2.2%)
    assert low.min() >= 0
    assert abs(float((low == 0).mean()) - math.exp(-5.0)) < 5 * math.sqrt(math.exp(-5.0) / low.size)
    assert abs(low.mean() - 5.0) < 5 * math.sqrt(5.0 / low.size)
    # the Gaussian branch: Poisson(50.5)'s mean and variance (+1/12 of rounding), its CDF within 0.0094 (+ sampling, DKW)
    assert abs(high.mean() - 50.5) < 5 * math.sqrt(50.5 / high.size)
    assert abs(high.var() - 50.5 - 1 / 12) < 5 * 50.5 * math.sqrt(2.0 / high.size)
    k = np.arange(0, 120)
    ecdf = np.searchsorted(np.sort(high), k, side="right") / high.size
    assert np.abs(ecdf - stats.poisson.cdf(k, 50.5)).max() < 0.0094 + 0.012


@pytest.mark.parametrize("psf", [{}, {"psf": "gaussian", "psf_sigma_px": 0.8}, {"defocus_radius_px": 2.0}])  # 3x3, 7x7, a disc
def test_sparse_convolution_is_convolve_value_for_value(psf):
    """The sparse path's optics PSF (convolve_sparse, on the scene's support) equals convolve(), edges included."""
    from starnav.sensor.sparse import convolve_sparse

    k = psf_kernel(dataclasses.replace(BUILTIN["cheap"], **psf))
    img = _scene(128, 3.0)[:100]  # not square
    img[0, :5] = 1.0  # flux over the edges is lost alike
    img[:, -1] += 0.5
    out_q, values = convolve_sparse(img, k)
    direct = convolve(img, k).ravel()
    assert np.array_equal(out_q, np.flatnonzero(direct))
    assert np.array_equal(values, direct[out_q])


@pytest.mark.parametrize("variant", ["startracker", "clipping"])
def test_developed_frames_equal_developing_the_adu(variant, kernel_mode):
    """apply_sensor(develop=table) gives table[adu] bit for bit, also once the background is developed from the normal bins.

    ``clipping``: a bias of 2 ADU, so the dark sky is clipped at 0 (the dense pass's unsafe branch), with dead and hot
    pixels, cosmic rays and saturating stars; with numpy the second and later frames of a camera take the bins' code
    steps, with the compiled kernels (starnav.sensor.kernels) every frame codes its background in one pass.
    """
    from starnav.sensor.background import _PLANS, _background_plan
    from starnav.sensor.render import _encode_table

    w, zp = 512, 3.0
    s = dataclasses.replace(BUILTIN["startracker"], cosmic_rate_cm2_s=200.0, dead_pixel_fraction=1e-3, dead_columns=1,
                            hot_fraction=1e-3)
    if variant == "clipping":
        s = dataclasses.replace(s, bias_adu=2.0, column_offset_adu=0.0)
    lum = _scene(w, zp)
    patterns = fixed_patterns(0, "top", w)
    table = _encode_table(s.adc_max, 8)
    _PLANS.clear()
    for seed in range(4):
        adu = apply_sensor(lum, s, zp, 60.0, np.random.default_rng(seed), patterns)
        codes = apply_sensor(lum, s, zp, 60.0, np.random.default_rng(seed), patterns, develop=table)
        assert codes.dtype == np.uint8 and codes.shape == (w, w)
        assert np.array_equal(codes, table[adu]), seed
    plan = _background_plan(s, patterns, w, w)
    if kernel_mode:
        assert "code_steps" not in plan  # never needed: the compiled pass codes the background itself
    else:
        steps = [v[1] for v in plan["code_steps"].values()]
        assert steps and steps[0] is not None  # the code steps were built and used
    assert plan["safe"] == (variant == "startracker")
