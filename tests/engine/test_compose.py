"""The compiled compositions of rigid transforms equal numpy's broadcast products."""

from __future__ import annotations

import numpy as np
import pytest

from engine.transforms import compose_all, compose_along, compose_rows, placement_matrix


def _poses(rng: np.random.Generator, *shape: int) -> np.ndarray:
    n = int(np.prod(shape))
    return placement_matrix(rng.normal(size=(n, 6))).reshape(*shape, 4, 4)


def test_compose_all_rows_and_along_match_numpy() -> None:
    rng = np.random.default_rng(3)
    A, C = _poses(rng, 5), _poses(rng, 7)
    np.testing.assert_allclose(compose_all(A, C), A[:, None] @ C[None], atol=1e-14)
    stack = _poses(rng, 5, 7, 3)
    np.testing.assert_allclose(compose_rows(A, stack), A[:, None, None] @ stack, atol=1e-14)
    assert compose_rows(A, stack).shape == (5, 7, 3, 4, 4)
    per_sample = _poses(rng, 5, 7)
    np.testing.assert_allclose(compose_along(per_sample, C), per_sample @ C, atol=1e-14)


def test_compose_along_refuses_unpaired_shapes() -> None:
    rng = np.random.default_rng(4)
    with pytest.raises(ValueError, match=r"do not pair along S"):
        compose_along(_poses(rng, 2, 3), _poses(rng, 4))
