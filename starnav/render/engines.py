"""Render engines by name: a small table of engine name to import path.

The core registers only its own numpy renderer.  Other packages register theirs
(``blender_gen`` registers ``cycles`` and ``eevee`` when it is imported), or
declare them as ``starnav.engines`` entry points in their package metadata, so
the core never names a Blender module.  Pure python: Blender's bundled Python
imports it.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, runtime_checkable

if TYPE_CHECKING:
    import numpy as np

    from starnav.probe.poses import Pose
    from starnav.sky.stars import Sky

ENTRY_POINT_GROUP = "starnav.engines"

_REGISTRY: dict[str, str] = {"reference": "starnav.render.reference:ReferenceRenderer"}


class Renderer(Protocol):
    """What every engine's renderer gives the generator: built once per run from ``(config, sky, rig)``."""

    name: str
    version: str
    sky: Sky
    cameras: tuple[str, ...]

    def size(self, camera: str) -> tuple[int, int]:
        """(width, height) in px of one rig camera."""
        ...

    def sigma(self, camera: str) -> float:
        """The PSF sigma in px the renderer draws one camera's stars with."""
        ...

    def render_pair(self, pose: Pose, paths: dict[tuple[str, str], Path]) -> None:
        """Render every (camera, extension) of ``paths`` for ``pose``, each file written atomically."""
        ...


@runtime_checkable
class InMemoryRenderer(Renderer, Protocol):
    """A renderer that hands its linear image over in memory (the reference renderer); others go through EXR files."""

    def render_planes(self, pose: Pose, camera: str) -> np.ndarray:
        """The unclipped linear RGB planes (3, H, W) of one camera."""
        ...

    def render_lit(self, pose: Pose, camera: str, luminance: bool = False,
                   leave_out: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(flat indices of the lit pixels, their values (C, n)) of one camera, without the stars in ``leave_out``."""
        ...


class EngineUnavailable(ImportError):
    """An engine that is not registered or whose module cannot be imported; one-line message."""


def register_engine(name: str, import_path: str) -> None:
    """Make ``name`` render with the class at ``import_path`` (``"package.module:ClassName"``)."""
    if ":" not in import_path:
        raise ValueError(f"engine import path must be 'module:Class', got {import_path!r}")
    _REGISTRY[name] = import_path


def registered_engines() -> dict[str, str]:
    """Engine name to import path, for every engine known now (explicit registrations win)."""
    found = dict(_entry_points())
    found.update(_REGISTRY)
    return found


def _entry_points() -> dict[str, str]:
    """Engines declared by installed packages under the ``starnav.engines`` entry-point group."""
    try:
        from importlib.metadata import entry_points

        return {ep.name: ep.value for ep in entry_points(group=ENTRY_POINT_GROUP)}
    except Exception:  # no metadata (e.g. Blender's own Python with the repo on sys.path)
        return {}


def renderer_class(name: str) -> type[Renderer]:
    """The renderer class registered for ``name``; EngineUnavailable with the reason otherwise."""
    path = registered_engines().get(name)
    if path is None:
        raise EngineUnavailable(
            f"--engine {name}: no such engine is registered (known: {', '.join(sorted(registered_engines()))}); "
            "Blender engines come with blender_gen: pip install 'starnav[render]' or run blender_gen/make.py"
        )
    module_name, _, attr = path.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise EngineUnavailable(
            f"--engine {name} needs {module_name} ({exc}): pip install 'starnav[render]' or run under blender -b -P"
        ) from exc
    return getattr(module, attr)
