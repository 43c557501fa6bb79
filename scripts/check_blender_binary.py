"""Check the `blender -b -P blender_gen/make.py --` entry point with a Blender binary (4.2 or newer).

    python scripts/check_blender_binary.py [/path/to/blender]

Not part of the pytest suite: CI machines have no Blender 4.2+ binary (Debian 12's
`blender` package is 3.4, too old for this script), and the suite skips nothing.
Renders one 64 px pair into a temporary folder and checks both PNGs decode.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from starnav.io.png import read_png  # noqa: E402


def main() -> int:
    """Run the check; exit 0 on success, 1 with one line on failure."""
    exe = sys.argv[1] if len(sys.argv) > 1 else shutil.which("blender")
    if not exe:
        print("check_blender_binary: no blender on PATH; pass its path", file=sys.stderr)
        return 1
    version = subprocess.run([exe, "--version"], capture_output=True, text=True, timeout=120).stdout.split()
    if len(version) < 2 or tuple(int(p) for p in version[1].split(".")[:2]) < (4, 2):
        print(f"check_blender_binary: {exe} is Blender {version[1] if len(version) > 1 else '?'}; 4.2 or newer is needed", file=sys.stderr)
        return 1
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "data"
        cmd = [exe, "-b", "-P", str(REPO / "blender_gen" / "make.py"), "--",
               "--n", "1", "--out", str(out), "--resolution", "64", "--samples", "2"]
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=600)
        if proc.returncode != 0:
            print(f"check_blender_binary: {' '.join(cmd)} failed: {proc.stderr.strip().splitlines()[-1:]}", file=sys.stderr)
            return 1
        for cam in ("top", "bottom"):
            assert read_png(out / "images" / f"0000000_{cam}.png").shape == (64, 64, 3)
    print(f"ok: {exe} (Blender {version[1]}) rendered a pair through blender_gen/make.py")
    return 0


if __name__ == "__main__":
    sys.exit(main())
