"""Bench for issue 12, item 7: the pose solver with the Moon and planets as beacons, on `solar` renders.

    python bench/bench_solve_bodies.py [--n 150] [--resolution 512] [--priors none] [--keep DIR]

Renders a `solar` dataset with the real generator (reference engine), solves it with
`starnav solve`'s code in one process, and compares each pose whose position was fitted from
the bodies with `starnav observe`'s Cramer-Rao bound for the same pose (bodies in view, blinded
cameras left out) at the centroid noise the solver measured.  Prints the command, the machine,
one summary row per prior, the breakdown by how many bodies the bound sees, and the poses.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from starnav.config import resolve  # noqa: E402
from starnav.frames import UNITS_KM  # noqa: E402
from starnav.generate import run as generate  # noqa: E402
from starnav.machine import describe_machine  # noqa: E402
from starnav.observe import general_observability  # noqa: E402
from starnav.solve_dataset import _label_prior, _pose, solve_samples, solver_for, summarise  # noqa: E402
from starnav.validate import check_dataset  # noqa: E402


def run(n: int, resolution: int, priors: list[str], root: Path, show_poses: bool) -> None:
    """Generate, solve and print."""
    data = root / f"solar_{resolution}"
    if not (data / "labels").exists():
        t = time.perf_counter()
        generate(resolve({"preset": "solar", "n": n, "out": str(data), "resolution": resolution, "quiet": True}),
                 log=lambda *_: None)
        print(f"rendered {n} solar pairs at {resolution} px in {time.perf_counter() - t:.1f} s")
    check = check_dataset(data, decode=False)
    config, solver = solver_for(check.config, data)
    samples = check.samples[:n]
    for prior in priors:
        priors_by = {s.index: (_label_prior(s, solver) if prior == "labels" else None) for s in samples}
        t = time.perf_counter()
        results = solve_samples(solver, samples, priors_by)
        wall = time.perf_counter() - t
        s = summarise(config, solver, samples, results, prior, 100, wall)
        sigma = s["centroid_sigma_px"]
        print(f"\nprior {prior}: solved {s['solved']}/{s['n']}, centroid noise {sigma:.4f} px, yaw RMSE "
              f"{s['yaw_rmse_arcsec']:.3f}\" (confidently wrong {s['confident_wrong']}), velocity RMSE "
              f"{s['velocity_rmse_kms']:.3f} km/s, {s['seconds_per_pair'] * 1e3:.0f} ms per pair")
        print("| prior | pairs | position fitted | RMSE km | median km | bound median km | median error / bound | "
              "within 2x bound | median error / own sigma | beyond 5 own sigma |")
        print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        print(f"| {prior} | {s['n']} | {s['position_fitted']} | {s['position_fitted_rmse_km']:.3g} | "
              f"{s['position_fitted_median_km']:.3g} | {s.get('position_fitted_crb_median_km', math.nan):.3g} | "
              f"{s.get('position_error_over_bound_median', math.nan):.2f} | "
              f"{100 * s.get('position_within_2x_bound', math.nan):.0f}% | {s['position_error_over_sigma_median']:.2f} | "
              f"{s['position_confident_wrong']} |")
        # every pose: the bound's bodies, whether the solver fitted the position, error, own sigma, bound
        rows = []
        for smp in samples:
            r = results[smp.index]
            g = general_observability(solver.sky, _pose(smp), config, sigma)
            crb = math.hypot(g["crb_x_km"], g["crb_z_km"])
            err = math.hypot(r.x - smp.x, r.z - smp.z) * UNITS_KM if r.solved else math.nan
            own = math.hypot(r.sigma_x, r.sigma_z) * UNITS_KM if r.solved else math.nan
            bodies = {b.split(":", 1)[1] for b in g["bodies_in_view"]}
            rows.append((smp.index, len(bodies), r.solved and r.position_observable, err, own, crb, r.note.split("bodies: ")[-1]))
        print("\nby bodies in view (the bound's count): poses, position fitted, median error / bound of the fitted")
        for k in sorted({row[1] for row in rows}):
            sel = [row for row in rows if row[1] == k]
            fit = [row for row in sel if row[2]]
            ratio = np.median([row[3] / row[5] for row in fit]) if fit else math.nan
            print(f"  {k} bodies: {len(sel)} poses, fitted {len(fit)}, median error / bound {ratio:.2f}, "
                  f"bound median {np.median([row[5] for row in sel]):.3g} km")
        if show_poses:
            print("\nindex bodies fitted error_km own_sigma_km bound_km note")
            for row in rows:
                print(f"{row[0]:5d} {row[1]:2d} {int(row[2])} {row[3]:11.4g} {row[4]:11.4g} {row[5]:11.4g}  {row[6][:100]}")


def main() -> None:
    """Command line."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n", type=int, default=150)
    p.add_argument("--resolution", type=int, default=512)
    p.add_argument("--priors", default="none", help="comma-separated: none, labels")
    p.add_argument("--keep", type=Path, default=None, help="render into (and reuse) this folder")
    p.add_argument("--poses", action="store_true", help="print every pose")
    a = p.parse_args()
    print(f"command: python bench/bench_solve_bodies.py --n {a.n} --resolution {a.resolution} --priors {a.priors}"
          + (" --poses" if a.poses else ""))
    print(f"machine: {describe_machine()}")
    print(f"load average: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    priors = [q.strip() for q in a.priors.split(",") if q.strip()]
    if a.keep is not None:
        a.keep.mkdir(parents=True, exist_ok=True)
        run(a.n, a.resolution, priors, a.keep, a.poses)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            run(a.n, a.resolution, priors, Path(tmp), a.poses)
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
