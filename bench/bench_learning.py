"""Ablation of learned pose models in the seed regime, one run, one machine, one test set.

Seed regime: default preset (stars on a sphere of radius 1000 x 1e6 km), 60 deg, 512 px renders.
Every arm trains with the product's command line (`python -m trainer`), each for about the same
wall time, then `starnav eval RUN DATA --split test` on the same fixed folder.  The bound is
`starnav observe`'s Cramer-Rao bound at 512 px.  Also measured: the online loader's throughput
against the training step at 128 and 256 px, and the star-list model's cost per sample
(detection + network) beside the CNNs' on CPU.

    python bench/bench_learning.py --minutes 5 --threads 2
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from starnav.machine import describe_machine

REPO = Path(__file__).resolve().parents[1]
ONLINE = "--resolution 512"
SPLIT = "0.1,0.45,0.45"

ARMS = {
    # name: (trainer options, description)
    "paper": ("--arch resnet50 --target theta --batch-size 12 --lr 1e-3 --image-size 128",
              "paper's recipe: ResNet-50 stem, theta target, batch 12, Adam 1e-3, fixed folder"),
    "paper_online": ("--arch resnet50 --target theta --batch-size 12 --lr 1e-3 --image-size 128 --online '{online}'",
                     "paper's recipe + online data"),
    "resnet18": ("--arch resnet18 --batch-size 32 --lr 1e-3 --lr-schedule cosine --image-size 128 --online '{online}'",
                 "ResNet-18 stem, (cos, sin) yaw, batch 32, cosine, online"),
    "resnet18_gn12": ("--arch resnet18 --norm group --batch-size 12 --lr 1e-3 --lr-schedule cosine --image-size 128 --online '{online}'",
                      "ResNet-18, GroupNorm, batch 12, cosine, online"),
    "coord_resnet18": ("--arch coord_resnet18 --batch-size 32 --lr 1e-3 --lr-schedule cosine --image-size 128 --online '{online}'",
                       "sub-pixel stem + CoordConv, batch 32, cosine, online"),
    "stars_pointnet": ("--arch stars_pointnet --stars 256 --batch-size 64 --lr 1e-3 --lr-schedule cosine --online '{online}'",
                       "PointNet on detected star lists (256/camera), batch 64, cosine, online"),
    "stars_phase": ("--arch stars_phase --stars 512 --batch-size 64 --online '{online}'",
                    "ridge readouts of yaw/shift-equivariant phase features of detected star lists (512/camera), "
                    "closed-form fit, online"),
    "stars_fourier": ("--arch stars_fourier --stars 512 --batch-size 64 --lr 1e-3 --lr-schedule cosine --online '{online}'",
                      "learned Fourier pooling of detected star lists (512/camera), batch 64, cosine, online"),
}
RATE = {"paper": 2.0, "paper_online": 2.0, "resnet18": 6.0, "resnet18_gn12": 5.0, "coord_resnet18": 1.5,
        "stars_pointnet": 15.0, "stars_fourier": 15.0, "stars_phase": 8.0}
"""Rough training samples/s on the 2-core machine; sizes each arm's epochs to the time budget."""


def sh(cmd: str, env: dict[str, str], log) -> str:
    log(f"$ {cmd}")
    r = subprocess.run(cmd, shell=True, cwd=REPO, env=env, capture_output=True, text=True)
    if r.returncode:
        raise SystemExit(f"failed ({r.returncode}): {cmd}\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}")
    return r.stdout


def val_curve(run: Path) -> list[float]:
    with open(run / "metrics.csv", newline="") as f:
        return [float(r["val_loss"]) for r in csv.DictReader(f)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="bench_out/learning")
    ap.add_argument("--minutes", type=float, default=5.0, help="training wall time per arm")
    ap.add_argument("--epochs", type=int, default=5, help="epochs per arm (samples per epoch from the budget)")
    ap.add_argument("--pairs", type=int, default=400, help="fixed folder: 10%% train, 45%% val, 45%% test (SPLIT)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--workers", type=int, default=1, help="DataLoader workers (online rendering)")
    ap.add_argument("--arms", default="paper,paper_online,resnet18,coord_resnet18,stars_fourier,stars_pointnet,stars_phase")
    ap.add_argument("--skip-throughput", action="store_true")
    a = ap.parse_args(argv)
    out = Path(a.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "OMP_NUM_THREADS": str(a.threads), "MKL_NUM_THREADS": str(a.threads)}
    lines: list[str] = []

    def log(m: str) -> None:
        print(m, flush=True)
        lines.append(m)

    t_all = time.perf_counter()
    log(f"command: python bench/bench_learning.py {' '.join(sys.argv[1:] if argv is None else argv)}")
    log(f"machine: {describe_machine()}; torch threads {a.threads}; load average {os.getloadavg()[0]:.2f} at start")
    data = out / "data"
    sh(f"{sys.executable} -m starnav gen {ONLINE} --n {a.pairs} --out {data} --quiet", env, log)
    obs = out / "observe.json"
    if not obs.is_file():
        sh(f"{sys.executable} -m starnav observe {ONLINE} --poses 50 --json {obs}", env, log)
    bound = json.loads(obs.read_text())
    crb_pos = (bound["crb_x_km"] ** 2 + bound["crb_z_km"] ** 2) ** 0.5
    crb_yaw = bound["crb_yaw_arcsec"] / 3600.0

    rows = []
    for name in a.arms.split(","):
        opts, desc = ARMS[name]
        run = out / "runs" / name
        per_epoch = max(24, int(RATE[name] * a.minutes * 60 / a.epochs))
        if "--online" in opts:
            opts += f" --online-samples {per_epoch}"
        workers = max(a.workers, 2) if name.startswith("stars_") else a.workers  # detection is the loader's cost
        cmd = (f"{sys.executable} -m trainer {data} --out {run} {opts.format(online=ONLINE)} --split {SPLIT} "
               f"--epochs {a.epochs} --workers {workers} --time-limit {a.minutes:g} --device cpu --no-progress")
        if not (run / "last.pt").is_file():
            t = time.perf_counter()
            sh(cmd, env, log)
            train_s = time.perf_counter() - t
        else:
            train_s = float("nan")
        sh(f"{sys.executable} -m starnav eval {run} {data} --split test --device cpu", env, log)
        rep = json.loads((run / "report.json").read_text())
        curve = val_curve(run)
        seen = per_epoch * len(curve) if "--online" in opts else 0
        rows.append({"arm": name, "what": desc, "pos_km": rep["position_rmse_km"], "yaw_deg": rep["yaw_mae_deg"],
                     "base_pos_km": rep["baseline_position_rmse_km"], "base_yaw_deg": rep["baseline_yaw_mae_deg"],
                     "n": rep["n"], "epochs": len(curve), "online_seen": seen, "train_s": train_s,
                     "val_min_epoch": 1 + curve.index(min(curve)), "val_last_over_min": curve[-1] / min(curve),
                     "command": cmd})
        log(f"{name}: pos {rep['position_rmse_km']:.4g} km, yaw {rep['yaw_mae_deg']:.3g} deg, "
            f"val curve {[float(f'{v:.4g}') for v in curve]}")

    log("")
    log("| arm | model and recipe | position RMSE km | / bound | yaw MAE deg | / bound | mean baseline pos km / yaw deg | epochs | "
        "online samples | train min | best val epoch | last/best val |")
    log("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        log(f"| {r['arm']} | {r['what']} | {r['pos_km']:,.0f} | {r['pos_km'] / crb_pos:,.0f} | {r['yaw_deg']:.3f} | "
            f"{r['yaw_deg'] / crb_yaw:,.0f} | {r['base_pos_km']:,.0f} / {r['base_yaw_deg']:.1f} | {r['epochs']} | "
            f"{r['online_seen']} | {r['train_s'] / 60:.1f} | {r['val_min_epoch']} | {r['val_last_over_min']:.2f} |")
    log(f"bound (starnav observe, 512 px, sigma 0.05 px): position {crb_pos:,.0f} km, yaw {crb_yaw:.2e} deg; "
        f"test n = {rows[0]['n'] if rows else 0}")

    if not a.skip_throughput:
        sh(f"{sys.executable} bench/bench_online.py --threads {a.threads} --json {out / 'throughput.json'}", env, log)
        for line in json.loads((out / "throughput.json").read_text())["table"]:
            log(line)
    log(f"total wall time {(time.perf_counter() - t_all) / 60:.1f} min")
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    (out / "summary.json").write_text(json.dumps({"rows": rows, "crb_pos_km": crb_pos, "crb_yaw_deg": crb_yaw}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
