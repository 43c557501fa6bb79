"""How closely Blender renders match the reference projection: centroid offsets, brightness ranks, flux.

    python bench/bench_accuracy.py [--resolution 256] [--samples 16] [--poses 2] [--engines cycles,eevee]

For each engine, renders --poses pairs of the default sky through the real generator
(8-bit PNG), detects stars with starnav.solve.detect and matches them to the catalogue
projection (isolated, unsaturated stars away from the edge).  Prints the command and
the machine with the medians over all images.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from starnav.generate import run  # noqa: E402
from starnav.io.imaging import linear_from_png_pixels  # noqa: E402
from starnav.io.png import read_png  # noqa: E402
from starnav.machine import describe_machine  # noqa: E402
from starnav.options import resolve  # noqa: E402
from starnav.probe.poses import sample_pose  # noqa: E402
from starnav.sky.stars import load_sky  # noqa: E402
from starnav.solve.compare import compare_to_reference  # noqa: E402


def main() -> None:
    """Render, detect, match and print one line per engine."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--poses", type=int, default=2)
    ap.add_argument("--engines", default="cycles,eevee")
    a = ap.parse_args()
    print(f"command: python bench/bench_accuracy.py --resolution {a.resolution} --samples {a.samples} --poses {a.poses} "
          f"--engines {a.engines}")
    print(f"machine: {describe_machine()}")
    print(f"{'engine':<8} {'images':>6} {'scored stars':>12} {'median offset px':>16} {'spearman':>9} {'flux ratio':>10}")
    for engine in a.engines.split(","):
        with tempfile.TemporaryDirectory() as tmp:
            config = resolve({"engine": engine, "n": a.poses, "out": tmp, "resolution": a.resolution,
                              "samples": a.samples, "quiet": True})
            run(config, log=lambda *_: None)
            sky = load_sky(config)
            scores = []
            for i in range(a.poses):
                pose = sample_pose(config.seed, i, config.sampler, config.position_range)
                for cam in ("top", "bottom"):
                    png = read_png(Path(tmp) / "images" / f"{i:07d}_{cam}.png")
                    scores.append(compare_to_reference(linear_from_png_pixels(png), sky, pose, cam, a.resolution, config.fov_deg))
        med = lambda k, scores=scores: float(np.median([s[k] for s in scores]))  # noqa: E731
        print(f"{engine:<8} {len(scores):>6} {sum(s['scored'] for s in scores):>12} {med('median_offset'):>16.3f} "
              f"{med('spearman'):>9.3f} {med('flux_ratio'):>10.3f}")


if __name__ == "__main__":
    main()
