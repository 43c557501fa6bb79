"""Bench for issue 12: the position bound with the Sun, Moon and planets as beacons, and the cost of rendering them.

    python bench/bench_bodies.py [--poses 200] [--sigma 0.05 0.008] [--resolutions 512 2048] [--render 20] [--rig RIG]

For each resolution and centroid noise: ``starnav observe --preset solar``'s figures (medians over
poses, best decile, the fraction of poses under 10,000 and 2,000 km) beside the stars alone; then the
reference renderer's seconds per sample of the solar preset with and without bodies.  ``--rig``: another
rig than the preset's ``ecliptic6`` (``ecliptic4``: the rig the preset had before issue 29).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from starnav.observe import observability  # noqa: E402
from starnav.options import resolve  # noqa: E402
from starnav.probe.poses import pose_of  # noqa: E402
from starnav.sky.stars import load_sky  # noqa: E402


def bound_rows(poses: int, sigmas: list[float], resolutions: list[int], rig: str | None = None) -> None:
    """Print one row per (resolution, sigma); ``rig``: the preset's when None."""
    extra = {"rig": rig} if rig else {}
    names = None
    for res in resolutions:
        config = resolve({"preset": "solar", "resolution": res, **extra})
        sky = load_sky(config)
        if names is None:
            from starnav.geometry.rigs import load_rig

            names = [c.name for c in load_rig(config.rig, config.resolution, config.fov_deg).cameras]
            print(f"rig: {config.rig}")
            print(f"| px | sigma px | bodies/pose | Sun-flagged {', '.join(names)} | x, z, y median (km) | best decile | "
                  "poses < 10,000 km | < 2,000 km | stars alone (median x) |")
            print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        for sigma in sigmas:
            r = observability(sky, config, sigma, poses)
            worst = np.array([max(p["crb_x_km"], p["crb_z_km"], p["crb_y_km"]) for p in r["per_pose"]])
            flagged = ", ".join(f"{100 * f:.0f}%" for f in r["sun_in_view_fraction"])
            print(f"| {res} | {sigma:g} | {r['bodies_in_view_mean']:.2f} | {flagged} "
                  f"| {r['crb_x_km']:.3g}, {r['crb_z_km']:.3g}, {r['crb_y_km']:.3g} | "
                  f"{r['crb_x_km_p10']:.3g}, {r['crb_z_km_p10']:.3g}, {r['crb_y_km_p10']:.3g} | {100 * np.mean(worst < 1e4):.0f}% | "
                  f"{100 * np.mean(worst < 2e3):.0f}% | {r['crb_x_km_stars_only']:.3g} |", flush=True)


def render_seconds(n: int, resolution: int = 512, rig: str | None = None) -> None:
    """Seconds per sample (all the rig's cameras) of the solar preset, with and without bodies."""
    from starnav.render.reference import ReferenceRenderer

    for bodies in ("all", "none"):
        config = resolve({"preset": "solar", "resolution": resolution, "bodies": bodies, **({"rig": rig} if rig else {})})
        renderer = ReferenceRenderer(config, load_sky(config))
        t = time.perf_counter()
        for i in range(n):
            pose = pose_of(config, i)
            for cam in renderer.cameras:
                renderer.render_lit(pose, cam)
        print(f"render --bodies {bodies}: {(time.perf_counter() - t) / n:.4f} s/sample ({resolution} px, "
              f"{len(renderer.cameras)} cameras, {n} samples)")


def main() -> None:
    """Command line."""
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--poses", type=int, default=200)
    p.add_argument("--sigma", type=float, nargs="+", default=[0.05, 0.008])
    p.add_argument("--resolutions", type=int, nargs="+", default=[512, 2048])
    p.add_argument("--render", type=int, default=20, help="samples to time (0: skip)")
    p.add_argument("--rig", default=None, help="a rig other than the preset's ecliptic6 (e.g. ecliptic4)")
    a = p.parse_args()
    bound_rows(a.poses, a.sigma, a.resolutions, a.rig)
    if a.render:
        render_seconds(a.render, rig=a.rig)


if __name__ == "__main__":
    main()
