"""Time derivatives of sampled trajectories by finite differences.

Interior points use the 8th-order central stencil (9 points); the first and
last four points use one-sided stencils of ``accuracy + order`` points (9 for
the first derivative, 10 for the second), so the whole trajectory keeps the
interior's order of accuracy.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from ..errors import InvalidArgument


@lru_cache(maxsize=None)
def fd_weights(offsets: tuple[int, ...], order: int) -> np.ndarray:
    """Weights ``w`` with ``f^(order)(0) ~ sum_j w_j f(offsets_j)`` for unit spacing (Fornberg by Vandermonde).

    Returns
    -------
    (len(offsets),) ndarray
    """
    s = np.asarray(offsets, float)
    n = len(s)
    vander = np.vander(s, n, increasing=True).T  # row i: s^i
    rhs = np.zeros(n)
    rhs[order] = math.factorial(order)
    return np.linalg.solve(vander, rhs)


def derivative(q: np.ndarray, dt: float, order: int = 1, accuracy: int = 8) -> np.ndarray:
    """Derivative along the last axis of ``q`` (..., K) sampled every ``dt``.

    Central stencil of ``accuracy + 1`` points (``accuracy`` even) in the
    interior; at the ends, one-sided stencils of ``accuracy + order`` points so
    that the ends keep the interior's order of accuracy.

    Returns
    -------
    ndarray
        The same shape as ``q``.
    """
    q = np.asarray(q, float)
    k = q.shape[-1]
    half = accuracy // 2
    n_side = accuracy + order
    if k < n_side:
        raise InvalidArgument(f"need at least {n_side} samples for an order-{accuracy} derivative, got {k}")
    out = np.empty_like(q)
    wc = fd_weights(tuple(range(-half, half + 1)), order)
    interior = sum(w * q[..., half + j: k - half + j] for j, w in zip(range(-half, half + 1), wc))
    out[..., half: k - half] = interior
    for i in range(half):
        offs = tuple(range(-i, n_side - i))
        out[..., i] = np.tensordot(q[..., :n_side], fd_weights(offs, order), axes=([-1], [0]))
        offs_r = tuple(range(-(n_side - 1 - i), i + 1))
        out[..., k - 1 - i] = np.tensordot(q[..., k - n_side:], fd_weights(offs_r, order), axes=([-1], [0]))
    return out / dt**order
