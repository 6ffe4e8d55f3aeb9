"""Small dense linear solves for the tick (M q̈ = F − a with n = 7 or 9, the optimizers' 3×3 and
4×4 systems): LAPACK's dgesv called directly. np.linalg.solve's Python layer (type dispatch, an
errstate context, wrapping) costs ~8 µs per call on these sizes, about three times the solve itself
(bench/README.md); a tick makes one to five of them."""

from __future__ import annotations

import numpy as np
from scipy.linalg import get_lapack_funcs

(_dgesv,) = get_lapack_funcs(("gesv",), (np.zeros((1, 1)),))  # dgesv: the double-precision one


def solve(a, b) -> np.ndarray:
    """x with ``a`` x = ``b``, ``a`` square (n × n), ``b`` n or n × k, as np.linalg.solve gives it
    (LU with partial pivoting); raises np.linalg.LinAlgError for a singular ``a``. Non-finite
    input gives a non-finite x, no error (the controller's non-finite path counts it). Real-time
    safe (allocates the result and a copy of ``a``)."""
    _, _, x, info = _dgesv(a, b)
    if info != 0:
        raise np.linalg.LinAlgError(
            f"singular matrix (dgesv: U[{info - 1}, {info - 1}] is zero)" if info > 0 else f"dgesv argument {-info}"
        )
    return x
