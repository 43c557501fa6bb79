"""`starnav data check DIR [--expect N]`: is this dataset folder complete and sound?

Built on :func:`starnav.validate.check_dataset` (the check the trainer runs before
training), plus what only a whole-dataset view shows: gaps in the index range
covered by the shard manifests (or in 0..N-1 with --expect) and incomplete shards.
Exit 0 when nothing is wrong, 1 when something is, 2 for a folder that is no dataset.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import click


@dataclass(frozen=True)
class Summary:
    """Counts over a dataset folder."""

    pairs: int
    shards: int
    incomplete_shards: list[int]
    gaps: list[int]
    duplicates: int
    bad_files: int
    problems: list[str]

    @property
    def ok(self) -> bool:
        """True when nothing at all is wrong."""
        return not (self.gaps or self.problems or self.incomplete_shards)


def _ranges(indices: list[int]) -> str:
    """'3..5, 9' style text for sorted integers (first 10 runs)."""
    runs: list[tuple[int, int]] = []
    for i in indices:
        if runs and i == runs[-1][1] + 1:
            runs[-1] = (runs[-1][0], i)
        else:
            runs.append((i, i))
    text = ", ".join(f"{a}..{b}" if a != b else f"{a}" for a, b in runs[:10])
    return text + (f", ... ({len(runs) - 10} more runs)" if len(runs) > 10 else "")


def _labelled_indices(root: Path) -> set[int]:
    """Every index that has a label row (good or bad) in any readable shard CSV."""
    from starnav.dataset import LABELS_DIR, DatasetError, read_label_rows

    found: set[int] = set()
    for path in sorted((root / LABELS_DIR).glob("[0-9]*.csv")):
        try:
            rows = read_label_rows(path)
        except (DatasetError, OSError, ValueError):
            continue  # check_dataset reports the unreadable file
        for row in rows:
            try:
                found.add(int(row["index"]))
            except (TypeError, ValueError):
                pass
    return found


def summarise(root: Path, expect: int | None = None, input_kind: str = "png") -> Summary:
    """Run every check on a dataset folder (raises starnav.dataset.DatasetError if it is no dataset)."""
    from starnav.validate import check_dataset

    check = check_dataset(root, input_kind)
    present = _labelled_indices(root)
    expected: set[int] = set()
    for offset, manifest in check.manifests.items():
        expected.update(range(offset, offset + int(manifest.get("n", 0))))
    extra: list[int] = []
    if expect is not None:
        expected = set(range(expect))
        extra = sorted(present - expected)
    gaps = sorted(expected - present)
    problems = [str(p) for p in check.problems]
    if extra:
        problems.append(f"{root}: {len(extra)} sample(s) beyond --expect {expect}: {_ranges(extra)}")
    incomplete = sorted(o for o, m in check.manifests.items() if m.get("status") != "complete")
    return Summary(
        pairs=len(check.samples), shards=len(check.manifests), incomplete_shards=incomplete, gaps=gaps,
        duplicates=sum("duplicate index" in p.message for p in check.problems),
        bad_files=len({p.path for p in check.problems if "/images/" in p.path.replace("\\", "/")}),
        problems=problems,
    )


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
    from starnav.dataset import DatasetError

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
