"""engine.lbfgsb drives scipy's compiled L-BFGS-B exactly as scipy.optimize.minimize does."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from scipy.optimize import minimize, rosen, rosen_der

from engine import lbfgsb
from engine.lbfgsb import minimize_lbfgsb

Objective = Callable[[np.ndarray], tuple[float, np.ndarray]]
Bounds = list[tuple[float | None, float | None]]


def _recorded(fun: Objective) -> tuple[Objective, list[np.ndarray]]:
    calls: list[np.ndarray] = []

    def f(x: np.ndarray) -> tuple[float, np.ndarray]:
        calls.append(x.copy())
        return fun(x)

    return f, calls


def _rosen(x: np.ndarray) -> tuple[float, np.ndarray]:
    return float(rosen(x)), rosen_der(x)


CASES: list[tuple[np.ndarray, Bounds, dict[str, float]]] = [
    # (x0, bounds, options): free, box-bound with an active bound, one-sided bounds, a tight
    # iteration limit, and a start outside the box (clipped).
    (np.array([-1.2, 1.0, 0.3]), [(None, None)] * 3, {}),
    (np.array([0.1, 0.2, 0.3, 0.4]), [(-2.0, 0.8)] * 4, {"ftol": 1e-6, "gtol": 1e-8}),
    (np.array([3.0, -3.0]), [(0.5, None), (None, 0.2)], {}),
    (np.array([-1.2, 1.0]), [(-5.0, 5.0)] * 2, {"maxiter": 3}),
    (np.array([9.0, -9.0, 0.0]), [(-1.0, 1.0)] * 3, {"maxcor": 3, "maxls": 5}),
]


@pytest.mark.parametrize(("x0", "bounds", "options"), CASES)
def test_same_iterates_and_evaluations_as_scipy(
    x0: np.ndarray, bounds: Bounds, options: dict[str, float]
) -> None:
    ours_f, ours_calls = _recorded(_rosen)
    ours_steps: list[np.ndarray] = []
    ours = minimize_lbfgsb(ours_f, x0, bounds, callback=ours_steps.append, **options)  # type: ignore[arg-type]

    ref_f, ref_calls = _recorded(_rosen)
    ref_steps: list[np.ndarray] = []
    ref = minimize(
        ref_f, x0, jac=True, method="L-BFGS-B", bounds=bounds, callback=ref_steps.append,
        options=options,
    )  # fmt: skip

    assert lbfgsb.compiled_routine() is not None  # the fast path is the one under test
    assert len(ours_calls) == len(ref_calls) == ours.nfev == ref.nfev
    for a, b in zip(ours_calls, ref_calls, strict=True):
        np.testing.assert_array_equal(a, b)  # bit for bit: the same routine, the same calls
    assert len(ours_steps) == len(ref_steps) == ours.nit == ref.nit
    for a, b in zip(ours_steps, ref_steps, strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(ours.x, ref.x)
    assert ours.fun == ref.fun
    assert ours.status == ref.status


def test_fallback_is_scipy_minimize(monkeypatch: pytest.MonkeyPatch) -> None:
    """Without the compiled module (another scipy), the same minimisation runs through scipy."""
    x0, bounds, _ = CASES[1]
    fast = minimize_lbfgsb(_rosen, x0, bounds, ftol=1e-6)
    monkeypatch.setattr(lbfgsb, "compiled_routine", lambda: None)
    slow = minimize_lbfgsb(_rosen, x0, bounds, ftol=1e-6)
    np.testing.assert_array_equal(fast.x, slow.x)
    assert (fast.nit, fast.nfev, fast.status) == (slow.nit, slow.nfev, slow.status)


def test_a_module_of_another_signature_is_not_used() -> None:
    class Other:
        @staticmethod
        def setulb() -> None:
            """setulb(m,x,l,u,nbd,f,g,factr,pgtol,wa,iwa,csave,lsave,isave,dsave,maxls)"""

    assert not lbfgsb._usable(Other)  # type: ignore[arg-type]


def test_bad_bounds_are_refused() -> None:
    with pytest.raises(ValueError, match=r"bounds\[1\]: lower 2.0 above upper 1.0"):
        minimize_lbfgsb(_rosen, np.zeros(2), [(0.0, 1.0), (2.0, 1.0)])
    with pytest.raises(ValueError, match="bounds has 1 entries for 2 variables"):
        minimize_lbfgsb(_rosen, np.zeros(2), [(0.0, 1.0)])
