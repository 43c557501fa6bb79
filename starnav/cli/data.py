"""`starnav data check DIR [--expect N]`: is this dataset folder complete and sound?

Built on :func:`starnav.data.check.check_dataset` (the check the trainer runs before
training), plus what only a whole-dataset view shows: gaps in the index range
covered by the shard manifests (or in 0..N-1 with --expect) and incomplete shards.
Exit 0 when nothing is wrong, 1 when something is, 2 for a folder that is no dataset.
"""

from __future__ import annotations

import json
from pathlib import Path

import click

from starnav.data.summary import _ranges, summarise


@click.group("data")
def data() -> None:
    """Dataset tools."""


@data.command("check")
@click.argument("root", type=click.Path(path_type=Path))
@click.option("--expect", type=click.IntRange(min=1), default=None, help="the dataset should hold indices 0..N-1 exactly")
@click.option("--input", "input_kind", type=click.Choice(["png", "exr"]), default="png", show_default=True)
@click.option("--json", "json_path", type=click.Path(path_type=Path), default=None, help="also write the summary as JSON")
def check(root: Path, expect: int | None, input_kind: str, json_path: Path | None) -> None:
    """Verify a dataset: every index once, images complete and decodable, sizes and labels valid, one configuration."""
    from starnav.errors import DatasetError

    try:
        s = summarise(root, expect, input_kind)
    except DatasetError as exc:
        click.echo(f"starnav data check: error: {exc}", err=True)
        raise SystemExit(2) from None
    for line in s.problems[:200]:
        click.echo(line)
    if len(s.problems) > 200:
        click.echo(f"... and {len(s.problems) - 200} more problems")
    if s.gaps:
        click.echo(f"{root}: {len(s.gaps)} missing index(es): {_ranges(s.gaps)}")
    if s.incomplete_shards:
        click.echo(f"{root}: shard(s) not marked complete: {', '.join(f'{o:07d}' for o in s.incomplete_shards)} (rerun them to finish)")
    click.echo(f"{root}: {s.pairs} good pairs in {s.shards} shards; {len(s.gaps)} gaps, {s.duplicates} duplicates, "
               f"{s.bad_files} bad files, {len(s.problems)} problems -> {'OK' if s.ok else 'NOT OK'}")
    if json_path:
        json_path.write_text(json.dumps({**s.__dict__, "ok": s.ok}, indent=2) + "\n")
    raise SystemExit(0 if s.ok else 1)
