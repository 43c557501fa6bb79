"""Benchmark: the least a per-pixel noise model can cost in numpy, beside the ideal frame it is added to (512 px).

    python bench/bench_sensor_floor.py [--n 100] [--resolution 512] [--repeats 5]

Issue 13's cost goal allows the sensor model 20% on top of the reference renderer's time.
This measures, in one process and side by side:
- the ideal frame: ``render_lit`` and ``png_from_lit`` of the default preset's cameras, the
  work an ideal sample does per camera;
- the two passes any numpy noise model at this size must make over every pixel: 16 random
  bits a pixel from numpy's bit generators (``random_raw``: PCG64, the generator's, and the
  faster SFC64), and one table look-up from those bits to an 8-bit code;
- encoding a noisy 8-bit frame (``png_from_codes``), which replaces the ideal PNG (timed too);
- with numba installed, the compiled passes (``starnav.sensor.kernels``): the SplitMix64 bits, the
  background's codes, the Huffman-only PNG, and the star tracker's whole sensor model
  (``sensor_frame`` on the generator's lit pixels) and PNG per frame, that PNG also on the
  stdlib's zlib and on ISA-L (with their mean sizes);
- the frame's generator (``sensor.frame_rng``) beside a SeedSequence-seeded one;
- the ``cheap`` sensor's whole frame as the generator makes it (the render without its missing
  stars, the model, the PNG), its background pass with the optics PSF convolved in it
  (``kernels.psf_background_codes``, the generator's path for it), and its optics PSF on the lit
  pixels alone, compiled (``sensor.convolve_lit``, on the lit pixels' list) and numpy's
  (``sensor.convolve_sparse``, on the dense image);
- the sensor frames' rendering: their one luminance plane (``render_lit(luminance=True)``,
  as the generator hands it to the sensor model) beside the ideal frames' RGB planes, and
  the whole star-tracker frame (that render, the model, its PNG) against the ideal frame.

Every row is timed in every repeat, in turn (a slow spell of a shared machine hits them all).

It prints each as ms per frame and as a share of the ideal frame. The best of the repeats
is shown, with the command, the machine and the load average.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from starnav.machine import describe_machine  # noqa: E402
from starnav.options import resolve  # noqa: E402


def best_ms(fn, n: int, repeats: int) -> float:
    """Best over ``repeats`` of the mean ms per call over ``n`` calls."""
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        for i in range(n):
            fn(i)
        best = min(best, (time.perf_counter() - t) / n * 1e3)
    return best


def _sparse(renderer, pose, camera, leave_out=None):
    """The camera's linear luminance as the generator hands it to the sensor model (its lit pixels; ``leave_out``: missing stars)."""
    from starnav.sensor.render import _luminance_and_support

    return _luminance_and_support(renderer, pose, camera, renderer.config, sparse=True, leave_out=leave_out)[0]


def _zlib_png(codes: np.ndarray) -> bytes:
    """png_from_codes on the stdlib's zlib (Z_HUFFMAN_ONLY), whatever backend is installed."""
    from starnav.io import png as pngio
    from starnav.sensor.render import png_from_codes

    previous = pngio.DEFLATE
    pngio.set_deflate("zlib")
    try:
        return png_from_codes(codes)
    finally:
        pngio.set_deflate(previous)


def _isal_png(codes: np.ndarray) -> bytes:
    """png_from_codes on ISA-L's own deflate (level 1), as without numba: the compiled Huffman encoder off."""
    from starnav import jit
    from starnav.sensor.render import png_from_codes

    jit.set_enabled(False)
    try:
        return png_from_codes(codes)
    finally:
        jit.set_enabled(True)


def main(argv: list[str] | None = None) -> int:
    """Print the table."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=100)
    p.add_argument("--resolution", type=int, default=512)
    p.add_argument("--repeats", type=int, default=5)
    a = p.parse_args(argv)
    from starnav import jit
    from starnav.io import png as pngio
    from starnav.probe.poses import pose_of
    from starnav.render.reference import ReferenceRenderer
    from starnav.sensor import kernels
    from starnav.sensor.model import BUILTIN
    from starnav.sensor.optics import psf_kernel, stray_factors
    from starnav.sensor.render import develop_table, missing_stars, png_from_codes, sensor_frame
    from starnav.sensor.rng import SENSOR_STREAM, clamped_normal_table, frame_rng
    from starnav.sensor.sparse import convolve_lit, convolve_sparse, tap_arrays
    from starnav.sky.stars import load_sky

    load_before = os.getloadavg()
    config = resolve({"n": a.n, "resolution": a.resolution, "out": "unused"})
    renderer = ReferenceRenderer(config, load_sky(config))
    cameras = list(renderer.cameras)
    poses = [pose_of(config, i) for i in range(a.n)]
    pixels = a.resolution * a.resolution

    def ideal(i: int) -> None:
        cam = cameras[i % len(cameras)]
        lit, values = renderer.render_lit(poses[i], cam)
        renderer.png_from_lit(lit, values, cam)

    lits = [renderer.render_lit(poses[i], cameras[i % len(cameras)]) for i in range(a.n)]

    def ideal_png(i: int) -> None:
        renderer.png_from_lit(lits[i][0], lits[i][1], cameras[i % len(cameras)])

    pcg = np.random.Generator(np.random.PCG64(1)).bit_generator
    sfc = np.random.SFC64(1)
    words = (pixels + 3) // 4
    table = np.random.default_rng(2).integers(0, 256, 65536).astype(np.uint8)
    raw = pcg.random_raw(words).view("<u2")[:pixels]
    codes = table.take(raw).reshape(a.resolution, a.resolution)
    sensor = BUILTIN["startracker"]
    st_config = resolve({"n": a.n, "resolution": a.resolution, "out": "unused", "sensor": "startracker"})
    develop = develop_table(sensor, st_config)
    sparse = [_sparse(renderer, poses[i], cameras[i % len(cameras)]) for i in range(a.n)]
    frames = [None] * a.n

    def sensor_model(i: int) -> None:
        frames[i] = sensor_frame(sparse[i], st_config, sensor, poses[i], cameras[i % len(cameras)], renderer.sky, None, develop)

    def sensor_png(i: int) -> None:
        png_from_codes(frames[i])

    compiled = jit.set_enabled(True)
    rows = {
        "ideal frame (render_lit + png_from_lit)": ideal,
        "  of which the ideal PNG (png_from_lit)": ideal_png,
        "  of which the ideal render (render_lit, RGB)": lambda i: renderer.render_lit(poses[i], cameras[i % len(cameras)]),
        "sensor frames' render (render_lit, luminance)": lambda i: _sparse(renderer, poses[i], cameras[i % len(cameras)]),
        "16 random bits a pixel, PCG64 random_raw": lambda i: pcg.random_raw(words),
        "16 random bits a pixel, SFC64 random_raw": lambda i: sfc.random_raw(words),
        "one uint16 -> uint8 table look-up pass": lambda i: table.take(raw, mode="wrap"),
        "noisy 8-bit frame to PNG, zlib Huffman only": lambda i: _zlib_png(codes),
    }
    if compiled:
        mean = np.full(pixels, 64.5, dtype=np.float32)
        sd = np.full(pixels, 1.6, dtype=np.float32)
        bins = np.empty(words, dtype=np.uint64)
        out = np.empty(pixels, dtype=np.uint8)
        slots = np.empty(256, dtype=np.int64)
        clamped = clamped_normal_table()
        no_lit, no_lam = np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.float32)  # the background alone
        rows.update({
            "16 random bits a pixel, SplitMix64 (compiled)": lambda i: kernels.kernel("splitmix_words")(np.uint64(i), bins),
            "background codes, one compiled pass": lambda i: kernels.kernel("background_codes")(
                raw, clamped, mean, sd, True, 4095, develop, a.resolution, a.resolution, out, slots, no_lit, no_lam, np.float32(0.5)),
            "noisy 8-bit frame to PNG, compiled Huffman": lambda i: png_from_codes(codes),
            "star tracker: sensor model (sensor_frame, compiled)": sensor_model,
            "star tracker: its PNG (png_from_codes, compiled)": sensor_png,
            "star tracker: its PNG on the stdlib's zlib (Huffman only)": lambda i: _zlib_png(frames[i]),
        })
        if pngio.DEFLATE == "isal":
            rows["star tracker: its PNG on ISA-L, level 1 (no numba)"] = lambda i: _isal_png(frames[i])
        cheap = BUILTIN["cheap"]
        cheap_config = resolve({"n": a.n, "resolution": a.resolution, "out": "unused", "sensor": "cheap"})
        cheap_develop = develop_table(cheap, cheap_config)
        missing = missing_stars(renderer.sky, cheap_config.seed, cheap.missing_star_fraction)
        cheap_lit = [_sparse(renderer, poses[i], cameras[i % len(cameras)], missing) for i in range(a.n)]
        cheap_frames = [None] * a.n

        def cheap_model(i: int) -> None:  # as the generator: the missing stars left out of the render, the glints added
            cheap_frames[i] = sensor_frame(cheap_lit[i], cheap_config, cheap, poses[i], cameras[i % len(cameras)], None, None,
                                           cheap_develop)

        defocus = psf_kernel(cheap)
        dense = [sparse[i].dense() for i in range(a.n)]
        dense_flat = [np.ascontiguousarray(d, dtype=np.float32).reshape(-1) for d in dense]
        taps = tap_arrays(defocus)
        electrons = np.full(pixels, 9500.0, dtype=np.float32)  # about cheap's e- per unit of linear light
        over = np.empty(pixels, dtype=np.int64)
        glow = stray_factors(cheap, a.resolution, (0.6, 0.8), 35.0, 60.0)  # a Sun just outside the field, toward a corner
        scanlines = np.zeros(a.resolution * (a.resolution + 1), dtype=np.uint8)
        light = np.empty(pixels, dtype=np.float32)
        lit_counts = {"star tracker": np.mean([f.index.size for f in sparse]),
                      "cheap, through its optics PSF": np.mean([convolve_lit(f, defocus)[0].size for f in sparse])}
        rows.update({
            "cheap: sensor frames' render, missing stars left out": lambda i: _sparse(renderer, poses[i], cameras[i % len(cameras)],
                                                                                      missing),
            "cheap: sensor model (sensor_frame, compiled)": cheap_model,
            "cheap: its PNG (png_from_codes, compiled)": lambda i: png_from_codes(cheap_frames[i]),
            "cheap: background codes with its stray light, one compiled pass": lambda i: kernels.kernel("stray_background_codes")(
                raw, clamped, glow.grad_x, glow.grad_y, glow.glow_x, glow.glow_y, np.zeros(0, np.float32), np.float32(0.5), mean, mean,
                True, 4095, develop, a.resolution + 1, scanlines, slots, light, no_lit, no_lam),
            "cheap: background codes with its optics PSF and stray light, one compiled pass": lambda i: kernels.kernel(
                "psf_background_codes")(raw, clamped, no_lam, no_lam, glow.grad_x, glow.grad_y, glow.glow_x, glow.glow_y,
                                        np.zeros(0, np.float32), mean, mean, np.float32(0.5), 4095, develop, a.resolution,
                                        a.resolution + 1, scanlines, slots, dense_flat[i], *taps, electrons, np.float32(8000.0),
                                        over),
            "cheap: optics PSF on the lit pixels, compiled (convolve_lit)": lambda i: convolve_lit(sparse[i], defocus),
            "cheap: optics PSF on the lit pixels, numpy (convolve_sparse)": lambda i: convolve_sparse(dense[i], defocus),
        })
    rows["the frame's generator (sensor.frame_rng)"] = lambda i: frame_rng(config.seed, i, "top")
    rows["a SeedSequence generator (np.random.default_rng)"] = lambda i: np.random.default_rng([SENSOR_STREAM, 0, i, 1])
    times = {name: float("inf") for name in rows}
    for _ in range(a.repeats):  # interleaved: every row in every repeat, so a slow spell of the machine hits all
        for name, fn in rows.items():
            times[name] = min(times[name], best_ms(fn, a.n, 1))
    ideal_ms = times["ideal frame (render_lit + png_from_lit)"]
    print(f"command: python bench/bench_sensor_floor.py --n {a.n} --resolution {a.resolution} --repeats {a.repeats}")
    print(f"machine: {describe_machine()}")
    print(f"load average (1, 5, 15 min): before {' '.join(f'{v:.2f}' for v in load_before)}, "
          f"after {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    print(f"| {a.resolution} px, per frame | ms (best of {a.repeats}) | share of the ideal frame |")
    print("| --- | --- | --- |")
    for name, ms in times.items():
        print(f"| {name} | {ms:.3f} | {100 * ms / ideal_ms:.0f}% |")
    floor = min(times["16 random bits a pixel, PCG64 random_raw"], times["16 random bits a pixel, SFC64 random_raw"]) \
        + times["one uint16 -> uint8 table look-up pass"]
    print(f"floor of a numpy noise model (fastest bits + one pass): {floor:.3f} ms = {100 * floor / ideal_ms:.0f}% "
          f"of the ideal frame; the goal allows 20% ({0.2 * ideal_ms:.3f} ms) for the whole model")
    if compiled:
        extra = (times["star tracker: sensor model (sensor_frame, compiled)"] + times["star tracker: its PNG (png_from_codes, compiled)"]
                 - times["  of which the ideal PNG (png_from_lit)"])
        print(f"star tracker, compiled: sensor model + its PNG - the ideal PNG = {extra:.3f} ms = {100 * extra / ideal_ms:.0f}% "
              "of the ideal frame (file writes not included)")
        saved = times["  of which the ideal render (render_lit, RGB)"] - times["sensor frames' render (render_lit, luminance)"]
        print(f"the sensor frames' luminance render saves {saved:.3f} ms = {100 * saved / ideal_ms:.0f}% of the ideal frame "
              f"against the RGB render: the whole star-tracker frame costs {100 * (extra - saved) / ideal_ms:+.0f}% "
              "over the ideal frame (file writes not included)")
        cheap_frame = (times["cheap: sensor frames' render, missing stars left out"] + times["cheap: sensor model (sensor_frame, compiled)"]
                       + times["cheap: its PNG (png_from_codes, compiled)"])
        print(f"cheap, compiled: its render + sensor model + PNG = {cheap_frame:.3f} ms, {100 * (cheap_frame / ideal_ms - 1):+.0f}% "
              "over the ideal frame (file writes not included)")
        sizes = {"compiled Huffman": [len(png_from_codes(f)) for f in frames],
                 "stdlib zlib, Huffman only": [len(_zlib_png(f)) for f in frames]}
        if pngio.DEFLATE == "isal":
            sizes["ISA-L level 1"] = [len(_isal_png(f)) for f in frames]
        print("lit pixels a frame, mean: " + ", ".join(f"{k} {v:,.0f}" for k, v in lit_counts.items()))
        print("star tracker PNG, mean size: " + ", ".join(f"{k} {np.mean(v) / 1000:.1f} KB" for k, v in sizes.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
