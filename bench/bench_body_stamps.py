"""Bench for issue 29 (item 2): the reference renderer's cost of drawing the bodies, this tree against another.

    python bench/bench_body_stamps.py [--poses 10] [--resolution 512] [--rig ecliptic6] [--other /work/main]

Times (CPU seconds of the process, less sensitive to a shared machine than wall time), per sample of the
``solar`` preset (all the rig's cameras), ``render_bodies`` alone (the Sun, Moon and planets: grown stamps,
phase) and the whole ``render_lit`` (stars and bodies), in this tree and in ``--other`` (e.g. a checkout of
main, before the grown stamps), each in a fresh process on the same poses, and prints both side by side with
their ratio.  Also the mean stamp half-width of the unresolved bodies drawn here.  The machine line says where
it ran (a shared machine: repeat it).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]


def worker(poses: int, resolution: int, rig: str | None) -> dict:
    """Seconds per sample in the tree on sys.path (imported fresh)."""
    import numpy as np

    from starnav.options import resolve
    from starnav.probe.poses import pose_of
    from starnav.render import bodies as body_module
    from starnav.render.reference import ReferenceRenderer
    from starnav.sky.stars import load_sky

    config = resolve({"preset": "solar", "resolution": resolution, **({"rig": rig} if rig else {})})
    renderer = ReferenceRenderer(config, load_sky(config))
    sample = [pose_of(config, i) for i in range(poses)]
    for cam in renderer.cameras:  # warm-up: caches, the ephemeris
        renderer.render_lit(sample[0], cam)
    t = time.process_time()
    for pose in sample:
        for cam in renderer.cameras:
            body_module.render_bodies(renderer, pose, cam)
    bodies = (time.process_time() - t) / poses
    t = time.process_time()
    for pose in sample:
        for cam in renderer.cameras:
            renderer.render_lit(pose, cam)
    whole = (time.process_time() - t) / poses
    stamps = []
    if hasattr(body_module, "draw_bodies"):
        from starnav.sky.bodies import body_view

        for pose in sample:
            view = body_view(config, pose)
            for cam in renderer.cameras:
                c = renderer.rig.camera(cam)
                stamps += [b.stamp for b in body_module.camera_bodies(view, c, pose.attitude, renderer.sigma(cam)) if not b.resolved]
    return {"bodies_s": bodies, "render_lit_s": whole, "cameras": len(renderer.cameras), "rig": config.rig,
            "mean_point_stamp": float(np.mean(stamps)) if stamps else None}


def main() -> None:
    """Command line."""
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--poses", type=int, default=10)
    p.add_argument("--resolution", type=int, default=512)
    p.add_argument("--rig", default="ecliptic6", help="the solar preset's rig to time ('' for the preset's own)")
    p.add_argument("--other", default="/work/main", help="another checkout to time the same way (before)")
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.worker is not None:
        sys.path.insert(0, a.worker)
        print(json.dumps(worker(a.poses, a.resolution, a.rig or None)))
        return
    print(f"machine: {platform.node()} {platform.processor() or platform.machine()}, {os.cpu_count()} cores (shared); "
          f"python bench/bench_body_stamps.py --poses {a.poses} --resolution {a.resolution} --rig {a.rig} --other {a.other}")
    rows = {}
    for name, tree in (("other", a.other), ("this", str(HERE))):
        out = subprocess.run([sys.executable, __file__, "--worker", tree, "--poses", str(a.poses), "--resolution", str(a.resolution),
                              "--rig", a.rig], check=True, capture_output=True, text=True, cwd=tree)
        rows[name] = json.loads(out.stdout.strip().splitlines()[-1])
    o, t = rows["other"], rows["this"]
    print(f"solar preset, rig {t['rig']}, {t['cameras']} cameras, {a.resolution} px, {a.poses} samples")
    print("| s per sample | other (before) | this | this / other |")
    print("| --- | --- | --- | --- |")
    for key, label in (("bodies_s", "render_bodies"), ("render_lit_s", "render_lit (stars + bodies)")):
        print(f"| {label} | {o[key]:.4f} | {t[key]:.4f} | {t[key] / o[key]:.2f} |")
    print(f"mean stamp half-width of the unresolved bodies drawn (this tree): {t['mean_point_stamp']} px (stars: 3)")


if __name__ == "__main__":
    main()
