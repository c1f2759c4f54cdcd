"""Do no harm: a controller that tracks worse than zero input backs off while it runs.

A controller's own predictions cannot see a ROM's structural errors (dynamics it does not
have), and on the robot as built such a controller can drive the outputs further from the
reference than doing nothing would. :class:`HarmGuard` watches what the controller measures:
over a sliding window of ``window`` steps it compares the weighted tracking error
``sum |y_k - y*_k|^2_W`` with the weighted reference ``sum |y*_k|^2_W``, what zero input would
leave. When the first exceeds the second the controller backs off: its input and rate
weights become ``factor`` times larger (tenfold each time, up to ``max_factor``) and its
disturbance estimate restarts; harm at ``max_factor``, or severe harm at any factor (an
error energy ``severe`` times the reference's: twice as far as doing nothing at 4), stops
it, and the robot gets the safe input (zero pressure) from then on. After a back-off the guard lets ``window`` steps pass
(the robot returning from where the harm took it) and then judges the next ``window``, so
each step of ``factor`` is judged on its own.
"""

from __future__ import annotations

import collections

import numpy as np


class HarmGuard:
    """The sliding comparison of the module docstring.

    Parameters
    ----------
    weights : (p,) output weights W
    window : steps compared; 0 switches the guard off
    max_factor : the largest factor on the input and rate weights
    severe : the ratio of error to reference energy that stops the controller at once
    floor : the least reference energy a step counts with, so that the still start of a reference
        (y* near 0, where any error looks large beside it) is no harm
    start_factor : the factor at the start; a window whose error energy is at most ``relax`` times
        the reference's divides it by 10, down to 1 or to the lowest factor at which harm was seen
        times 10
    relax : see ``start_factor`` (0.25: a windowed e_r of 0.5)

    Examples
    --------
    >>> g = HarmGuard(np.ones(1), window=3)
    >>> [g.observe(np.array([2.0]), np.array([1.0])) for _ in range(4)]  # |y - y*| = |y*|: no harm yet
    [False, False, False, False]
    >>> [g.observe(np.array([2.5]), np.array([1.0])) for _ in range(3)]  # 1.5 times as far as doing nothing
    [True, False, False]
    >>> [g.observe(np.array([2.5]), np.array([1.0])) for _ in range(4)]  # 3 steps of grace, then 3 judged
    [False, False, False, True]
    >>> g.factor, g.events
    (100.0, 2)
    >>> g = HarmGuard(np.ones(1), window=2, start_factor=10.0)
    >>> [g.observe(np.array([1.1]), np.array([1.0])) for _ in range(3)], g.factor  # tracks: earns factor 1
    ([False, True, False], 1.0)
    """

    def __init__(self, weights: np.ndarray, window: int, max_factor: float = 1e4, severe: float = 4.0,
                 floor: float = 0.0, start_factor: float = 1.0, relax: float = 0.25):
        self.weights, self.window, self.max_factor = np.asarray(weights, float), int(window), float(max_factor)
        self.severe, self.floor, self.start_factor, self.relax = float(severe), float(floor), float(start_factor), relax
        self.reset()

    def reset(self) -> None:
        """The start factor, an empty window."""
        self.factor, self.events, self.stopped, self._grace = self.start_factor, 0, False, 0
        self.harmed = False  # whether the last change of factor was harm (the disturbance estimate restarts)
        self._lowest = 1.0
        n = max(self.window, 1)
        self._err, self._ref = collections.deque(maxlen=n), collections.deque(maxlen=n)

    def observe(self, y: np.ndarray, reference: np.ndarray) -> bool:
        """Take step k's centered measurement ``y`` (p,) and reference ``y*_k`` (p,).

        Returns
        -------
        bool
            True when the factor changed now (raised after harm, or ``stopped``; or lowered after
            good tracking); ``harmed`` says which.
        """
        if self.window <= 0 or self.stopped:
            return False
        if self._grace:
            self._grace -= 1
            return False
        self._err.append(float(self.weights @ (y - reference) ** 2))
        self._ref.append(max(float(self.weights @ reference ** 2), self.floor))
        if len(self._err) < self.window:
            return False
        err, ref = sum(self._err), sum(self._ref)
        if err <= ref:
            if self.factor <= self._lowest or err > self.relax * ref:
                return False
            self.factor, self.harmed = max(self.factor / 10.0, self._lowest), False
        else:
            if self.factor >= self.max_factor or err > self.severe * ref:
                self.stopped = True
            self.factor = min(10.0 * self.factor, self.max_factor)
            self._lowest, self.harmed = self.factor, True
            self.events += 1
            self._grace = self.window
        self._err.clear()
        self._ref.clear()
        return True
