"""Benchmark: the hybrid (a trained network's poses as the solver's prior) against lost in space, same test pairs.

    python bench/bench_hybrid.py [--root bench/out/learned_vs_solved] [--presets default,physical] [--limit N]
                                 [--repeat R] [--sigma auto|none|KM,DEG]

Uses the runs and datasets of ``bench/learned_vs_solved.py`` (ROOT/PRESET/run, ROOT/PRESET/data;
run that first, or give --pairs/--epochs to build small ones here).  For each preset the
network predicts the test split (``starnav predict``), and every test pair's images are decoded
once; then, per pair and alternating (the order rotates every repeat), the solver runs

- lost in space (no prior),
- the hybrid: the network's pose as an uncertain prior, searched within 3 sigma of the network's
  validation error (``--sigma auto``: RUN/metrics.csv; or KM,DEG),
- the former hybrid: the network's pose as one exact start (then lost in space when it fails),
- the labels as prior (the fast path, for reference),

and the benchmark prints, per preset and variant, solved pairs, position and yaw RMSE against
the labels, how many poses equal lost in space's (50 km, 0.05 arcsec), fallbacks to lost in
space and the solver's seconds per pair (mean over pairs of the per-pair median of the repeats;
PNG decoding excluded, the same for all), with the command, the machine and the load average.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import shlex
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from starnav.machine import describe_machine  # noqa: E402

VARIANTS = ("lost in space", "hybrid (window)", "former hybrid (one start)", "labels")


def _load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"{one:.2f}, {five:.2f}, {fifteen:.2f}"


def _build(root: Path, preset: str, pairs: int, epochs: int, resolution: int, image_size: int, arch: str) -> None:
    """A dataset and a trained run as learned_vs_solved.py makes them (only what is missing)."""
    data, run = root / preset / "data", root / preset / "run"
    py = sys.executable
    if not (data / "labels").is_dir():
        subprocess.check_call([py, "-m", "starnav", "gen", "--preset", preset, "--n", str(pairs), "--resolution",
                               str(resolution), "--out", str(data), "--workers", "2", "--quiet"], cwd=REPO)
    if not (run / "best.pt").is_file():
        subprocess.check_call([py, "-m", "trainer", str(data), "--out", str(run), "--arch", arch, "--epochs", str(epochs),
                               "--image-size", str(image_size), "--workers", "2", "--no-progress"], cwd=REPO)


def _bench_preset(root: Path, preset: str, limit: int | None, repeat: int, sigma_arg: str) -> dict:
    from starnav.data.check import check_dataset
    from starnav.data.split import assign
    from starnav.solve.dataset import _label_prior, parse_prior_sigma, solver_for
    from starnav.solve.solver import load_linear
    from trainer.cli import predictions_csv
    from trainer.refine import run_prior_sigma

    data, run = root / preset / "data", root / preset / "run"
    check = check_dataset(data, decode=False)
    _, solver = solver_for(check.config, data)
    meta = json.loads((run / "config.json").read_text())["meta"]
    test = set(assign([s.index for s in check.samples], tuple(meta["split"]))["test"])
    samples = [s for s in check.samples if s.index in test][:limit]
    pred_csv = root / preset / "bench_hybrid_predictions.csv"
    predictions_csv(run, data, "test", pred_csv)
    with open(pred_csv, newline="") as fh:
        pred = {int(r["index"]): r for r in csv.DictReader(fh)}
    sigma = run_prior_sigma(run) if sigma_arg == "auto" else parse_prior_sigma(sigma_arg)
    y0 = 0.5 * sum(solver.bounds["y"])
    seconds = {v: [] for v in VARIANTS}
    results = {v: [] for v in VARIANTS}
    net_err = []
    for k, s in enumerate(samples):
        images = {cam: load_linear(p) for cam, p in s.image_paths.items()}
        p = pred[s.index]
        prior = np.array([float(p["x"]), float(p["z"]), y0, float(p["yaw_deg"])])
        net_err.append((math.hypot(prior[0] - s.x, prior[1] - s.z), abs((prior[3] - s.yaw_deg + 180) % 360 - 180)))
        calls = {  # (prior, prior_sigma)
            "lost in space": (None, None),
            "hybrid (window)": (prior, sigma),
            "former hybrid (one start)": (prior, None),
            "labels": (_label_prior(s, solver), None),
        }
        times = {v: [] for v in VARIANTS}
        for r in range(repeat):
            order = VARIANTS[(k + r) % len(VARIANTS):] + VARIANTS[:(k + r) % len(VARIANTS)]
            for v in order:
                t0 = time.perf_counter()
                res = solver.solve(images, calls[v][0], prior_sigma=calls[v][1])
                times[v].append(time.perf_counter() - t0)
                if r == 0:
                    results[v].append(res)
        for v in VARIANTS:
            seconds[v].append(statistics.median(times[v]))
    rows = []
    lis = results["lost in space"]
    for v in VARIANTS:
        res = results[v]
        ok = [(s, r) for s, r in zip(samples, res) if r.solved]
        pos = [math.hypot(r.x - s.x, r.z - s.z) * 1e6 for s, r in ok]
        yaw = [((r.yaw_deg - s.yaw_deg + 180) % 360 - 180) * 3600 for s, r in ok]
        same = sum(a.solved and b.solved and (not solver.position_free or math.hypot(a.x - b.x, a.z - b.z) * 1e6 < 50)
                   and abs((a.yaw_deg - b.yaw_deg + 180) % 360 - 180) * 3600 < 0.05 for a, b in zip(lis, res))
        rows.append({
            "variant": v, "n": len(samples), "solved": len(ok),
            "position_rmse_km": float(np.sqrt(np.mean(np.square(pos)))) if pos and solver.position_free else None,
            "yaw_rmse_arcsec": float(np.sqrt(np.mean(np.square(yaw)))) if yaw else None,
            "same_as_lost_in_space": int(same),
            "fallbacks": sum(r.mode == "lost-in-space after prior" for r in res),
            "seconds_per_pair": float(np.mean(seconds[v])),
        })
    e = np.array(net_err)
    return {"preset": preset, "distance_model": check.config.get("distance_model"), "position_observable": solver.position_free,
            "sigma_km": None if sigma is None else sigma[0] * 1e6, "sigma_yaw_deg": None if sigma is None else sigma[1],
            "network_position_rmse_km": float(np.sqrt(np.mean(e[:, 0] ** 2)) * 1e6),
            "network_yaw_mae_deg": float(np.mean(e[:, 1])), "rows": rows}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", type=Path, default=REPO / "bench" / "out" / "learned_vs_solved")
    ap.add_argument("--presets", default="default,physical")
    ap.add_argument("--limit", type=int, default=None, help="first N test pairs (default all)")
    ap.add_argument("--repeat", type=int, default=1, help="timed solves per pair and variant (the median counts)")
    ap.add_argument("--sigma", default="auto", help="auto (the run's validation error), none, or KM,DEG")
    ap.add_argument("--pairs", type=int, default=None, help="build a missing dataset and run with this many pairs")
    ap.add_argument("--epochs", type=int, default=2)
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--image-size", type=int, default=128)
    ap.add_argument("--arch", default="resnet18")
    a = ap.parse_args()
    command = "python bench/bench_hybrid.py " + " ".join(shlex.quote(x) for x in sys.argv[1:])
    load0 = _load()
    t0 = time.perf_counter()
    out = []
    for preset in a.presets.split(","):
        if a.pairs:
            _build(a.root, preset, a.pairs, a.epochs, a.resolution, a.image_size, a.arch)
        out.append(_bench_preset(a.root, preset, a.limit, a.repeat, a.sigma))
    wall = time.perf_counter() - t0
    md = [f"Command: `{command}`; machine: {describe_machine()}; load average {load0} at the start, {_load()} at the end; "
          f"{wall / 60:.1f} min.", ""]
    for p in out:
        model = "sphere" if p["distance_model"] == "sphere" else "Hipparcos distances"
        md += [f"{p['preset']} ({model}): network position RMSE {p['network_position_rmse_km']:,.0f} km, yaw MAE "
               f"{p['network_yaw_mae_deg']:.2f} deg; window 3 x ({p['sigma_km'] or float('nan'):,.0f} km, "
               f"{p['sigma_yaw_deg'] or float('nan'):.2f} deg)", "",
               "| variant | solved | position RMSE km | yaw RMSE arcsec | same pose as lost in space | fallbacks | s per pair "
               "| vs lost in space |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
        base = p["rows"][0]["seconds_per_pair"]
        for r in p["rows"]:
            pos = "unobservable" if not p["position_observable"] else f"{r['position_rmse_km']:,.0f}"
            md.append(f"| {r['variant']} | {r['solved']}/{r['n']} | {pos} | {r['yaw_rmse_arcsec']:.3f} "
                      f"| {r['same_as_lost_in_space']}/{r['n']} | {r['fallbacks']} | {r['seconds_per_pair']:.4f} "
                      f"| {r['seconds_per_pair'] / base:.2f} |")
        md.append("")
    (a.root / "bench_hybrid.md").write_text("\n".join(md) + "\n")
    (a.root / "bench_hybrid.json").write_text(json.dumps({"command": command, "machine": describe_machine(),
                                                          "load_start": load0, "load_end": _load(), "presets": out},
                                                         indent=2) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
