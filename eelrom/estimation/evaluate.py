"""Open- and closed-loop estimation laws and the relative error ``e_y``."""

from __future__ import annotations

import numpy as np

from ..rom.base import LinearROM


def open_loop(rom: LinearROM, inputs: np.ndarray) -> np.ndarray:
    """Predicted outputs (p, K) from the inputs alone, ``x_0 = 0``."""
    return rom.simulate(inputs)


def closed_loop(rom: LinearROM, inputs: np.ndarray, outputs: np.ndarray, gain: np.ndarray,
                x0: np.ndarray | None = None, return_states: bool = False):
    """Predictor-form observer driven by the measured outputs.

    ``x_{k+1} = A x_k + B u_k + L (y_k - C x_k - D u_k)``, ``y^_k = C x_k + D u_k``.

    Parameters
    ----------
    inputs : (m, K)
    outputs : (p, K) measured
    gain : (r, p)

    Returns
    -------
    estimate : (p, K)
    states : (r, K), only when ``return_states``
    """
    a, b, c, d = rom.A, rom.B, rom.C, rom.D
    k = inputs.shape[1]
    x = np.zeros((rom.r, k))
    if x0 is not None:
        x[:, 0] = x0
    y_hat = np.empty((rom.p, k))
    a_lc = a - gain @ c
    b_ld = b - gain @ d
    for i in range(k):
        y_hat[:, i] = c @ x[:, i] + d @ inputs[:, i]
        if i + 1 < k:
            x[:, i + 1] = a_lc @ x[:, i] + b_ld @ inputs[:, i] + gain @ outputs[:, i]
    return (y_hat, x) if return_states else y_hat


def relative_error(truth: np.ndarray, estimate: np.ndarray) -> float:
    """``||Y - Y~||_F / ||Y||_F`` (1 for the zero predictor)."""
    return float(np.linalg.norm(truth - estimate) / np.linalg.norm(truth))


def pointwise_error(truth: np.ndarray, estimate: np.ndarray) -> np.ndarray:
    """Relative error per control point (P,), over its x and z rows together."""
    t = truth.reshape(-1, 2, truth.shape[-1])
    e = estimate.reshape(-1, 2, estimate.shape[-1])
    return np.linalg.norm(t - e, axis=(1, 2)) / np.maximum(np.linalg.norm(t, axis=(1, 2)), 1e-300)
