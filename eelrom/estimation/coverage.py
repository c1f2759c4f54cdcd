"""Which input directions a ROM's training data excite, and how much of a trial lies outside them.

A linear ROM learns the response to the input directions its training inputs
span and nothing about the others: least squares, truncation or regularization
sets those. The study's training trials (40, 17, 36) drive all three segments
with equal amplitudes at phases 0, 120 and 240 degrees, so their three segment
inputs sum to zero at every instant: they span 2 of the 3 independent
directions of the six antagonistic inputs. A trial that drives one segment has
``1/sqrt(3)`` of its input norm along the missing common-mode direction.
"""

from __future__ import annotations

import numpy as np

from ..rom.base import input_span  # the span basis lives with the ROMs (ERA identifies on it)

__all__ = ["OUTSIDE", "input_span", "outside_fraction", "coverage"]

#: a trial counts as outside a ROM's training span when more than this share of its input norm lies outside
OUTSIDE = 0.01


def outside_fraction(inputs: np.ndarray, basis: np.ndarray) -> float:
    """``||(I - Q Q^T) U||_F / ||U||_F``: the share of an input history U (m, K) outside span(Q), Q (m, k).

    0 for an all-zero input.

    Returns
    -------
    float
        In [0, 1].

    Examples
    --------
    >>> q = np.array([[-1.0], [1.0], [0.0]]) / np.sqrt(2)  # the span of one antagonistic pair's inputs
    >>> round(outside_fraction(np.array([[1.0], [0.0], [1.0]]), q), 4)
    0.866
    """
    u = np.asarray(inputs, float)
    norm = np.linalg.norm(u)
    if norm == 0:
        return 0.0
    return float(np.linalg.norm(u - basis @ (basis.T @ u)) / norm)


def coverage(fraction: float) -> str:
    """'inside' or 'outside' the training span, for a share :func:`outside_fraction` of an input.

    Returns
    -------
    str

    Examples
    --------
    >>> coverage(0.5), coverage(0.001)
    ('outside', 'inside')
    """
    return "outside" if fraction > OUTSIDE else "inside"
