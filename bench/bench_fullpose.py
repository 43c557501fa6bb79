"""6-DoF on the tracker3 rig: a trained network and the pose solver side by side, against the mean baseline and the bound.

For each attitude model (uniform on SO(3), and a cone) it renders one dataset with the product's
command line (`starnav gen --rig tracker3 --preset physical --velocity orbital --attitude A`:
Hipparcos distances, orbital velocity with stellar aberration, three orthogonal 20 deg 1024 px
cameras), trains `python -m trainer` (target rot6d: x, z, y, 6-D rotation, velocity), evaluates
on the test split (`starnav eval`), solves the same split lost in space (`starnav solve`) and
computes `starnav observe`'s Cramer-Rao bound for those poses at the solver's centroid noise.

    python bench/bench_fullpose.py --pairs 2000 --epochs 12 --image-size 64

Writes bench/results/fullpose_tracker3.{json,md}; prints the command and the machine.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from starnav.machine import describe_machine  # noqa: E402

ATTITUDES = {"uniform": "uniform", "cone20": "cone:270,66.56,20"}
"""Arms: attitude uniform on SO(3), and body +b3 within 20 deg of the ecliptic north pole."""


def sh(cmd: list[str], log: Path) -> float:
    """Run a command (output to ``log``); seconds taken; exits on failure."""
    t = time.perf_counter()
    with open(log, "w") as fh:
        fh.write(" ".join(shlex.quote(c) for c in cmd) + "\n")
        fh.flush()
        proc = subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, cwd=REPO)
    if proc.returncode:
        sys.exit(f"failed ({proc.returncode}): {' '.join(cmd)}; see {log}")
    return time.perf_counter() - t


def velocity_bound(data: Path, split_json: dict, samples: int) -> float:
    """RMS over test poses of the 3-D velocity bound (km/s) at the solver's centroid noise."""
    from starnav.data.check import check_dataset
    from starnav.data.split import assign
    from starnav.observe import general_observability
    from starnav.solve.dataset import _pose, solver_for

    check = check_dataset(data, decode=False)
    config, solver = solver_for(check.config, data)
    by_index = {s.index: s for s in check.samples}
    test = [by_index[i] for i in assign(by_index, (0.7, 0.15, 0.15))["test"]][:samples]
    sigma = float(split_json["centroid_sigma_px"])
    rows = [general_observability(solver.sky, _pose(s), config, sigma) for s in test]
    return float(np.sqrt(np.mean([sum(v * v for v in r["crb_velocity_kms"]) for r in rows])))


def arm(name: str, attitude: str, args: argparse.Namespace, out: Path) -> dict:
    """One attitude model end to end; its figures."""
    data, run = out / f"data_{name}", out / f"run_{name}"
    py = sys.executable
    t_gen = 0.0
    if not (data / "shards").is_dir():
        t_gen = sh([py, "-m", "starnav", "gen", "--rig", "tracker3", "--preset", "physical", "--attitude", attitude,
                    "--velocity", "orbital", "--n", str(args.pairs), "--out", str(data), "--quiet"], out / f"gen_{name}.log")
    t_train = sh([py, "-m", "trainer", str(data), "--out", str(run), "--arch", args.arch, "--image-size", str(args.image_size),
                  "--epochs", str(args.epochs), "--batch-size", "32", "--lr", "1e-3", "--lr-schedule", "cosine", "--cache",
                  "--workers", str(args.workers), "--device", "cpu", "--no-progress"], out / f"train_{name}.log")
    sh([py, "-m", "starnav", "eval", str(run), str(data), "--split", "test", "--device", "cpu"], out / f"eval_{name}.log")
    report = json.loads((run / "report.json").read_text())
    solve_json = out / f"solve_{name}.json"
    t_solve = sh([py, "-m", "starnav", "solve", str(data), "--split", "test", "--workers", str(args.workers),
                  "--json", str(solve_json), "--out", str(out / f"solve_{name}.csv"), "--quiet",
                  "--bound-poses", str(args.bound_poses)], out / f"solve_{name}.log")
    solved = json.loads(solve_json.read_text())
    return {
        "arm": name, "attitude": attitude, "n_test": report["n"], "train_seconds": t_train, "gen_seconds": t_gen,
        "solve_seconds": t_solve,
        "net_attitude_median_deg": report["attitude_error_median_deg"], "net_attitude_p95_deg": report["attitude_error_p95_deg"],
        "baseline_attitude_median_deg": report["baseline_attitude_error_median_deg"],
        "net_velocity_rmse_kms": report["velocity_rmse_kms"], "baseline_velocity_rmse_kms": report["baseline_velocity_rmse_kms"],
        "net_position_rmse_km": report["position_rmse_km"], "baseline_position_rmse_km": report["baseline_position_rmse_km"],
        "solver_success_rate": solved["success_rate"], "solver_attitude_median_arcsec": solved["attitude_median_arcsec"],
        "solver_attitude_rmse_arcsec": solved["attitude_rmse_arcsec"], "solver_velocity_rmse_kms": solved["velocity_rmse_kms"],
        "bound_attitude_arcsec": solved.get("crb_attitude_total_arcsec", math.nan),
        "bound_velocity_kms": velocity_bound(data, solved, args.bound_poses),
        "solver_seconds_per_sample": solved["seconds_per_pair"], "centroid_sigma_px": solved["centroid_sigma_px"],
    }


def markdown(rows: list[dict], command: str, machine: str, args: argparse.Namespace) -> str:
    """The results table."""
    lines = [
        "# 6-DoF on tracker3: learned vs solved vs bound", "",
        f"`{command}`", "", f"Machine: {machine}.", "",
        f"Data: `starnav gen --rig tracker3 --preset physical --velocity orbital --attitude A --n {args.pairs}` "
        "(star distance model: Hipparcos parallaxes, the real sky; stellar aberration on; three orthogonal 20 deg, "
        "1024 px cameras). Network: "
        f"`python -m trainer DATA --arch {args.arch} --image-size {args.image_size} --epochs {args.epochs} --batch-size 32 "
        "--lr-schedule cosine --cache` (target rot6d), `starnav eval --split test`. Solver: `starnav solve DATA --split test` "
        "(lost in space). Bound: `starnav observe`'s Cramer-Rao bound (attitude: the three axes' RSS) for the test poses "
        "at the solver's measured centroid noise. Position is unobservable from stars on the real sky, so no position "
        "figure is a result here (the network's position RMSE is at its baseline).", "",
        "| attitude | test n | network attitude median (deg) | mean baseline (deg) | network velocity RMSE (km/s) "
        "| baseline (km/s) | solver solved | solver attitude RMSE (median) (arcsec) | bound (arcsec) | solver velocity RMSE (km/s) "
        "| bound (km/s) | train (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['attitude']} | {r['n_test']} | {r['net_attitude_median_deg']:.1f} | {r['baseline_attitude_median_deg']:.1f} "
            f"| {r['net_velocity_rmse_kms']:.1f} | {r['baseline_velocity_rmse_kms']:.1f} | {100 * r['solver_success_rate']:.1f}% "
            f"| {r['solver_attitude_rmse_arcsec']:.3f} ({r['solver_attitude_median_arcsec']:.3f}) | {r['bound_attitude_arcsec']:.3f} "
            f"| {r['solver_velocity_rmse_kms']:.2f} "
            f"| {r['bound_velocity_kms']:.2f} | {r['train_seconds']:.0f} |")
    return "\n".join(lines) + "\n"


def saved_args(command: str, parser: argparse.ArgumentParser) -> argparse.Namespace:
    """The options of a saved run's command line."""
    return parser.parse_args(shlex.split(command)[2:])


def main() -> None:
    """Run every arm and write the results."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pairs", type=int, default=2000)
    p.add_argument("--epochs", type=int, default=12)
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--arch", default="resnet18")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--bound-poses", type=int, default=100)
    p.add_argument("--arms", default=",".join(ATTITUDES))
    p.add_argument("--out", type=Path, default=REPO / "bench" / "out" / "fullpose")
    p.add_argument("--table-only", action="store_true", help="rewrite the .md from the saved .json, run nothing")
    args = p.parse_args()
    results = REPO / "bench" / "results"
    if args.table_only:
        saved = json.loads((results / "fullpose_tracker3.json").read_text())
        text = markdown(saved["rows"], saved["command"], saved["machine"], saved_args(saved["command"], p))
        (results / "fullpose_tracker3.md").write_text(text)
        print(text)
        return
    args.out.mkdir(parents=True, exist_ok=True)
    command = "python bench/bench_fullpose.py " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    machine = describe_machine()
    print(command, "\n" + machine, flush=True)
    rows = []
    for name in args.arms.split(","):
        rows.append(arm(name, ATTITUDES[name], args, args.out))
        print(json.dumps(rows[-1], indent=1), flush=True)
    (results / "fullpose_tracker3.json").write_text(json.dumps({"command": command, "machine": machine, "rows": rows}, indent=2) + "\n")
    text = markdown(rows, command, machine, args)
    (results / "fullpose_tracker3.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
