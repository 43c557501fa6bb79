"""starnav.sensor.kernels and starnav.sensor.kernels_exact: the compiled passes give numpy's frames bit for bit; the Huffman-only
deflate is a valid, optimal code."""

from __future__ import annotations

import dataclasses
import heapq
import io
import os
import subprocess
import sys
import zlib
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from starnav import jit
from starnav.io import deflate
from starnav.io import png as pngio
from starnav.io.imaging import LUMA
from starnav.options import resolve
from starnav.probe.poses import sample_pose
from starnav.render.reference import ReferenceRenderer
from starnav.sensor import kernels, kernels_exact
from starnav.sensor.background import TAIL_SLOTS
from starnav.sensor.detector import cosmic_tracks
from starnav.sensor.model import BUILTIN
from starnav.sensor.optics import SeparableStray
from starnav.sensor.pipeline import apply_sensor
from starnav.sensor.render import develop_table, sensor_frame
from starnav.sensor.rng import clamped_normal_table, fixed_patterns, frame_rng, normal_bins, splitmix_words
from starnav.sensor.sparse import SparseImage
from starnav.sky.stars import load_sky

MASK64 = (1 << 64) - 1


def splitmix64_reference(seed: int, count: int) -> list[int]:
    """SplitMix64 as published (Steele, Lea and Flood 2014; Vigna's splitmix64.c), in plain Python integers."""
    out, x = [], seed & MASK64
    for _ in range(count):
        x = (x + 0x9E3779B97F4A7C15) & MASK64
        z = x
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK64
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK64
        out.append(z ^ (z >> 31))
    return out


@pytest.mark.parametrize("key", [0, 1, 1234567, MASK64, 0x5EED5EED5EED5EED])
def test_splitmix_words_are_splitmix64(kernel_mode, key):
    """numpy's words and the compiled kernel's are SplitMix64's outputs from state ``key``."""
    expected = np.array(splitmix64_reference(key, 257), dtype=np.uint64)
    assert np.array_equal(splitmix_words(key, 257), expected)
    if kernel_mode:
        words = np.empty(257, dtype=np.uint64)
        kernels.kernel("splitmix_words")(np.uint64(key), words)
        assert np.array_equal(words, expected)


def test_normal_bins_are_uniform_and_the_same_either_way():
    """The bins are 16-bit lanes of the words (pixel 4k + j: bits 16j..), uniform (chi^2), equal with and without numba."""
    n = 1 << 22
    bins = {}
    for on in (False, True):
        assert jit.set_enabled(on) is on
        try:
            bins[on] = normal_bins(np.random.default_rng(5), n)
        finally:
            jit.set_enabled(None)
    assert np.array_equal(bins[False], bins[True])
    key = int(np.random.default_rng(5).bit_generator.random_raw())
    words = np.array(splitmix64_reference(key, 3), dtype=np.uint64)
    assert [int(b) for b in bins[True][:12]] == [(int(w) >> (16 * j)) & 0xFFFF for w in words for j in range(4)]
    counts = np.bincount(bins[True], minlength=65536)
    expected = n / 65536
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    assert abs(chi2 - 65535) < 5 * np.sqrt(2 * 65535), chi2


def _sensors() -> dict[str, object]:
    """The built-in sensors and variants that reach every branch of the compiled passes."""
    st = BUILTIN["startracker"]
    return {
        "startracker": st,
        "cheap": BUILTIN["cheap"],
        "stray light, PRNU, dead pixels and columns": dataclasses.replace(
            st, stray_gradient_e_s=4000.0, stray_glow_e_s=20000.0, dead_pixel_fraction=0.002, dead_columns=3, prnu=0.02),
        "stray light, no PRNU": dataclasses.replace(st, stray_gradient_e_s=4000.0, stray_glow_e_s=20000.0, prnu=0.0),
        "optics PSF, stray light, no PRNU": dataclasses.replace(BUILTIN["cheap"], prnu=0.0),
        "optics PSF, no stray light": dataclasses.replace(BUILTIN["cheap"], stray_gradient_e_s=0.0, stray_glow_e_s=0.0),
        # read noise^2 < 7.41 e^2: exact Poisson counts beside an optics PSF and stray light floored at 0 (at 256 px the frame
        # is mostly lit: the pass-by-pass model, whose variance the floor keeps from going negative)
        "optics PSF, stray light, poisson pixels": dataclasses.replace(BUILTIN["cheap"], read_noise_e=1.0),
        "cosmic rays, hot pixels": dataclasses.replace(st, cosmic_rate_cm2_s=3000.0, hot_fraction=1e-3),
        "no blooming (capped at the full well), cosmic rays": dataclasses.replace(st, blooming=False, cosmic_rate_cm2_s=3000.0),
        "clipping at 0 (no bias), 8 bits": dataclasses.replace(st, bias_adu=0.0, bits=8, gain_e_per_adu=40.0, column_offset_adu=0.0),
        "no fixed patterns, poisson pixels": dataclasses.replace(st, read_noise_e=1.0, dark_e_s=0.0, dsnu=0.0, prnu=0.0, hot_fraction=0.0),
    }


@pytest.mark.parametrize("name", list(_sensors()))
@pytest.mark.parametrize("developed", [True, False], ids=["8-bit codes", "ADU"])
def test_compiled_frames_equal_numpy_frames(name, developed):
    """sensor_frame with the compiled kernels is numpy's frame pixel for pixel (256 px: the table-driven draw)."""
    sensor = _sensors()[name]
    config = resolve({"n": 1, "resolution": 256, "sensor": "startracker"})
    renderer = ReferenceRenderer(config, load_sky(config))
    develop = develop_table(sensor, config) if developed else None
    for index in range(3):
        pose = sample_pose(config.seed, index)
        lit, values = renderer.render_lit(pose, "top")
        lum = np.zeros(256 * 256, dtype=np.float32)
        at = (LUMA @ values).astype(np.float32)
        lum[lit] = at
        frames = []
        for on in (False, True):
            assert jit.set_enabled(on) is on
            try:
                frames.append(sensor_frame(lum.reshape(256, 256), config, sensor, pose, "top", renderer.sky, (lit, at), develop))
                sparse = SparseImage((256, 256), np.asarray(lit, dtype=np.int64), at)  # the generator's input: lit pixels only
                frames.append(sensor_frame(sparse, config, sensor, pose, "top", renderer.sky, None, develop))
            finally:
                jit.set_enabled(None)
        assert all(f.dtype == (np.uint8 if developed else np.uint16) for f in frames)
        for other in frames[1:]:
            assert np.array_equal(frames[0], other), (name, index, np.count_nonzero(frames[0] != other))


@pytest.mark.parametrize("developed", [True, False], ids=["8-bit codes", "ADU"])
def test_optics_psf_frames_lit_on_most_pixels_equal_numpy_frames(developed):
    """A scene lit on most pixels through cheap's optics PSF: the compiled frame (its PSF convolved in the background pass)
    is numpy's pixel for pixel, from the lit pixels' list and from the dense image (no path takes the dense model instead)."""
    sensor = BUILTIN["cheap"]
    config = resolve({"n": 1, "resolution": 256, "sensor": "cheap"})
    develop = develop_table(sensor, config) if developed else None
    rng = np.random.default_rng(3)
    n = 256 * 256
    index = rng.choice(n, int(0.6 * n), replace=False).astype(np.int64)
    values = rng.exponential(2e-3, index.size).astype(np.float32)
    values[:50] = 50.0  # a few pixels past the full well: blooming columns
    sparse = SparseImage((256, 256), index, values)
    pose = sample_pose(config.seed, 0)
    frames = []
    for on in (False, True):
        assert jit.set_enabled(on) is on
        try:
            frames.append(sensor_frame(sparse, config, sensor, pose, "top", None, None, develop))
            frames.append(sensor_frame(sparse.dense(), config, sensor, pose, "top", None, None, develop))
        finally:
            jit.set_enabled(None)
    for other in frames[1:]:
        assert np.array_equal(frames[0], other), np.count_nonzero(frames[0] != other)
    full_scale = sensor.adc_max if develop is None else develop[sensor.adc_max]
    assert np.count_nonzero(frames[0] == full_scale) > 50  # the saturated, bloomed columns are there


def test_compiled_frames_equal_numpy_frames_where_pixels_clip_at_full_scale():
    """A background near the ADC's top (not 'safe'): the compiled pass clips as numpy does."""
    sensor = dataclasses.replace(BUILTIN["startracker"], bias_adu=4090.0, column_offset_adu=0.0)
    frames = []
    for on in (False, True):
        assert jit.set_enabled(on) is on
        try:
            rng = frame_rng(7, 0, "top")
            frames.append(apply_sensor(np.zeros((256, 256), np.float32), sensor, 3.0, 60.0, rng, fixed_patterns(7, "top", 256)))
        finally:
            jit.set_enabled(None)
    assert frames[0].max() == sensor.adc_max  # the clipped pixels are there
    assert np.array_equal(frames[0], frames[1])


@pytest.mark.parametrize("developed", [True, False], ids=["8-bit codes", "ADU"])
# cosmic-ray rates for about 64 tracks a frame either way (rate x exposure x the 256 px frame's area in cm^2)
@pytest.mark.parametrize("base, step, rate", [("startracker", 2, 3000.0), ("cheap", 8, 2e5)])
def test_lit_pixels_under_cosmic_rays_and_blooming_equal_numpy_frames(developed, base, step, rate):
    """Half the frame lit (every even row; for ``cheap``, every 8th row, which its optics PSF spreads over 3 of 8), a star far
    over the full well, many cosmic rays: the compiled passes (the exact pixels' scene looked up among the lit ones, the
    columns bloomed on windows grown to the whole column; for ``cheap`` its optics PSF convolved in the background pass and
    the exact pixels' stray light computed from its factors) give numpy's frames."""
    w = 256
    sensor = dataclasses.replace(BUILTIN[base], cosmic_rate_cm2_s=rate, hot_fraction=1e-3)
    config = resolve({"n": 1, "resolution": w, "sensor": base})
    develop = develop_table(sensor, config) if developed else None
    lit = (np.arange(0, w, step)[:, None] * w + np.arange(w)[None, :]).ravel()  # at most n / 2 pixels: the sparse path still
    values = np.full(lit.size, 1e-4, dtype=np.float32)
    values[(lit // w >= 120) & (lit // w < 130) & (lit % w >= 60) & (lit % w < 64)] = 50.0  # 3.5e6 e- a pixel: blooms
    lit_hits = 0
    for index in range(6):
        pose = sample_pose(config.seed, index)
        frames = []
        for on in (False, True):
            assert jit.set_enabled(on) is on
            try:
                frames.append(sensor_frame(SparseImage((w, w), lit.astype(np.int64), values), config, sensor, pose, "top", None,
                                           None, develop))
            finally:
                jit.set_enabled(None)
        assert np.array_equal(frames[0], frames[1]), (index, np.count_nonzero(frames[0] != frames[1]))
        tracks = cosmic_tracks(frame_rng(config.seed, index, "top"), sensor, w, w)  # the frame's first draws (apply_sensor)
        lit_hits += sum(int(np.count_nonzero((t[0] // w) % step == 0)) for t in tracks)
    assert lit_hits >= 6  # cosmic-ray samples on lit pixels: the exact pass looks their scene up
    full_adu = int(sensor.full_well_e / sensor.gain_e_per_adu + sensor.bias_adu) - 10
    column = frames[1][:, 61]
    assert (column >= (full_adu if develop is None else develop[full_adu])).sum() > 10  # bloomed beyond the block's rows


def test_compiled_sparse_convolution_is_numpys_value_for_value():
    """sensor.convolve_lit (compiled) gives convolve_sparse's indices and float32 sums bit for bit: every built-in optics
    PSF kernel and a ragged one, stars on the borders and corners, an empty image, a non-square one."""
    from starnav.sensor.optics import DIRECT_CONVOLVE_TAPS, convolve, psf_kernel
    from starnav.sensor.sparse import convolve_lit, convolve_sparse

    kernels_ = [psf_kernel(dataclasses.replace(BUILTIN["cheap"], psf=psf, psf_sigma_px=0.7)) for psf in ("defocus", "gaussian", "airy")]
    ragged = np.zeros((5, 3), dtype=np.float32)
    ragged[0, 0], ragged[2, 1], ragged[4, 2], ragged[1, 2] = 0.4, 0.3, 0.2, 0.1  # taps that fill no rectangle
    kernels_.append(ragged)
    rng = np.random.default_rng(11)
    images = []
    for shape in ((64, 64), (40, 70)):
        img = np.zeros(shape, dtype=np.float32)
        idx = rng.choice(img.size, 150, replace=False)
        img.reshape(-1)[idx] = rng.random(150).astype(np.float32) * 3
        img[0, 0] = img[-1, -1] = img[0, -1] = img[-1, 0] = 1.5  # the corners
        images.append(img)
    images.append(np.zeros((32, 32), dtype=np.float32))
    checked = 0
    assert jit.set_enabled(True)
    try:
        for kernel in kernels_:
            assert kernel is not None and np.count_nonzero(kernel) > 1
            for img in images:
                q, v = convolve_lit(img, kernel)
                jit.set_enabled(False)
                q0, v0 = convolve_sparse(img, kernel)
                assert jit.set_enabled(True)
                assert np.array_equal(q, q0) and np.array_equal(v, v0) and v.dtype == np.float32
                assert (q.size > 0) == bool(img.any())
                if np.count_nonzero(kernel) <= DIRECT_CONVOLVE_TAPS:  # the dense shifted adds: the same sums everywhere
                    dense = convolve(img, kernel).reshape(-1)
                    assert np.array_equal(v, dense[q]) and not np.delete(dense, q).any()
                    checked += 1
    finally:
        jit.set_enabled(None)
    assert checked == 3 * len(images)  # defocus, gaussian and the ragged kernel against the dense convolution


NO_LIT, NO_LAM = np.zeros(0, np.int64), np.zeros(0, np.float32)


def _background_pass_inputs(rng: np.random.Generator, n: int) -> tuple[np.ndarray, ...]:
    """A background pass's inputs for n pixels: the clamped normal table, random 16-bit bins, ADU sd and mean maps, the
    variance map (sd x sd in float32) and 1 / gain."""
    table = clamped_normal_table()
    raw = rng.integers(0, 65536, n).astype(np.uint16)
    base_sd = (rng.random(n) * 3 + 0.5).astype(np.float32)
    base_mean = (rng.random(n) * 300 + 20).astype(np.float32)
    return table, raw, base_sd, base_mean, base_sd * base_sd, np.float32(1 / 2.13)


def test_every_background_pass_lists_the_outer_bins_in_order():
    """The three background passes (plain, stray light from its factors, the optics PSF in the pass) return how many pixels
    drew an outer bin (raw 0 or 65535) and the first TAIL_SLOTS of their flat indices in increasing order: numpy's
    flatnonzero of the bins, for outer bins at the frame's first and last pixels, at both ends of a row, a whole row of them,
    fewer and more than TAIL_SLOTS in all, and none."""
    from starnav.sensor.optics import psf_kernel
    from starnav.sensor.sparse import tap_arrays

    rng = np.random.default_rng(23)
    h, w = 31, 45
    n = h * w
    table, raw0, base_sd, base_mean, var_adu, inv_gain = _background_pass_inputs(rng, n)
    raw0[(raw0 == 0) | (raw0 == 65535)] = 1
    factors = SeparableStray.of(rng.random(w) * 900, rng.random(h) * 700, rng.random(w) * 3e4, np.exp(-rng.random(h)))
    dys, dxs, kvs = tap_arrays(psf_kernel(BUILTIN["cheap"]))
    image, resp = np.zeros(n, np.float32), np.full(n, 1000.0, np.float32)
    develop = (np.arange(65536) // 7 % 256).astype(np.uint8)
    few = np.array([0, w - 1, w, 3 * w + 17, n - w, n - 1])
    cases = {"none": np.zeros(0, np.int64), "few": few, "a whole row": np.concatenate([few, np.arange(7 * w, 8 * w)]),
             "more than the slots": np.sort(rng.choice(n, TAIL_SLOTS + 40, replace=False))}
    assert jit.set_enabled(True)
    try:
        for name, at in cases.items():
            raw = raw0.copy()
            raw[at] = np.where(rng.random(at.size) < 0.5, 0, 65535)
            want = np.flatnonzero((raw == 0) | (raw == 65535))
            assert want.size == at.size
            for which in ("plain", "stray", "psf"):
                tail = np.full(TAIL_SLOTS, -1, np.int64)
                out = np.zeros(h * (w + 1), np.uint8)
                if which == "plain":
                    count = kernels.kernel("background_codes")(raw, table, base_mean, base_sd, False, 65535, develop, w, w + 1, out,
                                                               tail, NO_LIT, NO_LAM, inv_gain)
                elif which == "stray":
                    count = kernels.kernel("stray_background_codes")(
                        raw, table, factors.grad_x, factors.grad_y, factors.glow_x, factors.glow_y, NO_LAM, inv_gain, var_adu,
                        base_mean, False, 65535, develop, w + 1, out, tail, NO_LAM, NO_LIT, NO_LAM)
                else:
                    count, _ = kernels.kernel("psf_background_codes")(
                        raw, table, base_mean, base_sd, NO_LAM, NO_LAM, NO_LAM, NO_LAM, NO_LAM, NO_LAM, NO_LAM, inv_gain, 65535,
                        develop, w, w + 1, out, tail, image, dys, dxs, kvs, resp, np.float32(1e9), np.empty(n, np.int64))
                kept = min(count, TAIL_SLOTS)
                assert count == want.size, (name, which)
                assert np.array_equal(tail[:kept], want[:kept]) and (tail[kept:] == -1).all(), (name, which)
    finally:
        jit.set_enabled(None)


def test_background_pass_codes_the_lit_pixels_as_the_scene_pass():
    """The background passes (without and with stray light) code the lit pixels they are given after each row: the same codes
    as the separate scene pass (kernels.scene_codes) after them, and as numpy's float32 arithmetic of the documented formula
    (sqrt(lam/g^2 + var) z + lam/g + mean, clipped, truncated), both layouts (ADU and PNG scanlines)."""

    rng = np.random.default_rng(11)
    h, w = 40, 70
    n = h * w
    table, raw, base_sd, base_mean, var_adu, inv_gain = _background_pass_inputs(rng, n)
    q = np.sort(rng.choice(n, 600, replace=False)).astype(np.int64)  # the first and last rows included, a bright tail
    q = np.unique(np.concatenate([q, [0, w - 1, n - w, n - 1]])).astype(np.int64)
    lam = (rng.exponential(800, q.size) * (rng.random(q.size) < 0.9)).astype(np.float32)
    factors = SeparableStray.of(rng.random(w) * 900, rng.random(h) * 700, rng.random(w) * 3e4, np.exp(-rng.random(h)))
    z = table[raw]
    for develop, stride, top in ((np.arange(65536, dtype=np.uint16), w, 4095),
                                 ((np.arange(65536) // 7 % 256).astype(np.uint8), w + 1, 65535)):
        for stray_adu in (None, np.zeros(0, np.float32), (rng.random(n) * 0.5).astype(np.float32)):
            got, want = (np.zeros(h * stride, develop.dtype) for _ in range(2))
            tails = [np.empty(TAIL_SLOTS, np.int64) for _ in range(2)]
            assert jit.set_enabled(True)
            try:
                if stray_adu is None:  # no stray light: the plan's maps
                    mean, var = base_mean, var_adu
                    counts = [kernels.kernel("background_codes")(raw, table, base_mean, base_sd, False, top, develop, w, stride,
                                                                 out, tail, lit, lit_lam, inv_gain)
                              for out, tail, lit, lit_lam in ((got, tails[0], q, lam), (want, tails[1], NO_LIT, NO_LAM))]
                    stray, per_e = NO_LAM, NO_LAM
                else:
                    lights = [np.empty(n, np.float32) for _ in range(2)]
                    counts = [kernels.kernel("stray_background_codes")(raw, table, factors.grad_x, factors.grad_y, factors.glow_x,
                                                                       factors.glow_y, stray_adu, inv_gain, var_adu, base_mean,
                                                                       False, top, develop, stride, out, tail, light, lit, lit_lam)
                              for out, tail, light, lit, lit_lam in ((got, tails[0], lights[0], q, lam),
                                                                      (want, tails[1], lights[1], NO_LIT, NO_LAM))]
                    assert np.array_equal(lights[0], lights[1])
                    stray, per_e = lights[0], stray_adu
                    in_adu = stray * (stray_adu if stray_adu.size else inv_gain)
                    mean, var = in_adu + base_mean, in_adu * inv_gain + var_adu
                kernels.kernel("scene_codes")(q, lam, base_mean, base_sd, stray, per_e, inv_gain, top, raw, table, develop, w,
                                              stride, want)
            finally:
                jit.set_enabled(None)
            assert counts[0] == counts[1] and np.array_equal(got, want)
            s = np.sqrt(lam * (inv_gain * inv_gain) + var[q]) * z[q]
            s = np.clip(s + lam * inv_gain + mean[q], np.float32(0), np.float32(top))
            at = q + (q // w + 1) * (stride - w)
            assert np.array_equal(got[at], develop[s.astype(np.int64)])
            assert np.count_nonzero(got != np.zeros_like(got)) > n // 2  # the background was coded too


def test_psf_in_the_background_pass_codes_as_the_sparse_convolution_and_its_passes():
    """kernels.psf_background_codes (the optics PSF convolved row by row inside the background pass) gives the frame of the
    sparse convolution (convolve_lit) coded by the background passes after it, code for code, with the same pixels over the
    threshold, and kernels_exact.psf_lookup the sparse list's electrons at any pixel (0 where unlit): with and without stray light,
    both layouts, dead pixels, the defocus PSF (nine taps, written out) and two ragged ones (four taps; nine over five rows),
    an odd-sized image lit on more than half its pixels."""
    from starnav.sensor.optics import psf_kernel
    from starnav.sensor.sparse import apply_pixel_changes, tap_arrays, tap_column_masks

    rng = np.random.default_rng(5)
    h, w = 37, 53
    n = h * w
    table, raw, base_sd, base_mean, var_adu, inv_gain = _background_pass_inputs(rng, n)
    factors = SeparableStray.of(rng.random(w) * 900, rng.random(h) * 700, rng.random(w) * 3e4, np.exp(-rng.random(h)))
    index = rng.choice(n, int(0.3 * n), replace=False).astype(np.int64)  # dilated by the PSF: more than half the pixels
    index = np.unique(np.concatenate([index, [0, w - 1, n - w, n - 1, 5 * w, 6 * w - 1]])).astype(np.int64)
    rng.shuffle(index)  # the renderer's order
    values = (rng.exponential(0.3, index.size) * (rng.random(index.size) < 0.95)).astype(np.float32)  # some exact zeros
    removed = rng.choice(index, 40, replace=False).astype(np.int64)
    removed_values = (rng.random(40) * 0.4).astype(np.float32)
    added = rng.choice(n, 30, replace=False).astype(np.int64)
    added_values = (rng.random(30) * 2).astype(np.float32)
    resp = (rng.random(n) * 3000 + 500).astype(np.float32)
    resp[rng.choice(n, 25, replace=False)] = 0.0  # dead pixels
    threshold = np.float32(1200.0)
    ragged = np.zeros((5, 3), dtype=np.float32)
    ragged[0, 0], ragged[2, 1], ragged[4, 2], ragged[1, 2] = 0.4, 0.3, 0.2, 0.1
    ragged_nine = np.zeros((5, 4), dtype=np.float32)  # nine taps (the written-out pass) over five rows and four columns
    ragged_nine.reshape(-1)[[0, 3, 5, 6, 9, 10, 13, 16, 19]] = np.arange(1, 10, dtype=np.float32) / 45
    dense = np.zeros(n, np.float32)
    dense[index] = values
    dense = apply_pixel_changes(dense, (removed, removed_values), (added, added_values))
    checked = 0
    assert jit.set_enabled(True)
    try:
        image = np.zeros(n, np.float32)
        kernels.kernel("scatter_image")(index, values, removed, removed_values, added, added_values, image)
        assert np.array_equal(image, dense)  # the lists on the scratch: the sparse image's dense()
        for kernel in (psf_kernel(BUILTIN["cheap"]), ragged, ragged_nine):
            dys, dxs, kvs = tap_arrays(kernel)
            assert dys.size == (4 if kernel is ragged else 9)
            q, lam, over = (np.empty(n, np.int64), np.empty(n, np.float32), np.empty(n, np.int64))
            count, n_over = kernels.kernel("convolve_lit")(
                index, values, removed, removed_values, added, added_values, h, w, dys, dxs, kvs, tap_column_masks(h, w, dxs),
                np.zeros(n, np.float32), np.zeros((n + 63) // 64, np.uint64), np.zeros((n + 63) // 64, np.uint64), q, lam, resp,
                threshold, over)
            q, lam, over = q[:count], lam[:count], over[:n_over]
            assert n // 2 < count < n and 0 < n_over < count and (lam == 0).any()
            idx = np.sort(rng.choice(n, 300, replace=False)).astype(np.int64)
            looked = np.empty(idx.size, np.float32)
            kernels_exact.kernel("psf_lookup")(idx, image, h, w, dys, dxs, kvs, resp, looked)
            want_at = np.zeros(n, np.float32)
            want_at[q] = lam
            assert np.array_equal(looked, want_at[idx]) and np.count_nonzero(looked) > 100
            for develop, stride, top in ((np.arange(65536, dtype=np.uint16), w, 4095),
                                         ((np.arange(65536) // 7 % 256).astype(np.uint8), w + 1, 65535)):
                for stray_adu in (None, np.zeros(0, np.float32), (rng.random(n) * 0.5).astype(np.float32)):
                    got, want = (np.zeros(h * stride, develop.dtype) for _ in range(2))
                    tails = [np.empty(TAIL_SLOTS, np.int64) for _ in range(2)]
                    got_over = np.empty(n, np.int64)
                    if stray_adu is None:
                        count_want = kernels.kernel("background_codes")(raw, table, base_mean, base_sd, False, top, develop, w,
                                                                        stride, want, tails[1], q, lam, inv_gain)
                        count_got, got_n = kernels.kernel("psf_background_codes")(
                            raw, table, base_mean, base_sd, NO_LAM, NO_LAM, NO_LAM, NO_LAM, NO_LAM, NO_LAM, NO_LAM, inv_gain, top,
                            develop, w, stride, got, tails[0], image, dys, dxs, kvs, resp, threshold, got_over)
                    else:
                        count_want = kernels.kernel("stray_background_codes")(
                            raw, table, factors.grad_x, factors.grad_y, factors.glow_x, factors.glow_y, stray_adu, inv_gain,
                            var_adu, base_mean, False, top, develop, stride, want, tails[1], NO_LAM, q, lam)
                        count_got, got_n = kernels.kernel("psf_background_codes")(
                            raw, table, NO_LAM, NO_LAM, factors.grad_x, factors.grad_y, factors.glow_x, factors.glow_y, stray_adu,
                            var_adu, base_mean, inv_gain, top, develop, w, stride, got, tails[0], image, dys, dxs, kvs, resp,
                            threshold, got_over)
                    assert count_got == count_want and np.array_equal(tails[0][:count_got], tails[1][:count_want])
                    assert np.array_equal(got_over[:got_n], over)
                    assert np.array_equal(got, want), np.count_nonzero(got != want)
                    checked += 1
    finally:
        jit.set_enabled(None)
    assert checked == 3 * 2 * 3


def test_compiled_stray_light_maps_are_numpys():
    """The stray light's separable map (square and not) and the frame's background maps with it (kernels.stray_background;
    the background pass from the factors, kernels.stray_background_codes) are numpy's bit for bit; frames with stray light
    are compared whole in test_compiled_frames_equal_numpy_frames."""
    from starnav.sensor.optics import _separable_stray

    rng = np.random.default_rng(5)
    for h, w in ((64, 64), (48, 80)):
        parts = (rng.random(w) * 900, rng.random(h) * 700, rng.random(w) * 3e4, np.exp(-rng.random(h)))
        maps = []
        for on in (False, True):
            assert jit.set_enabled(on) is on
            try:
                maps.append(_separable_stray(*parts))
            finally:
                jit.set_enabled(None)
        assert maps[0].dtype == maps[1].dtype == np.float32 and maps[0].shape == (h, w)
        assert np.array_equal(maps[0], maps[1])
        expected = (parts[3].astype(np.float32)[:, None] * parts[2].astype(np.float32)[None, :] + parts[0].astype(np.float32)) \
            + parts[1].astype(np.float32)[:, None]
        assert np.array_equal(maps[1], expected)
    n = 5000  # this frame's background maps with stray light: the numpy passes of apply_sensor, written out here
    stray, var_adu, base = (rng.random(n) * 2e4).astype(np.float32), (rng.random(n) * 4).astype(np.float32), \
        (rng.random(n) * 300).astype(np.float32)
    inv_gain = np.float32(1 / 2.13)
    for stray_adu in (np.zeros(0, np.float32), (rng.random(n) * 0.5).astype(np.float32)):
        mean, sd = np.empty(n, np.float32), np.empty(n, np.float32)
        assert jit.set_enabled(True)
        try:
            kernels.kernel("stray_background")(stray, stray_adu, inv_gain, var_adu, base, mean, sd)
        finally:
            jit.set_enabled(None)
        in_adu = stray * (stray_adu if stray_adu.size else inv_gain)
        assert np.array_equal(mean, in_adu + base) and np.array_equal(sd, np.sqrt(in_adu * inv_gain + var_adu))
    h, w = 50, 100  # the background pass with the stray light from its factors: the same map, the codes of the same maps
    factors = SeparableStray.of(rng.random(w) * 900, rng.random(h) * 700, rng.random(w) * 3e4, np.exp(-rng.random(h)))
    var_adu, base = (rng.random(h * w) * 4).astype(np.float32), (rng.random(h * w) * 300).astype(np.float32)
    raw = rng.integers(0, 65536, h * w).astype(np.uint16)
    develop = (np.arange(65536) // 300 % 256).astype(np.uint8)
    table = clamped_normal_table()
    for stray_adu in (np.zeros(0, np.float32), (rng.random(h * w) * 0.5).astype(np.float32)):
        assert jit.set_enabled(True)
        try:
            light = np.empty(h * w, np.float32)
            got = np.zeros((h, w + 1), np.uint8)
            tail = np.empty(TAIL_SLOTS, np.int64)
            count = kernels.kernel("stray_background_codes")(raw, table, factors.grad_x, factors.grad_y, factors.glow_x,
                                                             factors.glow_y, stray_adu, inv_gain, var_adu, base, False, 65535,
                                                             develop, w + 1, got.reshape(-1), tail, light, NO_LIT, NO_LAM)
            mean, sd = np.empty(h * w, np.float32), np.empty(h * w, np.float32)
            kernels.kernel("stray_background")(factors.dense().reshape(-1), stray_adu, inv_gain, var_adu, base, mean, sd)
            want = np.zeros((h, w + 1), np.uint8)
            tail0 = np.empty(TAIL_SLOTS, np.int64)
            count0 = kernels.kernel("background_codes")(raw, table, mean, sd, False, 65535, develop, w, w + 1, want.reshape(-1), tail0,
                                                        NO_LIT, NO_LAM, inv_gain)
        finally:
            jit.set_enabled(None)
        assert np.array_equal(light, factors.dense().reshape(-1)) and np.array_equal(factors.at(np.arange(h * w)), light)
        kept = min(count, TAIL_SLOTS)
        assert np.array_equal(got, want) and count == count0 and np.array_equal(tail[:kept], tail0[:kept])
        adu = np.clip(sd * table[raw] + mean, 0, 65535).astype(np.int64)  # numpy's arithmetic, written out
        assert np.array_equal(got[:, 1:].reshape(-1), develop[adu]) and count == np.count_nonzero((raw == 0) | (raw == 65535))


def test_stray_light_bound_is_above_its_map_and_close():
    """SeparableStray.bound(): never below the float32 map's maximum (gradients of either sign, near-cancelling terms), at
    most the factors' maxima combined and a 1e-5 margin; for the sensor's stray light within 1e-5 of the map's maximum."""
    from starnav.sensor.optics import stray_factors

    rng = np.random.default_rng(8)
    for trial in range(200):
        h, w = rng.integers(2, 60, 2)
        scale = 10.0 ** rng.uniform(-3, 5)
        glow_x, glow_y = rng.random(w) * scale, np.exp(-3 * rng.random(h))
        grad_x = (rng.random(w) - 0.5) * scale * (1.0 if trial % 2 else 1.0001)
        grad_y = -glow_y * glow_x.max() * (trial % 3 == 0) + rng.random(h) * scale  # some rows cancel the glow
        f = SeparableStray.of(grad_x, grad_y, glow_x, glow_y)
        top, bound = float(f.dense().max()), f.bound()
        maxima = float(f.glow_y.max()) * float(f.glow_x.max()) + float(f.grad_x.max()) + float(f.grad_y.max())
        magnitude = float(f.glow_y.max()) * float(f.glow_x.max()) + float(np.abs(f.grad_x).max()) + float(np.abs(f.grad_y).max())
        assert top <= bound <= maxima + 1e-5 * magnitude
    sensor = BUILTIN["cheap"]
    for direction in ((1.0, 0.0), (-0.6, 0.8), (0.0, -1.0)):
        f = stray_factors(sensor, 128, direction, 35.0, 60.0)
        assert float(f.dense().max()) <= f.bound() <= float(f.dense().max()) * (1 + 1e-5)


def test_generated_datasets_are_the_same_with_and_without_the_kernels(tmp_path):
    """starnav gen --sensor startracker: every PNG decodes to the same pixels with STARNAV_JIT on and off."""
    from starnav.generate import run

    images = {}
    for on in (False, True):
        assert jit.set_enabled(on) is on
        try:
            out = tmp_path / str(on)
            run(resolve({"n": 3, "out": str(out), "resolution": 256, "quiet": True, "sensor": "startracker"}), log=lambda *_: None)
            images[on] = {p.name: pngio.read_png(p) for p in sorted((out / "images").glob("*.png"))}
        finally:
            jit.set_enabled(None)
    assert len(images[True]) == 6 and images[True].keys() == images[False].keys()
    for name in images[True]:
        assert np.array_equal(images[True][name], images[False][name]), name


def test_jit_environment_variable_turns_the_kernels_off():
    """STARNAV_JIT=0 runs numpy's passes; unset, the kernels run (numba is installed)."""
    code = "from starnav import jit; print(jit.enabled())"
    root = Path(__file__).resolve().parents[1]
    for value, expected in (("0", "False"), (None, "True")):
        env = {k: v for k, v in os.environ.items() if k != jit.JIT_ENV}
        if value is not None:
            env[jit.JIT_ENV] = value
        result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=root, check=True)
        assert result.stdout.strip() == expected


# ---------------------------------------------------------------- Huffman-only deflate

def _samples() -> list[tuple[str, np.ndarray]]:
    rng = np.random.default_rng(3)
    noisy = np.clip(np.rint(40 + 3 * rng.standard_normal(512 * 513)), 0, 255).astype(np.uint8)
    noisy[::513] = 0  # the filter bytes of 512 rows
    return [
        ("empty", np.zeros(0, np.uint8)),
        ("one byte", np.array([7], np.uint8)),
        ("two bytes", np.array([255, 0], np.uint8)),
        ("one value", np.full(1001, 200, np.uint8)),
        ("every value, odd length", rng.integers(0, 256, 99_999).astype(np.uint8)),
        ("skewed (codes of 15 bits)", np.minimum(rng.geometric(0.35, 300_000), 255).astype(np.uint8)),
        ("zipf", (rng.zipf(1.3, 40_001) % 256).astype(np.uint8)),
        ("noisy frame", noisy),
    ]


@pytest.mark.parametrize("name,data", _samples(), ids=[n for n, _ in _samples()])
def test_huffman_stream_decodes_to_the_data(name, data):
    """zlib inflates the stream to the data, whose adler32 closes it."""
    assert jit.set_enabled(True)
    stream = deflate.huffman_zlib(data.tobytes())
    assert zlib.decompress(stream) == data.tobytes()
    assert stream[:2] == b"\x78\x01" and int.from_bytes(stream[-4:], "big") == zlib.adler32(data.tobytes())


def test_pngs_of_noisy_frames_use_the_compiled_encoder_on_isal():
    """On the isal backend the huffman strategy is deflate.huffman_zlib; Pillow and our reader decode the PNG."""
    from PIL import Image

    assert jit.set_enabled(True)
    rng = np.random.default_rng(8)
    img = np.clip(np.rint(30 + 2 * rng.standard_normal((300, 301))), 0, 255).astype(np.uint8)
    scan = np.concatenate([np.zeros((300, 1), np.uint8), img], axis=1)
    assert pngio.set_deflate("isal") == "isal"
    try:
        assert pngio.deflate(scan.tobytes(), 1, "huffman") == deflate.huffman_zlib(scan.tobytes())
        blob = pngio.png_from_scanlines(scan, 301, 8, colour_type=0, strategy="huffman")
    finally:
        pngio.set_deflate("auto")
    assert np.array_equal(pngio.decode_png(blob).reshape(300, 301), img)
    assert np.array_equal(np.asarray(Image.open(io.BytesIO(blob))), img)


def _huffman_cost(freq: list[int]) -> int:
    """The optimal (unlimited) Huffman code's total bits for counts ``freq`` (heapq: independent of the kernel)."""
    heap = [f for f in freq if f > 0]
    heapq.heapify(heap)
    cost = 0
    while len(heap) > 1:
        a, b = heapq.heappop(heap), heapq.heappop(heap)
        cost += a + b
        heapq.heappush(heap, a + b)
    return cost


@pytest.mark.parametrize("seed", range(12))
def test_code_lengths_are_complete_limited_and_optimal(seed):
    """Kraft sum exactly 1, no length over the limit, and where the limit binds nothing, the optimal Huffman cost."""
    assert jit.set_enabled(True)
    rng = np.random.default_rng(seed)
    size = int(rng.integers(2, 287))
    if seed % 3 == 0:
        freq = (2.0 ** rng.integers(0, 40, size)).astype(np.int64)  # depths far beyond 15: the limit binds
    else:
        freq = rng.integers(0, 5000, size).astype(np.int64)
        freq[rng.integers(0, size, 2)] += 1  # at least one symbol present
    for max_len in (7, 15):
        if np.count_nonzero(freq) > 2 ** max_len:
            continue
        lengths = deflate.kernel("code_lengths")(freq, max_len)
        used = lengths[lengths > 0]
        assert used.size >= 2 and used.max() <= max_len
        assert sum(Fraction(1, 2 ** int(n)) for n in used) == 1  # complete: zlib inflates it
        assert np.all(lengths[freq > 0] > 0)
        cost = int((lengths.astype(np.int64) * freq).sum())
        assert cost >= _huffman_cost(freq.tolist())
        depth_free = max_len >= 15 and seed % 3 != 0
        if depth_free:
            assert cost == _huffman_cost(freq.tolist())


def test_huffman_frames_are_as_small_as_zlibs_huffman_only():
    """On a star-tracker frame the sampled counts cost at most 1% over zlib's Z_HUFFMAN_ONLY (exact counts) and beat ISA-L's level 1."""
    assert jit.set_enabled(True)
    config = resolve({"n": 1, "resolution": 512, "sensor": "startracker"})
    renderer = ReferenceRenderer(config, load_sky(config))
    pose = sample_pose(config.seed, 0)
    lit, values = renderer.render_lit(pose, "top")
    lum = np.zeros(512 * 512, dtype=np.float32)
    at = (LUMA @ values).astype(np.float32)
    lum[lit] = at
    sensor = BUILTIN["startracker"]
    codes = sensor_frame(lum.reshape(512, 512), config, sensor, pose, "top", renderer.sky, (lit, at), develop_table(sensor, config))
    scan = np.concatenate([np.zeros((512, 1), np.uint8), codes], axis=1).tobytes()
    packer = zlib.compressobj(1, zlib.DEFLATED, 15, 9, zlib.Z_HUFFMAN_ONLY)
    reference = len(packer.compress(scan) + packer.flush())
    ours = len(deflate.huffman_zlib(scan))
    assert ours <= 1.01 * reference, (ours, reference)
    try:
        from isal import isal_zlib
    except ImportError:
        return
    assert ours < len(isal_zlib.compress(scan, 1))


def test_frame_generators_are_distinct_deterministic_and_uniform():
    """frame_rng: PCG64 seeded by key_words(stream, seed, index, camera); 4,000 frames' first draws are distinct and uniform."""
    from starnav.sensor.rng import SENSOR_STREAM, camera_code, frame_rng, key_words

    assert frame_rng(3, 7, "top").random(5).tolist() == frame_rng(3, 7, "top").random(5).tolist()
    words = key_words(SENSOR_STREAM, 3, 7, camera_code("top"))
    assert len(words) == 4 and len(set(words)) == 4 and all(0 <= w < 2 ** 64 for w in words)
    first = np.array([frame_rng(seed, index, camera).random() for seed in (0, 1) for index in range(1000)
                      for camera in ("top", "bottom")])
    assert np.unique(first).size == first.size
    assert abs(first.mean() - 0.5) < 4 * np.sqrt(1 / 12 / first.size)
    counts = np.histogram(first, bins=20, range=(0, 1))[0]
    expected = first.size / 20
    assert float(((counts - expected) ** 2 / expected).sum()) < 43.8  # chi^2, 19 dof, p = 0.001


def test_kernels_compile_without_a_writable_cache():
    """Where numba can cache nowhere (it raises at decoration), the kernels compile uncached and still run."""
    code = """
import numba, zlib
real = numba.njit
def refusing(*a, **k):
    if k.get("cache"):
        raise RuntimeError("cannot cache function: no locator available")
    return real(*a, **k)
numba.njit = refusing
from starnav import jit
from starnav.io import deflate
assert jit.enabled()
assert zlib.decompress(deflate.huffman_zlib(b"stars " * 99)) == b"stars " * 99
print("ok")
"""
    root = Path(__file__).resolve().parents[1]
    env = {k: v for k, v in os.environ.items() if k != jit.JIT_ENV}
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=root, timeout=300)
    assert result.returncode == 0 and result.stdout.strip() == "ok", result.stderr[-2000:]


def test_warm_compiles_every_kernel():
    """warm() (the Dockerfile's build step) runs every kernel once with the sensor model's types: none is left out
    (a fresh process, so only warm() has called them)."""
    code = """
from starnav.io import deflate
from starnav.sensor import kernels, kernels_exact
from starnav.sensor.warm import warm
assert warm() is True
kernel_sets = (kernels.kernel, kernels_exact.kernel, deflate.kernel)
print(",".join(name for ks in kernel_sets for name in ks.kernels if not ks(name).signatures) or "all")
"""
    root = Path(__file__).resolve().parents[1]
    env = {k: v for k, v in os.environ.items() if k != jit.JIT_ENV}
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=root, timeout=300)
    assert result.returncode == 0 and result.stdout.strip() == "all", (result.stdout, result.stderr[-2000:])


@pytest.mark.parametrize("args,named", [(["--kernels", "maybe"], "--kernels"), (["--deflate", "nope"], "--deflate"),
                                        (["--strategies", "lz77"], "--strategies")])
def test_bench_sensor_refuses_a_bad_option_in_one_line(args, named):
    """bench/bench_sensor.py: an impossible --kernels, --deflate or --strategies is a usage error naming it (exit 2), no traceback."""
    root = Path(__file__).resolve().parents[1]
    result = subprocess.run([sys.executable, str(root / "bench" / "bench_sensor.py"), "--n", "1", *args], capture_output=True,
                            text=True, cwd=root, timeout=300)
    assert result.returncode == 2
    assert "Traceback" not in result.stderr and named in result.stderr.strip().splitlines()[-1]
