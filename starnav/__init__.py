"""starnav: render the star sky a probe's cameras see, and learn the probe's pose back from it.

The public API, each a module loaded on first use:

* :mod:`starnav.generate`: ``run(config)`` renders a dataset shard
  (``config`` from :func:`starnav.options.resolve`);
* :mod:`starnav.solve`: the pose solver (``PoseSolver``), the detector (``detect``) and the
  dataset solve (``solve_dataset``);
* :mod:`starnav.observe`: ``observability(sky, config)``, the pixel motion and Cramer-Rao bound;
* ``trainer.data.StarnavDataset`` (the ``train`` extra): a dataset folder as a torch Dataset.
"""

from __future__ import annotations

import importlib
from types import ModuleType
from typing import TYPE_CHECKING

from starnav.version import __version__

if TYPE_CHECKING:
    from starnav import generate, observe, solve

__all__ = ["__version__", "generate", "observe", "solve"]
_LAZY = ("generate", "observe", "solve")


def __getattr__(name: str) -> ModuleType:
    """``starnav.generate``, ``starnav.solve`` and ``starnav.observe`` without importing them at ``import starnav``."""
    if name in _LAZY:
        return importlib.import_module(f"starnav.{name}")
    raise AttributeError(f"module 'starnav' has no attribute {name!r}")
