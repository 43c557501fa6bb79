"""Learned, solved, hybrid and the bound, side by side on one test split, per star distance model.

    python bench/learned_vs_solved.py [--pairs 1000] [--epochs 3] [--resolution 256] [--image-size 128] [--arch resnet18]

For each preset (``default``: stars on a sphere of radius 1000 x 1e6 km; ``physical``:
Hipparcos distances) it renders one dataset with the reference renderer, trains a
network (``starnav-train``), evaluates it with the hybrid (``starnav eval --refine``:
the solver searches within 3 sigma of the network's validation error around its poses),
and solves the same test split lost in space (``starnav solve --split test``).  The bound
is `starnav observe`'s over the test poses at the centroid noise the solver measured.
Prints a Markdown table (with each one's seconds per pair, two worker processes) with the
command and the machine, and writes it with the JSON next to the runs.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PY = sys.executable
sys.path.insert(0, str(REPO))

from starnav.machine import describe_machine  # noqa: E402


def sh(argv: list[str]) -> None:
    """Run one command (printed); stop on failure."""
    print("$ " + " ".join(shlex.quote(a) for a in argv).replace(shlex.quote(PY), "python"), flush=True)
    code = subprocess.call(argv, cwd=REPO)
    if code:
        raise SystemExit(f"learned_vs_solved: command failed ({code})")


def main() -> None:
    """Run both presets and print the table."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pairs", type=int, default=1000)
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--resolution", type=int, default=256, help="rendered px per camera")
    ap.add_argument("--image-size", type=int, default=128, help="px per camera fed to the network")
    ap.add_argument("--arch", default="resnet18")
    ap.add_argument("--presets", default="default,physical")
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "out" / "learned_vs_solved")
    a = ap.parse_args()
    invocation = (f"python bench/learned_vs_solved.py --pairs {a.pairs} --epochs {a.epochs} --resolution {a.resolution} "
                  f"--image-size {a.image_size} --arch {a.arch} --presets {a.presets}")
    t0 = time.perf_counter()
    rows = []
    for preset in a.presets.split(","):
        data, run = a.out / preset / "data", a.out / preset / "run"
        sh([PY, "-m", "starnav", "gen", "--preset", preset, "--n", str(a.pairs), "--resolution", str(a.resolution),
            "--out", str(data), "--workers", "2", "--quiet"])
        train = [PY, "-m", "trainer", str(data), "--out", str(run), "--arch", a.arch, "--epochs", str(a.epochs),
                 "--image-size", str(a.image_size), "--workers", "2", "--no-progress"]
        if (run / "last.pt").exists():
            train = [PY, "-m", "trainer", str(data), "--resume", str(run), "--epochs", str(a.epochs), "--no-progress"]
        sh(train)
        sh([PY, "-m", "starnav", "eval", str(run), str(data), "--split", "test", "--refine", "--workers", "2"])
        report = json.loads((run / "report.json").read_text())
        solve_json = run / "solve_test.json"
        sh([PY, "-m", "starnav", "solve", str(data), "--split", "test", "--workers", "2", "--quiet",
            "--out", str(run / "solve_test.csv"), "--json", str(solve_json)])
        solve = json.loads(solve_json.read_text())
        rows.append({"preset": preset, "distance_model": "sphere r=1000" if preset == "default" else "Hipparcos distances",
                     "report": report, "solve": solve})
    wall = time.perf_counter() - t0

    def km(v) -> str:
        return "-" if v is None else f"{v:,.0f}"

    def deg(v) -> str:
        return "-" if v is None else f"{v:.3g}"

    md = [f"Command: `{invocation}`; machine: {describe_machine()}; wall time {wall / 60:.1f} min.", "",
          "| star distance model | test n | learned pos. RMSE km | learned yaw MAE deg | solved pos. RMSE km | solved yaw RMSE deg "
          "| solved | hybrid pos. RMSE km | hybrid yaw MAE deg | hybrid solved | bound pos. km | bound yaw deg | mean baseline pos. km "
          "| solved s/pair | hybrid s/pair |",
          "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        rep, sol = r["report"], r["solve"]
        observable = sol.get("position_observable", True)
        md.append(
            f"| {r['distance_model']} | {rep['n']} | {km(rep['position_rmse_km'])} | {deg(rep['yaw_mae_deg'])} "
            f"| {km(sol.get('position_rmse_km')) if observable else 'unobservable'} "
            f"| {deg(None if sol.get('yaw_rmse_arcsec') is None else sol['yaw_rmse_arcsec'] / 3600)} "
            f"| {sol['solved']}/{sol['n']} | {km(rep.get('hybrid_position_rmse_km'))} | {deg(rep.get('hybrid_yaw_mae_deg'))} "
            f"| {deg(rep.get('hybrid_success_rate'))} | {km(sol.get('crb_position_km'))} "
            f"| {deg(None if sol.get('crb_yaw_arcsec') is None else sol['crb_yaw_arcsec'] / 3600)} "
            f"| {km(rep['baseline_position_rmse_km'])} | {deg(sol.get('seconds_per_pair'))} "
            f"| {deg(rep.get('hybrid_seconds_per_pair'))} |")
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "results.md").write_text("\n".join(md) + "\n")
    (a.out / "results.json").write_text(json.dumps({"invocation": invocation, "machine": describe_machine(),
                                                    "wall_seconds": wall, "rows": rows}, indent=2) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
