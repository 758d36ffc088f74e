"""The compiled kernels' decorator: numba's on-disk cache where possible, never a failed import."""

from __future__ import annotations

from typing import Any

import numba
import pytest

from engine import compiled


def _add_one(x: float) -> float:
    return x + 1.0


def test_kernel_compiles_with_the_cache() -> None:
    f = compiled.kernel(_add_one)
    assert isinstance(f, numba.core.registry.CPUDispatcher)
    assert f(1.5) == 2.5
    assert f._cache.__class__.__name__ == "FunctionCache"  # cache=True took


def test_kernel_without_a_writable_cache_location_compiles_per_process(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    real = numba.njit

    def njit(**options: Any) -> Any:
        if options.get("cache"):  # what numba raises where no cache locator applies
            raise RuntimeError("cannot cache function '_add_one': no locator available")
        return real(**options)

    monkeypatch.setattr(compiled, "njit", njit)
    f = compiled.kernel(inline="always")(_add_one)
    assert f(1.5) == 2.5
    assert f._cache.__class__.__name__ == "NullCache"
