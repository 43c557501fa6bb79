"""Benchmark: the pose solver's success, accuracy against the Cramer-Rao bound, and speed.

    python bench/bench_solve.py [--n 1000] [--physical 200] [--cycles 30] [--resolution 512]

Renders datasets with the real generator (reference engine; Cycles at 16 samples
for --cycles), then runs `starnav solve` lost in space and with the labels as a
prior, in one process (one core), and prints one row per run: success rate,
position and yaw RMSE, the bound at the solver's measured centroid noise and
the ratio, and pairs per second.  Prints the command and the machine.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from starnav.config import resolve  # noqa: E402
from starnav.generate import run as generate  # noqa: E402
from starnav.machine import describe_machine  # noqa: E402
from starnav.solve_dataset import build_parser, run as solve  # noqa: E402


def _dataset(root: Path, n: int, resolution: int, preset: str, engine: str = "reference") -> Path:
    out = root / f"{preset}_{engine}"
    overrides = {"n": n, "out": str(out), "resolution": resolution, "preset": preset, "engine": engine, "quiet": True,
                 "workers": 2 if engine == "reference" else 1}
    if engine != "reference":
        import blender_gen  # noqa: F401  registers the Blender engines

        overrides["samples"] = 16
    generate(resolve(overrides), log=lambda *_: None)
    return out


def _solve(data: Path, prior: str) -> dict:
    args = vars(build_parser("bench").parse_args([str(data), "--prior", prior, "--quiet", "--bound-poses", "100"]))
    return solve(args, log=lambda *_: None)


def main() -> None:
    """Render, solve, print the table."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=1000, help="default-preset pairs (reference renders)")
    ap.add_argument("--physical", type=int, default=200, help="physical-preset pairs (0: skip)")
    ap.add_argument("--cycles", type=int, default=30, help="Cycles pairs (0: skip)")
    ap.add_argument("--resolution", type=int, default=512)
    a = ap.parse_args()
    print(f"command: python bench/bench_solve.py --n {a.n} --physical {a.physical} --cycles {a.cycles} --resolution {a.resolution}")
    print(f"machine: {describe_machine()}")
    root = Path(tempfile.mkdtemp(prefix="starnav-bench-solve-"))
    runs = [("default", "reference", a.n)]
    if a.cycles:
        runs.append(("default", "cycles", a.cycles))
    if a.physical:
        runs.append(("physical", "reference", a.physical))
    head = (f"{'preset':<9} {'engine':<10} {'prior':<7} {'n':>5} {'solved %':>8} {'pos RMSE km':>12} {'CRB pos km':>11} "
            f"{'ratio':>6} {'yaw RMSE s':>10} {'CRB yaw s':>10} {'ratio':>6} {'sigma px':>9} {'pairs/s':>8} {'wrong':>5}")
    print(head)
    try:
        for preset, engine, n in runs:
            t = time.perf_counter()
            data = _dataset(root, n, a.resolution, preset, engine)
            render_s = time.perf_counter() - t
            for prior in ("none", "labels"):
                s = _solve(data, prior)
                pos_ratio = s["position_rmse_km"] / s["crb_position_km"] if s["position_observable"] else float("nan")
                pos = f"{s['position_rmse_km']:>12,.0f}" if s["position_observable"] else f"{'unobs.':>12}"
                sig = f"{s['position_sigma_median_km']:.2g}" if not s["position_observable"] else ""
                print(f"{preset:<9} {engine:<10} {prior:<7} {s['n']:>5} {100 * s['success_rate']:>8.2f} {pos} "
                      f"{s['crb_position_km']:>11,.0f} {pos_ratio:>6.2f} {s['yaw_rmse_arcsec']:>10.3f} {s['crb_yaw_arcsec']:>10.3f} "
                      f"{s['yaw_rmse_arcsec'] / s['crb_yaw_arcsec']:>6.2f} {s['centroid_sigma_px']:>9.4f} "
                      f"{1.0 / s['seconds_per_pair']:>8.2f} {s['confident_wrong']:>5}" + (f"  (position 1-sigma median {sig} km)" if sig else ""))
            print(f"  ({preset}/{engine}: {n} pairs rendered in {render_s:.0f} s; star distance model "
                  f"{'sphere r=1000' if preset == 'default' else 'Hipparcos distances'})")
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
