"""Solving: detection, identification, the pose fit, the star tracker and the dataset solver.

The names most callers need, loaded on first use: :class:`PoseSolver` and
:class:`SolveResult` (:mod:`starnav.solve.solver`), :class:`Detections`
(:mod:`starnav.solve.detections`; the detector itself is :func:`starnav.solve.detect.detect`),
:func:`solve_dataset` and :class:`SolveOptions` (:mod:`starnav.solve.dataset`) and
:func:`solve_file` (:mod:`starnav.solve.image`, one photograph).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from starnav.solve.dataset import SolveOptions
    from starnav.solve.dataset import run as solve_dataset
    from starnav.solve.detections import Detections
    from starnav.solve.image import solve_file
    from starnav.solve.solver import PoseSolver, SolveResult

_EXPORTS: dict[str, tuple[str, str]] = {
    "PoseSolver": ("starnav.solve.solver", "PoseSolver"),
    "SolveResult": ("starnav.solve.solver", "SolveResult"),
    "Detections": ("starnav.solve.detections", "Detections"),
    "SolveOptions": ("starnav.solve.dataset", "SolveOptions"),
    "solve_dataset": ("starnav.solve.dataset", "run"),
    "solve_file": ("starnav.solve.image", "solve_file"),
}
__all__ = ["Detections", "PoseSolver", "SolveOptions", "SolveResult", "solve_dataset", "solve_file"]


def __getattr__(name: str) -> Any:
    """Load an exported name's module on first use (``import starnav.solve`` stays cheap)."""
    if name in _EXPORTS:
        module, attr = _EXPORTS[name]
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module 'starnav.solve' has no attribute {name!r}")
