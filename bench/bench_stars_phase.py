"""How ``stars_phase`` scales with training pairs, and what its ladders do as the position signal fades.

Per star distance model (the default sphere of radius 1000 x 1e6 km, radius 1e4, Hipparcos distances)
one dataset of ``--pairs`` pairs from the real generator (reference renderer, 60 deg, ``--resolution``);
the last ``--test`` pairs are the test set; ``stars_phase`` is fitted in closed form on the first N
pairs for each N of ``--train`` and evaluated on the test set against the generator's labels and the
mean baseline.  Star lists are the trainer's (``trainer.stars``: detections on the PNGs).

    python bench/bench_stars_phase.py --pairs 3000 --test 600 --train 150,300,600,1200,2400
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from starnav.data.check import load_checked
from starnav.generate import main as generate
from starnav.machine import describe_machine
from trainer.data import InputSpec, PairDataset
from trainer.model import build_model
from trainer.targets import yaw_error_deg

MODELS = {"sphere r=1000": [], "sphere r=1e4": ["--radius", "10000"], "Hipparcos distances": ["--preset", "physical"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="bench_out/stars_phase")
    ap.add_argument("--pairs", type=int, default=3000)
    ap.add_argument("--test", type=int, default=600)
    ap.add_argument("--train", default="150,300,600,1200,2400")
    ap.add_argument("--resolution", type=int, default=512)
    ap.add_argument("--models", default=",".join(MODELS))
    a = ap.parse_args(argv)
    sizes = [int(n) for n in a.train.split(",")]
    if max(sizes) + a.test > a.pairs:
        raise SystemExit("--train: the largest training size plus --test exceeds --pairs")
    torch.set_num_threads(2)
    print(f"command: python bench/bench_stars_phase.py {' '.join(sys.argv[1:] if argv is None else argv)}")
    print(f"machine: {describe_machine()}; load average {os.getloadavg()[0]:.2f} at start")
    rows = []
    t_all = time.perf_counter()
    for name in a.models.split(","):
        root = Path(a.out) / name.replace(" ", "_").replace("=", "")
        if not (root / "labels").is_dir():
            assert generate(["--engine", "reference", "--n", str(a.pairs), "--out", str(root), "--resolution",
                             str(a.resolution), "--quiet", *MODELS[name]]) == 0
        samples = load_checked(root, log=lambda _m: None).samples
        ds = PairDataset(samples, InputSpec("png", a.resolution, 1, "sum", 3, stars=512), "yaw", 100.0)
        t = time.perf_counter()
        x = torch.stack([ds[i][0] for i in range(len(ds))])
        detect_s = (time.perf_counter() - t) / len(ds)
        y = ds.targets
        test = slice(len(ds) - a.test, len(ds))
        held = samples[test]
        tx, tz, tyaw = (np.array([getattr(s, k) for s in held]) for k in ("x", "z", "yaw_deg"))
        base = float(np.sqrt(np.mean((tx - tx.mean()) ** 2 + (tz - tz.mean()) ** 2))) * 1e6
        for n in sizes:
            model = build_model("stars_phase", 3, 4)
            t = time.perf_counter()
            for b in range(0, n, 64):
                model.accumulate(x[b:min(b + 64, n)], y[b:min(b + 64, n)])
            model.solve()
            fit_s = time.perf_counter() - t
            out = model(x[test]).numpy()
            pos = np.hypot(out[:, 0] * 100.0 - tx, out[:, 1] * 100.0 - tz) * 1e6
            yaw = yaw_error_deg(np.degrees(np.arctan2(out[:, 3], out[:, 2])), tyaw)
            r = {"model": name, "train": n, "test": a.test, "position_rmse_km": float(np.sqrt(np.mean(pos ** 2))),
                 "position_max_km": float(pos.max()), "baseline_km": base, "yaw_mae_deg": float(yaw.mean()),
                 "yaw_max_deg": float(yaw.max()), "rungs": model.rungs(), "fit_s": fit_s, "detect_s_per_pair": detect_s}
            rows.append(r)
            print(f"{name}, {n} train: position {r['position_rmse_km']:,.0f} km (max {r['position_max_km']:,.0f}), "
                  f"yaw MAE {r['yaw_mae_deg']:.4f} deg, rungs {r['rungs']}", flush=True)
    print()
    print("| star distance model | training pairs | position RMSE km | max km | mean baseline km | yaw MAE deg | max deg | "
          "rungs yaw / x / z | fit s |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        g = r["rungs"]
        print(f"| {r['model']} | {r['train']:,} | {r['position_rmse_km']:,.0f} | {r['position_max_km']:,.0f} | "
              f"{r['baseline_km']:,.0f} | {r['yaw_mae_deg']:.4f} | {r['yaw_max_deg']:.3f} | {g['yaw']} / {g['x']} / {g['z']} | "
              f"{r['fit_s']:.1f} |")
    print(f"{a.test} test pairs per model, {a.resolution} px, 60 deg; total wall time {(time.perf_counter() - t_all) / 60:.1f} min")
    Path(a.out).mkdir(parents=True, exist_ok=True)
    (Path(a.out) / "summary.json").write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
