"""What the MPC's compiled loops share: their floating-point freedom and one product.

The loops may reassociate their sums (SIMD) and fuse multiply-adds; they do not assume
finite values, so an unstable ROM's overflow still shows as inf or NaN.
"""

from __future__ import annotations

import numpy as np
from numba import njit

LOOP_MATH = {"reassoc", "contract"}


@njit(cache=True, fastmath=LOOP_MATH)
def add_rows(out: np.ndarray, m: np.ndarray, x: np.ndarray) -> None:
    """``out += m' x`` in place, for ``m`` (k, n), ``x`` (k,), ``out`` (n,): a sum of m's
    contiguous rows, which the compiler vectorizes (a dot product per entry would not)."""
    for j in range(m.shape[0]):
        xj = x[j]
        for i in range(m.shape[1]):
            out[i] += m[j, i] * xj
