"""The compiled kernels' decorator: numba's on-disk cache where possible, never a failed import;
a kernel loaded from the cache without the compiler's start, and the compiler still there."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numba
import pytest

from engine import compiled

ROOT = Path(__file__).resolve().parents[2]


def _add_one(x: float) -> float:
    return x + 1.0


def test_kernel_compiles_with_the_cache() -> None:
    f = compiled.kernel(_add_one)
    assert isinstance(f, numba.core.registry.CPUDispatcher)
    assert f(1.5) == 2.5
    assert isinstance(f._cache, compiled.LoadingCache)  # an on-disk cache took


def test_kernel_without_a_writable_cache_location_compiles_per_process(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    def no_locator(fn: object) -> None:  # what numba raises where no cache locator applies
        raise RuntimeError("cannot cache function '_add_one': no locator available")

    monkeypatch.setattr(compiled, "LoadingCache", no_locator)
    f = compiled.kernel(inline="always")(_add_one)
    assert f(1.5) == 2.5
    assert f._cache.__class__.__name__ == "NullCache"


#: Kernels of a module of their own: one inlined into another, which allocates an array (NRT).
_KERNELS = """
import numpy as np
from engine.compiled import kernel

@kernel(inline="always")
def _scale(x, s):
    return x * s

@kernel
def doubled(a):
    out = np.empty_like(a)
    for i in range(a.size):
        out[i] = _scale(a[i], 2.0)
    return out
"""

#: A process that calls them, then compiles a kernel that was never cached (numpy's sort and
#: linear algebra: numba's array registries), and prints what it saw.
_RUN = """
import sys, numpy as np
import kernels
from engine.compiled import kernel
x = kernels.doubled(np.arange(4.0))
hits = sum(kernels.doubled.stats.cache_hits.values())
started = "numba.np.arraymath" in sys.modules
@kernel
def fresh(a):
    return np.sort(a)[::-1].copy(), np.linalg.det(np.diag(a))
y, d = fresh(np.array([2.0, 3.0, 1.0]))
print(x.tolist() == [0.0, 2.0, 4.0, 6.0], hits, started, y.tolist() == [3.0, 2.0, 1.0],
      abs(d - 6.0) < 1e-12, sum(fresh.stats.cache_misses.values()))
"""


def test_a_cached_kernel_loads_without_the_compiler_and_the_compiler_still_compiles(
    tmp_path: Path,
) -> None:
    """The first process compiles and saves; the next loads the kernel from the cache without
    numba's array registries (``numba.np.arraymath`` is one: the compiler's start imports it),
    and right after compiles a kernel the cache never saw, with the registries that needs."""
    (tmp_path / "kernels.py").write_text(textwrap.dedent(_KERNELS))
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(tmp_path), str(ROOT)]),
        "NUMBA_CACHE_DIR": str(tmp_path / "numba-cache"),
    }

    def run() -> list[str]:
        done = subprocess.run(
            [sys.executable, "-c", _RUN], env=env, capture_output=True, text=True, timeout=300,
            cwd=tmp_path, check=True,
        )  # fmt: skip
        return done.stdout.split()

    first = run()  # compiled here: the compiler started, nothing was in the cache
    assert first == ["True", "0", "True", "True", "True", "1"]
    again = run()  # doubled loaded from the cache, the compiler not started until fresh
    assert again == ["True", "1", "False", "True", "True", "1"]
