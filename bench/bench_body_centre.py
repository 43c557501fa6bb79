"""Bench for issue 29, item 3: body centres (starnav.solve.body_centre) against independent synthetic images.

    python bench/bench_body_centre.py [--noise 5] [--positions 6] [--seed 29] [--quick]

For each kind (``psf``: unresolved, ``limb``: resolved discs, ``saturated``: clipped cores,
``point``: unresolved bodies drawn as the renderer does, a point at the centre of light), radius and
phase angle: the error of the measured centre of figure against the truth (``tests/body_images.py``:
a Lambert sphere sampled finely, each sample a pixel-integrated Gaussian of sigma 0.8 px), over
``--positions`` sub-pixel positions and bright-limb directions times ``--noise`` noise realisations.
Columns: ``noise-free max``: the largest error without noise (the model's own bias); ``bias``: the
length of the mean error vector with noise; ``RMS``: per axis; ``norm RMS``: RMS of the errors
normalised by the reported covariance (the fit's part only: the images have the exact radius and
phase, so the assumed radius/phase/limb errors are set to 0); ``ms``: time per measurement.
Then two bodies at a few edge-to-edge gaps (joint fit, or flagged ``blend``), and bodies near the
edge of a camera's field (tests/body_images.camera_body_image), measured with the camera's shape
(starnav.solve.body_geometry.project_body) and as a plain circle.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from starnav.geometry.frames import CameraModel, mount_from  # noqa: E402
from starnav.solve.body_centre import BLEND_GAP_FWHM, Neighbour, measure_body  # noqa: E402
from starnav.solve.body_geometry import project_body  # noqa: E402
from tests.body_images import camera_body_image, disc_image, point_at_light  # noqa: E402

SIGMA = 0.8
PHASES = (0, 30, 60, 90, 120, 150)
EXACT = dict(radius_sigma_frac=0.0, phase_sigma_rad=0.0, limb_sigma_rad=0.0)


def machine() -> str:
    """One line naming the machine."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return f"{cpu}, {os.cpu_count()} logical CPUs, load {load:.1f}, {platform.system()}, Python {platform.python_version()}"


def case(kind: str, radius: float, phase_deg: float, peak: float, noise: float, positions: int, reps: int,
         rng: np.random.Generator) -> tuple[float, float, float, float, float, int]:
    """(noise-free max error, bias, RMS per axis, normalised RMS, ms per measurement, measurements not usable)."""
    a = math.radians(phase_deg)
    size = int(2 * math.ceil(radius + 14))
    errs, norms, free, times, bad = [], [], [], [], 0
    for _ in range(positions):
        ang = rng.uniform(0.0, 2.0 * math.pi)
        col, row = size / 2 + rng.uniform(-0.5, 0.5), size / 2 + rng.uniform(-0.5, 0.5)
        draw = point_at_light if kind == "point" else disc_image
        img0 = draw(size, col, row, radius, a, ang, 1.0, SIGMA)
        img0 *= peak / img0.max()
        limb = (math.cos(ang), math.sin(ang))
        gc, gr = col + rng.normal(0, 0.5), row + rng.normal(0, 0.5)
        m = measure_body(np.minimum(img0, 1.0), gc, gr, radius, a, limb, SIGMA, 1.0, noise, **EXACT)
        free.append(math.hypot(m.col - col, m.row - row) if m.usable else math.inf)
        for _ in range(reps):
            img = np.minimum(img0 + rng.normal(0.0, noise, img0.shape), 1.0)
            t = time.perf_counter()
            m = measure_body(img, gc, gr, radius, a, limb, SIGMA, 1.0, noise, **EXACT)
            times.append(time.perf_counter() - t)
            if not m.usable:
                bad += 1
                continue
            e = np.array([m.col - col, m.row - row])
            errs.append(e)
            norms.append(float(e @ np.linalg.solve(m.cov, e)) / 2.0)
    e = np.array(errs).reshape(-1, 2)
    return (max(free), float(np.hypot(*e.mean(axis=0))) if len(e) else math.nan, float(np.sqrt((e ** 2).mean())) if len(e) else math.nan,
            float(np.sqrt(np.mean(norms))) if norms else math.nan, 1e3 * float(np.median(times)), bad)


def blend_rows(noise: float, reps: int, rng: np.random.Generator) -> None:
    """Two bodies at edge-to-edge gaps in PSF FWHM: the first body's error, normalised RMS and how often it is flagged."""
    fwhm = 2.0 * math.sqrt(2.0 * math.log(2.0)) * SIGMA
    print(f"\n## Two bodies (joint fit; flagged blend below {BLEND_GAP_FWHM:g} FWHM edge to edge), phase 60 deg, noise {noise}\n")
    print("| body (R px) | neighbour (R px, flux ratio) | gap FWHM | blend | bias px | RMS px | norm RMS |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    a, ang = math.radians(60.0), 0.7
    limb = (math.cos(ang), math.sin(ang))
    for r1, r2, ratio in ((0.3, 0.3, 0.3), (2.0, 0.6, 0.1), (6.0, 1.5, 0.05)):
        for gap in (0.0, 0.5, 1.0, 2.0, 3.0):
            errs, norms, flagged = [], [], 0
            for _ in range(reps):
                d = rng.uniform(0, 2 * math.pi)
                c1 = np.array([32.0, 32.0]) + rng.uniform(-0.5, 0.5, 2)
                c2 = c1 + (r1 + r2 + gap * fwhm) * np.array([math.cos(d), math.sin(d)])
                img = disc_image(64, c1[0], c1[1], r1, a, ang, 1.0) + disc_image(64, c2[0], c2[1], r2, a, ang, ratio)
                img *= 0.6 / img.max()
                img = np.minimum(img + rng.normal(0.0, noise, img.shape), 1.0)
                g = rng.normal(0.0, 0.3, 4)
                m = measure_body(img, c1[0] + g[0], c1[1] + g[1], r1, a, limb, SIGMA, 1.0, noise,
                                 others=[Neighbour(c2[0] + g[2], c2[1] + g[3], r2, a, limb)], **EXACT)
                if m.kind == "blend":
                    flagged += 1
                if not m.usable:
                    continue
                e = np.array([m.col - c1[0], m.row - c1[1]])
                errs.append(e)
                norms.append(float(e @ np.linalg.solve(m.cov, e)) / 2.0)
            e = np.array(errs).reshape(-1, 2)
            fmt = (lambda v: f"{v:.4f}") if len(e) else (lambda v: "–")
            print(f"| {r1:g} | {r2:g}, {ratio:g} | {gap:g} | {flagged}/{reps} | {fmt(float(np.hypot(*e.mean(axis=0))) if len(e) else 0)} | "
                  f"{fmt(float(np.sqrt((e ** 2).mean())) if len(e) else 0)} | {f'{math.sqrt(np.mean(norms)):.2f}' if norms else '–'} |")


def off_axis_rows(rng: np.random.Generator) -> None:
    """Bodies 25-28 deg off the axis of a 160 px, 60 deg camera (pinhole and with a lens): with the camera's shape, and as a circle."""
    print("\n## Off axis (160 px, 60 deg camera; noise-free; guess 0.5 px off)\n")
    print("| lens | off axis deg | R px | phase deg | error with shape px | ms | error as a circle px | ms |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for lens, dist in (("pinhole", {}), ("k1 -0.08, k2 0.01", dict(k1=-0.08, k2=0.01))):
        cam = CameraModel("c", mount_from([0, 0, 1], [0, 1, 0]), 160, 160, 60.0, 60.0, **dist)
        right, up, fwd = cam.axes(np.eye(3))
        for off, radius, ph in ((0, 10.0, 90), (25, 1.5, 90), (25, 6.0, 150), (25, 10.0, 90), (25, 20.0, 60), (25, 20.0, 120)):
            th, a = math.radians(off), math.radians(ph)
            unit = math.cos(th) * fwd + math.sin(th) * (0.8 * right + 0.6 * up)
            across = np.cross(unit, up)
            across /= np.linalg.norm(across)
            to_sun = -math.cos(a) * unit + math.sin(a) * across
            rho = radius / max(cam.fx, cam.fy)
            img = camera_body_image(cam, np.eye(3), unit, rho, to_sun, 1.0, SIGMA)
            img *= 0.5 / img.max()
            pb = project_body(cam, np.eye(3), unit, rho, to_sun)
            out = []
            for shape in (pb.shape, None):
                t = time.perf_counter()
                m = measure_body(img, pb.col + 0.4, pb.row - 0.3, pb.radius_px, pb.phase_rad, pb.limb_dir, SIGMA, 1.0, 0.01, shape=shape)
                out += [math.hypot(m.col - pb.col, m.row - pb.row), 1e3 * (time.perf_counter() - t)]
            print(f"| {lens} | {off} | {radius:g} | {ph} | {out[0]:.4f} | {out[1]:.0f} | {out[2]:.3f} | {out[3]:.0f} |")


def main() -> None:
    """Print the tables."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--noise", type=int, default=5, help="noise realisations per position")
    ap.add_argument("--positions", type=int, default=6, help="sub-pixel positions and limb directions per case")
    ap.add_argument("--seed", type=int, default=29)
    ap.add_argument("--quick", action="store_true", help="fewer radii and phases")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    print(f"# bench_body_centre: python bench/bench_body_centre.py {' '.join(sys.argv[1:])}\n")
    print(f"Machine: {machine()}; PSF sigma {SIGMA} px; noise 0.01 (unsaturated: peak pixel 0.5), 0.003 (saturated)\n")
    phases = (0, 90, 150) if args.quick else PHASES
    rows = [("psf", r, 0.5, 0.01) for r in (0.2, 0.5, 1.0, 2.0)] + [("point", r, 0.5, 0.01) for r in (0.2, 0.45)]
    rows += [("limb", r, 0.5, 0.01) for r in (2.5, 6.0, 20.0)]
    rows += [("saturated", r, p, 0.003) for r in (0.3, 1.0, 2.0, 6.0) for p in (10.0, 100.0, 1000.0)]
    if args.quick:
        rows = [r for r in rows if r[1] in (0.2, 1.0, 6.0, 20.0)]
    print("| kind | R px | peak / saturation | phase deg | noise-free max px | bias px | RMS px | norm RMS | ms | not usable |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    summary: dict[str, list[tuple[float, ...]]] = {}
    for kind, radius, peak, noise in rows:
        for ph in phases:
            free, bias, rms, norm, ms, bad = case(kind, radius, ph, peak, noise, args.positions, args.noise, rng)
            print(f"| {kind} | {radius:g} | {peak:g} | {ph} | {free:.4f} | {bias:.4f} | {rms:.4f} | {norm:.2f} | {ms:.1f} | {bad} |")
            key = f"{kind} R {min(r[1] for r in rows if r[0] == kind):g}-{max(r[1] for r in rows if r[0] == kind):g} px"
            summary.setdefault(key, []).append((free, bias, norm, ms, bad))
    print("\n## Summary over radii and phases (0-150 deg)\n")
    print("| kind | cases | worst noise-free px | worst bias px | norm RMS range | median ms | not usable |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for key, vals in summary.items():
        v = np.array(vals)
        print(f"| {key} | {len(v)} | {v[:, 0].max():.4f} | {v[:, 1].max():.4f} | {v[:, 2].min():.2f}-{v[:, 2].max():.2f} | "
              f"{np.median(v[:, 3]):.1f} | {int(v[:, 4].sum())} |")
    blend_rows(0.005, args.positions * 2, rng)
    off_axis_rows(rng)


if __name__ == "__main__":
    main()
