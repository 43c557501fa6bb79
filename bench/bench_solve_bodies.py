"""Bench for issue 12, item 7: the pose solver with the Moon and planets as beacons, on `solar` renders.

    python bench/bench_solve_bodies.py [--n 150] [--resolution 512] [--priors none] [--keep DIR] [--poses] [--calibrate]

Renders a `solar` dataset with the real generator (reference engine), solves it with
`starnav solve`'s code in one process, and compares each pose whose position was fitted from
the bodies with `starnav observe`'s Cramer-Rao bound for the same pose (bodies in view, blinded
cameras left out) at the centroid noise the solver measured.  Prints the command, the machine,
one summary row per prior, the breakdown by how many bodies the bound sees, and the poses.
``--calibrate`` measures instead the bodies' centroid errors at the true poses by kind of blob
(unsaturated, saturated by pixel count, blended with another body, crowded by a star), the
figures behind ``starnav.solve.solver.BODY_SIGMA_SATURATED_PX``.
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

from starnav.data.check import check_dataset  # noqa: E402
from starnav.generate import run as generate  # noqa: E402
from starnav.geometry.frames import UNITS_KM  # noqa: E402
from starnav.machine import describe_machine  # noqa: E402
from starnav.observe import general_observability  # noqa: E402
from starnav.options import resolve  # noqa: E402
from starnav.solve.dataset import _label_prior, _pose, solve_samples, solver_for, summarise  # noqa: E402

NETWORK_PRIOR_ERROR = (26.0, 10.0)
"""--priors network: 1-sigma per axis of the priors' position (1e6 km) and yaw (deg): the ResNet-18 on `solar` with
`ecliptic6` (images + time), 36.8e6 km RMSE (26e6 km per axis) and 10.1 deg median (docs/results/solar6_network.md)."""


def render(n: int, resolution: int, seed: int, root: Path) -> Path:
    """The `solar` dataset of the bench (rendered once into ``root``, reused after)."""
    data = root / f"solar_{resolution}_seed{seed}"
    if not (data / "labels").exists():
        t = time.perf_counter()
        generate(resolve({"preset": "solar", "n": n, "out": str(data), "resolution": resolution, "quiet": True, "seed": seed}),
                 log=lambda *_: None)
        print(f"rendered {n} solar samples at {resolution} px in {time.perf_counter() - t:.1f} s")
    return data


def run(n: int, resolution: int, seed: int, priors: list[str], root: Path, show_poses: bool, centres: list[str] = ("fit",)) -> None:
    """Generate, solve and print."""
    data = render(n, resolution, seed, root)
    check = check_dataset(data, decode=False)
    config, solver = solver_for(check.config, data)
    samples = check.samples[:n]
    by_prior = {}
    for prior, how in [(p, c) for c in centres for p in priors]:
        solver.measure_bodies = how == "fit"
        what = "fitted to the images (starnav.solve.body_measure)" if how == "fit" else "the blobs' centroids (before issue 29)"
        print(f"\nbody centres: {what}")
        prior_sigma = None
        if prior == "network":  # the labels off by a network's measured errors, as `starnav eval --refine` seeds the solver
            rng = np.random.default_rng(seed)
            pos, yaw = NETWORK_PRIOR_ERROR
            priors_by = {s.index: np.array([s.x + rng.normal(0.0, pos), s.z + rng.normal(0.0, pos), s.y,
                                            (s.yaw_deg + rng.normal(0.0, yaw)) % 360.0]) for s in samples}
            prior_sigma = (pos, yaw)
        else:
            priors_by = {s.index: (_label_prior(s, solver) if prior == "labels" else None) for s in samples}
        t = time.perf_counter()
        results = solve_samples(solver, samples, priors_by, prior_sigma=prior_sigma)
        by_prior[(prior, how)] = results
        wall = time.perf_counter() - t
        s = summarise(config, solver, samples, results, prior, 100, wall)
        sigma = s["centroid_sigma_px"]
        print(f"\nprior {prior}: solved {s['solved']}/{s['n']}, centroid noise {sigma:.4f} px, yaw RMSE "
              f"{s['yaw_rmse_arcsec']:.3f}\" (confidently wrong {s['confident_wrong']}), velocity RMSE "
              f"{s['velocity_rmse_kms']:.3f} km/s, {s['seconds_per_pair'] * 1e3:.0f} ms per pair")
        print("| prior | pairs | position fitted | RMSE km | bound RMS km | median km | bound median km | median error / bound | "
              "within 2x bound | own sigma median km | median error / own sigma | beyond 5 own sigma |")
        print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        print(f"| {prior} | {s['n']} | {s['position_fitted']} | {s['position_fitted_rmse_km']:.3g} | "
              f"{s.get('position_fitted_crb_rms_km', math.nan):.3g} | "
              f"{s['position_fitted_median_km']:.3g} | {s.get('position_fitted_crb_median_km', math.nan):.3g} | "
              f"{s.get('position_error_over_bound_median', math.nan):.2f} | "
              f"{100 * s.get('position_within_2x_bound', math.nan):.0f}% | {s['position_fitted_sigma_median_km']:.3g} | "
              f"{s['position_error_over_sigma_median']:.2f} | "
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
        norm = np.array([((results[m.index].x - m.x) / results[m.index].sigma_x, (results[m.index].z - m.z) / results[m.index].sigma_z)
                         for m in samples if results[m.index].solved and results[m.index].position_observable]).reshape(-1, 2)
        fitted = [row for row in rows if row[2]]
        if len(norm):
            rmse = math.sqrt(np.mean([row[3] ** 2 for row in fitted]))
            bound_rms = math.sqrt(np.mean([row[5] ** 2 for row in fitted]))
            print(f"goals ({len(norm)} positions fitted): median error / bound {np.median([row[3] / row[5] for row in fitted]):.2f} "
                  f"(<= 1.5), RMSE / bound RMS {rmse / bound_rms:.2f} (<= 2), normalised errors' RMS "
                  f"{math.sqrt(np.mean(norm ** 2)):.2f} (0.7-1.5), beyond 5 sigma {100 * np.mean(np.abs(norm).max(axis=1) > 5):.1f}% "
                  f"(<= 0.5%), bound median over all poses {np.median([row[5] for row in rows]):.3g} km")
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
    for how in centres:
        if ("none", how) in by_prior and ("network", how) in by_prior:
            compare_hybrid(samples, by_prior[("none", how)], by_prior[("network", how)])


def compare_hybrid(samples, lis, hybrid) -> None:
    """Where lost in space fixes the position from two or more bodies: the hybrid's error against lost in space's."""
    def err(r, smp):
        return math.hypot(r.x - smp.x, r.z - smp.z) * UNITS_KM

    both = [(err(lis[s.index], s), err(hybrid[s.index], s)) for s in samples
            if lis[s.index].solved and lis[s.index].position_fix == "bodies"]
    if not both:
        print("\nhybrid: no pose fixed by two bodies lost in space")
        return
    e = np.array(both)
    fixed = sum(1 for s in samples if lis[s.index].solved and lis[s.index].position_fix == "bodies"
                and hybrid[s.index].solved and hybrid[s.index].position_fix == "bodies")
    print(f"\nhybrid (priors off by {NETWORK_PRIOR_ERROR[0]:g}e6 km per axis and {NETWORK_PRIOR_ERROR[1]:g} deg, their sigma) "
          f"where lost in space fixes the position from the bodies ({len(e)} poses): also fixed by the bodies {fixed}, "
          f"error at or below lost in space's (within 1 km or 1%) {int(np.sum(e[:, 1] <= np.maximum(e[:, 0] * 1.01, e[:, 0] + 1.0)))}, "
          f"RMSE {math.sqrt(np.mean(e[:, 1] ** 2)):.4g} km against {math.sqrt(np.mean(e[:, 0] ** 2)):.4g} km")


def calibrate(n: int, resolution: int, seed: int, root: Path) -> None:
    """Per-axis centroid errors of the bodies' candidate detections at the true poses, by kind of blob."""
    from starnav.sky.bodies import body_view
    from starnav.solve.fit import Beacons
    from starnav.solve.identify import body_candidates
    from starnav.solve.solver import BLEND_PX, CROWD_CONTRAST, CROWD_PX, load_linear

    data = render(n, resolution, seed, root)
    check = check_dataset(data, decode=False)
    config, solver = solver_for(check.config, data)
    rows = []
    for smp in check.samples[:n]:
        pose = _pose(smp)
        view = body_view(config, pose, solver.body_names, aberration=False)
        solver.model.beacons = Beacons(view.unit * view.distance[:, None], pose.position.copy())
        theta = np.r_[smp.x, smp.z, smp.y, smp.yaw_deg, smp.velocity]
        for cam in solver.rig.cameras:
            col, row, inside = solver.model.pixels(theta, cam.name, np.arange(len(view.names)), bodies=True)
            inside &= (view.mag <= config.mag_limit) & (col > 3) & (col < cam.width - 3) & (row > 3) & (row < cam.height - 3)
            if not inside.any():
                continue
            image = load_linear(smp.image_paths[cam.name])
            if np.mean(image.max(axis=-1) >= 0.999) > 0.5:
                continue  # blinded
            cands = body_candidates(solver.model, theta, cam.name, solver.detect(image), solver.candidates[cam.name])
            if not len(cands):
                continue
            scol, srow, sin = solver.model.pixels(theta, cam.name, solver.candidates[cam.name])
            for b in np.flatnonzero(inside):
                j = int(np.argmin(np.hypot(cands.col - col[b], cands.row - row[b])))
                others = np.hypot(col[inside] - col[b], row[inside] - row[b])
                others = others[others > 0]
                near = sin & (np.hypot(scol - col[b], srow - row[b]) < CROWD_PX)
                crowd = float(solver.sky.flux[solver.candidates[cam.name][near]].max() / cands.flux[j]) if near.any() else 0.0
                kind = ("blend" if others.size and others.min() < BLEND_PX else "crowded" if crowd >= CROWD_CONTRAST
                        else "unsaturated" if not cands.saturated[j] else
                        "saturated, < 45 px" if cands.npix[j] < 45 else "saturated, 45-49 px" if cands.npix[j] < 50 else
                        "saturated, >= 50 px")
                rows.append((kind, cands.col[j] - col[b], cands.row[j] - row[b]))
    print(f"\nbody centroid errors at the true poses ({n} pairs, {resolution} px): per-axis RMS and robust sigma (px)")
    print("| blob | bodies | beyond 3 px | RMS | robust sigma | 90th percentile |")
    print("| --- | --- | --- | --- | --- | --- |")
    for kind in ("unsaturated", "saturated, < 45 px", "saturated, 45-49 px", "saturated, >= 50 px", "blend", "crowded"):
        e = np.array([(r[1], r[2]) for r in rows if r[0] == kind]).reshape(-1, 2)
        far = np.hypot(e[:, 0], e[:, 1]) >= 3.0
        e = e[~far]
        if not e.size:
            print(f"| {kind} | 0 | | | | |")
            continue
        print(f"| {kind} | {len(far)} | {int(far.sum())} | {np.sqrt(np.mean(e**2)):.4f} | {np.median(np.abs(e)) / 0.6745:.4f} | "
              f"{np.percentile(np.abs(e), 90):.4f} |")
    calibrate_centres(config, solver, check.samples[:n])


def calibrate_centres(config, solver, samples) -> None:
    """Each body's fitted centre of figure at the true pose against the model's projection, by kind, with its own sigma."""
    from collections import Counter

    from starnav.sky.bodies import body_view
    from starnav.solve.body_measure import BodyMeasurer, PredictedBody, centre_sigma, image_bits
    from starnav.solve.fit import Beacons
    from starnav.solve.solver import load_linear

    rows = []
    for smp in samples:
        pose = _pose(smp)
        view = body_view(config, pose, solver.body_names, aberration=False)
        solver.model.beacons = Beacons(view.unit * view.distance[:, None], pose.position.copy())
        theta = np.r_[smp.x, smp.z, smp.y, smp.yaw_deg, smp.velocity]
        images = {cam.name: load_linear(smp.image_paths[cam.name]) for cam in solver.rig.cameras}
        measurer = BodyMeasurer(images, image_bits(config))
        attitude = solver.model.attitude(theta)
        for cam in solver.rig.cameras:
            col, row, inside = solver.model.pixels(theta, cam.name, np.arange(len(view.names)), bodies=True)
            inside &= (view.mag <= config.mag_limit) & (col > 3) & (col < cam.width - 3) & (row > 3) & (row < cam.height - 3)
            if not inside.any() or np.mean(images[cam.name].max(axis=-1) >= 0.999) > 0.5:
                continue
            scol, srow, sin = solver.model.pixels(theta, cam.name, solver.candidates[cam.name])
            measurer.mask_stars(cam.name, scol[sin], srow[sin], solver.sky.flux[solver.candidates[cam.name][sin]], config.psf_sigma)
            preds = [PredictedBody(int(b), float(col[b]), float(row[b]), float(view.angular_radius[b] * cam.fx))
                     for b in np.flatnonzero(inside)]
            for p in preds:
                got = measurer.measure(cam.name, cam, attitude, view, p, (p.col, p.row), config.psf_sigma, preds)
                rows.append((got.kind, got.col - p.col, got.row - p.row, centre_sigma(got), got.note.split(" (")[0]))
    print(f"\nfitted body centres at the true poses ({len(samples)} samples): error against the projection of the body's "
          "centre, per axis (px), and the centre's own 1-sigma")
    print("| kind | bodies | RMS error | median abs error | median own sigma | normalised RMS | beyond 5 sigma |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for kind in ("psf", "limb", "saturated"):
        e = np.array([(r[1], r[2]) for r in rows if r[0] == kind]).reshape(-1, 2)
        sig = np.array([r[3] for r in rows if r[0] == kind])
        if not len(e):
            print(f"| {kind} | 0 | | | | | |")
            continue
        nrm = e / sig[:, None]
        print(f"| {kind} | {len(e)} | {np.sqrt(np.mean(e ** 2)):.4f} | {np.median(np.abs(e)):.4f} | {np.median(sig):.4f} | "
              f"{np.sqrt(np.mean(nrm ** 2)):.2f} | {int(np.sum(np.abs(nrm).max(axis=1) > 5))} |")
    left = Counter(f"{r[0]}: {r[4]}" for r in rows if r[0] in ("blend", "rejected"))
    print("left out: " + ", ".join(f"{k} ({v})" for k, v in left.most_common()))


def main() -> None:
    """Command line."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n", type=int, default=150)
    p.add_argument("--resolution", type=int, default=512)
    p.add_argument("--seed", type=int, default=0, help="the dataset's --seed")
    p.add_argument("--priors", default="none", help="comma-separated: none, labels, network (labels off by a network's errors)")
    p.add_argument("--keep", type=Path, default=None, help="render into (and reuse) this folder")
    p.add_argument("--poses", action="store_true", help="print every pose")
    p.add_argument("--centres", default="fit", help="comma-separated: fit (the solver's body centres), blob (blob centroids)")
    p.add_argument("--calibrate", action="store_true", help="measure the bodies' centroid errors instead")
    a = p.parse_args()
    print(f"command: python bench/bench_solve_bodies.py --n {a.n} --resolution {a.resolution} --seed {a.seed} --priors {a.priors}"
          + (" --poses" if a.poses else "") + (" --calibrate" if a.calibrate else "") + f" --centres {a.centres}")
    print(f"machine: {describe_machine()}")
    print(f"load average: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    priors = [q.strip() for q in a.priors.split(",") if q.strip()]
    job = (lambda root: calibrate(a.n, a.resolution, a.seed, root)) if a.calibrate else \
        (lambda root: run(a.n, a.resolution, a.seed, priors, root, a.poses, [c.strip() for c in a.centres.split(",") if c.strip()]))
    if a.keep is not None:
        a.keep.mkdir(parents=True, exist_ok=True)
        job(a.keep)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            job(Path(tmp))
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
