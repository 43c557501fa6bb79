"""Benchmark: the sensor model's rendering cost on top of the reference renderer, at 512 px.

    python bench/bench_sensor.py [--n 40] [--resolution 512] [--repeats 3] [--deflate auto|isal,zlib,...] [--kernels on,off]

Runs the real generator (`starnav.generate.run`, one process, into a temporary folder,
PNG encoding and atomic writes included) for ``--sensor ideal`` (today's sparse path),
``startracker`` and ``cheap``, interleaved, and prints the best and the median of the
repeats (ms/pair, pairs/s, overhead over ideal), with the command, the machine and the
load average before and after (the machine may be shared: read the best as the cost, the
median as what a busy machine gives).  "The reference renderer's time" is the ideal run's:
the same command with ``--sensor ideal`` (setup, rendering, PNG encoding and writes).  Each renders
what its frames need: the ideal run RGB, the sensor runs one luminance plane (monochrome sensors).
Every run() includes its own setup (catalogue, renderer); the sensor's per-process caches
(fixed patterns, background maps, the normal table) are warm after the first repeat.
``--kernels on,off`` times the sensor frames with the compiled kernels (``starnav.sensor.kernels``, numba;
the README install's) and with numpy's passes, in the same repeats.  ``--deflate`` names the PNG deflate
backends to time (``starnav.io.png.set_deflate``; default
``auto``, the fastest installed: isal with the README's install), each with its own ideal
baseline, all interleaved in the same repeats (the last column: each repeat's run over that
repeat's baseline run, paired, its median and quartiles over the repeats); ``--strategies rle,huffman`` times each sensor's
frames under both deflate strategies (``starnav.sensor.render.NOISY_DEFLATE``; huffman is the
product's).
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from starnav.generate import run  # noqa: E402
from starnav.machine import describe_machine  # noqa: E402
from starnav.options import resolve  # noqa: E402


def time_sensor(sensor: str, n: int, resolution: int) -> float:
    """Seconds to generate n pairs with this sensor (one process)."""
    out = tempfile.mkdtemp(prefix="starnav-bench-sensor-")
    try:
        config = resolve({"n": n, "out": out, "resolution": resolution, "quiet": True, "sensor": sensor})
        t = time.perf_counter()
        run(config, log=lambda *_: None)
        return time.perf_counter() - t
    finally:
        shutil.rmtree(out, ignore_errors=True)


def picture(path: Path, resolution: int = 512) -> None:
    """docs/images/sensors.png: sample 0's top camera (centre 192 px) under each built-in sensor, the same asinh stretch."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from starnav.probe.poses import sample_pose
    from starnav.render.reference import ReferenceRenderer
    from starnav.sensor.calibration import calibrated_linear
    from starnav.sensor.model import BUILTIN
    from starnav.sensor.render import sensor_frame
    from starnav.sky.stars import load_sky

    fig, axes = plt.subplots(1, 3, figsize=(12, 4.3))
    pose = sample_pose(0, 0)
    for ax, name in zip(axes, BUILTIN):
        config = resolve({"n": 1, "resolution": resolution, "sensor": name})
        r = ReferenceRenderer(config, load_sky(config))
        lum = (np.array([0.2126, 0.7152, 0.0722]) @ r.render_planes(pose, "top")).reshape(resolution, resolution)
        if name == "ideal":
            img = np.minimum(lum, 1.0)
        else:
            s = BUILTIN[name]
            img = calibrated_linear(sensor_frame(lum, config, s, pose, "top", r.sky), s, config.zero_point_mag, config.fov_deg)
        c = resolution // 2
        crop = img[c - 96:c + 96, c - 96:c + 96]
        ax.imshow(np.arcsinh(np.clip(crop, -0.01, None) / 0.002), cmap="gray", vmin=0, vmax=np.arcsinh(0.3 / 0.002))
        ax.set_title(f"{name}" + ("" if name == "ideal" else f" ({BUILTIN[name].exposure_s * 1000:g} ms)"))
        ax.axis("off")
    fig.suptitle("sample 0, top camera, centre 192 px of 512 (asinh stretch, calibrated to the renderer's linear unit)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def main(argv: list[str] | None = None) -> int:
    """Print the table (or, with --image, draw the picture)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=40)
    p.add_argument("--resolution", type=int, default=512)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--sensors", default="ideal,startracker,cheap")
    p.add_argument("--deflate", default="auto", help="comma-separated PNG deflate backends (auto, isal, zlib-ng, zlib)")
    p.add_argument("--strategies", default="huffman",
                   help="comma-separated deflate strategies of the sensor frames (rle, huffman; isal ignores them)")
    p.add_argument("--kernels", default="on",
                   help="comma-separated: on (starnav.sensor.kernels compiled, the README install's), off (numpy), or both")
    p.add_argument("--image", type=Path, default=None, help="draw docs/images/sensors.png instead")
    a = p.parse_args(argv)
    if a.image is not None:
        picture(a.image)
        return 0
    from starnav.io import png as pngio
    from starnav.sensor import render as sensor_render

    strategies = a.strategies.split(",")
    bad = [name for name in strategies if name not in pngio.STRATEGIES]
    if bad:
        p.error(f"--strategies: {bad[0]!r} is not one of {', '.join(pngio.STRATEGIES)}")
    from starnav import jit

    modes = a.kernels.split(",")
    if any(m not in ("on", "off") for m in modes):
        p.error(f"--kernels: expected on, off or on,off, got {a.kernels!r}")
    if "on" in modes and not jit.set_enabled(True):
        p.error("--kernels on: numba is not installed (pip install -e '.[fast]')")
    sensors = []  # (row label, sensor, strategy of its noisy frames, compiled kernels on)
    for name in a.sensors.split(","):
        for mode in (modes[:1] if name == "ideal" else modes):
            suffix = "" if len(modes) == 1 or name == "ideal" else f", kernels {mode}"
            if name == "ideal" or len(strategies) == 1:
                sensors.append((name + suffix, name, strategies[0], mode == "on"))
            else:
                sensors.extend((f"{name} ({st}){suffix}", name, st, mode == "on") for st in strategies)
    try:
        backends = [pngio.set_deflate(name) for name in a.deflate.split(",")]
    except (ImportError, ValueError) as exc:  # a backend that is not installed, or no such backend
        p.error(f"--deflate: {exc}")
    times: dict[tuple[str, str], list[float]] = {(b, row[0]): [] for b in backends for row in sensors}
    load_before = _load()
    default_strategy = sensor_render.NOISY_DEFLATE
    try:
        for _ in range(a.repeats):
            for b in backends:
                pngio.set_deflate(b)
                for label, name, strategy, compiled in sensors:
                    sensor_render.NOISY_DEFLATE = strategy
                    jit.set_enabled(compiled)
                    times[(b, label)].append(time_sensor(name, a.n, a.resolution))
    finally:
        pngio.set_deflate("auto")
        sensor_render.NOISY_DEFLATE = default_strategy
        jit.set_enabled(None)
    load_after = _load()
    print(f"command: python bench/bench_sensor.py --n {a.n} --resolution {a.resolution} --repeats {a.repeats}"
          + ("" if a.sensors == "ideal,startracker,cheap" else f" --sensors {a.sensors}")
          + ("" if a.deflate == "auto" else f" --deflate {a.deflate}")
          + ("" if a.strategies == "huffman" else f" --strategies {a.strategies}")
          + ("" if a.kernels == "on" else f" --kernels {a.kernels}"))
    print(f"machine: {describe_machine()}")
    print(f"load average (1, 5, 15 min): before {load_before}, after {load_after}")
    first = sensors[0][0]
    print(f"| deflate | sensor | ms/pair best | ms/pair median | pairs/s (best) | overhead over {first}: best | median "
          "| paired (median, quartiles) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for b in backends:
        best0, med0 = min(times[(b, first)]) / a.n, statistics.median(times[(b, first)]) / a.n
        for s, _, _, _ in sensors:
            best, med = min(times[(b, s)]) / a.n, statistics.median(times[(b, s)]) / a.n
            print(f"| {b} | {s} | {1000 * best:.1f} | {1000 * med:.1f} | {1 / best:.1f} | {100 * (best / best0 - 1):+.0f}% "
                  f"| {100 * (med / med0 - 1):+.0f}% | {paired_overhead(times[(b, s)], times[(b, first)])} |")
    return 0


def paired_overhead(times: list[float], baseline: list[float]) -> str:
    """Each repeat's overhead over the baseline run of the same repeat (run just before it), as "median (lower, upper quartile)".

    A slow spell of a shared machine that lasts a repeat hits both runs of the pair, where
    the best and the median of each row come from different moments.
    """
    ratios = [100 * (t / t0 - 1) for t, t0 in zip(times, baseline)]
    if len(ratios) < 2:
        return f"{ratios[0]:+.0f}%"
    q1, q2, q3 = statistics.quantiles(ratios, n=4, method="inclusive")
    return f"{q2:+.0f}% ({q1:+.0f}%, {q3:+.0f}%)"


def _load() -> str:
    """The load average as "1.23 1.45 1.67" (or "n/a")."""
    try:
        return " ".join(f"{v:.2f}" for v in os.getloadavg())
    except (AttributeError, OSError):
        return "n/a"


if __name__ == "__main__":
    sys.exit(main())
