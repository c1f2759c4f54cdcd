"""Tracking metrics of the paper on the z coordinates of the control points.

``e_r = ||Y* - Y||_F / ||Y*||_F`` (1 for a do-nothing policy), ``e_{r,j}`` the same
per control point, ``e_{RMS,j} = ||Y*_j - Y_j|| / sqrt(K - 1)``. Inputs are centered
outputs (2P, K) in the ``[x_0, z_0, ...]`` layout; ``window`` selects time columns
(e.g. the last 5 s) and ``points`` the scored control points.
"""

from __future__ import annotations

import numpy as np


def _z(y: np.ndarray, points, window) -> np.ndarray:
    z = np.asarray(y)[1::2]
    if points is not None:
        z = z[np.asarray(points)]
    return z[:, window] if window is not None else z


def tracking_error(reference: np.ndarray, outputs: np.ndarray, points=None, window=None) -> float:
    """Full-body relative tracking error e_r on z."""
    r, y = _z(reference, points, window), _z(outputs, points, window)
    return float(np.linalg.norm(r - y) / np.linalg.norm(r))


def pointwise_tracking_error(reference: np.ndarray, outputs: np.ndarray, window=None) -> np.ndarray:
    """e_{r,j} (P,) on z; NaN at a point the reference holds still (a physical-robot reference's
    clamped head), whose relative error is undefined."""
    r, y = _z(reference, None, window), _z(outputs, None, window)
    scale = np.linalg.norm(r, axis=1)
    moving = scale > 1e-12 * scale.max(initial=0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(moving, np.linalg.norm(r - y, axis=1) / scale, np.nan)


def pointwise_rms_error(reference: np.ndarray, outputs: np.ndarray, window=None) -> np.ndarray:
    """e_{RMS,j} (P,) on z, in the units of the outputs (mm)."""
    r, y = _z(reference, None, window), _z(outputs, None, window)
    return np.linalg.norm(r - y, axis=1) / np.sqrt(max(r.shape[1] - 1, 1))


def last_seconds(n_steps: int, dt: float, seconds: float = 5.0) -> slice:
    """Column window of the last ``seconds`` of a run of ``n_steps`` samples."""
    return slice(max(0, n_steps - int(round(seconds / dt))), n_steps)
