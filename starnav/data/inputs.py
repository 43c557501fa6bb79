"""Input files identified by content: the rig, sensor, randomisation and catalogue files a dataset was made from.

A configuration names these files by path (``--rig rig.toml``); a shard manifest also records each
one's SHA-256 under ``inputs`` (``{"rig": {"path": "/abs/rig.toml", "sha256": "..."}}``).  Shards
are then compared by content, not by path: the same file under an absolute or a relative path, or a
copy elsewhere, is the same input; a file edited between shards is refused, naming the field.
``starnav data check`` hashes the recorded files again and reports one that changed since.
Pure python (hashlib): Blender's Python runs it too.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

from starnav.errors import DatasetError

FILE_FIELDS = ("rig", "sensor", "randomize", "catalog")
"""The configuration fields that may name a file (the others are values)."""
HASH_CHARS = 16
"""How many hex digits of a SHA-256 a message shows."""


def sha256_file(path: Path | str) -> str:
    """The SHA-256 of a file's bytes, in hex."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def input_records(files: dict[str, str]) -> dict[str, dict[str, str]]:
    """``{field: {"path": absolute path, "sha256": hex}}`` of the files a configuration names; DatasetError if one is unreadable."""
    records = {}
    for name, given in sorted(files.items()):
        try:
            records[name] = {"path": str(Path(given).resolve()), "sha256": sha256_file(given)}
        except OSError as exc:
            raise DatasetError(f"--{name} {given}: cannot read the file ({exc.strerror})") from None
    return records


def _short(digest: Any) -> str:
    return str(digest)[:HASH_CHARS] if digest else "unknown"


def content_differences(theirs: dict[str, Any], their_inputs: dict[str, Any], mine: dict[str, Any], my_inputs: dict[str, Any],
                        where: str) -> tuple[list[str], set[str]]:
    """(one message per file field whose content differs, the fields compared by content).

    A field is compared by content where both sides record its file; elsewhere (older manifests) it
    stays a plain value to compare.  ``where`` names the other side in messages (``shard 0``).
    """
    by_content = {f for f in FILE_FIELDS if isinstance(their_inputs.get(f), dict) and isinstance(my_inputs.get(f), dict)}
    messages = []
    for field in sorted(by_content):
        old, new = their_inputs[field], my_inputs[field]
        if old.get("sha256") == new.get("sha256"):
            continue
        given = mine.get(field) or new.get("path")
        if old.get("path") == new.get("path"):
            messages.append(f"{field} file {given} changed since {where} was written "
                            f"(sha256 {_short(old.get('sha256'))} then, {_short(new.get('sha256'))} now)")
        else:
            messages.append(f"{field} file {given} is not the {field} file {old.get('path')} that {where} was written with "
                            f"(sha256 {_short(new.get('sha256'))}, not {_short(old.get('sha256'))})")
    return messages, by_content


def changed_on_disk(inputs: dict[str, Any], where: str, config: dict[str, Any] | None = None) -> list[tuple[str, str]]:
    """(path, message) for every recorded input file whose content differs now.

    Where the recorded absolute path is gone, the path as the configuration gives it (``config``) is the one
    readers fall back to (:func:`with_recorded_paths`), so that file is checked instead; a file missing at both is
    not a change (readers then fail on it by name)."""
    found = []
    for field in FILE_FIELDS:
        record = inputs.get(field)
        if not isinstance(record, dict) or not record.get("path"):
            continue
        path = Path(record["path"])
        if not path.is_file() and config and config.get(field) and Path(str(config[field])).is_file():
            path = Path(str(config[field]))
        try:
            now = sha256_file(path)
        except OSError:
            continue
        if now != record.get("sha256"):
            found.append((str(path), f"{field} file changed since {where} was written "
                                     f"(sha256 {_short(record.get('sha256'))} then, {_short(now)} now); "
                                     f"solve and the trainer read it: restore it, or generate the dataset again"))
    return found


def with_recorded_paths(config: dict[str, Any], inputs: dict[str, Any]) -> dict[str, Any]:
    """``config`` with each file field that a shard recorded (``inputs``) naming the recorded absolute path, where that
    file is still there: a dataset made with ``--rig rig.toml`` is then read the same from any working folder.  A field
    whose recorded file is gone keeps its path as given."""
    out = dict(config)
    for field in FILE_FIELDS:
        record = inputs.get(field)
        if isinstance(record, dict) and record.get("path") and out.get(field) and Path(record["path"]).is_file():
            out[field] = record["path"]
    return out
