"""L-BFGS-B: scipy's compiled routine, driven here without importing ``scipy.optimize``.

The inner minimiser of SUMT (eq. 24, :mod:`engine.sumt`) is L-BFGS-B (Byrd, Lu, Nocedal and
Zhu 1995; Zhu et al. 1997): a limited-memory quasi-Newton method on a box,

    minimise F(z)  subject to  l <= z <= u,

which at every iterate builds the generalised Cauchy point on the box and a subspace step from
the last ``m`` pairs ``(s_k, y_k) = (z_{k+1} - z_k, g_{k+1} - g_k)``, then a line search on
the strong Wolfe conditions. Its stopping tests are the relative decrease

    (F_k - F_{k+1}) / max(|F_k|, |F_{k+1}|, 1) <= factr * eps_machine   ("ftol")

and the projected gradient ``max_i |proj g_i| <= pgtol`` ("gtol").

scipy ships the routine as the compiled module ``scipy.optimize._lbfgsb`` (its reverse-
communication entry ``setulb``, C since scipy 1.15). Importing it through ``scipy.optimize``
costs a cold process about 0.5 s (the package's ``__init__`` loads scipy.sparse, scipy.linalg
and every other optimiser) for a solve that itself takes a fraction of a second.
:func:`minimize_lbfgsb` loads the compiled module alone (6 ms,
:mod:`engine.extension_modules`) and drives ``setulb`` exactly
as ``scipy.optimize.minimize(method="L-BFGS-B", jac=True)`` does: the same workspace, the same
calls in the same order, so the iterates are the same bit for bit (``tests/engine/
test_lbfgsb.py`` checks it against scipy). Where the module is missing or its entry point does
not have the signature written against (another scipy), it falls back to
``scipy.optimize.minimize`` itself: slower to import, never wrong.
"""

from __future__ import annotations

from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass
from functools import cache
from types import ModuleType

import numpy as np

from engine.extension_modules import load_extension
from engine.transforms import Array

#: ``setulb``'s signature as scipy 1.15 - 1.17 document it (its docstring's first line).
SETULB_SIGNATURE = "setulb(m,x,l,u,nbd,f,g,factr,pgtol,wa,iwa,task,lsave,isave,dsave,maxls,ln_task)"

#: ``task[0]`` codes of ``setulb``: evaluate F and g at x; a new iterate was accepted;
#: converged; stop requested (``task[1]`` then says why).
FG, NEW_X, CONVERGENCE, STOP = 3, 1, 4, 5

#: ``task[1]`` codes the driver sets when it stops the routine: the callback asked, the
#: iteration limit, the evaluation limit.
STOP_CALLBACK, STOP_ITERATIONS, STOP_EVALUATIONS = 505, 504, 502

Objective = Callable[[Array], tuple[float, Array]]
Bounds = Sequence[tuple[float | None, float | None]]


@dataclass(frozen=True)
class LbfgsbResult:
    """The end of one minimisation: the last accepted point and why it stopped.

    Attributes:
        x: the final point (the routine ends on a point it evaluated).
        fun: F at ``x``.
        nit: accepted iterations.
        nfev: evaluations of F (and its gradient) made.
        status: 0 converged (ftol or gtol), 1 an iteration or evaluation limit, 2 other
            (line search failure, callback stop), as ``scipy.optimize.OptimizeResult.status``.
    """

    x: Array
    fun: float
    nit: int
    nfev: int
    status: int


@cache
def compiled_routine() -> ModuleType | None:
    """scipy's ``_lbfgsb`` extension module, loaded on its own
    (:func:`engine.extension_modules.load_extension`); None where it cannot be (no such file,
    or an entry point of another signature)."""
    module = load_extension("scipy.optimize._lbfgsb")
    return module if module is not None and _usable(module) else None


def _usable(module: ModuleType) -> bool:
    setulb = getattr(module, "setulb", None)
    doc = (getattr(setulb, "__doc__", None) or "").strip().splitlines()
    return bool(doc) and doc[0].replace(" ", "") == SETULB_SIGNATURE


def minimize_lbfgsb(
    fun: Objective,
    x0: Array,
    bounds: Bounds,
    callback: Callable[[Array], None] | None = None,
    maxiter: int = 15000,
    ftol: float = 2.2204460492503131e-09,
    gtol: float = 1e-5,
    maxcor: int = 10,
    maxls: int = 20,
    maxfun: int = 15000,
) -> LbfgsbResult:
    """Minimise ``fun`` (returning F and its gradient) from ``x0`` on the box ``bounds``.

    ``callback(x)`` is called with a copy of each accepted iterate. The arguments and their
    defaults are those of ``scipy.optimize.minimize(method="L-BFGS-B", jac=True)``, and so is
    the sequence of points ``fun`` is called at.

    Raises:
        ValueError: a lower bound above its upper bound, or ``len(bounds) != len(x0)``.
    """
    if compiled_routine() is None:
        return _scipy_minimize(
            fun, x0, bounds, callback, maxiter, ftol, gtol, maxcor, maxls, maxfun
        )
    steps = lbfgsb_steps(x0, bounds, callback, maxiter, ftol, gtol, maxcor, maxls, maxfun)
    try:
        x = next(steps)
        while True:
            x = steps.send(fun(x))
    except StopIteration as stop:
        result: LbfgsbResult = stop.value
        return result


def lbfgsb_steps(
    x0: Array,
    bounds: Bounds,
    callback: Callable[[Array], None] | None = None,
    maxiter: int = 15000,
    ftol: float = 2.2204460492503131e-09,
    gtol: float = 1e-5,
    maxcor: int = 10,
    maxls: int = 20,
    maxfun: int = 15000,
) -> Generator[Array, tuple[float, Array], LbfgsbResult]:
    """:func:`minimize_lbfgsb` turned inside out: yields each point where it needs F and its
    gradient, takes ``(F, g)`` back (``send``), returns the result. The caller decides how the
    point is evaluated, e.g. together with other minimisations' points in one batch
    (:func:`engine.sumt.run_together`). The same points in the same order as
    :func:`minimize_lbfgsb`; a point asked again is answered from memory, as scipy's
    ``ScalarFunction`` does. Needs scipy's compiled routine (:func:`compiled_routine`).

    Raises:
        ValueError: a lower bound above its upper bound, or ``len(bounds) != len(x0)``.
        RuntimeError: the compiled routine is not available.
    """
    routine = compiled_routine()
    if routine is None:
        raise RuntimeError("scipy's compiled L-BFGS-B routine is not available")
    x = np.array(x0, dtype=np.float64).ravel()
    n = len(x)
    low, high, nbd = _box(bounds, n)
    x = np.clip(x, np.where(np.isin(nbd, (1, 2)), low, -np.inf), np.where(nbd >= 2, high, np.inf))
    # scipy's ScalarFunction evaluates x0 when it is built; its memo answers a repeated point.
    last, calls = x.copy(), 1
    f_last, g_last = yield last.copy()
    g_last = np.asarray(g_last, dtype=np.float64).ravel()
    f, g = np.array(float(f_last), dtype=np.float64), g_last.copy()
    m = maxcor
    wa = np.zeros(2 * m * n + 5 * n + 11 * m * m + 8 * m, np.float64)
    iwa = np.zeros(3 * n, np.int32)
    task, ln_task = np.zeros(2, np.int32), np.zeros(2, np.int32)
    lsave, isave, dsave = np.zeros(4, np.int32), np.zeros(44, np.int32), np.zeros(29, np.float64)
    factr = ftol / np.finfo(float).eps
    nit = 0
    while True:
        routine.setulb(
            m, x, low, high, nbd, f, g, factr, gtol, wa, iwa, task, lsave, isave, dsave, maxls,
            ln_task,
        )  # fmt: skip
        if task[0] == FG:
            if not np.array_equal(x, last):
                last, calls = x.copy(), calls + 1
                f_now, g_now = yield last.copy()
                f_last, g_last = float(f_now), np.asarray(g_now, dtype=np.float64).ravel()
            f, g = np.array(f_last, dtype=np.float64), g_last.copy()
        elif task[0] == NEW_X:
            nit += 1
            if callback is not None:
                callback(x.copy())
            if nit >= maxiter:
                task[:] = STOP, STOP_ITERATIONS
            elif calls > maxfun:
                task[:] = STOP, STOP_EVALUATIONS
        else:
            break
    status = 0 if task[0] == CONVERGENCE else (1 if calls > maxfun or nit >= maxiter else 2)
    return LbfgsbResult(x=x, fun=float(f), nit=nit, nfev=calls, status=status)


def _box(bounds: Bounds, n: int) -> tuple[Array, Array, np.ndarray]:
    """``setulb``'s box: lower, upper and ``nbd`` (0 free, 1 lower only, 2 both, 3 upper only)."""
    if len(bounds) != n:
        raise ValueError(f"bounds has {len(bounds)} entries for {n} variables")
    low, high = np.zeros(n, np.float64), np.zeros(n, np.float64)
    nbd = np.zeros(n, np.int32)
    for i, (a, b) in enumerate(bounds):
        has_low = a is not None and np.isfinite(a)
        has_high = b is not None and np.isfinite(b)
        if has_low and has_high and float(a) > float(b):  # type: ignore[arg-type]
            raise ValueError(f"bounds[{i}]: lower {a} above upper {b}")
        if has_low:
            low[i] = float(a)  # type: ignore[arg-type]
        if has_high:
            high[i] = float(b)  # type: ignore[arg-type]
        nbd[i] = (2 if has_high else 1) if has_low else (3 if has_high else 0)
    return low, high, nbd


def _scipy_minimize(
    fun: Objective,
    x0: Array,
    bounds: Bounds,
    callback: Callable[[Array], None] | None,
    maxiter: int,
    ftol: float,
    gtol: float,
    maxcor: int,
    maxls: int,
    maxfun: int,
) -> LbfgsbResult:
    """The same minimisation through ``scipy.optimize.minimize`` (the fallback)."""
    from scipy.optimize import minimize

    res = minimize(
        fun,
        x0,
        jac=True,
        method="L-BFGS-B",
        bounds=list(bounds),
        callback=callback,
        options={
            "maxiter": maxiter,
            "ftol": ftol,
            "gtol": gtol,
            "maxcor": maxcor,
            "maxls": maxls,
            "maxfun": maxfun,
        },
    )
    return LbfgsbResult(
        x=np.asarray(res.x), fun=float(res.fun), nit=int(res.nit), nfev=int(res.nfev),
        status=int(res.status),
    )  # fmt: skip
