"""Benchmark: Cycles CPU, EEVEE and the reference renderer side by side, one subprocess per engine.

    python bench/bench_render.py [--n 4] [--resolution 512] [--samples 32] [--engines cycles,eevee,reference]
                                 [--image docs/images/sample_pair.png]

Each engine runs in its own process (so peak memory is its own): scene build time
(catalogue load excluded), then ``--n`` pairs of the default sky after one warm-up
pair (EEVEE compiles its shaders there).  Reports wall seconds per pair, process
CPU seconds per pair (with the wall figure this shows whether the cores were
shared), and peak resident memory (``ru_maxrss``).  Files are written through the
engines' real ``render_pair`` (PNG, atomic rename).  Prints the command and the
machine with the table.  ``--image`` also writes one Cycles pair, top above
bottom, as a labelled PNG for the README.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from starnav.machine import describe_machine  # noqa: E402


def cpu_seconds() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def worker(engine: str, n: int, resolution: int, samples: int, image: str | None) -> dict:
    """Runs in the child process: build one renderer, render warm-up + n pairs, return figures."""
    from starnav.generate import make_renderer
    from starnav.options import resolve
    from starnav.plan import plan_run
    from starnav.probe.poses import sample_pose
    from starnav.sky.stars import load_sky

    config = resolve({"engine": engine, "resolution": resolution, "samples": samples})
    sky = load_sky(config)
    t0 = time.perf_counter()
    renderer = make_renderer(plan_run(config))
    build = time.perf_counter() - t0
    out = Path(tempfile.mkdtemp(prefix=f"bench_{engine}_"))
    paths = lambda i: {(c, "png"): out / f"{i}_{c}.png" for c in ("top", "bottom")}  # noqa: E731
    t = time.perf_counter()
    renderer.render_pair(sample_pose(config.seed, 0), paths(0))
    first = time.perf_counter() - t
    wall0, cpu0 = time.perf_counter(), cpu_seconds()
    for i in range(1, n + 1):
        renderer.render_pair(sample_pose(config.seed, i), paths(i))
    wall, cpu = time.perf_counter() - wall0, cpu_seconds() - cpu0
    if image:
        combine(out / "0_top.png", out / "0_bottom.png", Path(image))
    return {
        "engine": engine, "version": getattr(renderer, "version", "?"), "stars": len(sky), "build_s": build,
        "first_pair_s": first, "s_per_pair": wall / n, "cpu_s_per_pair": cpu / n,
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def combine(top: Path, bottom: Path, final: Path) -> None:
    """Write top above bottom, separated by a grey line, as one PNG."""
    import numpy as np

    from starnav.io.atomic import atomic_file
    from starnav.io.png import read_png, write_png

    a, b = read_png(top)[..., :3], read_png(bottom)[..., :3]
    sep = np.full((4, a.shape[1], 3), 96, dtype=a.dtype)
    final.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(final) as tmp:
        write_png(tmp, np.concatenate([a, sep, b], axis=0), level=9)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, default=4, help="timed pairs per engine (after one warm-up pair)")
    p.add_argument("--resolution", type=int, default=512)
    p.add_argument("--samples", type=int, default=None, help="Blender samples (default: the generator's default)")
    p.add_argument("--engines", default="cycles,eevee,reference")
    p.add_argument("--image", default=None, help="also write the first Cycles pair here as one PNG")
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.samples is None:
        from starnav.config import GenConfig

        args.samples = GenConfig().samples
    if args.worker:
        print("RESULT " + json.dumps(worker(args.worker, args.n, args.resolution, args.samples, args.image)))
        return 0
    print("command: " + " ".join([Path(sys.executable).name, *sys.argv]))
    print("machine: " + describe_machine())
    print(f"sky: default preset, {args.resolution}x{args.resolution} px, {args.samples} samples (Blender), {args.n} timed pairs")
    rows = []
    for engine in args.engines.split(","):
        cmd = [sys.executable, __file__, "--worker", engine, "--n", str(args.n), "--resolution", str(args.resolution),
               "--samples", str(args.samples)]
        if args.image and engine == "cycles":
            cmd += ["--image", str(Path(args.image).resolve())]
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
        found = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
        if proc.returncode or not found:
            tail = (proc.stderr.strip().splitlines() or ["?"])[-1]
            print(f"{engine}: failed ({tail})")
            continue
        rows.append(json.loads(found[-1][7:]))
    print(f"{'engine':<10} {'version':<15} {'stars':>6} {'build s':>8} {'1st pair s':>10} {'s/pair':>8} {'s/image':>8} "
          f"{'CPU s/pair':>10} {'peak MiB':>9}")
    for r in rows:
        print(f"{r['engine']:<10} {r['version']:<15} {r['stars']:>6} {r['build_s']:>8.2f} {r['first_pair_s']:>10.2f} "
              f"{r['s_per_pair']:>8.3f} {r['s_per_pair'] / 2:>8.3f} {r['cpu_s_per_pair']:>10.2f} {r['peak_rss_mib']:>9.0f}")
    if args.image:
        print(f"wrote {args.image}: Cycles pair for sample 0 (seed 0), top camera above, bottom camera below")
    return 0


if __name__ == "__main__":
    sys.exit(main())
