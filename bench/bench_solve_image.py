"""`starnav solve-image` side by side with cedar-solve's tetra3 on the same synthetic real-camera frames.

    python bench/bench_solve_image.py [--n 30] [--fov 20] [--size 1024] [--bits 12] [--k1 0.03] [--seed 0]

Renders --n frames of the Hipparcos sky (:mod:`starnav.synthframe`: vignetting,
sky gradient, photon + read noise, hot pixels, an ADC of --bits, radial
distortion |k1| <= --k1, field stars fainter than the catalogue) at random
pointings and rolls; the solvers are told the FOV 4% wrong (alternately high and
low).  Solves each frame with starnav (robust detection + tracker) and, if
importable, with tetra3 (``pip install cedar-solve``, never a starnav
dependency): on its own centroids (``get_centroids_from_image``) and on
starnav's.  Reports success (boresight within 60" of the truth), boresight and
roll errors against the truth (median / p95), the two solvers' boresight
difference, and ms per frame for centroiding and solving separately.  Databases
are built (or loaded) before timing.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from catalogs import load_catalog  # noqa: E402
from starnav.detect import detect_stars_robust  # noqa: E402
from starnav.machine import describe_machine  # noqa: E402
from starnav.synthframe import FrameSpec, render_frame  # noqa: E402
from starnav.tracker import load_database, solve  # noqa: E402


def sep_arcsec(ra1, dec1, ra2, dec2) -> float:
    a = np.array([math.cos(math.radians(dec1)) * math.cos(math.radians(ra1)),
                  math.cos(math.radians(dec1)) * math.sin(math.radians(ra1)), math.sin(math.radians(dec1))])
    b = np.array([math.cos(math.radians(dec2)) * math.cos(math.radians(ra2)),
                  math.cos(math.radians(dec2)) * math.sin(math.radians(ra2)), math.sin(math.radians(dec2))])
    return math.degrees(2 * math.asin(min(1.0, np.linalg.norm(a - b) / 2))) * 3600.0


def roll_err_arcsec(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0) * 3600.0


class Tally:
    """Per-solver results over the frames."""

    def __init__(self, name: str):
        self.name, self.ok, self.wrong, self.err, self.roll, self.t_cent, self.t_solve = name, 0, 0, [], [], [], []
        self.fov_err = []

    def add(self, truth: FrameSpec, ra, dec, roll, fov, t_cent: float, t_solve: float) -> tuple[float, float] | None:
        self.t_cent.append(t_cent * 1e3)
        self.t_solve.append(t_solve * 1e3)
        if ra is None:
            return None
        e = sep_arcsec(ra, dec, truth.ra_deg, truth.dec_deg)
        if e > 60.0:
            self.wrong += 1
            return None
        self.ok += 1
        self.err.append(e)
        self.roll.append(roll_err_arcsec(roll, truth.roll_deg))
        self.fov_err.append(abs(fov - truth.fov_deg) / truth.fov_deg)
        return ra, dec

    def line(self, n: int) -> str:
        def q(v, p):
            return float(np.percentile(v, p)) if v else float("nan")

        return (f"| {self.name} | {self.ok}/{n} | {self.wrong} | {q(self.err, 50):.1f} / {q(self.err, 95):.1f} | "
                f"{q(self.roll, 50):.0f} / {q(self.roll, 95):.0f} | {q(self.fov_err, 50) * 100:.3f} | "
                f"{q(self.t_cent, 50):.1f} | {q(self.t_solve, 50):.1f} / {q(self.t_solve, 95):.1f} | "
                f"{q(self.t_cent, 50) + q(self.t_solve, 50):.1f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--fov", type=float, default=20.0)
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--bits", type=int, default=12, choices=(8, 12, 14, 16))
    ap.add_argument("--k1", type=float, default=0.03, help="largest |k1| of the frames' radial distortion")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    print(f"command: python bench/bench_solve_image.py --n {a.n} --fov {a.fov:g} --size {a.size} --bits {a.bits} "
          f"--k1 {a.k1:g} --seed {a.seed}")
    print(f"machine: {describe_machine()}")
    try:
        import tetra3

        logging.getLogger("tetra3").setLevel(logging.WARNING)
        logging.getLogger("tetra3.Tetra3").setLevel(logging.WARNING)
        t3 = tetra3.Tetra3()
        print(f"tetra3: cedar-solve {getattr(tetra3, '__version__', '')} default database "
              f"({t3.database_properties['num_patterns']} patterns, FOV {t3.database_properties['min_fov']:g}-"
              f"{t3.database_properties['max_fov']:g} deg, stars to mag {t3.database_properties['star_max_magnitude']:.1f})")
    except ImportError:
        t3 = None
        print("tetra3: not installed; starnav only (to compare: pip install cedar-solve)")
    stars = load_catalog()
    for fov in (a.fov * 1.04, a.fov * 0.96):  # build (or load) the databases before timing
        load_database(stars, fov)
    rng = np.random.default_rng(a.seed)
    ours, t3_own, t3_ours = Tally("starnav solve-image"), Tally("tetra3, own centroids"), Tally("tetra3, starnav centroids")
    diff = []
    for i in range(a.n):
        spec = FrameSpec(ra_deg=float(rng.uniform(0, 360)), dec_deg=math.degrees(math.asin(rng.uniform(-1, 1))),
                         roll_deg=float(rng.uniform(0, 360)), fov_deg=a.fov, width=a.size, height=a.size,
                         bits=a.bits, k1=float(rng.uniform(-a.k1, a.k1)), seed=a.seed * 1000 + i)
        frame = render_frame(spec, stars)
        given = a.fov * (1.04 if i % 2 else 0.96)
        t0 = time.perf_counter()
        det = detect_stars_robust(frame.pixels, max_code=frame.max_code)
        t1 = time.perf_counter()
        sol = solve(det.col, det.row, a.size, a.size, given, stars, det.saturated, db=load_database(stars, given))
        t2 = time.perf_counter()
        mine = ours.add(spec, sol.ra_deg if sol.solved else None, sol.dec_deg, sol.roll_deg, sol.fov_deg, t1 - t0, t2 - t1)
        if t3 is None:
            continue
        t0 = time.perf_counter()
        cent = tetra3.get_centroids_from_image(frame.pixels)
        t1 = time.perf_counter()
        r = t3.solve_from_centroids(cent, (a.size, a.size), fov_estimate=given, fov_max_error=0.05 * a.fov)
        t2 = time.perf_counter()
        theirs = t3_own.add(spec, r.get("RA"), r.get("Dec"), r.get("Roll"), r.get("FOV"), t1 - t0, t2 - t1)
        yx = np.stack([det.row, det.col], axis=1)
        t0 = time.perf_counter()
        r2 = t3.solve_from_centroids(yx, (a.size, a.size), fov_estimate=given, fov_max_error=0.05 * a.fov)
        t1 = time.perf_counter()
        ours_t = ours.t_cent[-1] / 1e3
        t3_ours.add(spec, r2.get("RA"), r2.get("Dec"), r2.get("Roll"), r2.get("FOV"), ours_t, t1 - t0)
        if mine and theirs:
            diff.append(sep_arcsec(mine[0], mine[1], theirs[0], theirs[1]))
    print()
    print("| solver | solved | wrong | boresight err median / p95 (arcsec) | roll err median / p95 (arcsec) | "
          "FOV err median (%) | centroiding ms | solve ms median / p95 | total ms |")
    print("|---|---|---|---|---|---|---|---|---|")
    for t in (ours, t3_own, t3_ours):
        if t.t_solve:
            print(t.line(a.n))
    if diff:
        print(f"\nstarnav vs tetra3 (own centroids) boresight difference: median {np.median(diff):.1f}\", "
              f"max {np.max(diff):.1f}\" over {len(diff)} frames both solved")
    print(f"(pixel scale {3600 * a.fov / a.size:.1f}\"/px; 'wrong' = solved more than 60\" from the truth)")


if __name__ == "__main__":
    main()
