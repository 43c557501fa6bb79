"""Are the solver's sigmas honest on sensor frames?  `starnav gen --sensor S --resolution R`, then `starnav solve`.

For each sensor and resolution: renders N pairs (the default preset: the ecliptic seed rig, stars on a
sphere of radius 1000 x 1e6 km, lost in space), solves them with this tree's solver and, with
``--baseline-src DIR`` (a checkout of another commit, e.g. ``git archive main | tar -x -C DIR``), with that
tree's solver too, on the same images in the same run, and scores both CSVs with
:mod:`starnav.solve.calibration`: solved share, confidently wrong (beyond 5 of its own sigmas in x, z or
yaw) count and share, the normalised errors' RMS, position RMSE against the median fit 1-sigma, yaw RMSE
against its median 1-sigma, and the failed samples' reasons.  Prints a markdown table, the command and
the machine.

    python bench/bench_solve_sigmas.py --n 200 --seed 1 --work /tmp/sigbench --baseline-src /tmp/main_src

``--calibrate`` instead measures the detector's centroid errors at the true pose (the labels), per class
of star: saturated, and unsaturated by the detector's own sigma; the residual RMS per axis against the
sigma the detector claims (the measurement behind ``starnav.solve.fit.SATURATED_SIGMA_PX``).

    python bench/bench_solve_sigmas.py --calibrate --n 20 --seed 0
"""

from __future__ import annotations

import argparse
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from starnav.data.check import check_dataset  # noqa: E402
from starnav.geometry.frames import UNITS_KM  # noqa: E402
from starnav.machine import describe_machine  # noqa: E402
from starnav.solve.calibration import normalised_errors, read_solve_csv, sigma_figures  # noqa: E402


def _run(cmd: list[str], env: dict[str, str] | None = None, cwd: Path | None = None) -> None:
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=cwd)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{done.stdout}\n{done.stderr}")


def score(root: Path, csv_path: Path) -> dict:
    """The figures of one solve CSV against the dataset's labels."""
    samples = check_dataset(root, decode=False).samples
    results = read_solve_csv(csv_path)
    samples = [s for s in samples if s.index in results]
    solved = [s for s in samples if results[s.index].solved]
    out = sigma_figures(samples, results, yaw_only=True)
    dpos, spos, dyaw, syaw = [], [], [], []
    for s in solved:
        r = results[s.index]
        _, _, datt, dp = normalised_errors(s, r, True)
        dpos.append(math.hypot(*dp) if dp.size else math.nan)
        spos.append(math.hypot(r.sigma_x, r.sigma_z) * UNITS_KM)
        dyaw.append(float(datt[0]))
        syaw.append(r.sigma_yaw_deg * 3600.0)
    rms = lambda v: float(np.sqrt(np.nanmean(np.square(v)))) if len(v) else math.nan  # noqa: E731
    med = lambda v: float(np.nanmedian(v)) if len(v) else math.nan  # noqa: E731
    reasons: dict[str, int] = {}
    for s in samples:
        r = results[s.index]
        if not r.solved:
            key = re.sub(r"\d+", "N", r.status.split(" (")[0])[:90]
            reasons[key] = reasons.get(key, 0) + 1
    out.update(n=len(samples), solved=len(solved), position_rmse_km=rms(dpos), position_sigma_median_km=med(spos),
               yaw_rmse_arcsec=rms(dyaw), yaw_sigma_median_arcsec=med(syaw), reasons=reasons,
               unexplained_failures=sum(1 for s in samples if not results[s.index].solved and not results[s.index].status.strip()))
    return out


def calibrate(root: Path, n: int) -> list[str]:
    """Lines: per class of matched star, the centroid residual RMS at the labels' pose against the detector's sigma."""
    from starnav.solve.dataset import _label_prior, solver_for
    from starnav.solve.identify import associate
    from starnav.solve.solver import GATES, load_linear

    check = check_dataset(root, decode=False)
    _, solver = solver_for(check.config, root)
    rows = []
    for s in check.samples[:n]:
        theta = _label_prior(s, solver)
        for camera, path in s.image_paths.items():
            det = solver.detect(load_linear(path))
            m = associate(solver.model, theta, {camera: det}, solver.candidates, GATES[-1][0])[camera]
            col, row, _ = solver.model.pixels(theta, camera, m.star)
            for k in range(len(m)):
                rows.append((bool(m.saturated[k]), float(m.sigma[k]), m.col[k] - col[k], m.row[k] - row[k]))
    a = np.array(rows, dtype=np.float64).reshape(-1, 4)
    sat = a[:, 0] > 0
    out = []
    for name, keep in (("saturated", sat), ("unsaturated, sigma < 0.01 px", ~sat & (a[:, 1] < 0.01)),
                       ("unsaturated, 0.01-0.03 px", ~sat & (a[:, 1] >= 0.01) & (a[:, 1] < 0.03)),
                       ("unsaturated, >= 0.03 px", ~sat & (a[:, 1] >= 0.03))):
        if keep.sum() >= 2:
            out.append(f"| {root.name} | {name} | {int(keep.sum())} | {np.sqrt(np.mean(a[keep, 2] ** 2)):.4f} | "
                       f"{np.sqrt(np.mean(a[keep, 3] ** 2)):.4f} | {np.median(a[keep, 1]):.4f} |")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--sensors", default="startracker,cheap")
    ap.add_argument("--resolutions", default="128,512")
    ap.add_argument("--work", type=Path, default=Path("/tmp/starnav_sigmas"))
    ap.add_argument("--baseline-src", type=Path, default=None, help="a source tree whose solver is scored too")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--calibrate", action="store_true", help="measure centroid errors at the true pose per class of star")
    ap.add_argument("--reuse", action="store_true", help="score a solve CSV already in the dataset folder instead of solving again")
    a = ap.parse_args(argv)
    starnav = [sys.executable, "-m", "starnav"]
    print(f"command: python bench/bench_solve_sigmas.py {' '.join(argv if argv is not None else sys.argv[1:])}")
    print(f"machine: {describe_machine()}")
    rows = []
    for sensor in a.sensors.split(","):
        for res in (int(r) for r in a.resolutions.split(",")):
            root = a.work / f"{sensor}{res}_seed{a.seed}_n{a.n}"
            _run(starnav + ["gen", "--n", str(a.n), "--seed", str(a.seed), "--sensor", sensor, "--resolution", str(res),
                            "--out", str(root), "--workers", str(a.workers), "--quiet"])
            if a.calibrate:
                rows.append(calibrate(root, a.n))
                continue
            trees = [("this tree", None)] + ([("baseline", a.baseline_src)] if a.baseline_src else [])
            for name, src in trees:
                csv_path = root / f"solve_{'new' if src is None else 'baseline'}.csv"
                env = dict(os.environ)
                if src is not None:  # run from the other tree (python -m puts the working directory first on sys.path)
                    env["PYTHONPATH"] = str(Path(src).resolve())
                if not (a.reuse and csv_path.is_file()):
                    _run(starnav + ["solve", str(root.resolve()), "--quiet", "--workers", str(a.workers), "--out", str(csv_path.resolve()),
                                    "--json", str(csv_path.with_suffix(".json").resolve())], env=env,
                         cwd=None if src is None else Path(src).resolve())
                rows.append((sensor, res, name, score(root, csv_path)))
    if a.calibrate:
        print("\n| dataset | stars | matched | residual RMS col (px) | row (px) | detector's sigma, median (px) |")
        print("| --- | --- | --- | --- | --- | --- |")
        print("\n".join(line for lines in rows for line in lines))
        return 0
    print()
    print("| sensor | px | solver | solved | confidently wrong | normalised RMS (pos, yaw) | position RMSE / median 1-sigma (km) "
          "| yaw RMSE / median 1-sigma (arcsec) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for sensor, res, name, s in rows:
        print(f"| {sensor} | {res} | {name} | {s['solved']}/{s['n']} | {s['confident_wrong']} "
              f"({100 * s['confident_wrong_fraction']:.1f}%) | {s['normalised_rms']:.2f} ({s['normalised_position_rms']:.2f}, "
              f"{s['normalised_attitude_rms']:.2f}) | {s['position_rmse_km']:,.0f} / {s['position_sigma_median_km']:,.0f} "
              f"| {s['yaw_rmse_arcsec']:.2f} / {s['yaw_sigma_median_arcsec']:.2f} |")
    print()
    for sensor, res, name, s in rows:
        if s["reasons"]:
            top = sorted(s["reasons"].items(), key=lambda kv: -kv[1])
            print(f"{sensor} {res} px, {name}: failed " + "; ".join(f"{v} x {k}" for k, v in top))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
