"""Counts over a dataset folder: pairs, gaps in the index range, incomplete shards and the check's problems."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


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
    from starnav.data.layout import LABELS_DIR, read_label_rows
    from starnav.errors import DatasetError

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
    """Run every check on a dataset folder (raises starnav.errors.DatasetError if it is no dataset)."""
    from starnav.data.check import check_dataset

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
