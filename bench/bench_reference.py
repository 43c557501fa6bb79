"""Benchmark: catalogue load time and the reference renderer's pairs per second, before and after, side by side.

    python bench/bench_reference.py [--n 400] [--resolution 512] [--repeats 3] [--baseline f57442e]

Prints the command and the machine with the figures.  Each measurement runs the
real generator (`starnav.generate.run`) in a fresh subprocess into a temporary
folder, so PNG encoding, the atomic writes, the label CSV and the worker pool are
included.  Variants, measured in interleaved rounds so that a busy machine slows
them alike (the table gives the median and best of the rounds, and the median's
ratio to the first row of the same worker count, ``before`` when measured):

* ``before``: the source tree of git revision ``--baseline`` (default f57442e, the
  renderer before the sparse splat and the fast deflate; stdlib zlib), exported
  with ``git archive``; skipped with ``--baseline none`` or outside a git checkout;
* ``zlib``: this tree with the stdlib deflate (``STARNAV_DEFLATE=zlib``);
* ``zlib-ng``: this tree with zlib-ng's deflate, when ``zlib_ng`` is installed;
* ``auto``: this tree as installed (isal, else zlib-ng, else zlib; the name used is shown).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import shutil
import statistics
import subprocess
import sys
import tarfile
import tempfile
import timeit
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from catalogs import load_catalog  # noqa: E402
from starnav.machine import describe_machine  # noqa: E402

DEFAULT_BASELINE = "f57442e"

_CHILD = r"""
import json, shutil, sys, tempfile, time
sys.path.insert(0, sys.argv[1])
from starnav.config import resolve
from starnav.generate import run
try:
    from starnav.io.png import DEFLATE
except ImportError:
    DEFLATE = "zlib"
out = tempfile.mkdtemp(prefix="starnav-bench-")
try:
    config = resolve({"n": int(sys.argv[2]), "out": out, "resolution": int(sys.argv[3]), "workers": int(sys.argv[4]), "quiet": True})
    t = time.perf_counter()
    run(config, log=lambda *_: None)
    wall = time.perf_counter() - t
finally:
    shutil.rmtree(out, ignore_errors=True)
print(json.dumps({"wall": wall, "deflate": DEFLATE}))
"""


def export_tree(rev: str, dest: Path) -> bool:
    """Write the starnav and catalogs packages of git revision ``rev`` under ``dest``; False if git cannot."""
    try:
        blob = subprocess.run(["git", "-C", str(REPO), "archive", "--format=tar", rev, "starnav", "catalogs"],
                              capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        print(f"before: skipped (git archive {rev} failed: {getattr(exc, 'stderr', b'').decode(errors='replace').strip() or exc})")
        return False
    tar_path = dest / "tree.tar"
    tar_path.write_bytes(blob)
    with tarfile.open(tar_path) as tar:
        tar.extractall(dest, filter="data")
    return True


def measure(tree: Path, env: dict[str, str], n: int, resolution: int, workers: int) -> dict:
    """Wall seconds of one `run` of n pairs in a fresh interpreter whose imports come from ``tree``."""
    proc = subprocess.run([sys.executable, "-c", _CHILD, str(tree), str(n), str(resolution), str(workers)],
                          capture_output=True, text=True, env={**os.environ, **env}, cwd=tree, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    """Run the benchmark and print a table."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=400, help="pairs per measurement")
    ap.add_argument("--resolution", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=3, help="interleaved rounds of every variant")
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    ap.add_argument("--baseline", default=DEFAULT_BASELINE, help="git revision measured as 'before' ('none': skip)")
    args = ap.parse_args()
    workers_list = [int(w) for w in args.workers.split(",")]
    print(f"command: python bench/bench_reference.py --n {args.n} --resolution {args.resolution} "
          f"--repeats {args.repeats} --workers {args.workers} --baseline {args.baseline}")
    print(f"machine: {describe_machine()}")
    try:
        load = os.getloadavg()
        print(f"load average at start: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    except OSError:
        pass
    loads = timeit.repeat(load_catalog, number=1, repeat=10)
    print(f"catalogue load (default Hipparcos table, {len(load_catalog())} stars): best {min(loads) * 1e3:.1f} ms, "
          f"first {loads[0] * 1e3:.1f} ms")

    scratch = Path(tempfile.mkdtemp(prefix="starnav-bench-trees-"))
    try:
        variants: list[tuple[str, Path, dict[str, str]]] = []
        if args.baseline.lower() != "none" and export_tree(args.baseline, scratch):
            variants.append((f"before ({args.baseline})", scratch, {"STARNAV_DEFLATE": "zlib"}))
        variants.append(("zlib", REPO, {"STARNAV_DEFLATE": "zlib"}))
        if importlib.util.find_spec("zlib_ng") is not None:
            variants.append(("zlib-ng", REPO, {"STARNAV_DEFLATE": "zlib-ng"}))
        variants.append(("auto", REPO, {"STARNAV_DEFLATE": "auto"}))
        walls: dict[tuple[str, int], list[float]] = {}
        deflate: dict[str, str] = {}
        for _ in range(args.repeats):
            for workers in workers_list:
                for name, tree, env in variants:
                    got = measure(tree, env, args.n, args.resolution, workers)
                    walls.setdefault((name, workers), []).append(got["wall"])
                    deflate[name] = got["deflate"]
    finally:
        shutil.rmtree(scratch, ignore_errors=True)

    print(f"{'variant':<18} {'deflate':>8} {'workers':>7} {'px':>5} {'pairs':>6} {'median s':>9} "
          f"{'pairs/s':>8} {'best p/s':>9} {'x row 1':>9}")
    for workers in workers_list:
        base = None
        for name, _, _ in variants:
            w = walls[(name, workers)]
            rate = args.n / statistics.median(w)
            base = rate if base is None else base
            print(f"{name:<18} {deflate[name]:>8} {workers:>7} {args.resolution:>5} {args.n:>6} {statistics.median(w):>9.2f} "
                  f"{rate:>8.1f} {args.n / min(w):>9.1f} {rate / base:>9.2f}")
    try:
        load = os.getloadavg()
        print(f"load average at end: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    except OSError:
        pass


if __name__ == "__main__":
    main()
