"""Camera rigs: the built-in ones and rig files in TOML (stdlib ``tomllib``).

A rig is an ordered list of :class:`starnav.geometry.frames.CameraModel`.  Built-in rigs:

* ``seed``: the paper's two cameras, ``top`` along +b3 and ``bottom`` along -b3, both
  with up = +b1 (exactly :func:`starnav.geometry.frames.camera_axes`), square images of the
  configuration's ``--resolution`` and ``--fov``;
* ``tracker3``: three orthogonal star trackers, ``cam_x`` (+b1), ``cam_y`` (+b2), ``cam_z`` (+b3),
  20 deg, 1024 x 1024 px;
* ``ecliptic4``: ``top`` and ``bottom`` as the seed's, plus ``fore`` (+b1) and ``aft``
  (-b1) looking along the body's b1-b2 plane (the ecliptic plane for a yaw-only
  attitude), at the configuration's size and field of view;
* ``ecliptic6``: six cameras around the body's b1-b2 plane, ``az000`` (+b1), ``az060``, ...,
  ``az300`` at azimuths 60 deg apart from +b1 toward +b2, up = +b3, at the configuration's size
  and field of view (at 60 deg the whole ecliptic band is in view: the Moon and planets
  wherever they are).

A rig file::

    name = "nav2"
    [[camera]]
    name = "a"            # letters, digits, _ or -; used in file names and CSV columns
    forward = [1, 0, 0]   # body axes
    up = [0, 0, 1]
    width = 640
    height = 480
    hfov_deg = 40.0
    vfov_deg = 30.0       # optional: square pixels when absent
    psf_sigma = 0.9       # optional: --psf-sigma when absent
    k1 = 0.02             # optional Brown-Conrady terms k1, k2, p1, p2

Mistakes end in :class:`starnav.errors.ConfigError` naming the file, camera and field.
Pure python + numpy.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from starnav.columns import reserved_column
from starnav.errors import ConfigError
from starnav.geometry.frames import SEED_MOUNTS, CameraModel, mount_from
from starnav.tomlfile import read_toml

BUILTIN_RIGS = ("seed", "tracker3", "ecliptic4", "ecliptic6")
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_-]{0,31}$")
_REQUIRED = ("name", "forward", "up", "width", "height", "hfov_deg")
_OPTIONAL = ("vfov_deg", "psf_sigma", "k1", "k2", "p1", "p2")


@dataclass(frozen=True)
class Rig:
    """A probe's cameras, in order."""

    name: str
    cameras: tuple[CameraModel, ...]

    @property
    def names(self) -> tuple[str, ...]:
        """Camera names in rig order."""
        return tuple(c.name for c in self.cameras)

    def camera(self, name: str) -> CameraModel:
        """The camera called ``name`` (KeyError otherwise)."""
        for c in self.cameras:
            if c.name == name:
                return c
        raise KeyError(name)

    def describe(self) -> list[dict[str, Any]]:
        """A JSON-ready description of every camera (for shard manifests)."""
        return [{"name": c.name, "forward": c.mount[2].tolist(), "up": c.mount[1].tolist(), "width": c.width,
                 "height": c.height, "hfov_deg": c.hfov_deg, "vfov_deg": c.vfov_deg, "psf_sigma": c.psf_sigma,
                 "k1": c.k1, "k2": c.k2, "p1": c.p1, "p2": c.p2} for c in self.cameras]


def _square(name: str, mount: np.ndarray, resolution: int, fov_deg: float) -> CameraModel:
    return CameraModel(name=name, mount=mount, width=resolution, height=resolution, hfov_deg=fov_deg, vfov_deg=fov_deg)


def builtin_rig(name: str, resolution: int, fov_deg: float) -> Rig:
    """One of BUILTIN_RIGS at the configuration's image size and field of view (tracker3 has its own)."""
    if name == "seed":
        return Rig("seed", tuple(_square(c, SEED_MOUNTS[c], resolution, fov_deg) for c in ("top", "bottom")))
    if name == "tracker3":
        axes = {"cam_x": ([1, 0, 0], [0, 0, 1]), "cam_y": ([0, 1, 0], [0, 0, 1]), "cam_z": ([0, 0, 1], [1, 0, 0])}
        return Rig("tracker3", tuple(_square(n, mount_from(f, u), 1024, 20.0) for n, (f, u) in axes.items()))
    if name == "ecliptic4":
        seed = builtin_rig("seed", resolution, fov_deg).cameras
        extra = (_square("fore", mount_from([1, 0, 0], [0, 0, 1]), resolution, fov_deg),
                 _square("aft", mount_from([-1, 0, 0], [0, 0, 1]), resolution, fov_deg))
        return Rig("ecliptic4", seed + extra)
    if name == "ecliptic6":
        cams = []
        for az in range(0, 360, 60):
            a = math.radians(az)
            cams.append(_square(f"az{az:03d}", mount_from([math.cos(a), math.sin(a), 0.0], [0, 0, 1]), resolution, fov_deg))
        return Rig("ecliptic6", tuple(cams))
    raise ConfigError(f"--rig: unknown rig {name!r}; choose {', '.join(BUILTIN_RIGS)} or a .toml file")


def _number(path: str, where: str, key: str, value: Any, integer: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (integer and not isinstance(value, int)):
        kind = "an integer" if integer else "a number"
        raise ConfigError(f"{path}: {where}: field {key} must be {kind}, got {value!r}")
    if not math.isfinite(value):
        raise ConfigError(f"{path}: {where}: field {key} must be finite, got {value!r}")
    return value


def _vector(path: str, where: str, key: str, value: Any) -> np.ndarray:
    if not isinstance(value, list) or len(value) != 3:
        raise ConfigError(f"{path}: {where}: field {key} must be a list of three numbers, got {value!r}")
    v = np.array([_number(path, where, key, x) for x in value], dtype=np.float64)
    if np.linalg.norm(v) == 0:
        raise ConfigError(f"{path}: {where}: field {key} must not be the zero vector")
    return v


def camera_from_table(path: str, k: int, table: dict[str, Any], default_psf: float | None = None) -> CameraModel:
    """One ``[[camera]]`` table of a rig file as a CameraModel; ConfigError naming the file, camera and field."""
    where = f"camera {k}"
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: {where}: must be a table")
    unknown = sorted(set(table) - set(_REQUIRED) - set(_OPTIONAL))
    if unknown:
        raise ConfigError(f"{path}: {where}: unknown field {unknown[0]}")
    for key in _REQUIRED:
        if key not in table:
            raise ConfigError(f"{path}: {where}: missing field {key}")
    name = table["name"]
    if not isinstance(name, str) or not _NAME.match(name):
        raise ConfigError(f"{path}: {where}: field name {name!r} must be letters, digits, _ or - (not a label column)")
    if reserved_column(name):
        raise ConfigError(f"{path}: {where}: field name {name!r} is a label column (the labels hold a column per camera); "
                          f"rename the camera")
    where = f"camera {k} ({name})"
    width = int(_number(path, where, "width", table["width"], integer=True))
    height = int(_number(path, where, "height", table["height"], integer=True))
    for key, value in (("width", width), ("height", height)):
        if value < 16:
            raise ConfigError(f"{path}: {where}: field {key} must be >= 16 px, got {value}")
    hfov = float(_number(path, where, "hfov_deg", table["hfov_deg"]))
    if not 0.0 < hfov < 180.0:
        raise ConfigError(f"{path}: {where}: field hfov_deg must be in (0, 180) degrees, got {hfov:g}")
    if "vfov_deg" in table:
        vfov = float(_number(path, where, "vfov_deg", table["vfov_deg"]))
        if not 0.0 < vfov < 180.0:
            raise ConfigError(f"{path}: {where}: field vfov_deg must be in (0, 180) degrees, got {vfov:g}")
    else:
        vfov = math.degrees(2.0 * math.atan(math.tan(math.radians(hfov) / 2.0) * height / width))
    psf = table.get("psf_sigma", default_psf)
    if psf is not None:
        psf = float(_number(path, where, "psf_sigma", psf))
        if not 0.05 <= psf <= 10.0:
            raise ConfigError(f"{path}: {where}: field psf_sigma must be in [0.05, 10] px, got {psf:g}")
    lens = {key: float(_number(path, where, key, table.get(key, 0.0))) for key in ("k1", "k2", "p1", "p2")}
    for key, value in lens.items():
        if abs(value) > 1.0:
            raise ConfigError(f"{path}: {where}: field {key} = {value:g} is not a slight distortion (|value| <= 1)")
    forward, up = _vector(path, where, "forward", table["forward"]), _vector(path, where, "up", table["up"])
    try:
        mount = mount_from(forward, up)
    except ValueError:
        raise ConfigError(f"{path}: {where}: field up must not be parallel to forward") from None
    return CameraModel(name=name, mount=mount, width=width, height=height, hfov_deg=hfov, vfov_deg=vfov,
                       psf_sigma=psf, **lens)


def load_rig_file(path: str | Path) -> Rig:
    """A rig from a TOML file; ConfigError naming the file (and camera and field) for any mistake."""
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"--rig {p}: no such rig file (built-in rigs: {', '.join(BUILTIN_RIGS)})")
    data = read_toml(p, f"--rig {p}")
    unknown = sorted(set(data) - {"name", "camera"})
    if unknown:
        raise ConfigError(f"{p}: unknown field {unknown[0]} (a rig file has name and [[camera]] tables)")
    tables = data.get("camera")
    if not isinstance(tables, list) or not tables:
        raise ConfigError(f"{p}: missing field camera (at least one [[camera]] table)")
    cameras = tuple(camera_from_table(str(p), k + 1, t) for k, t in enumerate(tables))
    names = [c.name for c in cameras]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f"{p}: camera name {dup[0]!r} is used twice")
    name = data.get("name", p.stem)
    if not isinstance(name, str):
        raise ConfigError(f"{p}: field name must be a string")
    return Rig(name, cameras)


def load_rig(spec: str, resolution: int, fov_deg: float) -> Rig:
    """A built-in rig by name or a rig file by path."""
    if spec in BUILTIN_RIGS:
        return builtin_rig(spec, resolution, fov_deg)
    if spec.endswith(".toml") or "/" in spec or Path(spec).exists():
        return load_rig_file(spec)
    return builtin_rig(spec, resolution, fov_deg)
