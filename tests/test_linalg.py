"""rt_controller/linalg.py: the tick's small solves through LAPACK's dgesv agree with np.linalg.solve
(the same LU), raise on a singular matrix as it does, and pass non-finite input through."""

from __future__ import annotations

import numpy as np
import pytest

from rt_controller.linalg import solve

pytestmark = pytest.mark.unit


@pytest.mark.parametrize("n", [3, 4, 7, 9])
def test_solve_agrees_with_numpy(n):
    rng = np.random.default_rng(n)
    for _ in range(50):
        a = rng.standard_normal((n, n)) + n * np.eye(n) * rng.uniform(0, 1)
        b, B = rng.standard_normal(n), rng.standard_normal((n, 2))
        assert np.allclose(solve(a, b), np.linalg.solve(a, b), rtol=1e-12, atol=1e-12)
        assert np.allclose(solve(a, B), np.linalg.solve(a, B), rtol=1e-12, atol=1e-12)
        assert np.allclose(a @ solve(a, b), b, atol=1e-9 * max(1.0, float(np.abs(b).max())))
    J = rng.standard_normal((3, 5))  # a column selection, not contiguous (the Jib/Extension step)
    assert np.allclose(solve(J[:, [0, 2, 3]], b[:3]), np.linalg.solve(J[:, [0, 2, 3]], b[:3]))


def test_singular_and_non_finite():
    with pytest.raises(np.linalg.LinAlgError, match="singular"):
        solve(np.array([[1.0, 2.0], [2.0, 4.0]]), np.ones(2))
    with pytest.raises(np.linalg.LinAlgError):
        solve(np.zeros((7, 7)), np.ones(7))
    assert not np.isfinite(solve(np.eye(3) * np.nan, np.ones(3))).any()
    assert not np.isfinite(solve(np.eye(3), np.array([1.0, np.inf, 0.0]))).all()
