"""Small linear-algebra helpers shared by the ROM fits: singular values from a Gram matrix and
the numerical rank of a descending singular-value list."""

from __future__ import annotations

import numpy as np


def numerical_rank(s: np.ndarray, rtol: float) -> int:
    """How many of the descending singular values ``s`` exceed ``rtol`` times the largest.

    Returns
    -------
    0 for an empty list or an all-zero one

    Examples
    --------
    >>> numerical_rank(np.array([2.0, 1e-3, 1e-12]), 1e-9)
    2
    """
    s = np.asarray(s)
    if not s.size or not s[0] > 0:
        return 0
    return int((s > rtol * s[0]).sum())


def gram_eig(g: np.ndarray, symmetrize: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Singular values and right singular vectors of ``W`` from its Gram matrix ``g = W^T W``.

    Parameters
    ----------
    g : (c, c) symmetric positive semidefinite
    symmetrize : use ``(g + g^T) / 2`` (a Gram matrix accumulated over trials, whose halves
        differ by round-off)

    Returns
    -------
    s : (c,) descending, ``sqrt`` of the eigenvalues clipped at 0 (accurate to about
        ``sqrt(machine eps)`` of the largest)
    v : (c, c) the eigenvectors in the same order

    Examples
    --------
    >>> s, v = gram_eig(np.diag([4.0, 9.0]))
    >>> s.tolist()
    [3.0, 2.0]
    """
    w, v = np.linalg.eigh(0.5 * (g + g.T) if symmetrize else g)
    order = np.argsort(w)[::-1]
    return np.sqrt(np.clip(w[order], 0, None)), v[:, order]
