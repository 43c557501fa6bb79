"""Generate a dataset shard with Blender (Cycles by default, or ``--engine eevee``).

    blender -b -P blender_gen/make.py -- --n 500 --offset 2000     # a Blender 4.2+ binary
    python blender_gen/make.py [--] --n 500 --offset 2000          # the pip ``bpy`` module

Both end in ``starnav.generate.main``: the same options, defaults and files as
``starnav gen --engine cycles``.  The script puts the repository root on
``sys.path`` itself and needs nothing beyond numpy from Blender's Python.
"""

from __future__ import annotations

import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def script_args(argv: list[str]) -> list[str]:
    """The generator's arguments: everything after ``--``; else, with plain python, argv[1:].

    Under a Blender binary ``sys.argv`` holds Blender's own arguments (``-b -P file``),
    so without ``--`` there are none for the script.
    """
    if "--" in argv:
        return argv[argv.index("--") + 1:]
    first = os.path.abspath(argv[0]) if argv else ""
    if first == os.path.abspath(__file__):
        return argv[1:]
    return []


def run(argv: list[str] | None = None) -> int:
    """Run the generator with the script's arguments; returns the exit code."""
    if ROOT not in sys.path:
        sys.path.insert(0, ROOT)
    import blender_gen  # noqa: F401  registers the cycles and eevee engines
    from starnav.generate import main  # stdlib + numpy only: no click, no starnav.cli.main

    return main(script_args(sys.argv if argv is None else argv), prog="make.py", default_engine="cycles")


if __name__ == "__main__":
    code = run()
    sys.stdout.flush()
    sys.stderr.flush()
    if code:
        sys.exit(code)
