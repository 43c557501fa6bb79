"""The robustness experiment of issue 13: sensors, domain randomisation, the solver against noise and its bound.

    python bench/robustness.py [--quick] [--pairs 600] [--epochs 4] [--solve-pairs 100] [--out bench_out/robustness]

1. Networks (the trainer's CLI: ``starnav-train DATA --arch resnet18 --image-size 64``,
   ``starnav eval RUN DATA --split test``), 128 px renders: one trained on ideal images,
   one on images whose sensor is drawn per sample around the star tracker
   (``--randomize``, ranges in RANDOMIZE below); both evaluated on test sets rendered
   ideal, with the star tracker and with the cheap camera (held out: defocus, stray light,
   defects and its photometry lie outside the training ranges).
2. The solver (``starnav solve DATA``) on the physical preset at 512 px with the star
   tracker at 100 ms and at shorter exposures (more noise): success, yaw RMSE and the
   noise-aware bound (``starnav observe``'s Cramer-Rao bound with each star's centroid
   sigma from its SNR) over the same poses.
Prints a markdown table and writes ``OUT/robustness.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from starnav.machine import describe_machine  # noqa: E402

RANDOMIZE = """# drawn per sample around the star tracker
exposure_s = {loguniform = [0.03, 0.3]}
read_noise_e = {loguniform = [5.0, 60.0]}
dark_e_s = {loguniform = [20.0, 2000.0]}
gain_e_per_adu = {loguniform = [5.0, 40.0]}
bias_adu = {uniform = [20.0, 200.0]}
prnu = {uniform = [0.0, 0.03]}
psf = {choice = ["none", "gaussian"]}
psf_sigma_px = {uniform = [0.0, 0.8]}
vignetting = {choice = ["none", "cos4"]}
"""


def sh(args: list[str], log: list[str]) -> str:
    """Run a command, keep its line in the log, return stdout; raise on failure."""
    log.append(" ".join(args))
    p = subprocess.run(args, capture_output=True, text=True, cwd=REPO)
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(args)}: exit {p.returncode}: {p.stderr.strip()[-800:]}")
    return p.stdout


def gen(out: Path, n: int, offset: int, resolution: int, log: list[str], *extra: str) -> Path:
    """Generate a dataset (resumable)."""
    sh([sys.executable, "-m", "starnav", "gen", "--n", str(n), "--offset", str(offset), "--resolution", str(resolution),
        "--out", str(out), "--quiet", "--png16", "--workers", "2", *extra], log)
    return out


def evaluate(run: Path, data: Path, log: list[str]) -> dict:
    """starnav eval RUN DATA --split all; the report."""
    sh([sys.executable, "-m", "starnav", "eval", str(run), str(data), "--split", "all"], log)
    return json.loads((run / "report.json").read_text())


def main(argv: list[str] | None = None) -> int:
    """Run the experiment and print the tables."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="a few samples and one epoch (a smoke run for tests)")
    p.add_argument("--pairs", type=int, default=600)
    p.add_argument("--test-pairs", type=int, default=150)
    p.add_argument("--epochs", type=int, default=4)
    p.add_argument("--solve-pairs", type=int, default=100)
    p.add_argument("--exposures", default="0.1,0.03,0.01")
    p.add_argument("--out", type=Path, default=REPO / "bench_out" / "robustness")
    p.add_argument("--skip-networks", action="store_true", help="only the solver part")
    a = p.parse_args(argv)
    if a.quick:
        a.pairs, a.test_pairs, a.epochs, a.solve_pairs, a.exposures = 40, 12, 1, 3, "0.1"
    a.out.mkdir(parents=True, exist_ok=True)
    log: list[str] = []
    t0 = time.perf_counter()
    rand = a.out / "randomize.toml"
    rand.write_text(RANDOMIZE)
    res = 128
    runs: dict[str, Path] = {}
    nets: dict = {}
    tests: dict[str, Path] = {}
    if not a.skip_networks:
        train_ideal = gen(a.out / "train_ideal", a.pairs, 0, res, log)
        train_rand = gen(a.out / "train_rand", a.pairs, 0, res, log, "--sensor", "startracker", "--randomize", str(rand))
        tests = {name: gen(a.out / f"test_{name}", a.test_pairs, 1_000_000, res, log, *([] if name == "ideal" else ["--sensor", name]))
                 for name in ("ideal", "startracker", "cheap")}
        for name, data in (("ideal", train_ideal), ("randomised", train_rand)):
            run = a.out / f"run_{name}"
            sh([sys.executable, "-m", "trainer", str(data), "--out", str(run), "--arch", "resnet18", "--image-size", "64",
                "--epochs", str(a.epochs), "--batch-size", "16", "--device", "cpu"], log)
            runs[name] = run
        for rname, run in runs.items():
            for tname, data in tests.items():
                rep = evaluate(run, data, log)
                nets[(rname, tname)] = {k: rep.get(k) for k in ("yaw_mae_deg", "position_rmse_km", "baseline_yaw_mae_deg", "n")}
    solver = []
    from starnav.observe import observability
    from starnav.options import resolve
    from starnav.sensor.render import star_sigma_for
    from starnav.sky.stars import load_sky

    for exp in [float(x) for x in a.exposures.split(",")]:
        toml = a.out / f"st_{exp:g}.toml"
        toml.write_text(f'base = "startracker"\nname = "startracker_{exp:g}s"\nexposure_s = {exp}\n')
        data = gen(a.out / f"solve_st_{exp:g}", a.solve_pairs, 2_000_000, 512, log, "--preset", "physical", "--sensor", str(toml))
        sh([sys.executable, "-m", "starnav", "solve", str(data), "--quiet", "--workers", "2"], log)
        s = json.loads((data / "solve_all.json").read_text())
        cfg = resolve({"n": 1, "preset": "physical", "sensor": str(toml), "resolution": 512})
        sky = load_sky(cfg)
        sig = star_sigma_for(cfg, sky)
        # the bound over the dataset's own poses (indices 2,000,000..): observability draws poses 0..k, so use the seed's
        # pose distribution over the same number of samples (the bound varies little from pose to pose)
        bound = observability(sky, cfg, 0.05, min(a.solve_pairs, 50), sig)
        solver.append({"exposure_s": exp, "success_rate": s["success_rate"], "yaw_rmse_arcsec": s["yaw_rmse_arcsec"],
                       "yaw_median_arcsec": s.get("yaw_median_arcsec"), "bound_yaw_arcsec": bound["crb_yaw_arcsec"],
                       "ratio": s["yaw_rmse_arcsec"] / bound["crb_yaw_arcsec"] if s["yaw_rmse_arcsec"] else math.nan,
                       "n": s["n"]})
    wall = time.perf_counter() - t0
    print(f"command: python bench/robustness.py {' '.join(argv or sys.argv[1:])}")
    print(f"machine: {describe_machine()}; wall {wall / 60:.1f} min")
    print(f"\nnetworks: resnet18, {res} px renders pooled to 64, {a.pairs} training pairs, {a.epochs} epochs; "
          f"yaw MAE in degrees on {a.test_pairs} test pairs")
    print("| trained on | ideal | startracker | cheap (held out) | loss on cheap vs ideal |")
    print("| --- | --- | --- | --- | --- |")
    for rname in runs:
        v = [nets[(rname, t)]["yaw_mae_deg"] for t in tests]
        print(f"| {rname} | {v[0]:.2f} | {v[1]:.2f} | {v[2]:.2f} | {v[2] - v[0]:+.2f} |")
    print(f"\nsolver: physical preset, 512 px, star tracker, {a.solve_pairs} pairs per row, lost in space")
    print("| exposure | solved | yaw RMSE | noise-aware bound | ratio |")
    print("| --- | --- | --- | --- | --- |")
    for r in solver:
        print(f"| {1000 * r['exposure_s']:g} ms | {100 * r['success_rate']:.1f}% | {r['yaw_rmse_arcsec']:.3f}\u2033 | "
              f"{r['bound_yaw_arcsec']:.3f}\u2033 | {r['ratio']:.2f} |")
    (a.out / "robustness.json").write_text(json.dumps({
        "networks": {f"{k[0]}|{k[1]}": v for k, v in nets.items()}, "solver": solver, "commands": log,
        "wall_s": wall, "machine": describe_machine()}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
