"""The frame's fixed maps and its background: the plan of a sensor and camera, and the background's codes from the normal draw.

Dark current (DSNU, hot pixels), dead pixels, gain, bias and column offsets make maps of
one sensor and camera (:func:`_background_plan`, cached), the scene's response (electrons
per unit through the vignetting and the PRNU) more maps (:func:`_response`, cached in the
plan); a frame's background pixel is then mean + sd x its normal value, truncated
(:func:`_background_adu`), developed into 8-bit codes straight from its normal bin where the
camera allows (:func:`_code_steps`), or coded with the normal bins' draw in one compiled
pass (:func:`_compiled_background`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from starnav.sensor import kernels
from starnav.sensor.detector import dead_mask
from starnav.sensor.model import Sensor
from starnav.sensor.optics import SeparableStray, vignetting_for, vignetting_map
from starnav.sensor.rng import NORMAL_BINS, NORMAL_TABLE_MIN, clamped_normal_table, normal_bins, normal_body_max, normal_table
from starnav.sensor.scratch import _buffer

_PLANS: dict[tuple, dict[str, Any]] = {}


def _background_plan(sensor: Sensor, patterns: dict[str, np.ndarray] | None, h: int, w: int) -> dict[str, Any]:
    """The frame-independent part of :func:`starnav.sensor.pipeline.apply_sensor` of one sensor and camera (cached): maps in e- and in ADU.

    ``bg``: the dark signal (DSNU, hot pixels; 0 at dead pixels), flat; ``mean``: the ADU of
    a pixel with no scene light before read noise, plus 0.5 (rounding by truncation);
    ``sd``: its noise in ADU (dark shot noise and read noise); ``safe``: no such pixel can
    leave 0..adc_max within the normal table's inner bins.
    """
    key = (sensor, None if patterns is None else id(patterns), h, w)
    plan = _PLANS.get(key)
    if plan is not None and plan["patterns"] is patterns:
        return plan
    gain_map = None
    if sensor.prnu > 0 and patterns is not None:
        gain_map = np.maximum(1.0 + np.float32(sensor.prnu) * patterns["prnu"], 0.0).ravel()
    dark = np.float32(sensor.dark_e_s * sensor.exposure_s)
    if patterns is not None and sensor.dsnu > 0:
        bg = np.maximum(dark * (1.0 + np.float32(sensor.dsnu) * patterns["dsnu"]), 0.0).ravel()
    else:
        bg = np.full(h * w, dark, dtype=np.float32)
    if patterns is not None and sensor.hot_fraction > 0:
        bg[np.flatnonzero(patterns["hot"] < sensor.hot_fraction)] += np.float32(sensor.hot_dark_e_s * sensor.exposure_s)
    bg_max = float(bg.max()) if bg.size else 0.0
    mask = dead_mask(sensor, patterns, h, w)
    dead = None if mask is None else np.flatnonzero(mask)
    if dead is not None:
        bg[dead] = 0.0  # a dead pixel collects nothing: read noise only
    read2 = np.float32(sensor.read_noise_e) ** 2
    inv_gain = np.float32(1.0 / sensor.gain_e_per_adu)
    offset = np.full(w, np.float32(sensor.bias_adu) + np.float32(0.5), dtype=np.float32)
    if patterns is not None and sensor.column_offset_adu > 0:
        offset += np.float32(sensor.column_offset_adu) * patterns["column"]
    mean = (bg.reshape(h, w) * inv_gain + offset[None, :]).ravel()
    sd = np.sqrt(bg + read2) * inv_gain
    zb = normal_body_max()
    safe = bool(mean.size == 0 or (float((mean - sd * zb).min()) >= 0.0 and float((mean + sd * zb).max()) < sensor.adc_max + 1.0))
    flat_dead = None if mask is None else mask.ravel()
    stray_gain = gain_map  # what stray light is multiplied by: the PRNU, 0 on dead pixels (None: 1 everywhere)
    if dead is not None:
        stray_gain = np.ones(h * w, dtype=np.float32) if gain_map is None else gain_map.copy()
        stray_gain[dead] = 0.0
    plan = {"patterns": patterns, "gain_map": gain_map, "gain_max": 1.0 if gain_map is None else float(gain_map.max()),
            "bg": bg, "bg_max": bg_max, "dead": dead, "dead_mask": flat_dead,
            "stray_gain": stray_gain, "stray_adu": None if stray_gain is None else stray_gain * inv_gain,
            "var_adu": sd * sd, "var_adu_max": float((sd * sd).max()) if sd.size else 0.0,
            "mean_min": float(mean.min()) if mean.size else 0.0, "mean_max": float(mean.max()) if mean.size else 0.0,
            "read2": read2, "inv_gain": inv_gain, "offset": offset, "offset_map": np.tile(offset, h), "mean": mean, "sd": sd,
            "safe": safe, "noisy": bool(sd.max() > 0)}
    if len(_PLANS) > 8:
        _PLANS.clear()
    _PLANS[key] = plan
    return plan


def _response(plan: dict[str, Any], sensor: Sensor, zero_point_mag: float, fov_deg: float, camera: Any, h: int,
              w: int) -> np.ndarray:
    """Per-pixel maps (H x W, 4) float32, cached in the plan: electrons per unit of signal, background ADU mean and variance, stray gain.

    Column 0: electrons per unit x vignetting x PRNU (0 on dead pixels: no photo-response);
    columns 1 and 2: the plan's ``mean`` and ``var_adu``; column 3 its ``stray_adu`` (ADU per
    e- of stray light: PRNU over gain, 0 on dead pixels) or 0.  Side by side, one gather of
    a pixel's 16 bytes brings all four (:func:`starnav.sensor.pipeline.apply_sensor`'s scene pixels).
    """
    key = (float(zero_point_mag), float(fov_deg), None if camera is None else id(camera))
    cache = plan.setdefault("response", {})
    hit = cache.get(key)
    if hit is not None and hit[0] is camera:
        return hit[1]
    packed = np.zeros((h * w, 4), dtype=np.float32)
    resp = packed[:, 0]
    resp[:] = np.float32(sensor.electrons_per_unit(zero_point_mag))
    vig = vignetting_map(sensor, w, fov_deg) if camera is None else vignetting_for(sensor, camera)
    if vig is not None:
        resp *= vig.ravel()
    if plan["gain_map"] is not None:
        resp *= plan["gain_map"]
    if plan["dead"] is not None:
        resp[plan["dead"]] = 0.0  # a dead pixel has no photo-response
    packed[:, 1] = plan["mean"]
    packed[:, 2] = plan["var_adu"]
    if plan["stray_adu"] is not None:
        packed[:, 3] = plan["stray_adu"]
    if len(cache) > 8:
        cache.clear()
    cache[key] = (camera, packed)
    return packed


def _response_map(packed: np.ndarray) -> np.ndarray:
    """Column 0 of :func:`_response`'s maps (electrons per unit at each pixel), contiguous (cached with them)."""
    cache = _RESPONSE_MAPS.get(id(packed))
    if cache is None or cache[0] is not packed:
        if len(_RESPONSE_MAPS) > 8:
            _RESPONSE_MAPS.clear()
        cache = _RESPONSE_MAPS[id(packed)] = (packed, np.ascontiguousarray(packed[:, 0]))
    return cache[1]


_RESPONSE_MAPS: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _gather_rows(packed: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """``packed[idx]`` for an (N, 4) float32 array, by one gather of 16-byte items (numpy's row gather is far slower)."""
    return packed.view(np.complex128).reshape(-1).take(idx).view(np.float32).reshape(-1, 4)


CODE_STEPS_MAX = 8
"""A camera whose background can step over more output codes than this within the normal table's inner bins is developed after the frame."""


def _background_adu(z: np.ndarray, sd: np.ndarray, mean: np.ndarray, safe: bool, adc_max: int) -> np.ndarray:
    """uint16 ADU of background pixels: mean + sd x z, truncated (``mean`` holds the + 0.5 of rounding); clipped unless ``safe``.

    The one copy of the dense pass's arithmetic, which :func:`_code_steps` bisects against
    (the developed frames are bit for bit the ADU's only if both run these very operations).
    ``z`` is overwritten.
    """
    np.multiply(z, sd, out=z)
    if safe:  # no pixel can leave 0..adc_max: truncated as by astype, in the same pass
        adu = np.empty(z.size, dtype=np.uint16)
        np.add(z, mean, out=adu, casting="unsafe")
        return adu
    z += mean
    np.maximum(z, 0.0, out=z)
    np.minimum(z, np.float32(adc_max), out=z)
    return z.astype(np.uint16)


def _background_codes(plan: dict[str, Any], sensor: Sensor, develop: np.ndarray, z: np.ndarray,
                      idx: np.ndarray | None = None) -> np.ndarray:
    """The output codes of background pixels (all, or flat indices ``idx``) for normal values ``z``, as the dense pass computes them.

    The same float32 operations as :func:`starnav.sensor.pipeline.apply_sensor`'s dense pass with no stray light
    (mean + sd x z, truncated; clipped where the plan is not ``safe``), then
    ``develop``'s code of the ADU.  ``z`` is overwritten.
    """
    sd, mean = (plan["sd"], plan["mean"]) if idx is None else (plan["sd"][idx], plan["mean"][idx])
    return develop.take(_background_adu(z, sd, mean, plan["safe"], sensor.adc_max), mode="wrap")


def _code_steps(plan: dict[str, Any], sensor: Sensor, develop: np.ndarray) -> tuple[np.ndarray, list[np.ndarray], np.ndarray] | None:
    """Each background pixel's output code as a step function of its normal bin (cached in the plan), or None.

    The dense pass maps a pixel's bin k (1 .. NORMAL_BINS - 2; the two outer bins are
    drawn exactly and computed with the exact pixels) through mean + sd x table[k],
    truncation and the development table ``develop``: a non-decreasing function of k,
    since the table is increasing.  So it is ``base + sum_j (k >= step_j)``, with
    ``base`` the code at k = 1 and ``step_j`` the first bin that reaches ``base + j``
    (NORMAL_BINS - 1 where it never does), found by bisection against that very
    arithmetic: the frame's background codes come out bit for bit as developing its ADU,
    from one comparison per step instead of three passes and two table look-ups.
    Returns (base, steps, wide): ``wide``, the pixels that span more than CODE_STEPS_MAX
    codes (hot pixels near a steep part of the curve), which each frame computes by the
    dense pass's arithmetic instead.  Built on a plan's second request (a randomised
    sensor, whose plan is new every sample, never pays the bisection); None before that,
    for small frames, and where more than 1/64 of the pixels are wide.
    """
    cache = plan.setdefault("code_steps", {})
    key = id(develop)
    if key in cache and cache[key][0] is develop:
        return cache[key][1]
    n = plan["mean"].size
    plan["code_requests"] = plan.get("code_requests", 0) + 1
    if n < NORMAL_TABLE_MIN or plan["code_requests"] < 2:
        return None
    table = normal_table()

    def code_at(bins: np.ndarray) -> np.ndarray:
        return _background_codes(plan, sensor, develop, table.take(bins))

    first = np.ones(n, dtype=np.uint16)
    base = code_at(first)
    span = code_at(np.full(n, NORMAL_BINS - 2, dtype=np.uint16)).astype(np.int32) - base
    wide = np.flatnonzero(span > CODE_STEPS_MAX)
    result = None
    if wide.size <= n // 64:
        steps = []
        for j in range(1, min(int(span.max(initial=0)), CODE_STEPS_MAX) + 1):
            target = base.astype(np.int32) + j
            lo = first.astype(np.int32)  # below the step (the code at lo < target)
            hi = np.full(n, NORMAL_BINS - 1, dtype=np.int32)  # at or past it (NORMAL_BINS - 1: never within the inner bins)
            while int((hi - lo).max()) > 1:
                mid = (lo + hi) >> 1
                reached = code_at(mid.astype(np.uint16)) >= target
                hi = np.where(reached, mid, hi)
                lo = np.where(reached, lo, mid)
            steps.append(hi.astype(np.uint16))
        result = (base, steps, wide)
    cache[key] = (develop, result)
    return result


def _developed_background(steps: tuple[np.ndarray, list[np.ndarray], np.ndarray], raw: np.ndarray) -> np.ndarray:
    """(n,) uint8: the background codes of a frame whose normal bins are ``raw``, from :func:`_code_steps` (wide pixels not yet set)."""
    base, thresholds, _ = steps
    out = base.copy()
    reached = np.empty(raw.size, dtype=bool)
    for step in thresholds:
        np.greater_equal(raw, step, out=reached)
        out += reached.view(np.uint8)
    return out


_NO_STRAY = np.zeros(0, dtype=np.float32)
"""An empty float32 array: what the compiled kernels read as no map (no stray light, no lit pixels' electrons)."""
_NO_LIT = np.zeros(0, dtype=np.int64)
"""An empty int64 array: no pixels."""
_IDENTITY_ADU = np.arange(65536, dtype=np.uint16)
TAIL_SLOTS = 256
"""Outer-bin pixels the compiled background pass lists itself (8 expected at 512 x 512); more are found again by numpy."""


def compiled_table(develop: np.ndarray | None) -> np.ndarray:
    """The table the compiled kernels map ADU through: the 8-bit development table, or the identity (ADU out)."""
    return _IDENTITY_ADU if develop is None else develop


def _compiled_background(rng: np.random.Generator, h: int, w: int, mean: np.ndarray | None, sd: np.ndarray | None, safe: bool,
                         adc_max: int, develop: np.ndarray | None,
                         stray: tuple[SeparableStray, np.ndarray, np.ndarray, np.float32, np.ndarray, np.ndarray,
                                      np.ndarray] | None = None,
                         lit: tuple[np.ndarray, np.ndarray, np.float32] | None = None,
                         psf: "tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.float32, np.float32] | None" = None
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(bins, frame, outer-bin pixels, PSF pixels over the threshold): :func:`starnav.sensor.rng.normal_bins`' draw and every
    pixel's background code (or ADU) by the compiled kernel.

    The frame holds, at each pixel, what the dense pass (:func:`_background_adu`, then
    ``develop``) gives for its bin; the outer-bin pixels (``tail``, sorted) are left for the
    exact pass.  With ``develop``: uint8 codes laid out as PNG scanlines (H, 1 + W), each
    row after its filter byte 0 (what :func:`starnav.sensor.render.png_from_codes` writes
    as it is); else uint16 ADU (H, W).  ``stray``: (its factors, ADU per e- of stray light
    (empty: 1 / gain), 1 / gain, the plan's ``var_adu`` and ``mean``, the flat map to fill)
    instead of ``mean`` and ``sd``: the background's maps with the stray light made row by
    row in the same pass (:func:`starnav.sensor.kernels._stray_background_codes`), the map filled.
    ``lit``: (flat indices in increasing order, their scene e-, 1 / gain): the lit pixels,
    coded in the same pass after their row, as :func:`starnav.sensor.kernels._scene_codes` would
    (``mean`` and ``sd`` then the background's maps without stray light).  ``psf``: (the
    linear image, flat; the optics PSF's dys, dxs, weights; the electrons per unit; the
    threshold; 1 / gain): the scene convolved and coded in the same pass
    (:func:`starnav.sensor.kernels._psf_background_codes`), its pixels above the threshold returned
    (else none).
    """
    n = h * w
    raw = normal_bins(rng, n)
    table_out = compiled_table(develop)
    stride = w + 1 if develop is not None else w
    frame = np.empty((h, stride), dtype=table_out.dtype)
    if develop is not None:
        frame[:, 0] = 0  # filter type None
    slots = np.empty(TAIL_SLOTS, dtype=np.int64)
    q, lam = (_NO_LIT, _NO_STRAY) if lit is None else lit[:2]
    over = _NO_LIT
    if psf is not None:
        image, dys, dxs, kvs, resp, threshold, lit_gain = psf
        over = _buffer("psf_over", n, np.int64)
        if stray is None:
            count, n_over = kernels.kernel("psf_background_codes")(
                raw, clamped_normal_table(), mean, sd, _NO_STRAY, _NO_STRAY, _NO_STRAY, _NO_STRAY, _NO_STRAY, _NO_STRAY, _NO_STRAY,
                np.float32(lit_gain), int(adc_max), table_out, w, stride, frame.reshape(-1), slots, image, dys, dxs, kvs, resp,
                np.float32(threshold), over)
        else:
            factors, stray_adu, inv_gain, var_adu, base_mean, _ = stray
            count, n_over = kernels.kernel("psf_background_codes")(
                raw, clamped_normal_table(), _NO_STRAY, _NO_STRAY, factors.grad_x, factors.grad_y, factors.glow_x, factors.glow_y,
                stray_adu, var_adu, base_mean, inv_gain, int(adc_max), table_out, w, stride, frame.reshape(-1), slots, image, dys,
                dxs, kvs, resp, np.float32(threshold), over)
        over = over[:n_over]
    elif stray is None:
        count = kernels.kernel("background_codes")(raw, clamped_normal_table(), mean, sd, bool(safe), int(adc_max), table_out,
                                                   w, stride, frame.reshape(-1), slots, q, lam,
                                                   np.float32(1.0) if lit is None else lit[2])
    else:
        factors, stray_adu, inv_gain, var_adu, base_mean, light = stray
        count = kernels.kernel("stray_background_codes")(
            raw, clamped_normal_table(), factors.grad_x, factors.grad_y, factors.glow_x, factors.glow_y, stray_adu, inv_gain,
            var_adu, base_mean, bool(safe), int(adc_max), table_out, stride, frame.reshape(-1), slots, light, q, lam)
    tail = slots[:count] if count <= TAIL_SLOTS else np.flatnonzero((raw + np.uint16(1)) <= np.uint16(1))
    return raw, frame, tail, over
