"""A network on the `solar` preset: does it read the position from the Sun, Moon and planets, with and without the time?

It renders one dataset with the product's command line (`starnav gen --preset solar`: Hipparcos
distances, the `ecliptic4` rig of four 60 deg cameras, orbital velocity with aberration, the Sun,
Moon and planets from DE421 at epochs uniform in 2025-2035), trains `python -m trainer` on it twice
with the README's reduced CPU recipe (ResNet-18, 128 px per camera, batch 12, Adam 1e-3, target
auto = rot6d), once without and once with `--time-input`, each under `--time-limit`, evaluates both
on the test split (`starnav eval --split test`) and compares the position RMSE with the mean
baseline (the goal of issue 12: position RMSE <= 0.5 x baseline).

It also says what the test images hold (from the labels and `starnav.sky.bodies`: how often the Sun is
in a camera, how many planets and the Moon are drawn) and splits each arm's position error by
whether the Sun is in view.

    python bench/bench_solar_network.py --pairs 2000 --resolution 256 --image-size 128 --epochs 6 --time-limit 11

Writes docs/results/solar_network.{json,md}; prints the command and the machine.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import shlex
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench_fullpose import sh  # noqa: E402  (bench/ is on sys.path when this runs as a script)

from starnav.machine import describe_machine  # noqa: E402

ARMS = {"images": [], "images + time": ["--time-input"]}
ARM_TAGS = {"images": "images", "time": "images + time"}
"""--arms names of the arms."""
"""Arm name -> extra trainer options."""

GOAL_RATIO = 0.5
"""Issue 12: position RMSE at most half the mean baseline's."""


def load() -> str:
    """The 1, 5 and 15 minute load averages."""
    return ", ".join(f"{v:.2f}" for v in os.getloadavg())


def test_views(data: Path) -> dict[int, dict]:
    """Per test sample: Sun in an image (its camera blinded), and the Moon and planets drawn, brighter than the mag limit.

    From the labels and the product's own body geometry (`starnav.sky.bodies.body_view` / `camera_bodies`,
    what the reference renderer draws); bodies in a blinded camera are counted apart (the glare covers them).
    """
    from starnav.data.check import check_dataset
    from starnav.data.split import assign
    from starnav.geometry.rigs import load_rig
    from starnav.render.bodies import camera_bodies
    from starnav.sky.bodies import body_view, sun_in_view
    from starnav.solve.dataset import _pose, solver_for

    check = check_dataset(data, decode=False)
    config, _ = solver_for(check.config, data)
    cameras = load_rig(config.rig, config.resolution, config.fov_deg).cameras
    by_index = {s.index: s for s in check.samples}
    out = {}
    for i in assign(by_index, (0.7, 0.15, 0.15))["test"]:
        pose = _pose(by_index[i])
        view = body_view(config, pose)
        blinded = sun_in_view(config, pose, cameras)
        clear, under_glare = set(), set()
        sun_drawn = False
        for cam, off in zip(cameras, blinded):
            for b in camera_bodies(view, cam, pose.attitude, config.psf_sigma):
                if b.name == "sun":
                    sun_drawn = True
                    continue
                if view.mag[view.index(b.name)] > config.mag_limit:
                    continue
                (under_glare if off else clear).add(b.name)
        sun_dist = float(view.distance[view.index("sun")])
        out[i] = {"sun_in_view": bool(any(blinded)), "sun_drawn": sun_drawn, "bodies_clear": sorted(clear),
                  "bodies_under_glare": sorted(under_glare - clear), "sun_distance_1e6km": sun_dist}
    return out


def position_errors(run: Path) -> dict[int, tuple[float, float]]:
    """Per test sample: the 3-D position error (km) and the attitude error (deg), from predictions_test.csv."""
    out = {}
    with open(run / "predictions_test.csv") as fh:
        for row in csv.DictReader(fh):
            d = [float(row[f"{c}_pred"]) - float(row[f"{c}_true"]) for c in ("x", "z", "y")]
            out[int(row["index"])] = (1e6 * math.sqrt(sum(v * v for v in d)), float(row["attitude_error_deg"]))
    return out


def rms(values: list[float]) -> float:
    return float(np.sqrt(np.mean(np.square(values)))) if values else math.nan


def epochs_run(run: Path) -> tuple[int, list[float], float]:
    """Epochs in metrics.csv, the validation position RMSE (km) of each and the seconds of all."""
    with open(run / "metrics.csv") as fh:
        rows = list(csv.DictReader(fh))
    return len(rows), [float(r["val_position_rmse_km"]) for r in rows], sum(float(r["seconds"]) for r in rows)


def arm(name: str, extra: list[str], data: Path, args: argparse.Namespace, out: Path, views: dict[int, dict]) -> dict:
    """Train, evaluate and score one arm."""
    tag = ("time" if extra else "images") + args.run_suffix
    run = out / f"run_{tag}"
    py = sys.executable
    cmd = [py, "-m", "trainer", str(data), "--out", str(run), "--arch", args.arch, "--image-size", str(args.image_size),
           "--epochs", str(args.epochs), "--time-limit", str(args.time_limit), "--batch-size", "12", "--lr", "1e-3",
           "--target", "auto", "--cache", "--workers", str(args.workers), "--device", "cpu", "--no-progress", *extra]
    load_before = load()
    reused = args.reuse_runs and (run / "best.pt").is_file() and (run / "metrics.csv").is_file()
    t_train = math.nan if reused else sh(cmd, out / f"train_{tag}.log")
    sh([py, "-m", "starnav", "eval", str(run), str(data), "--split", "test", "--device", "cpu"], out / f"eval_{tag}.log")
    log = out / f"train_{tag}.log"
    ran = log.read_text().splitlines()[0] if log.is_file() else " ".join(shlex.quote(c) for c in cmd)
    rep = json.loads((run / "report.json").read_text())
    n_epochs, val_curve, epoch_seconds = epochs_run(run)
    errs = position_errors(run)
    sun = [e for i, (e, _) in errs.items() if views[i]["sun_in_view"]]
    dark = [e for i, (e, _) in errs.items() if not views[i]["sun_in_view"]]
    two = [e for i, (e, _) in errs.items() if len(views[i]["bodies_clear"]) >= 2]
    ratio = rep["position_rmse_km"] / rep["baseline_position_rmse_km"]
    att = [a for _, a in errs.values()]
    sun_d = [views[i]["sun_distance_1e6km"] * 1e6 for i in errs]
    return {
        "arm": name, "options": extra, "train_command": ran.replace(py + " ", "python ").replace(str(REPO) + "/", ""),
        "n_test": rep["n"], "epochs_run": n_epochs, "train_seconds": epoch_seconds,
        "train_wall_seconds": t_train, "reused_run": bool(reused), "load_before": load_before,
        "val_position_rmse_km_per_epoch": val_curve,
        "position_rmse_km": rep["position_rmse_km"], "position_median_km": rep["position_median_km"],
        "x_rmse_km": rep["x_rmse_km"], "z_rmse_km": rep["z_rmse_km"], "y_rmse_km": rep["y_rmse_km"],
        "baseline_position_rmse_km": rep["baseline_position_rmse_km"], "baseline_y_rmse_km": rep.get("baseline_y_rmse_km"),
        "ratio": ratio, "goal_met": bool(ratio <= GOAL_RATIO),
        "attitude_error_median_deg": rep["attitude_error_median_deg"],
        "attitude_error_p95_deg": rep["attitude_error_p95_deg"],
        "baseline_attitude_error_median_deg": rep["baseline_attitude_error_median_deg"],
        "velocity_rmse_kms": rep.get("velocity_rmse_kms"), "baseline_velocity_rmse_kms": rep.get("baseline_velocity_rmse_kms"),
        "position_rmse_km_sun_in_view": rms(sun), "n_sun_in_view": len(sun),
        "position_rmse_km_sun_not_in_view": rms(dark), "n_sun_not_in_view": len(dark),
        "position_rmse_km_two_clear_bodies": rms(two), "n_two_clear_bodies": len(two),
        # A body's direction from its image position needs the attitude: an attitude error of a deg turns the Sun's
        # direction by a deg, i.e. moves the position by the chord 2 d sin(a / 2) at the distance d to the Sun.
        "sun_direction_position_error_from_attitude_median_km": float(np.median(
            [2 * d * math.sin(math.radians(a) / 2) for d, a in zip(sun_d, att)])),
    }


def view_summary(views: dict[int, dict]) -> dict:
    """What the test images hold."""
    v = list(views.values())
    n = len(v)
    clear = [len(s["bodies_clear"]) for s in v]
    names: dict[str, int] = {}
    for s in v:
        for b in s["bodies_clear"]:
            names[b] = names.get(b, 0) + 1
    return {
        "n_test": n, "sun_in_view_fraction": sum(s["sun_in_view"] for s in v) / n,
        "sun_drawn_fraction": sum(s["sun_drawn"] for s in v) / n,
        "clear_bodies_mean": float(np.mean(clear)),
        "clear_bodies_fraction": {str(k): sum(c == k for c in clear) / n for k in range(0, max(clear) + 1)},
        "clear_bodies_at_least_two_fraction": sum(c >= 2 for c in clear) / n,
        "clear_body_frequency": dict(sorted(names.items(), key=lambda kv: -kv[1])),
        "bodies_under_glare_only_mean": float(np.mean([len(s["bodies_under_glare"]) for s in v])),
        "sun_distance_1e6km_median": float(np.median([s["sun_distance_1e6km"] for s in v])),
    }


def km(v: float) -> str:
    return f"{v / 1e6:.1f} × 10⁶"


def markdown(res: dict) -> str:
    """The results table and the notes."""
    a, vs = res["args"], res["views"]
    lines = [
        "# A network on `solar`: position from the solar system, with and without the time", "",
        f"`{res['command']}`", "", f"Machine: {res['machine']}; load average (1, 5, 15 min) {res['load_start']} at the start, "
        f"{res['load_end']} at the end; total wall time {res['wall_minutes']:.1f} min.", "",
        f"Data: `starnav gen --preset solar --n {a['pairs']} --resolution {a['resolution']}` (reference renderer; Hipparcos "
        "distances, `ecliptic4` rig: top/bottom along ±b3, fore/aft along ±b1, 60°; yaw attitude; orbital velocity with "
        "aberration; Sun, Moon and the eight planets from DE421 at epochs uniform in 2025–2035; x, z within ±10⁸ km, "
        f"y = 0), {res['gen_seconds']:.0f} s to render. Split 70/15/15 by the index hash: {res['views']['n_test']} test samples. "
        f"Network: `python -m trainer DATA --arch {a['arch']} --image-size {a['image_size']} --epochs {a['epochs']} "
        f"--time-limit {a['time_limit']} --batch-size 12 --lr 1e-3 --target auto --cache` (target rot6d: x, z, y, 6-D "
        "rotation, velocity; four cameras tiled), arms: "
        f"{', '.join(r['arm'] + (' (`' + ' '.join(r['options']) + '`)' if r['options'] else ' (as is)') for r in res['rows'])}; "
        "`starnav eval RUN DATA --split test`. Baselines: the training split's mean position and chordal mean rotation "
        "(report.json's `baseline_*`). "
        f"Goal (issue 12): position RMSE ≤ {GOAL_RATIO} × baseline.", "",
        *([f"Note: {res['note']}", ""] if res.get("note") else []),
        "| arm | epochs run | train min | position RMSE km | x, z, y RMSE km | mean baseline km | ratio | goal ≤ 0.5 "
        "| attitude error median (p95) | baseline median | RMSE, Sun in view (n) | RMSE, Sun not in view (n) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in res["rows"]:
        lines.append(
            f"| {r['arm']} | {r['epochs_run']} | {r['train_seconds'] / 60:.1f} | {km(r['position_rmse_km'])} "
            f"| {km(r['x_rmse_km'])}, {km(r['z_rmse_km'])}, {r['y_rmse_km']:.3g} | {km(r['baseline_position_rmse_km'])} "
            f"| {r['ratio']:.3f} | {'met' if r['goal_met'] else 'not met'} "
            f"| {r['attitude_error_median_deg']:.2f}° ({r['attitude_error_p95_deg']:.2f}°) "
            f"| {r['baseline_attitude_error_median_deg']:.1f}° "
            f"| {km(r['position_rmse_km_sun_in_view'])} ({r['n_sun_in_view']}) "
            f"| {km(r['position_rmse_km_sun_not_in_view'])} ({r['n_sun_not_in_view']}) |")
    freq = ", ".join(f"{k} {100 * v / vs['n_test']:.0f}%" for k, v in vs["clear_body_frequency"].items())
    dist = ", ".join(f"{k}: {100 * v:.0f}%" for k, v in vs["clear_bodies_fraction"].items())
    lines += [
        "", "What the test images hold (labels and `starnav.sky.bodies`' geometry, what the reference renderer draws):", "",
        f"- The Sun is in a camera's field (that camera flagged `sun_in_view_*` and blinded by glare) in "
        f"{100 * vs['sun_in_view_fraction']:.0f}% of the test samples (its disc drawn in {100 * vs['sun_drawn_fraction']:.0f}%); "
        f"median distance to the Sun {vs['sun_distance_1e6km_median']:.0f} × 10⁶ km.",
        f"- Moon and planets brighter than the magnitude limit in an unblinded camera: {vs['clear_bodies_mean']:.2f} per "
        f"sample (samples with 0, 1, 2, ... of them: {dist}); at least two in {100 * vs['clear_bodies_at_least_two_fraction']:.0f}%. "
        f"Samples showing each: {freq}. A further {vs['bodies_under_glare_only_mean']:.2f} per sample lie under a blinded camera's glare.",
    ]
    for r in res["rows"]:
        lines.append(
            f"- {r['arm']}: validation position RMSE per epoch (km) "
            f"{', '.join(f'{v:.3g}' for v in r['val_position_rmse_km_per_epoch'])}; on the {r['n_two_clear_bodies']} test "
            f"samples with two or more clear bodies {km(r['position_rmse_km_two_clear_bodies'])} km. The network's attitude "
            f"error alone would move the Sun's direction by a median {km(r['sun_direction_position_error_from_attitude_median_km'])} km "
            "across the line of sight.")
    return "\n".join(lines) + "\n"


def main() -> None:
    """Render, train both arms, evaluate, write the results."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pairs", type=int, default=2000)
    p.add_argument("--resolution", type=int, default=256)
    p.add_argument("--image-size", type=int, default=128)
    p.add_argument("--epochs", type=int, default=6)
    p.add_argument("--time-limit", type=float, default=11.0, help="minutes per arm (trainer --time-limit)")
    p.add_argument("--arch", default="resnet18")
    p.add_argument("--workers", type=int, default=2, help="DataLoader workers of the trainer")
    p.add_argument("--gen-workers", type=int, default=1,
                   help="starnav gen --workers (default 1: forked render workers share the DE421 kernel's open file "
                        "and can read a segment torn, 'cannot reshape array of size 61600 into shape (0,0)')")
    p.add_argument("--out", type=Path, default=REPO / "bench" / "out" / "solar_network")
    p.add_argument("--results", type=Path, default=REPO / "docs" / "results")
    p.add_argument("--reuse-runs", action="store_true",
                   help="evaluate an arm's existing run folder (best.pt and metrics.csv) instead of training it again")
    p.add_argument("--note", default="", help="a sentence printed under the data paragraph (how the run went)")
    p.add_argument("--table-only", action="store_true", help="rewrite the .md from the saved .json, run nothing")
    p.add_argument("--arms", default="images,time", help="which arms to run: images, time or both (comma-separated)")
    p.add_argument("--run-suffix", default="", help="appended to the run folders (run_images, run_time) and log names")
    p.add_argument("--results-name", default="solar_network", help="stem of the .md and .json written under --results")
    args = p.parse_args()
    md, js = args.results / f"{args.results_name}.md", args.results / f"{args.results_name}.json"
    arms = [a.strip() for a in args.arms.split(",") if a.strip()]
    unknown = sorted(set(arms) - set(ARM_TAGS))
    if unknown or not arms:
        p.error(f"--arms: expected images and/or time, got {args.arms!r}")
    if args.table_only:
        text = markdown(json.loads(js.read_text()))
        md.write_text(text)
        print(text)
        return
    t0 = time.perf_counter()
    args.out.mkdir(parents=True, exist_ok=True)
    command = "python bench/bench_solar_network.py " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    machine = describe_machine()
    load_start = load()
    print(command, "\n" + machine, "\nload average", load_start, flush=True)
    data = args.out / "data"
    gen_seconds = 0.0
    if not (data / "shards").is_dir():
        gen_seconds = sh([sys.executable, "-m", "starnav", "gen", "--preset", "solar", "--n", str(args.pairs),
                          "--resolution", str(args.resolution), "--workers", str(args.gen_workers), "--out", str(data), "--quiet"],
                         args.out / "gen.log")
    else:  # an existing dataset: the render seconds its shard manifests recorded
        gen_seconds = sum(json.loads(f.read_text())["run"]["render_seconds_this_run"] for f in (data / "shards").glob("*.json"))
    print(f"rendered {args.pairs} samples in {gen_seconds:.0f} s", flush=True)
    views = test_views(data)
    summary = view_summary(views)
    print(json.dumps(summary, indent=1), flush=True)
    rows = []
    for tag, name in ARM_TAGS.items():
        if tag in arms:
            rows.append(arm(name, ARMS[name], data, args, args.out, views))
            print(json.dumps(rows[-1], indent=1), flush=True)
    res = {"command": command, "machine": machine, "load_start": load_start, "load_end": load(),
           "wall_minutes": (time.perf_counter() - t0) / 60, "gen_seconds": gen_seconds,
           "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
           "goal_ratio": GOAL_RATIO, "note": args.note, "views": summary, "rows": rows}
    args.results.mkdir(parents=True, exist_ok=True)
    js.write_text(json.dumps(res, indent=2) + "\n")
    text = markdown(res)
    md.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
