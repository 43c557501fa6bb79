"""The dataset contract's validation: is a folder a sound starnav dataset?  Core, no torch, no Blender.

`starnav data check` and the trainer both call :func:`check_dataset` / :func:`load_checked`.

Problems are collected, not raised one by one: every bad file and row is listed with
the file it is in and the label row (CSV line) that refers to it.  Only a folder that
cannot be a dataset at all (missing, no labels, no manifests) raises at once.
Needs no torch: PNGs are checked chunk by chunk (CRCs, the zlib stream, row filters),
which finds truncated and corrupt files; EXRs are read with OpenEXR.
"""

from __future__ import annotations

import csv
import json
import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from starnav.data.inputs import changed_on_disk, content_differences, with_recorded_paths
from starnav.data.layout import LABELS_DIR, SHARDS_DIR, config_differences, label_cameras, read_label_rows
from starnav.errors import DatasetError
from starnav.io.png import png_header, png_integrity
from starnav.probe.poses import position_bounds

INPUT_KINDS = ("png", "exr")
THETA_TOLERANCE = 1e-6
QUATERNION_TOLERANCE = 1e-6
"""A label quaternion's norm must be 1 within this."""
MAX_LISTED = 200


@dataclass(frozen=True)
class Sample:
    """One usable label row; image paths are absolute and of the chosen input kind."""

    index: int
    x: float
    z: float
    y: float
    yaw_deg: float
    theta: float
    top: Path
    bottom: Path
    where: str  # "labels/0000000.csv line 5"
    images: dict[str, Path] | None = None
    """Every camera's image by camera name (general label form; None for the seed's two-camera form)."""
    quat: tuple[float, float, float, float] | None = None
    velocity: tuple[float, float, float] | None = None
    epoch_tdb: str | None = None
    """The sample's time (ISO 8601 TDB) when the dataset has epochs."""

    @property
    def image_paths(self) -> dict[str, Path]:
        """Images by camera name, in rig order, for either label form."""
        return self.images if self.images is not None else {"top": self.top, "bottom": self.bottom}


@dataclass(frozen=True)
class Problem:
    """One thing wrong: the file it is in, what is wrong, and the label row that points at it."""

    path: str
    message: str
    where: str | None = None

    def __str__(self) -> str:
        return f"{self.path}: {self.message}" + (f" [{self.where}]" if self.where else "")


@dataclass
class DatasetCheck:
    """Result of check_dataset: the shared config, good samples and every problem found."""

    root: Path
    config: dict[str, Any]
    """The reference shard's configuration, its input files named by their recorded absolute paths where they exist."""
    manifests: dict[int, dict[str, Any]]
    samples: list[Sample]
    problems: list[Problem] = field(default_factory=list)
    bad_rows: int = 0
    total_rows: int = 0
    changed_inputs: list[str] = field(default_factory=list)
    """One line per input file (rig, sensor, randomisation, catalogue) whose content changed since a shard recorded it."""

    @property
    def ok(self) -> bool:
        return not self.problems

    def problem_lines(self, limit: int = MAX_LISTED) -> list[str]:
        lines = [str(p) for p in self.problems[:limit]]
        if len(self.problems) > limit:
            lines.append(f"... and {len(self.problems) - limit} more problems")
        return lines


class DataProblems(DatasetError):
    """The dataset has problems; str() is one line per problem plus a summary line."""

    def __init__(self, check: DatasetCheck):
        self.check = check
        lines = check.problem_lines()
        lines.append(
            f"{check.root}: {len(check.problems)} problem(s), {check.bad_rows} of {check.total_rows} readable label rows bad; "
            "fix them or pass --skip-bad to drop the bad rows"
        )
        super().__init__("\n".join(lines))


def check_image(path: Path, kind: str, resolution: int | tuple[int, int], bits: int) -> str | None:
    """None if the image is usable, else a short description of what is wrong.

    ``resolution``: the square size in px, or (width, height).
    """
    want = (resolution, resolution) if isinstance(resolution, int) else tuple(resolution)
    if kind == "exr":
        if not path.is_file():
            return "missing image file"
        try:
            from starnav.io.imaging import read_exr

            pixels = read_exr(path)
        except Exception as exc:  # OpenEXR raises several types for bad files
            return f"unreadable or corrupt EXR ({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})"
        h, w = pixels.shape[:2]
        if (w, h) != want:
            return f"{w}x{h} px, the manifest says {want[0]}x{want[1]}"
        import numpy as np

        if not np.isfinite(pixels).all():
            return "EXR has NaN or infinite pixels"
        return None
    try:
        blob = path.read_bytes()
    except FileNotFoundError:
        return "missing image file"
    except OSError as exc:
        return f"unreadable image file ({exc.strerror})"
    try:
        width, height, depth, _ = png_header(blob)
    except ValueError as exc:
        return str(exc) if blob else "empty file, not a PNG"
    if (width, height) != want:
        return f"{width}x{height} px, the manifest says {want[0]}x{want[1]}"
    if depth != bits:
        return f"{depth}-bit PNG, the manifest says {bits}-bit"
    try:
        png_integrity(blob)
    except ValueError as exc:
        return str(exc)
    return None


def _float(row: dict[str, Any], key: str) -> float:
    value = row.get(key)
    if value is None or value == "":
        raise ValueError(f"{key} is empty")
    try:
        v = float(value)
    except ValueError:
        raise ValueError(f"{key}={value!r} is not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"{key}={value} is not finite")
    return v


def _read_manifests(root: Path, problems: list[Problem]) -> dict[int, dict[str, Any]]:
    found: dict[int, dict[str, Any]] = {}
    for p in sorted((root / SHARDS_DIR).glob("[0-9]*.json")):
        try:
            manifest = json.loads(p.read_text(encoding="utf-8"))
            offset = int(p.stem)
            if not isinstance(manifest, dict) or not isinstance(manifest.get("config"), dict):
                raise ValueError("no 'config' object")
            int(manifest.get("n", 0))
        except (OSError, ValueError, UnicodeDecodeError) as exc:
            problems.append(Problem(str(p), f"unreadable shard manifest ({exc})"))
            continue
        found[offset] = manifest
    return found


def _inputs(manifest: dict[str, Any]) -> dict[str, Any]:
    """A manifest's input-file records (:mod:`starnav.data.inputs`); empty for older manifests."""
    inputs = manifest.get("inputs")
    return inputs if isinstance(inputs, dict) else {}


def reference_config(manifests: dict[int, dict[str, Any]]) -> tuple[int, dict[str, Any]]:
    """The config most samples were made with (ties: lowest offset), and its shard offset."""
    offset = max(sorted(manifests), key=lambda o: int(manifests[o].get("n", 0)))
    return offset, manifests[offset]["config"]


def check_dataset(root: Path | str, input_kind: str = "png", decode: bool = True, workers: int | None = None) -> DatasetCheck:
    """Validate a dataset folder; DatasetError only if it cannot be a dataset at all.

    Checks: label CSV headers and values (NaN, out of the sampler's range, theta
    inconsistent with yaw, index outside its shard), duplicate indices, shard
    manifests with different configs or input files of other content, input files
    changed on disk since (:func:`starnav.data.inputs.changed_on_disk`), and for every row both images: present,
    readable, the manifest's resolution and bit depth, complete and decodable.
    """
    root = Path(root)
    if input_kind not in INPUT_KINDS:
        raise DatasetError(f"--input: unknown input kind {input_kind!r}; choose png or exr")
    if not root.exists():
        raise DatasetError(f"{root}: no such dataset folder")
    if not root.is_dir():
        raise DatasetError(f"{root}: not a folder (expected a dataset folder with labels/, images/, shards/)")
    labels_dir = root / LABELS_DIR
    if not labels_dir.is_dir():
        raise DatasetError(f"{labels_dir}: no labels folder; is {root} a starnav dataset?")
    csvs = sorted(labels_dir.glob("[0-9]*.csv"))
    if not csvs:
        raise DatasetError(f"{labels_dir}: no label CSV files")
    problems: list[Problem] = []
    manifests = _read_manifests(root, problems)
    if not manifests:
        raise DatasetError(f"{root / SHARDS_DIR}: no readable shard manifest; the image size and label ranges are unknown")
    ref_offset, config = reference_config(manifests)
    ref_name = f"{SHARDS_DIR}/{ref_offset:07d}.json"
    ref_inputs = _inputs(manifests[ref_offset])
    bad_offsets: set[int] = set()
    for offset, manifest in sorted(manifests.items()):
        changed, by_content = content_differences(config, ref_inputs, manifest["config"], _inputs(manifest), ref_name)
        diffs = changed + config_differences(manifest["config"], config, ignore=by_content)
        if diffs:
            bad_offsets.add(offset)
            problems.append(Problem(str(root / SHARDS_DIR / f"{offset:07d}.json"),
                                    f"config differs from {ref_name} ({'; '.join(diffs[:4])})"))
    changed_inputs: list[str] = []  # the files solve and the trainer read: the reference shard's
    for path, message in changed_on_disk(ref_inputs, f"shard {ref_offset}", config):
        changed_inputs.append(f"{path}: {message}")
        problems.append(Problem(path, message))
    if input_kind == "exr" and not config.get("exr"):
        raise DatasetError(f"--input exr: {root / ref_name} says the dataset was generated without --exr")
    try:
        resolution = int(config["resolution"])
        bounds = position_bounds(config["sampler"], float(config["position_range"]), float(config.get("y_range", 0.0)))
    except (KeyError, ValueError, TypeError) as exc:
        raise DatasetError(f"{root / ref_name}: manifest config lacks a usable resolution/sampler/position_range ({exc})") from None
    try:
        from starnav.geometry.rigs import load_rig

        rig_record = ref_inputs.get("rig") or {}
        rig_spec = rig_record["path"] if Path(rig_record.get("path") or "").is_file() else str(config.get("rig", "seed"))
        rig = load_rig(rig_spec, resolution, float(config.get("fov_deg", 60.0)))
    except Exception as exc:  # ConfigError (a rig file that moved or changed)
        raise DatasetError(f"{root / ref_name}: the manifest's rig cannot be loaded ({exc})") from None
    sizes = {c.name: (c.width, c.height) for c in rig.cameras}
    bits = 16 if config.get("png16") or config.get("raw") else 8  # --raw writes uint16 ADU

    rows: list[tuple[dict[str, Any], str, int]] = []  # (parsed row, where, offset)
    bad: set[str] = set()  # 'where' keys of bad rows
    total = 0
    for path in csvs:
        rel = f"{LABELS_DIR}/{path.name}"
        try:
            offset = int(path.stem)
            raw = read_label_rows(path)
        except (DatasetError, csv.Error, UnicodeDecodeError, OSError, ValueError) as exc:
            msg = str(exc).replace(f"{path}: ", "")
            problems.append(Problem(str(path), f"unreadable label CSV ({msg})"))
            continue
        manifest = manifests.get(offset)
        for k, row in enumerate(raw):
            where = f"{rel} line {k + 2}"
            total += 1
            try:
                if None in row:
                    raise ValueError("row has more fields than the header")
                try:
                    index = int(row["index"])
                except (TypeError, ValueError):
                    raise ValueError(f"index={row['index']!r} is not an integer") from None
                general = "qw" in row
                keys = ("x", "z", "y") + (("yaw_deg", "theta") if "yaw_deg" in row else ())
                parsed = {key: _float(row, key) for key in keys}
                parsed["index"] = index
                if general:
                    q = tuple(_float(row, key) for key in ("qw", "qx", "qy", "qz"))
                    norm = math.sqrt(sum(v * v for v in q))
                    if abs(norm - 1.0) > QUATERNION_TOLERANCE:
                        raise ValueError(f"quaternion (qw, qx, qy, qz) has norm {norm:.9g}, not 1")
                    parsed["quat"] = q
                    if "vx" in row:
                        parsed["velocity"] = tuple(_float(row, key) for key in ("vx", "vy", "vz"))
                    if "epoch_tdb" in row:  # the solar system's columns (starnav/sky/bodies.py)
                        from starnav.sky.ephemeris import parse_epoch

                        parse_epoch(row["epoch_tdb"] or "", "epoch_tdb")  # a ConfigError is a ValueError: one line
                        parsed["epoch_tdb"] = row["epoch_tdb"]
                    for key in (k for k in row if k.startswith("sun_in_view_")):
                        if row[key] not in ("0", "1"):
                            raise ValueError(f"{key}={row[key]!r} is not 0 or 1")
                for key, (lo, hi) in bounds.items():
                    if key not in parsed:
                        continue
                    tol = 1e-9 * max(1.0, abs(lo), abs(hi))
                    if not (lo - tol <= parsed[key] <= hi + tol):
                        raise ValueError(f"{key}={parsed[key]:g} outside [{lo:g}, {hi:g}] of the {config['sampler']} sampler")
                if "yaw_deg" in parsed:
                    expect = math.sin(math.radians(parsed["yaw_deg"]) / 2.0)
                    if abs(parsed["theta"] - expect) > THETA_TOLERANCE:
                        raise ValueError(f"theta={parsed['theta']:g} is not sin(yaw/2)={expect:g}")
                else:
                    parsed["yaw_deg"] = parsed["theta"] = math.nan
                cams = label_cameras(tuple(row.keys()))
                unknown = [c for c in cams if c not in sizes]
                if unknown:
                    raise ValueError(f"unknown camera {unknown[0]!r} (the rig {rig.name} has {', '.join(sizes)})")
                parsed["cams"] = cams
                for cam in cams:
                    value = row.get(cam) or ""
                    p = Path(value)
                    if not value or p.is_absolute() or ".." in p.parts:
                        raise ValueError(f"{cam}={value!r} is not a relative path inside the dataset")
                    if input_kind == "exr":
                        p = p.with_suffix(".exr")
                    parsed[cam] = root / p
            except ValueError as exc:
                problems.append(Problem(str(path), f"bad label row ({exc})", where))
                bad.add(where)
                continue
            if manifest is None:
                problems.append(Problem(str(path), f"no manifest {SHARDS_DIR}/{offset:07d}.json for this shard", where))
                bad.add(where)
            elif offset in bad_offsets:
                bad.add(where)
            elif not (offset <= index < offset + int(manifest.get("n", 0))):
                problems.append(Problem(str(path), f"index {index} outside shard {offset}..{offset + int(manifest['n']) - 1}", where))
                bad.add(where)
            rows.append((parsed, where, offset))

    by_index: dict[int, list[str]] = {}
    for parsed, where, _ in rows:
        by_index.setdefault(parsed["index"], []).append(where)
    for index, places in sorted(by_index.items()):
        if len(places) > 1:
            for where in places[1:]:
                problems.append(Problem(str(root / where.split(" line ")[0]), f"duplicate index {index} (also at {places[0]})", where))
            bad.update(places)

    jobs = [(parsed, where, cam) for parsed, where, _ in rows if where not in bad for cam in parsed["cams"]]

    def one(job: tuple[dict[str, Any], str, str]) -> tuple[str, Path, str | None]:
        parsed, where, cam = job
        path = parsed[cam]
        if not decode and input_kind == "png":
            return where, path, None if path.is_file() else "missing image file"
        return where, path, check_image(path, input_kind, sizes[cam], bits)

    with ThreadPoolExecutor(max_workers=workers or min(8, (os.cpu_count() or 1) + 2)) as pool:
        for where, path, msg in pool.map(one, jobs):
            if msg:
                problems.append(Problem(str(path), msg, where))
                bad.add(where)

    samples = [_sample(p, where) for p, where, _ in rows if where not in bad]
    samples.sort(key=lambda s: s.index)
    bad_rows = total - len(samples)
    return DatasetCheck(root=root, config=with_recorded_paths(config, ref_inputs), manifests=manifests, samples=samples, problems=problems,
                        bad_rows=bad_rows, total_rows=total, changed_inputs=changed_inputs)


def _sample(p: dict[str, Any], where: str) -> Sample:
    """A Sample from a parsed label row of either form."""
    images = {cam: p[cam] for cam in p["cams"]}
    cams = list(images)
    seed_form = "quat" not in p
    return Sample(index=p["index"], x=p["x"], z=p["z"], y=p["y"], yaw_deg=p["yaw_deg"], theta=p["theta"],
                  top=images.get("top", images[cams[0]]), bottom=images.get("bottom", images[cams[min(1, len(cams) - 1)]]),
                  where=where, images=None if seed_form else images, quat=p.get("quat"), velocity=p.get("velocity"),
                  epoch_tdb=p.get("epoch_tdb"))


def load_checked(root: Path | str, input_kind: str = "png", skip_bad: bool = False, log=print) -> DatasetCheck:
    """check_dataset, then raise DataProblems unless skip_bad (which logs how many rows were dropped).

    An input file (rig, sensor, randomisation, catalogue) changed since the dataset was made is refused even with
    skip_bad: every row would be read through it, not just some."""
    check = check_dataset(root, input_kind)
    if check.changed_inputs:
        raise DatasetError(check.changed_inputs[0])
    if check.problems and not skip_bad:
        raise DataProblems(check)
    if check.problems:
        log(f"--skip-bad: dropped {check.bad_rows} of {check.total_rows} label rows ({len(check.problems)} problems)")
    if not check.samples:
        raise DatasetError(f"{check.root}: no usable samples")
    return check
