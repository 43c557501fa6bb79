"""Benchmark: catalogue load time and the reference renderer's pairs per second, side by side.

    python bench/bench_reference.py [--n 400] [--resolution 512]

Prints the command and the machine with the figures.  Runs the real generator
(`starnav.generate.run`) into a temporary folder, so PNG encoding and the atomic
writes are included.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
import timeit
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from catalogs import load_catalog  # noqa: E402
from starnav.config import resolve  # noqa: E402
from starnav.generate import run  # noqa: E402
from starnav.machine import describe_machine  # noqa: E402


def main() -> None:
    """Run the benchmark and print a table."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=400, help="pairs per measurement")
    ap.add_argument("--resolution", type=int, default=512)
    args = ap.parse_args()
    print(f"command: python bench/bench_reference.py --n {args.n} --resolution {args.resolution}")
    print(f"machine: {describe_machine()}")
    loads = timeit.repeat(load_catalog, number=1, repeat=10)
    print(f"catalogue load (default Hipparcos table, {len(load_catalog())} stars): best {min(loads) * 1e3:.1f} ms, first {loads[0] * 1e3:.1f} ms")
    print(f"{'engine':<10} {'workers':>7} {'px':>5} {'pairs':>6} {'wall s':>8} {'pairs/s':>8} {'s/pair':>8}")
    for workers in (1, 2):
        out = Path(tempfile.mkdtemp(prefix="starnav-bench-"))
        try:
            config = resolve({"n": args.n, "out": str(out), "resolution": args.resolution, "workers": workers, "quiet": True})
            t = time.perf_counter()
            run(config, log=lambda *_: None)
            wall = time.perf_counter() - t
        finally:
            shutil.rmtree(out, ignore_errors=True)
        print(f"{'reference':<10} {workers:>7} {args.resolution:>5} {args.n:>6} {wall:>8.2f} {args.n / wall:>8.1f} {wall / args.n:>8.4f}")


if __name__ == "__main__":
    main()
