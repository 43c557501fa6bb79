"""Benchmark: what a rerun's check of a finished shard costs, against rendering it and against `data check`.

    python bench/bench_resume.py [--n 500] [--resolution 512]

Generates one shard (the reference engine, the default sky) into a temporary folder, then times,
in one process and on the same files: ``ShardWriter.open()`` on the complete shard (the rerun's
cheap check: label rows, PNG headers and ends, the shard lock), the same open without the image
checks (what a rerun did before: the files exist), and ``check_dataset`` (the full check:
chunk CRCs and zlib streams).  Prints the command, the machine and the figures per sample.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from starnav.machine import describe_machine  # noqa: E402


def best_of(fn, repeats: int = 3) -> float:
    """The fastest of ``repeats`` wall-clock runs of fn(), in seconds."""
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=500)
    parser.add_argument("--resolution", type=int, default=512)
    args = parser.parse_args()
    from starnav import generate
    from starnav.data import layout
    from starnav.data.check import check_dataset
    from starnav.options import resolve

    print(f"command: python bench/bench_resume.py --n {args.n} --resolution {args.resolution}")
    print(f"machine: {describe_machine()}")
    with tempfile.TemporaryDirectory() as tmp:
        config = resolve({"n": args.n, "resolution": args.resolution, "out": str(Path(tmp) / "d"), "quiet": True})
        t = time.perf_counter()
        generate.run(config, log=lambda _m: None)
        render_s = time.perf_counter() - t

        def open_shard(check_images: bool = True) -> None:
            writer = layout.ShardWriter(config, {})
            if not check_images:
                writer._image_problem = lambda index: None  # the rerun before: no look inside the files
            assert writer.open() == []
            writer.release()

        cheap = best_of(open_shard)
        exists_only = best_of(lambda: open_shard(False))
        full = best_of(lambda: check_dataset(config.out))
    per = 1e3 / args.n
    print(f"{args.n} pairs of {args.resolution} px, ms per pair (best of 3):")
    print(f"  generate (render + write)            {render_s * per:9.3f}")
    print(f"  rerun's open, rows only              {exists_only * per:9.3f}")
    print(f"  rerun's open, rows + image checks    {cheap * per:9.3f}   ({cheap / render_s:.2%} of generating)")
    print(f"  data check (CRCs, zlib streams)      {full * per:9.3f}   ({full / cheap:.1f}x the rerun's check)")


if __name__ == "__main__":
    main()
