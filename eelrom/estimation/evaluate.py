"""Open- and closed-loop estimation laws and the relative error ``e_y``."""

from __future__ import annotations

import numpy as np

from ..rom.base import LinearROM


def open_loop(rom: LinearROM, inputs: np.ndarray) -> np.ndarray:
    """Predicted outputs (p, K) from the inputs alone, ``x_0 = 0``.

    Returns
    -------
    (p, K) array

    Examples
    --------
    >>> from eelrom.rom import LinearROM
    >>> rom = LinearROM(A=np.diag([0.9, 0.8]), B=[[1.0], [1.0]], C=[[1.0, 1.0]], D=[[0.0]], dt=0.01)
    >>> open_loop(rom, np.ones((1, 4)))
    array([[0.  , 2.  , 3.7 , 5.15]])
    """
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

    Examples
    --------
    >>> from eelrom.rom import LinearROM
    >>> rom = LinearROM(A=np.diag([0.9, 0.8]), B=[[1.0], [1.0]], C=[[1.0, 1.0]], D=[[0.0]], dt=0.01)
    >>> u = np.ones((1, 20))
    >>> y = rom.simulate(u, x0=[1.0, -2.0])  # measured from a state the open loop does not know
    >>> from eelrom.estimation import luenberger_gain
    >>> estimate = closed_loop(rom, u, y, luenberger_gain(rom, [0.1, 0.2]))
    >>> bool(abs(estimate[0, -1] - y[0, -1]) < 1e-6)
    True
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
    """``||Y - Y~||_F / ||Y||_F`` (1 for the zero predictor).

    Returns
    -------
    float

    Examples
    --------
    >>> relative_error(np.array([[3.0, 4.0]]), np.array([[3.0, 3.0]]))
    0.2
    """
    return float(np.linalg.norm(truth - estimate) / np.linalg.norm(truth))


def pointwise_error(truth: np.ndarray, estimate: np.ndarray) -> np.ndarray:
    """Relative error per control point (P,), over its x and z rows together.

    Returns
    -------
    (P,) ndarray
    """
    t = truth.reshape(-1, 2, truth.shape[-1])
    e = estimate.reshape(-1, 2, estimate.shape[-1])
    return np.linalg.norm(t - e, axis=(1, 2)) / np.maximum(np.linalg.norm(t, axis=(1, 2)), 1e-300)
