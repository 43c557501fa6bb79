"""The dataset contract: folder layout, label CSVs, shard manifests, atomic writes, resume.

Layout of a dataset folder ``DIR``::

    DIR/images/{index:07d}_top.png, {index:07d}_bottom.png   (and .exr with --exr)
    DIR/labels/{offset:07d}.csv    one per shard, header LABEL_COLUMNS
    DIR/shards/{offset:07d}.json   configuration, catalogue, renderer, timings

Every file is written to a temporary name in the same folder and renamed into
place, so a reader never sees half a file.  A shard's CSV is rewritten (atomically)
at most every CSV_FLUSH_SECONDS and at the end; a sample counts as done only when its row is in the
CSV with finite numbers and its images pass a cheap check (header, size, the file's end), so
rerunning an interrupted or damaged shard redoes only the unfinished or broken samples and never
duplicates a row.  A run holds its shard's OS lock (``DIR/shards/.{offset:07d}.lock``) from
:meth:`ShardWriter.open` to :meth:`ShardWriter.close`: a second run of the same shard is refused
before it touches the first one's files.  Pure python: Blender imports it.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import time
from pathlib import Path
from typing import Any, Sequence

# The column names live in starnav.columns (one list, read by the rig loader too); imported here by the layout's users.
from starnav.columns import EPOCH_COLUMN, GENERAL_POSE_COLUMNS, LABEL_COLUMNS, SUN_PREFIX, VELOCITY_COLUMNS, YAW_COLUMNS, reserved_column
from starnav.config import GenConfig
from starnav.data.inputs import content_differences
from starnav.errors import DatasetError
from starnav.geometry.rigs import Rig, load_rig
from starnav.io.atomic import write_text_atomic
from starnav.io.lock import FileLock
from starnav.io.verify import exr_complete, png_complete
from starnav.probe.poses import Pose

FORMAT_VERSION = 1
IMAGES_DIR, LABELS_DIR, SHARDS_DIR = "images", "labels", "shards"
CSV_FLUSH_SECONDS = 0.5
"""A shard's CSV is rewritten at most this often (and at the end): a kill loses at most this much work."""


FOLDER_LOCK = ".starnav.lock"
"""The dataset folder's lock file: held by a run while it checks the folder and registers its shard."""
FOLDER_LOCK_WAIT_S = 60.0
"""How long a run waits for the folder's lock (others hold it only while opening their shard)."""


def shard_lock_path(out: Path, offset: int) -> Path:
    """The lock file a run holds while it writes the shard starting at ``offset``."""
    return Path(out) / SHARDS_DIR / f".{offset:07d}.lock"


def image_relpath(index: int, camera: str, ext: str = "png") -> str:
    """Path of a sample's image relative to the dataset folder."""
    return f"{IMAGES_DIR}/{index:07d}_{camera}.{ext}"


def labels_path(out: Path, offset: int) -> Path:
    """The label CSV of the shard starting at ``offset``."""
    return Path(out) / LABELS_DIR / f"{offset:07d}.csv"


def manifest_path(out: Path, offset: int) -> Path:
    """The JSON manifest of the shard starting at ``offset``."""
    return Path(out) / SHARDS_DIR / f"{offset:07d}.json"


def label_columns(config: GenConfig, cameras: tuple[str, ...] = ("top", "bottom")) -> tuple[str, ...]:
    """The label header of a configuration: the seed's, or the general form with a column per camera."""
    if not config.general_labels:
        return LABEL_COLUMNS
    cols = GENERAL_POSE_COLUMNS
    if config.attitude == "yaw":
        cols += YAW_COLUMNS
    if config.velocity != "none":
        cols += VELOCITY_COLUMNS
    if config.has_epoch:
        cols += (EPOCH_COLUMN,)
    cols += tuple(cameras)
    if config.bodies != "none":
        cols += tuple(SUN_PREFIX + cam for cam in cameras)
    return cols


def label_row(pose: Pose, columns: tuple[str, ...] = LABEL_COLUMNS) -> dict[str, Any]:
    """The CSV row of a pose for a header, image paths relative to the dataset folder."""
    if columns == LABEL_COLUMNS:
        return {
            "index": pose.index, "x": repr(pose.x), "z": repr(pose.z), "y": repr(pose.y),
            "yaw_deg": repr(pose.yaw_deg), "theta": repr(pose.theta),
            "top": image_relpath(pose.index, "top"), "bottom": image_relpath(pose.index, "bottom"),
        }
    q = pose.quaternion
    row: dict[str, Any] = {"index": pose.index, "x": repr(pose.x), "z": repr(pose.z), "y": repr(pose.y),
                           "qw": repr(float(q[0])), "qx": repr(float(q[1])), "qy": repr(float(q[2])), "qz": repr(float(q[3]))}
    if "yaw_deg" in columns:
        row.update(yaw_deg=repr(pose.yaw_deg), theta=repr(pose.theta))
    if "vx" in columns:
        v = pose.velocity or (0.0, 0.0, 0.0)
        row.update(vx=repr(float(v[0])), vy=repr(float(v[1])), vz=repr(float(v[2])))
    if EPOCH_COLUMN in columns:
        row[EPOCH_COLUMN] = pose.epoch_tdb
    for cam in columns[columns.index("qz") + 1:]:
        if not reserved_column(cam):
            row[cam] = image_relpath(pose.index, cam)
    return row


def read_label_rows(path: Path) -> list[dict[str, str]]:
    """Rows of one label CSV as dicts of strings; DatasetError on a header of neither form."""
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        header = tuple(reader.fieldnames or ())
        if header != LABEL_COLUMNS and header[:len(GENERAL_POSE_COLUMNS)] != GENERAL_POSE_COLUMNS:
            raise DatasetError(f"{path}: header {reader.fieldnames} is not {','.join(LABEL_COLUMNS)} "
                               f"nor {','.join(GENERAL_POSE_COLUMNS)},... (the general form)")
        return list(reader)


def label_cameras(header: tuple[str, ...]) -> tuple[str, ...]:
    """The camera (image) columns of a label header of either form."""
    if header == LABEL_COLUMNS:
        return ("top", "bottom")
    return tuple(c for c in header[len(GENERAL_POSE_COLUMNS):] if not reserved_column(c))


def read_manifests(out: Path) -> dict[int, dict[str, Any]]:
    """All shard manifests of a dataset folder, keyed by offset."""
    found: dict[int, dict[str, Any]] = {}
    shard_dir = Path(out) / SHARDS_DIR
    if not shard_dir.is_dir():
        return found
    for p in sorted(shard_dir.glob("[0-9]*.json")):
        try:
            found[int(p.stem)] = json.loads(p.read_text(encoding="utf-8"))
        except (ValueError, OSError) as exc:
            raise DatasetError(f"{p}: unreadable shard manifest ({exc})") from exc
    return found


def config_differences(a: dict[str, Any], b: dict[str, Any], ignore: set[str] | frozenset[str] = frozenset()) -> list[str]:
    """Human-readable 'key: a != b' items where two identity configs differ (``ignore``: fields compared elsewhere)."""
    keys = sorted((set(a) | set(b)) - set(ignore))
    return [f"{k}: {a.get(k)!r} != {b.get(k)!r}" for k in keys if a.get(k) != b.get(k)]


def _acquire(lock: FileLock, wait_s: float = 0.0) -> bool:
    """Take a dataset lock; DatasetError (one line) if its file cannot be opened."""
    try:
        return lock.acquire(wait_s)
    except OSError as exc:
        raise DatasetError(f"{lock.path}: cannot open or lock the lock file ({exc.strerror}; "
                           "a network filesystem needs working file locks)") from None


class ShardWriter:
    """Writes one shard (indices offset .. offset + n - 1) into a dataset folder, resumably."""

    def __init__(self, config: GenConfig, run_info: dict[str, Any], rig: Rig | None = None,
                 inputs: dict[str, dict[str, str]] | None = None):
        """``inputs``: the content records of the files the config names (:func:`starnav.data.inputs.input_records`);
        shards are compared by them instead of by path."""
        self.config = config
        self.inputs = dict(inputs or {})
        self.out = Path(config.out)
        self.run_info = dict(run_info)
        self.rig = load_rig(config.rig, config.resolution, config.fov_deg) if rig is None else rig
        self.cameras = self.rig.names
        self.columns = label_columns(config, self.cameras)
        self.rows: dict[int, dict[str, Any]] = {}
        self._lines: dict[int, str] = {}  # each row's CSV line, formatted once (a rewrite then only joins them)
        self._line_buf = io.StringIO()
        self._line_writer = csv.DictWriter(self._line_buf, fieldnames=self.columns, lineterminator="\n")
        self._line_writer.writeheader()
        self._header = self._line_buf.getvalue()
        self.started = time.time()
        self.render_seconds = 0.0
        self.rendered = 0
        self._last_csv_write = float("-inf")
        self.repairs: dict[int, str] = {}
        """Samples found broken by :meth:`open` (index: what was wrong), re-rendered by this run."""
        self._lock = FileLock(shard_lock_path(self.out, self.config.offset))

    @property
    def indices(self) -> range:
        """The global indices of this shard."""
        return range(self.config.offset, self.config.offset + self.config.n)

    def image_path(self, index: int, camera: str, ext: str = "png") -> Path:
        """Final path of an image of this dataset."""
        return self.out / image_relpath(index, camera, ext)

    def _exts(self) -> list[str]:
        return ["png", "exr"] if self.config.exr else ["png"]

    def open(self) -> list[int]:
        """Lock the shard, refuse a conflicting dataset, keep the sound finished rows; return the indices still to render.

        The shard's lock (:func:`shard_lock_path`) is held until :meth:`close` or :meth:`release`: a second
        run of the same shard is refused, naming the folder, before it touches anything.  The checks
        against the other shards' manifests and the shard's registration (its "running" manifest) run under
        the folder's lock (:data:`FOLDER_LOCK`, held for those steps only), so shards started together see
        each other.  Then, under the shard's lock alone, this shard's stale temporaries are removed.  A
        finished sample is kept only when its label row is sound (finite numbers, its own image paths) and
        its images pass :func:`starnav.io.verify.png_complete` /
        :func:`~starnav.io.verify.exr_complete`; the others are re-rendered (:attr:`repairs` says why).
        """
        try:
            for sub in (IMAGES_DIR, LABELS_DIR, SHARDS_DIR):
                (self.out / sub).mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise DatasetError(f"{self.out}: cannot create the dataset folder ({exc.strerror})") from exc
        if not os.access(self.out / IMAGES_DIR, os.W_OK):
            raise DatasetError(f"{self.out}: the dataset folder is not writable")
        lo, hi = self.indices.start, self.indices.stop
        folder = FileLock(self.out / FOLDER_LOCK)
        try:
            if not _acquire(folder, FOLDER_LOCK_WAIT_S):
                raise DatasetError(f"{self.out}: another run has held the folder's lock {FOLDER_LOCK} for {FOLDER_LOCK_WAIT_S:g} s; "
                                   "is a run stuck while opening its shard?")
            if not _acquire(self._lock):
                raise DatasetError(f"{self.out}: shard {lo}..{hi - 1} is being written by another run (it holds "
                                   f"{shard_lock_path(self.out, self.config.offset)}); wait for it to end, "
                                   "or give another --out or --offset")
            try:
                self._check_other_shards(lo, hi)
                self._write_manifest(status="running")  # registered: a shard opened after this one sees it
            except BaseException:
                self._lock.release()
                raise
        finally:
            folder.release()
        try:  # under the shard's lock alone: the folder's other shards open meanwhile
            self._remove_stale_temporaries()
            self._load_sound_rows(lo, hi)
            self._write_manifest(status="running")
        except BaseException:
            self._lock.release()
            raise
        return [i for i in self.indices if i not in self.rows]

    def _check_other_shards(self, lo: int, hi: int) -> None:
        """DatasetError if a manifest in the folder has another configuration or a shard overlapping this one."""
        mine = self.config.identity()
        for offset, manifest in read_manifests(self.out).items():
            changed, by_content = content_differences(manifest.get("config", {}), manifest.get("inputs") or {}, mine, self.inputs,
                                                      f"shard {offset}")
            if changed:
                raise DatasetError(f"{manifest_path(self.out, offset)}: {changed[0]}")
            diffs = config_differences(manifest.get("config", {}), mine, ignore=by_content)
            if diffs:
                raise DatasetError(
                    f"{manifest_path(self.out, offset)}: this folder holds a dataset with another configuration ({'; '.join(diffs[:3])})"
                )
            if offset != self.config.offset:
                o_lo, o_hi = offset, offset + int(manifest.get("n", 0))
                if o_lo < hi and lo < o_hi:
                    raise DatasetError(
                        f"{manifest_path(self.out, offset)}: shard {o_lo}..{o_hi - 1} overlaps this shard {lo}..{hi - 1}"
                    )

    def _load_sound_rows(self, lo: int, hi: int) -> None:
        """Keep the CSV's rows whose labels and images are sound; note the others in :attr:`repairs`."""
        csv_path = labels_path(self.out, self.config.offset)
        if not csv_path.exists():
            return
        for row in read_label_rows(csv_path):
            try:
                idx = int(row["index"])
            except (TypeError, ValueError):
                continue  # not a row of this shard's; the rewrite drops it
            if not lo <= idx < hi:
                continue
            problem = self._row_problem(idx, row) or self._image_problem(idx)
            if problem:
                self.repairs[idx] = problem
                self.rows.pop(idx, None)
                self._lines.pop(idx, None)
            elif idx not in self.repairs:
                self._add_row(idx, row)

    def _row_problem(self, index: int, row: dict[str, str]) -> str | None:
        """What is wrong with a label row of this shard, or None (every number finite, the image paths its own)."""
        if tuple(row) != self.columns:
            return f"label row has the columns {','.join(map(str, row))}, not {','.join(self.columns)}"
        for key, value in row.items():
            if key == "index":
                continue
            if key in self.cameras:
                if value != image_relpath(index, key):
                    return f"label {key}={value!r} is not {image_relpath(index, key)}"
            elif key.startswith(SUN_PREFIX):
                if value not in ("0", "1"):
                    return f"label {key}={value!r} is not 0 or 1"
            elif key == EPOCH_COLUMN:
                if not value:
                    return f"label {key} is empty"
            else:
                try:
                    number = float(value)
                except (TypeError, ValueError):
                    return f"label {key}={value!r} is not a number"
                if not math.isfinite(number):
                    return f"label {key}={value} is not finite"
        return None

    def _image_problem(self, index: int) -> str | None:
        """What is wrong with a sample's images (cheap: sizes, headers, the files' ends), or None."""
        depth = 16 if (self.config.png16 or self.config.raw) else 8
        for cam in self.rig.cameras:
            for ext in self._exts():
                path = self.image_path(index, cam.name, ext)
                if ext == "png":
                    problem = png_complete(path, cam.width, cam.height, depth)
                else:
                    problem = exr_complete(path, cam.width, cam.height)
                if problem:
                    return f"{path.name}: {problem}"
        return None

    def _remove_stale_temporaries(self) -> None:
        """Delete temporary files an interrupted run of this shard left behind (only the shard's lock holder calls it)."""
        with os.scandir(self.out / IMAGES_DIR) as entries:
            for entry in entries:
                name = entry.name
                if name.startswith(".") and ".tmp" in name and name[1:8].isdigit() and int(name[1:8]) in self.indices:
                    Path(entry.path).unlink(missing_ok=True)
        for sub, name in ((LABELS_DIR, labels_path(self.out, self.config.offset)),
                          (SHARDS_DIR, manifest_path(self.out, self.config.offset))):
            for stale in (self.out / sub).glob(f".{name.stem}.tmp*"):
                stale.unlink(missing_ok=True)

    def release(self) -> None:
        """Drop the shard's lock (:meth:`close` does it too); safe to call more than once."""
        self._lock.release()

    def commit(self, pose: Pose, render_seconds: float = 0.0, sun_in_view: Sequence[bool] | None = None) -> None:
        """Record a finished sample (its images already in place) and rewrite the CSV atomically.

        ``sun_in_view``: one flag per camera, in the rig's order (labels ``sun_in_view_<camera>``),
        given when the dataset draws the solar-system bodies.
        """
        for cam in self.cameras:
            for ext in self._exts():
                if not self.image_path(pose.index, cam, ext).exists():
                    raise DatasetError(f"{self.image_path(pose.index, cam, ext)}: missing after render")
        row = label_row(pose, self.columns)
        if (self.config.bodies != "none") != (sun_in_view is not None):
            raise ValueError(f"sample {pose.index}: the Sun flags go with --bodies, and only with it")
        if sun_in_view is not None:
            for cam, flag in zip(self.cameras, sun_in_view, strict=True):
                row[SUN_PREFIX + cam] = int(flag)
        self._add_row(pose.index, row)
        self.render_seconds += render_seconds
        self.rendered += 1
        if time.monotonic() - self._last_csv_write >= CSV_FLUSH_SECONDS:
            self._write_csv()

    def _add_row(self, index: int, row: dict[str, Any]) -> None:
        """Keep a row and its CSV line, formatted by the same DictWriter settings as the file."""
        self.rows[index] = row
        self._line_buf.seek(0)
        self._line_buf.truncate()
        self._line_writer.writerow(row)
        self._lines[index] = self._line_buf.getvalue()

    def _write_csv(self) -> None:
        """Rewrite the shard's CSV atomically from the cached lines (O(rows) joins, no re-formatting)."""
        self._last_csv_write = time.monotonic()
        text = self._header + "".join([self._lines[idx] for idx in sorted(self._lines)])
        write_text_atomic(labels_path(self.out, self.config.offset), text)

    def close(self) -> dict[str, Any]:
        """Mark the shard complete in its manifest and return the manifest."""
        try:
            self._write_csv()
            return self._write_manifest(status="complete" if len(self.rows) == self.config.n else "partial")
        finally:
            self.release()

    def _write_manifest(self, status: str) -> dict[str, Any]:
        manifest = {
            "format_version": FORMAT_VERSION,
            "status": status,
            "offset": self.config.offset,
            "n": self.config.n,
            "config": self.config.identity(),
            **({"inputs": self.inputs} if self.inputs else {}),
            "run": {
                **self.run_info,
                "device": self.config.device,
                "rendered_this_run": self.rendered,
                "repaired_this_run": len(self.repairs),
                "render_seconds_this_run": round(self.render_seconds, 4),
                "seconds_per_pair": round(self.render_seconds / self.rendered, 5) if self.rendered else None,
                "wall_seconds_this_run": round(time.time() - self.started, 3),
            },
        }
        write_text_atomic(manifest_path(self.out, self.config.offset), json.dumps(manifest, indent=2, sort_keys=True) + "\n")
        return manifest
