"""The compiled placement matrices of eq. 2 against :func:`engine.transforms.placement_matrix`."""

from __future__ import annotations

import numpy as np

from engine.placement import part_matrices
from engine.transforms import placement_matrix


def test_part_matrices_equal_placement_matrix_bit_for_bit() -> None:
    X = np.random.default_rng(3).uniform(-4.0, 4.0, size=(257, 6))
    X[0, 3:] = 0.0
    X[1, 3:] = (np.pi, -np.pi / 2, np.pi / 2)
    assert np.array_equal(part_matrices(X), placement_matrix(X))


def test_part_matrices_read_the_first_six_of_longer_read_only_rows() -> None:
    X = np.random.default_rng(4).normal(size=(9, 8))
    view = X[::2]  # not contiguous
    view.flags.writeable = False
    assert np.array_equal(part_matrices(view), placement_matrix(X[::2, :6]))
    assert part_matrices(X[0]).shape == (1, 4, 4)
