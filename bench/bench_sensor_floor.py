"""Benchmark: the least a per-pixel noise model can cost in numpy, beside the ideal frame it is added to (512 px).

    python bench/bench_sensor_floor.py [--n 100] [--resolution 512] [--repeats 5]

Issue 13's cost goal allows the sensor model 20% on top of the reference renderer's time.
This measures, in one process and side by side:
- the ideal frame: ``render_lit`` and ``png_from_lit`` of the default preset's cameras, the
  work an ideal sample does per camera;
- the two passes any numpy noise model at this size must make over every pixel: 16 random
  bits a pixel from numpy's bit generators (``random_raw``: PCG64, the generator's, and the
  faster SFC64), and one table look-up from those bits to an 8-bit code;
- encoding a noisy 8-bit frame (``png_from_codes``), which replaces the ideal PNG (timed too).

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

from starnav.config import resolve  # noqa: E402
from starnav.machine import describe_machine  # noqa: E402


def best_ms(fn, n: int, repeats: int) -> float:
    """Best over ``repeats`` of the mean ms per call over ``n`` calls."""
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        for i in range(n):
            fn(i)
        best = min(best, (time.perf_counter() - t) / n * 1e3)
    return best


def main(argv: list[str] | None = None) -> int:
    """Print the table."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=100)
    p.add_argument("--resolution", type=int, default=512)
    p.add_argument("--repeats", type=int, default=5)
    a = p.parse_args(argv)
    from starnav.poses import pose_of
    from starnav.reference import ReferenceRenderer
    from starnav.sensor_render import png_from_codes
    from starnav.sky import load_sky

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
    rows = [
        ("ideal frame (render_lit + png_from_lit)", best_ms(ideal, a.n, a.repeats)),
        ("  of which the ideal PNG (png_from_lit)", best_ms(ideal_png, a.n, a.repeats)),
        ("16 random bits a pixel, PCG64 random_raw", best_ms(lambda i: pcg.random_raw(words), a.n, a.repeats)),
        ("16 random bits a pixel, SFC64 random_raw", best_ms(lambda i: sfc.random_raw(words), a.n, a.repeats)),
        ("one uint16 -> uint8 table look-up pass", best_ms(lambda i: table.take(raw, mode="wrap"), a.n, a.repeats)),
        ("noisy 8-bit frame to PNG (png_from_codes)", best_ms(lambda i: png_from_codes(codes), a.n, a.repeats)),
    ]
    ideal_ms = rows[0][1]
    print(f"command: python bench/bench_sensor_floor.py --n {a.n} --resolution {a.resolution} --repeats {a.repeats}")
    print(f"machine: {describe_machine()}")
    print(f"load average (1, 5, 15 min): before {' '.join(f'{v:.2f}' for v in load_before)}, "
          f"after {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    print(f"| {a.resolution} px, per frame | ms (best of {a.repeats}) | share of the ideal frame |")
    print("| --- | --- | --- |")
    for name, ms in rows:
        print(f"| {name} | {ms:.3f} | {100 * ms / ideal_ms:.0f}% |")
    floor = min(rows[2][1], rows[3][1]) + rows[4][1]
    print(f"floor of a numpy noise model (fastest bits + one pass): {floor:.3f} ms = {100 * floor / ideal_ms:.0f}% "
          f"of the ideal frame; the goal allows 20% ({0.2 * ideal_ms:.3f} ms) for the whole model")
    return 0


if __name__ == "__main__":
    sys.exit(main())
