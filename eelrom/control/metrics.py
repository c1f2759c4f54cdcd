"""Tracking metrics of the paper on one tracked coordinate of the output points (the eel's z).

``e_r = ||Y* - Y||_F / ||Y*||_F`` (1 for a do-nothing policy), ``e_{r,j}`` the same
per output point, ``e_{RMS,j} = ||Y*_j - Y_j|| / sqrt(K - 1)``. Inputs are centered
outputs (a P, K) with ``a`` coordinates per point (the eel: ``[x_0, z_0, x_1, ...]``);
``coordinate`` is the tracked one's position within a point (the eel's z: 1 of 2),
``window`` selects time columns (e.g. the last 5 s) and ``points`` the scored points.
"""

from __future__ import annotations

import numpy as np


def _z(y: np.ndarray, points, window, layout: tuple[int, int]) -> np.ndarray:
    coordinate, n_coordinates = layout
    z = np.asarray(y)[coordinate::n_coordinates]
    if points is not None:
        z = z[np.asarray(points)]
    return z[:, window] if window is not None else z


#: (position of the tracked coordinate within a point, coordinates per point): the eel's z of (x, z)
EEL_LAYOUT = (1, 2)


def tracking_error(reference: np.ndarray, outputs: np.ndarray, points=None, window=None,
                   layout: tuple[int, int] = EEL_LAYOUT) -> float:
    """Full-body relative tracking error e_r on the tracked coordinate.

    Returns
    -------
    float
    """
    r, y = _z(reference, points, window, layout), _z(outputs, points, window, layout)
    return float(np.linalg.norm(r - y) / np.linalg.norm(r))


def pointwise_tracking_error(reference: np.ndarray, outputs: np.ndarray, window=None,
                             layout: tuple[int, int] = EEL_LAYOUT) -> np.ndarray:
    """e_{r,j} (P,) on the tracked coordinate; NaN at a point the reference holds still (a
    physical-robot reference's clamped head), whose relative error is undefined.

    Returns
    -------
    (P,) ndarray
    """
    r, y = _z(reference, None, window, layout), _z(outputs, None, window, layout)
    scale = np.linalg.norm(r, axis=1)
    moving = scale > 1e-12 * scale.max(initial=0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(moving, np.linalg.norm(r - y, axis=1) / scale, np.nan)


def pointwise_rms_error(reference: np.ndarray, outputs: np.ndarray, window=None,
                        layout: tuple[int, int] = EEL_LAYOUT) -> np.ndarray:
    """e_{RMS,j} (P,) on the tracked coordinate, in the units of the outputs (mm).

    Returns
    -------
    (P,) ndarray
    """
    r, y = _z(reference, None, window, layout), _z(outputs, None, window, layout)
    return np.linalg.norm(r - y, axis=1) / np.sqrt(max(r.shape[1] - 1, 1))


def last_seconds(n_steps: int, dt: float, seconds: float = 5.0) -> slice:
    """Column window of the last ``seconds`` of a run of ``n_steps`` samples.

    Returns
    -------
    slice
    """
    return slice(max(0, n_steps - int(round(seconds / dt))), n_steps)


def bound_share(inputs: np.ndarray, u_max: float) -> float:
    """Share of the applied inputs (m, K) at ``±u_max``.

    Returns
    -------
    float in [0, 1] (NaN for no inputs); near 1 the controller is saturated throughout (a
    chattering or overdriven loop), whatever its e_r
    """
    u = np.abs(np.asarray(inputs, float))
    return float(np.mean(u >= u_max * (1 - 1e-9))) if u.size else float("nan")
