"""Peak memory of `starnav gen` per pixel of the largest camera, beside the figures the memory check assumes.

    python bench/bench_memory.py [--small 1024] [--large 4096] [--blender-large 2048] [--cases reference,png16,exr,sensor,cycles,eevee]

Each case runs the real generator (one pair) in a fresh process at two resolutions and reads the
process's own VmPeak (address space) and VmHWM (resident) from /proc/self/status; bytes a pixel =
the difference over the difference in pixels.  Beside it: the bytes a pixel that
``starnav.options.check_image_memory`` assumes for that case (``IMAGE_BYTES_PER_PIXEL`` and the extras).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from starnav import options  # noqa: E402
from starnav.machine import describe_machine  # noqa: E402

CASES = {
    "reference": (["--engine", "reference"], options.IMAGE_BYTES_PER_PIXEL["reference"]),
    "png16": (["--engine", "reference", "--png16"], options.IMAGE_BYTES_PER_PIXEL["reference"] + options.PNG16_BYTES_PER_PIXEL),
    "exr": (["--engine", "reference", "--exr"], options.IMAGE_BYTES_PER_PIXEL["reference"] + options.EXR_BYTES_PER_PIXEL),
    "sensor": (["--engine", "reference", "--sensor", "startracker"],
               options.IMAGE_BYTES_PER_PIXEL["reference"] + options.SENSOR_BYTES_PER_PIXEL),
    "cycles": (["--engine", "cycles", "--samples", "1"], options.IMAGE_BYTES_PER_PIXEL["cycles"]),
    "eevee": (["--engine", "eevee", "--samples", "1"], options.IMAGE_BYTES_PER_PIXEL["eevee"]),
}
CHILD = ("import re, sys\nfrom starnav.generate import main\nassert main(sys.argv[1:]) == 0\n"
         "st = open('/proc/self/status').read()\n"
         "print(*(int(re.search(k + r':\\s+(\\d+)', st).group(1)) * 1024 for k in ('VmPeak', 'VmHWM')))\n")


def peak(argv: list[str], resolution: int) -> tuple[int, int]:
    """(VmPeak, VmHWM) in bytes of one generator run of one pair at ``resolution``."""
    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.run([sys.executable, "-c", CHILD, "--n", "1", "--resolution", str(resolution), "--quiet",
                               "--out", tmp + "/d", *argv], capture_output=True, text=True, check=True,
                              env=dict(os.environ, PYTHONPATH=str(REPO)))
    vm, rss = proc.stdout.split()[-2:]
    return int(vm), int(rss)


def main() -> None:
    """One line per case: bytes a pixel (address space, resident) and the figure assumed."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--small", type=int, default=1024)
    ap.add_argument("--large", type=int, default=4096)
    ap.add_argument("--blender-large", type=int, default=2048, help="the large size for Cycles and Eevee (slower)")
    ap.add_argument("--cases", default=",".join(CASES))
    a = ap.parse_args()
    print(f"command: python bench/bench_memory.py --small {a.small} --large {a.large} --blender-large {a.blender_large} "
          f"--cases {a.cases}")
    print(f"machine: {describe_machine()}")
    print(f"{'case':10s} {'VmPeak B/px':>12s} {'VmHWM B/px':>11s} {'assumed B/px':>13s}")
    for name in a.cases.split(","):
        argv, assumed = CASES[name]
        large = a.blender_large if name in ("cycles", "eevee") else a.large
        (vm0, rss0), (vm1, rss1) = peak(argv, a.small), peak(argv, large)
        pixels = large * large - a.small * a.small
        print(f"{name:10s} {(vm1 - vm0) / pixels:12.1f} {(rss1 - rss0) / pixels:11.1f} {assumed:13d}")


if __name__ == "__main__":
    main()
