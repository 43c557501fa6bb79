"""The seed paper's experiment, reproduced and improved, with the physical limit beside it.

    python bench/seed_experiment.py [--quick] [--pairs 3000] [--epochs 8] [--out bench/out/seed_experiment]

Every number comes from the project's own commands, run here one after another:

1. Datasets from the numpy reference renderer: the paper's setup (``--preset seed``,
   stars on a sphere of radius 1000 x 1e6 km) rendered at the network's input size,
   the same poses rendered at twice that size, the radius sweep (1e4, 1e5) and the
   real sky (``--preset physical``), plus a Blender (Cycles) test set of new poses.
2. Training with ``starnav-train`` and evaluation with ``starnav eval --split test``:
   the seed's recipe (target theta = sin(yaw/2), images as rendered) and ours
   (yaw as cos/sin, rendered at 2x and area-sum pooled, which keeps point sources).
3. ``starnav observe`` for each dataset: the Cramer-Rao bound for 0.05 px centroids.
4. One results table (Markdown and JSON) with the mean-prediction baseline,
   dataset size, image size, architecture, epochs, machine, wall time and command.

``--quick`` (used by the test suite) shrinks everything to finish in a few minutes.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
PY = sys.executable
sys.path.insert(0, str(REPO))

from starnav.machine import describe_machine  # noqa: E402


def sh(argv: list[str], log: list[str]) -> float:
    """Run one command (printing it); return its wall time; exit on failure."""
    shown = " ".join(shlex.quote(a) for a in argv).replace(shlex.quote(PY), "python").replace(str(REPO) + "/", "")
    print(f"$ {shown}", flush=True)
    log.append(shown)
    t = time.perf_counter()
    code = subprocess.call(argv, cwd=REPO)
    if code:
        raise SystemExit(f"seed_experiment: command failed with exit code {code}: {shown}")
    return time.perf_counter() - t


def main() -> None:
    """Run the experiment and write results.md / results.json."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="tiny version (minutes), as the test suite runs it")
    ap.add_argument("--pairs", type=int, default=None, help="pairs per dataset (default 3000; quick 60)")
    ap.add_argument("--epochs", type=int, default=None, help="training epochs (default 8; quick 2)")
    ap.add_argument("--image-size", type=int, default=None, help="px per camera fed to the network (default 128; quick 32)")
    ap.add_argument("--blender-pairs", type=int, default=None, help="Cycles test-set pairs (default 200; quick 4)")
    ap.add_argument("--arch", default="resnet18")
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "out" / "seed_experiment")
    args = ap.parse_args()
    pairs = args.pairs or (60 if args.quick else 3000)
    epochs = args.epochs or (2 if args.quick else 8)
    size = args.image_size or (32 if args.quick else 128)
    blender_pairs = args.blender_pairs or (4 if args.quick else 200)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    log: list[str] = []
    started = time.perf_counter()

    def gen(name: str, res: int, *extra: str, engine: str = "reference", n: int = pairs, offset: int = 0) -> Path:
        d = out / "data" / name
        cmd = [PY, "-m", "starnav", "gen", "--engine", engine, "--n", str(n), "--offset", str(offset), "--out", str(d),
               "--resolution", str(res), "--quiet", *extra]
        if engine == "reference":
            cmd += ["--workers", "2"]
        else:
            cmd += ["--samples", "16"]
        sh(cmd, log)
        return d

    def observe(name: str, res: int, *extra: str) -> dict[str, Any]:
        path = out / f"observe_{name}.json"
        sh([PY, "-m", "starnav", "observe", "--resolution", str(res), "--poses", "20" if args.quick else "100",
            "--json", str(path), *extra], log)
        return json.loads(path.read_text())

    def train_eval(name: str, data: Path, *extra: str) -> tuple[dict[str, Any], float, str]:
        run = out / "runs" / name
        cmd = [PY, "-m", "trainer", str(data), "--out", str(run), "--arch", args.arch, "--epochs", str(epochs),
               "--image-size", str(size), "--workers", "2", "--no-progress", *extra]
        if (run / "last.pt").exists():
            cmd = [PY, "-m", "trainer", str(data), "--resume", str(run), "--epochs", str(epochs), "--no-progress"]
        seconds = sh(cmd, log)
        command = log[-1]
        sh([PY, "-m", "starnav", "eval", str(run), str(data), "--split", "test"], log)
        return json.loads((run / "report.json").read_text()), seconds, command

    rows: list[dict[str, Any]] = []

    def add(label: str, model: str, recipe: str, report: dict[str, Any], obs: dict[str, Any], seconds: float, command: str,
            res: int) -> None:
        rows.append({
            "experiment": label, "star_distance_model": model, "recipe": recipe,
            "position_rmse_km": report["position_rmse_km"], "yaw_mae_deg": report["yaw_mae_deg"],
            "seed_mse": report["seed_mse"], "baseline_position_rmse_km": report["baseline_position_rmse_km"],
            "baseline_yaw_mae_deg": report["baseline_yaw_mae_deg"],
            "crb_position_km": (obs["crb_x_km"] ** 2 + obs["crb_z_km"] ** 2) ** 0.5 / 2**0.5,
            "crb_yaw_deg": obs["crb_yaw_arcsec"] / 3600.0, "n_test": report["n"], "pairs": pairs,
            "rendered_px": res, "input_px": size, "arch": args.arch, "epochs": epochs, "train_seconds": round(seconds, 1),
            "command": command,
        })

    # 1-3. The paper's setup: seed recipe (theta, as rendered) vs ours (cos/sin yaw, 2x + area-sum pooling).
    seed_small = gen("seed_r1000_small", size, "--preset", "seed")
    seed_big = gen("seed_r1000", 2 * size, "--preset", "seed")
    obs_small = observe("seed_r1000_small", size, "--preset", "seed")
    obs_big = observe("seed_r1000", 2 * size, "--preset", "seed")
    rep, sec, cmd = train_eval("seed_recipe", seed_small, "--target", "theta")
    add("seed preset, seed recipe", "sphere r=1000", "theta target, rendered at input size", rep, obs_small, sec, cmd, size)
    rep, sec, cmd = train_eval("ours_r1000", seed_big)
    add("seed preset, our recipe", "sphere r=1000", "cos/sin yaw, 2x render + sum pool", rep, obs_big, sec, cmd, 2 * size)

    # Transfer: the reference-trained model on Cycles renders of new poses (indices past the training set).
    blender = gen("seed_r1000_cycles", 2 * size, "--preset", "seed", engine="cycles", n=blender_pairs, offset=10_000_000)
    sh([PY, "-m", "starnav", "eval", str(out / "runs" / "ours_r1000"), str(blender), "--split", "all"], log)
    transfer = json.loads((out / "runs" / "ours_r1000" / "report.json").read_text())
    rows.append({"experiment": "seed preset, our recipe, evaluated on Cycles renders", "star_distance_model": "sphere r=1000",
                 "recipe": "model trained on reference renders", **{k: transfer[k] for k in (
                     "position_rmse_km", "yaw_mae_deg", "seed_mse", "baseline_position_rmse_km", "baseline_yaw_mae_deg")},
                 "crb_position_km": rows[-1]["crb_position_km"], "crb_yaw_deg": rows[-1]["crb_yaw_deg"],
                 "n_test": transfer["n"], "pairs": blender_pairs, "rendered_px": 2 * size, "input_px": size,
                 "arch": args.arch, "epochs": epochs, "train_seconds": 0.0, "command": log[-1]})
    # Restore the reference test-split report for the run folder.
    sh([PY, "-m", "starnav", "eval", str(out / "runs" / "ours_r1000"), str(seed_big), "--split", "test"], log)

    # The radius sweep and the real sky, with our recipe.
    for radius in ("1e4", "1e5"):
        d = gen(f"seed_r{radius}", 2 * size, "--preset", "seed", "--radius", radius)
        obs = observe(f"seed_r{radius}", 2 * size, "--preset", "seed", "--radius", radius)
        rep, sec, cmd = train_eval(f"ours_r{radius}", d)
        add(f"seed preset, radius {radius}", f"sphere r={radius}", "cos/sin yaw, 2x render + sum pool", rep, obs, sec, cmd, 2 * size)
    d = gen("physical", 2 * size, "--preset", "physical")
    obs = observe("physical", 2 * size, "--preset", "physical")
    rep, sec, cmd = train_eval("ours_physical", d)
    add("physical preset (real sky)", "Hipparcos distances", "cos/sin yaw, 2x render + sum pool", rep, obs, sec, cmd, 2 * size)

    wall = time.perf_counter() - started
    invocation = "python bench/seed_experiment.py" + (" --quick" if args.quick else "") + "".join(
        f" --{k.replace('_', '-')} {v}" for k, v in (("pairs", args.pairs), ("epochs", args.epochs),
                                                    ("image_size", args.image_size), ("blender_pairs", args.blender_pairs)) if v)
    result = {"invocation": invocation, "machine": describe_machine(), "wall_seconds": round(wall, 1), "rows": rows, "commands": log}
    (out / "results.json").write_text(json.dumps(result, indent=2) + "\n")
    md = [f"Command: `{invocation}`; machine: {describe_machine()}; total wall time {wall / 60:.1f} min.", "",
          "| experiment | star distance model | position RMSE km | yaw MAE deg | seed MSE | baseline pos. km | baseline yaw deg "
          "| CRB pos. km | CRB yaw deg | test n | pairs | px (render/input) | arch, epochs | train s |",
          "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        md.append(f"| {r['experiment']} | {r['star_distance_model']} | {r['position_rmse_km']:,.0f} | {r['yaw_mae_deg']:.3f} "
                  f"| {r['seed_mse']:.4g} | {r['baseline_position_rmse_km']:,.0f} | {r['baseline_yaw_mae_deg']:.1f} "
                  f"| {r['crb_position_km']:,.4g} | {r['crb_yaw_deg']:.2g} | {r['n_test']} | {r['pairs']} "
                  f"| {r['rendered_px']}/{r['input_px']} | {r['arch']}, {r['epochs']} | {r['train_seconds']:.0f} |")
    (out / "results.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
