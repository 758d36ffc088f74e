"""engine.extension_modules: scipy's compiled modules loaded without their packages' __init__."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from engine.extension_modules import extension_path, load_extension

ROOT = Path(__file__).resolve().parents[2]


def _fresh_python(code: str) -> list[str]:
    """What ``code`` prints in a fresh interpreter at the repository's root, split in words."""
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120,
        cwd=ROOT,
    )  # fmt: skip
    return out.stdout.split()


def test_a_missing_extension_is_none() -> None:
    assert extension_path("scipy.optimize._no_such_module") is None
    assert extension_path("no_such_package._x") is None
    assert load_extension("scipy.optimize._no_such_module") is None


def test_a_solve_imports_none_of_scipys_heavy_packages() -> None:
    """The point of the module (and of engine.extension_modules): a catalog solve of a box
    part leaves scipy.optimize, scipy.linalg (numba's BLAS check is served by the preloaded
    cython_blas) and scipy.spatial unimported; and coal too, whose queries that job never
    needs (the compiled kernel finishes capsules against boxes and each other)."""
    code = (
        "import sys, json; from engine import solve; from engine.boundary import build_problem;"
        "from schemas.job import parse_job;"
        "job = parse_job(json.load(open('examples/paper_box_seam.json')));"
        "sol = solve(build_problem(job));"
        "heavy = ('scipy.optimize', 'scipy.linalg', 'scipy.spatial', 'scipy.sparse', 'coal');"
        "print(sol.feasible, *[m in sys.modules for m in heavy])"
    )
    assert _fresh_python(code) == ["True", "False", "False", "False", "False", "False"]


def test_a_scene_imports_coal_with_its_first_query() -> None:
    """A box on the flange against a capsule (a pair the kernel bounds and coal finishes):
    building the scene leaves coal unimported, the first distance that needs it imports it,
    and the value is the hand value (1 cm) of test_collision's same case."""
    code = (
        "import sys, numpy as np; from engine.collision import CollisionScene, MovingShape;"
        "scene = CollisionScene([MovingShape.capsule(0, [0, 0, 0], [0, 0, 0.5], 0.02, 'c'),"
        " MovingShape.box(1, [0.1, 0.1, 0.1], None, 'tool:gun', is_tool=True)], [[0, 1]]);"
        "before = 'coal' in sys.modules;"
        "F = np.tile(np.eye(4), (1, 2, 1, 1)); F[0, 1, :3, 3] = [0.08, 0, 0.25];"
        "d = scene.distances(F).self_distance[0, 0];"
        "print(before, 'coal' in sys.modules, abs(d - 0.01) < 1e-6)"
    )
    assert _fresh_python(code) == ["False", "True", "True"]


def test_numba_linear_algebra_runs_on_the_preloaded_lapack() -> None:
    """np.linalg inside a kernel calls LAPACK through the cython_lapack entered alone, and a
    later import of scipy.linalg itself still works beside it."""
    code = (
        "import sys, numpy as np; import engine.compiled;"
        "from numba import njit;"
        "f = njit(lambda a, b: (np.linalg.solve(a, b), np.linalg.det(a)));"
        "x, d = f(np.array([[2.0, 1.0], [1.0, 3.0]]), np.array([1.0, 2.0]));"
        "before = 'scipy.linalg' in sys.modules;"
        "import scipy.linalg;"
        "y = scipy.linalg.solve(np.array([[2.0, 1.0], [1.0, 3.0]]), np.array([1.0, 2.0]));"
        "print(before, np.allclose(x, [0.2, 0.6]), abs(d - 5.0) < 1e-12, np.allclose(x, y))"
    )
    assert _fresh_python(code) == ["False", "True", "True", "True"]
