"""One function over many items, in order, in this process or in forked worker processes.

The generator's renders and the dataset solver's solves share this pool.  The objects every
call needs (a renderer, a solver) are handed to :func:`fork_map` as ``shared`` and read back
with :func:`shared`; forked workers inherit them with the parent's memory, so they are never
pickled.  Standard library only: Blender's bundled Python runs the generator through it.
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import Any, Callable, Iterable, Iterator, Mapping, TypeVar

T = TypeVar("T")
R = TypeVar("R")

_SHARED: dict[str, Any] = {}


def shared() -> dict[str, Any]:
    """The ``shared`` objects of the :func:`fork_map` running now, in this process or a worker it forked."""
    return _SHARED


@contextmanager
def fork_map(fn: Callable[[T], R], items: Iterable[T], workers: int, chunksize: int = 1,
             shared: Mapping[str, Any] | None = None) -> Iterator[Iterator[R]]:
    """``fn`` over ``items``, the results in the items' order.

    With ``workers`` > 1 and at least two items, ``workers`` processes forked from this one
    share the work (``chunksize`` items at a time); otherwise the calls run here, one by one,
    as the results are taken.  ``shared`` is what :func:`shared` returns inside ``fn``.
    Leaving the block stops the workers, whether or not every result was taken.
    """
    items = list(items)
    before = dict(_SHARED)
    _SHARED.clear()
    _SHARED.update(shared or {})
    try:
        if workers <= 1 or len(items) < 2:
            yield map(fn, items)
        else:
            import multiprocessing

            with multiprocessing.get_context("fork").Pool(workers) as pool:  # leaving it terminates the workers
                yield pool.imap(fn, items, chunksize=chunksize)
    finally:
        _SHARED.clear()
        _SHARED.update(before)
