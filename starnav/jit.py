"""The switch for compiled kernels (numba), and the set of kernels each compiled module declares.

Optional.  With numba installed (``pip install 'starnav[fast]'``, part of ``[all]``) the
modules that declare a :class:`KernelSet` (the sensor model's passes in
:mod:`starnav.sensor.kernels` and :mod:`starnav.sensor.kernels_exact`, the Huffman-only deflate
in :mod:`starnav.io.deflate`) run
compiled; without it their numpy code runs instead, computing the same float32 operations
in the same order.  ``STARNAV_JIT=0`` in the environment (read at first use) turns the
kernels off; :func:`set_enabled` does so at run time.

numba compiles each kernel on its first call (machine code cached next to the module, or in
numba's user cache where the package is read-only) and is imported only when a kernel is
first asked for, so commands that make no sensor frame never load it.
"""

from __future__ import annotations

import os
import sys
from typing import Any, Callable

JIT_ENV = "STARNAV_JIT"
_STATE: dict[str, Any] = {}


def _numba() -> Any:
    """The numba module, or None where it is not installed (imported once)."""
    if "numba" not in _STATE:
        try:
            import numba
        except ImportError:
            numba = None
        _STATE["numba"] = numba
    return _STATE["numba"]


def set_enabled(enabled: bool | None) -> bool:
    """Turn the compiled kernels on (when numba is installed) or off; None: as ``STARNAV_JIT`` says. Returns whether they run."""
    if enabled is None:
        enabled = os.environ.get(JIT_ENV, "1").strip().lower() not in ("0", "false", "no", "off")
    _STATE["enabled"] = bool(enabled) and sys.byteorder == "little" and _numba() is not None  # 16-bit lanes of words
    return _STATE["enabled"]


def enabled() -> bool:
    """Whether the compiled kernels run (numba installed and not turned off)."""
    if "enabled" not in _STATE:
        set_enabled(None)
    return _STATE["enabled"]


class KernelSet:
    """The compiled kernels of one module: its helpers and kernels, jitted together on first use.

    ``namespace`` is the module's ``globals()``: each helper's compiled dispatcher replaces
    the plain function there, where the compiled kernels look their callees up.
    """

    def __init__(self, namespace: dict[str, Any], helpers: tuple[str, ...], kernels: dict[str, Callable]) -> None:
        self._namespace = namespace
        self.helpers = helpers
        self.kernels = kernels
        self._compiled: dict[str, Callable] | None = None
        self._plain: dict[str, Callable] = {}

    def compiled(self) -> dict[str, Callable] | None:
        """The compiled kernels (numba's dispatchers, compiled on first call), or None without numba."""
        numba = _numba()
        if numba is None:
            return None
        if self._compiled is None:
            try:
                self._compiled = self._dispatchers(numba.njit(cache=True, nogil=True))
            except RuntimeError:  # no writable cache next to the package nor in numba's user cache: compile every run
                self._compiled = self._dispatchers(numba.njit(cache=False, nogil=True))
        return self._compiled

    def _dispatchers(self, jit: Callable) -> dict[str, Callable]:
        compiled = {}
        for name in self.helpers:
            compiled[name.lstrip("_")] = jit(self._plain.setdefault(name, self._namespace[name]))
            self._namespace[name] = compiled[name.lstrip("_")]
        compiled.update({name: jit(fn) for name, fn in self.kernels.items()})
        return compiled

    def __call__(self, name: str) -> Callable:
        """The compiled kernel ``name`` (only when :func:`enabled`): a key of ``kernels``, or a helper's name without its underscore."""
        return self.compiled()[name]
