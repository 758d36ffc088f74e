"""Print IK cost (microseconds per pose) of every catalog solver, N = 1000 poses, one branch.

Not a test: timings depend on the machine. Run: ``python3 bench/ik_speed.py``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

# Run from a checkout without installing: the repository root holds the engine package.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from engine.kinematics.numerical import NumericalIKSolver
from engine.robots.catalog import load_robot, robot_ids
from engine.robots.pinocchio_model import build_pinocchio_model

N = 1000


def _best_of(fn, repeats: int = 7) -> float:
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main() -> None:
    for robot_id in robot_ids():
        m = load_robot(robot_id)
        q = np.random.default_rng(0).uniform(m.lower, m.upper, size=(N, m.n_joints))
        T = m.chain.forward(q)
        per_branch = [
            _best_of(lambda b=b, m=m, T=T: m.ik.solve(T, b)) for b in range(len(m.ik.branches))
        ]
        print(
            f"{robot_id:16s} {type(m.ik).__name__:10s} {1e6 * np.mean(per_branch) / N:6.2f} us/pose/branch"
        )
    m = load_robot("ur5e")
    ik = NumericalIKSolver(build_pinocchio_model(m.chain, m.lower, m.upper, m.velocity))
    q0 = np.array([0.2, -1.0, 1.2, -1.5, -1.4, 0.3])
    path = m.chain.forward(q0 + np.linspace(0.0, 0.5, 200)[:, None])
    t = _best_of(lambda: ik.solve(path, 0, seed=q0), repeats=3)
    print(
        f"{'ur5e':16s} {'numerical':10s} {1e6 * t / path.shape[0]:6.1f} us/pose (warm-started path of 200)"
    )


if __name__ == "__main__":
    main()
