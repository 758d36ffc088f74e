"""Compiled kernels: the per-sample loops of the hot path, compiled with numba.

The optimiser evaluates small batches (one placement's finite-difference stencil is a few
rows of 17-95 samples), where numpy pays several microseconds per array operation and an
evaluation is mostly that overhead; the kernels run the same equations as plain loops.

:func:`kernel` is numba's ``njit`` with its on-disk cache (compiled once, loaded by later
processes in a fraction of a second) where the process can write one: beside the sources, or
numba's user cache directory, or ``NUMBA_CACHE_DIR``. Where none is writable (a read-only
install without a home directory) numba refuses ``cache=True`` at import; the kernels are then
compiled in every process instead (about 2 s at its first solve, 4 s more for a robot from
URDF) rather than failing.

Numba's compiler checks for scipy's BLAS when it starts, by importing
``scipy.linalg.cython_blas``, which runs all of ``scipy.linalg``'s ``__init__``; importing this
module first enters that compiled module (and ``cython_lapack``) on its own
(:func:`engine.extension_modules.preload_numba_blas`), so the first kernel call of a process
costs what numba itself needs.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

from numba import njit

from engine.extension_modules import preload_numba_blas

preload_numba_blas()

F = TypeVar("F", bound=Callable[..., Any])


def kernel(fn: F | None = None, **options: Any) -> Any:
    """``@kernel`` or ``@kernel(inline="always")``: ``njit(cache=True, **options)``, without the
    cache where numba finds no writable place for it."""

    def wrap(f: F) -> F:
        try:
            return njit(cache=True, **options)(f)
        except RuntimeError:  # "cannot cache function ...: no locator available"
            return njit(cache=False, **options)(f)

    return wrap(fn) if fn is not None else wrap
