"""Benchmark: the pose solver's success, accuracy against the Cramer-Rao bound, and speed.

    python bench/bench_solve.py [--n 1000] [--physical 200] [--cycles 30] [--resolution 512]
                                [--priors none,labels] [--cpu N] [--baseline REV [--baseline-only PATHS] --repeat R]

Renders datasets with the real generator (reference engine; Cycles at 16 samples
for --cycles), then runs `starnav solve` lost in space and with the labels as a
prior, in one process (one core), and prints one row per run: success rate,
position and yaw RMSE, the bound at the solver's measured centroid noise and
the ratio, and pairs per second.  Prints the command, the machine, the CPUs the
process may run on and the load average.

``--cpu N`` pins the benchmark (and its subprocesses) to logical CPU N, like
``taskset -c N``.  ``--baseline REV`` adds a side-by-side speed comparison on the
default-preset reference dataset: the starnav package of git revision REV
(extracted with ``git archive``; with ``--baseline-only starnav/solve/detect.py`` the working
tree with just that file from REV) and the working tree's solve the same pairs, each
in a fresh subprocess, alternating, ``--repeat`` times; it prints each one's
accuracy and its best and median pairs/s (other jobs on a shared machine only
ever slow a run down, so the best is the fairest figure).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from starnav.generate import run as generate  # noqa: E402
from starnav.machine import describe_machine  # noqa: E402
from starnav.options import resolve  # noqa: E402
from starnav.solve.dataset import SolveOptions  # noqa: E402
from starnav.solve.dataset import run as solve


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
    return solve(SolveOptions(data_dir=data, prior=prior, quiet=True, bound_poses=100), log=lambda *_: None)


ROOT = Path(__file__).resolve().parents[1]

_SOLVE_SNIPPET = """
import json, sys
from pathlib import Path
sys.path.insert(0, sys.argv[1])
from starnav.solve.dataset import run
# every option spelled out in a plain dict, which the run() of a --baseline revision that takes a dict reads too
args = {"data_dir": Path(sys.argv[2]), "split": "all", "fractions": "0.7,0.15,0.15", "prior": sys.argv[3],
        "prior_sigma": "none", "out": Path(sys.argv[4] + ".csv"), "json_path": Path(sys.argv[4] + ".json"),
        "workers": 1, "limit": None, "bound_poses": 100, "quiet": True}
s = run(args, log=lambda *_: None)
print(json.dumps({k: s[k] for k in ("n", "success_rate", "position_rmse_km", "yaw_rmse_arcsec", "seconds_per_pair")}))
"""


def _solve_with(code: Path, data: Path, prior: str, scratch: Path) -> dict:
    """Solve ``data`` in a fresh interpreter that imports starnav from ``code``; the summary's key figures."""
    out = subprocess.run([sys.executable, "-c", _SOLVE_SNIPPET, str(code), str(data), prior, str(scratch)],
                         capture_output=True, text=True, check=True, cwd=str(ROOT))
    return json.loads(out.stdout.strip().splitlines()[-1])


def _extract(rev: str, dest: Path, only: list[str]) -> str:
    """The starnav package of git revision ``rev`` under ``dest``; returns the revision's short hash.

    With ``only`` (paths such as ``starnav/solve/detect.py``): the working tree's package with just
    those files taken from ``rev``, so that the comparison isolates them from other changes.
    """
    short = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", rev], capture_output=True, text=True,
                           check=True).stdout.strip()
    dest.mkdir(parents=True)
    if only:
        shutil.copytree(ROOT / "starnav", dest / "starnav", ignore=shutil.ignore_patterns("__pycache__"))
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", short, *(only or ["starnav"])], capture_output=True,
                             check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return short


def _same_rows(a: Path, b: Path) -> str:
    """Whether two solve CSVs agree on every column but the timing: poses, sigmas, matches, statuses."""
    rows = []
    for path in (a, b):
        lines = path.read_text().splitlines()
        head = lines[0].split(",")
        drop = head.index("seconds")
        rows.append([tuple(v for j, v in enumerate(line.split(",")) if j != drop) for line in lines[1:]])
    differ = sum(x != y for x, y in zip(*rows)) + abs(len(rows[0]) - len(rows[1]))
    return (f"every pair's pose, 1-sigma, matched/detected stars, rms and status identical (first run of each, "
            f"{len(rows[0])} pairs)" if differ == 0 else f"{differ} of {len(rows[0])} pairs differ between the two")


def _side_by_side(rev: str, only: list[str], data: Path, priors: list[str], repeat: int, root: Path) -> None:
    """Baseline revision against the working tree on the same dataset, alternating runs; accuracy and pairs/s."""
    short = _extract(rev, root / "baseline", only)
    label = f"{rev} ({short})" + (f": {', '.join(only)}" if only else "")
    codes = [(label, root / "baseline"), ("working tree", ROOT)]
    print(f"side by side on {data.name}: each solve in a fresh process, alternating, {repeat} time(s), "
          f"CPUs {sorted(os.sched_getaffinity(0))}")
    print(f"{'code':<40} {'prior':<7} {'n':>5} {'solved %':>8} {'pos RMSE km':>12} {'yaw RMSE s':>10} "
          f"{'pairs/s best':>12} {'median':>7}  all runs")
    for prior in priors:
        runs: dict[str, list[dict]] = {name: [] for name, _ in codes}
        for i in range(repeat):
            for k, (name, code) in enumerate(codes):
                scratch = root / (f"side_{prior}_{k}" if i == 0 else "side_tmp")  # the first run's CSV is kept
                runs[name].append(_solve_with(code, data, prior, scratch))
        same = _same_rows(root / f"side_{prior}_0.csv", root / f"side_{prior}_1.csv")
        for name, _ in codes:
            rate = [1.0 / r["seconds_per_pair"] for r in runs[name]]
            r = runs[name][0]
            print(f"{name:<40} {prior:<7} {r['n']:>5} {100 * r['success_rate']:>8.2f} {r['position_rmse_km']:>12,.1f} "
                  f"{r['yaw_rmse_arcsec']:>10.4f} {max(rate):>12.2f} {statistics.median(rate):>7.2f}  "
                  + " ".join(f"{x:.2f}" for x in rate))
        print(f"  {prior}: {same}")
    print(f"  load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


def main() -> None:
    """Render, solve, print the table."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=1000, help="default-preset pairs (reference renders)")
    ap.add_argument("--physical", type=int, default=200, help="physical-preset pairs (0: skip)")
    ap.add_argument("--cycles", type=int, default=30, help="Cycles pairs (0: skip)")
    ap.add_argument("--resolution", type=int, default=512)
    ap.add_argument("--priors", default="none,labels", help="comma-separated: none (lost in space), labels")
    ap.add_argument("--cpu", type=int, default=None, help="pin to this logical CPU (one core, like taskset -c N)")
    ap.add_argument("--baseline", default=None, help="git revision to compare speed with on the default-preset dataset")
    ap.add_argument("--baseline-only", default="", help="comma-separated paths (e.g. starnav/solve/detect.py): the baseline "
                    "is the working tree with only these files from --baseline")
    ap.add_argument("--repeat", type=int, default=3, help="runs per code and prior in the --baseline comparison (>= 1)")
    ap.add_argument("--no-table", action="store_true", help="with --baseline: only the side-by-side comparison")
    a = ap.parse_args()
    priors = [p for p in a.priors.split(",") if p]
    if a.repeat < 1:
        ap.error("--repeat must be >= 1")
    if a.cpu is not None:
        os.sched_setaffinity(0, {a.cpu})
    extra = (f" --priors {a.priors}" + (f" --cpu {a.cpu}" if a.cpu is not None else "")
             + (f" --baseline {a.baseline}" + (f" --baseline-only {a.baseline_only}" if a.baseline_only else "")
                + f" --repeat {a.repeat}" if a.baseline else "") + (" --no-table" if a.no_table else ""))
    print(f"command: python bench/bench_solve.py --n {a.n} --physical {a.physical} --cycles {a.cycles} --resolution {a.resolution}{extra}")
    print(f"machine: {describe_machine()}")
    print(f"CPUs this process may use: {sorted(os.sched_getaffinity(0))}; load average: "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    root = Path(tempfile.mkdtemp(prefix="starnav-bench-solve-"))
    runs = [("default", "reference", a.n)]
    if a.cycles:
        runs.append(("default", "cycles", a.cycles))
    if a.physical:
        runs.append(("physical", "reference", a.physical))
    head = (f"{'preset':<9} {'engine':<10} {'prior':<7} {'n':>5} {'solved %':>8} {'pos RMSE km':>12} {'CRB pos km':>11} "
            f"{'ratio':>6} {'yaw RMSE s':>10} {'CRB yaw s':>10} {'ratio':>6} {'sigma px':>9} {'pairs/s':>8} {'wrong':>5}")
    if a.baseline and a.no_table:
        runs = runs[:1]
    printed_head = False
    try:
        for preset, engine, n in runs:
            t = time.perf_counter()
            data = _dataset(root, n, a.resolution, preset, engine)
            render_s = time.perf_counter() - t
            if a.baseline and preset == "default" and engine == "reference":
                _side_by_side(a.baseline, [p for p in a.baseline_only.split(",") if p], data, priors, a.repeat, root)
                if a.no_table:
                    continue
            for prior in priors:
                if not printed_head:
                    print(head)
                    printed_head = True
                s = _solve(data, prior)
                pos_ratio = s["position_rmse_km"] / s["crb_position_km"] if s["position_observable"] else float("nan")
                pos = f"{s['position_rmse_km']:>12,.0f}" if s["position_observable"] else f"{'unobs.':>12}"
                sig = f"{s['position_sigma_median_km']:.2g}" if not s["position_observable"] else ""
                print(f"{preset:<9} {engine:<10} {prior:<7} {s['n']:>5} {100 * s['success_rate']:>8.2f} {pos} "
                      f"{s['crb_position_km']:>11,.0f} {pos_ratio:>6.2f} {s['yaw_rmse_arcsec']:>10.3f} {s['crb_yaw_arcsec']:>10.3f} "
                      f"{s['yaw_rmse_arcsec'] / s['crb_yaw_arcsec']:>6.2f} {s['centroid_sigma_px']:>9.4f} "
                      f"{1.0 / s['seconds_per_pair']:>8.2f} {s['confident_wrong']:>5}"
                      + (f"  (position 1-sigma median {sig} km)" if sig else ""))
            print(f"  ({preset}/{engine}: {n} pairs rendered in {render_s:.0f} s; star distance model "
                  f"{'sphere r=1000' if preset == 'default' else 'Hipparcos distances'})")
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
