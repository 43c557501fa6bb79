"""Render engines by name: a small table of engine name to import path.

The core registers only its own numpy renderer.  Other packages register theirs
(``blender_gen`` registers ``cycles`` and ``eevee`` when it is imported), or
declare them as ``starnav.render.engines`` entry points in their package metadata, so
the core never names a Blender module.  Pure python: Blender's bundled Python
imports it.
"""

from __future__ import annotations

import importlib
from typing import Any

ENTRY_POINT_GROUP = "starnav.render.engines"

_REGISTRY: dict[str, str] = {"reference": "starnav.render.reference:ReferenceRenderer"}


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
    """Engines declared by installed packages under the ``starnav.render.engines`` entry-point group."""
    try:
        from importlib.metadata import entry_points

        return {ep.name: ep.value for ep in entry_points(group=ENTRY_POINT_GROUP)}
    except Exception:  # no metadata (e.g. Blender's own Python with the repo on sys.path)
        return {}


def renderer_class(name: str) -> Any:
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
