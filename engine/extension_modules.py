"""Compiled modules of scipy, loaded on their own: without running their package's ``__init__``.

A cold ``cellplace solve`` needs two things of scipy: the L-BFGS-B routine
(``scipy.optimize._lbfgsb``, :mod:`engine.lbfgsb`) and, for numba, proof that scipy's BLAS and
LAPACK are there (numba's ``numba.np.arraymath`` runs ``import scipy.linalg.cython_blas`` when
its compiler starts, and its ``np.linalg`` support calls LAPACK through
``scipy.linalg.cython_lapack``). Python imports a module's packages first, and those packages'
``__init__`` files are what costs: ``scipy.optimize`` loads every optimiser with scipy.sparse
and scipy.linalg (about 0.5 s in a cold process), ``scipy.linalg`` loads its decompositions,
scipy's array-API layer and the numpydoc parser of its decorators (0.3-0.4 s), all for a solve
that itself takes a fraction of a second.

:func:`load_extension` finds the extension's file under the installed package and loads that
file alone (an ``ExtensionFileLoader`` with the module's full name). Loaded with
``register=True`` it is entered in ``sys.modules`` under that name, so a later ``import
scipy.linalg.cython_blas`` (numba's) finds it there and imports nothing more; a later import of
the package itself runs its ``__init__`` as usual and shares the same extension module.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import sys
from pathlib import Path
from types import ModuleType

#: The modules numba imports to check for BLAS and LAPACK, and calls LAPACK through.
NUMBA_BLAS_MODULES = ("scipy.linalg.cython_blas", "scipy.linalg.cython_lapack")


def extension_path(fullname: str) -> Path | None:
    """The file of the compiled module ``fullname`` (``"scipy.optimize._lbfgsb"``) under its
    installed top-level package, found without importing the package; None if there is none."""
    top, *inner = fullname.split(".")
    spec = importlib.util.find_spec(top)
    if spec is None or not spec.submodule_search_locations or not inner:
        return None
    for folder in spec.submodule_search_locations:
        for suffix in importlib.machinery.EXTENSION_SUFFIXES:
            path = Path(folder, *inner[:-1], inner[-1] + suffix)
            if path.is_file():
                return path
    return None


def load_extension(fullname: str, register: bool = False) -> ModuleType | None:
    """The compiled module ``fullname``: the one already imported, else its file loaded alone
    (entered in ``sys.modules`` when ``register``); None where there is no such file or it does
    not load."""
    already = sys.modules.get(fullname)
    if already is not None:
        return already
    path = extension_path(fullname)
    if path is None:
        return None
    loader = importlib.machinery.ExtensionFileLoader(fullname, str(path))
    spec = importlib.util.spec_from_file_location(fullname, path, loader=loader)
    if spec is None:
        return None
    module = importlib.util.module_from_spec(spec)
    if register:
        sys.modules[fullname] = module
    try:
        loader.exec_module(module)
    except ImportError:
        if register:
            del sys.modules[fullname]
        return None
    return module


def preload_numba_blas() -> None:
    """Enter scipy's ``cython_blas`` and ``cython_lapack`` in ``sys.modules`` before numba's
    compiler starts, unless ``scipy.linalg`` is imported already (then numba's import costs
    nothing). Where they cannot be loaded alone, nothing is done: numba then imports
    ``scipy.linalg`` itself, slower, as it would without this."""
    if "scipy.linalg" in sys.modules:
        return
    for name in NUMBA_BLAS_MODULES:
        if load_extension(name, register=True) is None:
            return
