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

Loading a kernel from that cache skips the compiler's start (:class:`LoadingCache`): numba's
own cache refreshes the compiler's contexts before every load, which imports and installs all
of numba's typing and lowering registries (about 0.3 s of a cold ``cellplace solve``, the
largest single cost of its start) although compiled code needs none of them to run.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Any, TypeVar

from numba import njit
from numba.core.caching import FunctionCache
from numba.core.runtime import rtsys

from engine.extension_modules import preload_numba_blas

preload_numba_blas()

F = TypeVar("F", bound=Callable[..., Any])


#: numba's ``Cache.load_overload`` is ``refresh()`` then these two private steps (0.68.1, locked).
_LOADS_ALONE = all(
    hasattr(FunctionCache, name) for name in ("_load_overload", "_guard_against_spurious_io_errors")
)


class LoadingCache(FunctionCache):
    """numba's on-disk cache of one kernel (``FunctionCache``), loading compiled code without
    starting the compiler.

    ``Cache.load_overload`` calls ``target_context.refresh()`` first: that imports numba's
    implementations of Python and numpy (``numba.cpython.*``, ``numba.np.*``, the typed
    containers, jitclass, ...) and installs their registries in the typing and target
    contexts. Compiling needs them; the loaded code does not: rebuilding it takes the code
    generator and numba's runtime (NRT: the kernels that allocate arrays call it), which
    ``rtsys.initialize`` sets up alone (idempotent, as in ``refresh``). Where the cache misses,
    the dispatcher compiles as it always does, and the compiler refreshes both contexts itself
    (``numba.core.compiler.CompilerBase``) before it types anything; saving is numba's own.
    """

    def load_overload(self, sig: Any, target_context: Any) -> Any:
        if not _LOADS_ALONE:  # a numba without these private steps: its own load
            return super().load_overload(sig, target_context)
        rtsys.initialize(target_context)
        with self._guard_against_spurious_io_errors():
            return self._load_overload(sig, target_context)


def kernel(fn: F | None = None, **options: Any) -> Any:
    """``@kernel`` or ``@kernel(inline="always")``: ``njit(**options)`` with numba's on-disk
    cache (what ``cache=True`` enables, as a :class:`LoadingCache`); without a cache where
    numba finds no writable place for it."""

    def wrap(f: F) -> F:
        dispatcher = njit(cache=False, **options)(f)
        # What njit(cache=True) sets, loading faster; where numba finds no place for a cache
        # ("cannot cache function ...: no locator available") its NullCache stays: compiled
        # in every process.
        with contextlib.suppress(RuntimeError):
            dispatcher._cache = LoadingCache(f)
        return dispatcher

    return wrap(fn) if fn is not None else wrap
