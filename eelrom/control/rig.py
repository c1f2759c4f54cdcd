"""The robot as built: a plant's inputs and measurements as a test rig delivers them.

A :class:`Rig` wraps any plant of the closed loop (``output()``, ``step(u)``) between the
controller and the robot, and changes only what passes through it:

- input side, in this order: the commanded input ``u_k`` reaches the pressure regulator
  ``input_delay`` steps late (zero before the first command arrives); the regulator's set point
  is ``s_k = g * u_{k - input_delay}`` (``input_gain`` g, per input: a regulator's calibration);
  the pressure follows the set point with a first-order lag of time constant ``tau``
  (``regulator_lag``, s), exactly discretized for a set point held over the step,
  ``p_{k+1} = a p_k + (1 - a) s_k`` with ``a = exp(-dt / tau)``. The robot's step k -> k+1 is
  driven by ``p_{k+1}``, the pressure at the end of the step, where backward Euler evaluates its
  load; with ``tau = 0`` it is ``s_k``, so the nominal rig passes ``u_k`` unchanged.
- measurement side: the rig samples the robot's outputs every ``measurement_period`` steps
  and holds the sample in between (a slower motion capture); each sample carries Gaussian
  noise of standard deviation ``noise_std`` on every output (seeded, so a run repeats); the
  controller receives it ``measurement_delay`` steps late (the first sample before that).

:meth:`Rig.output` is the robot's true output, which the loop scores; :meth:`Rig.measure` is
what the controller is given.
"""

from __future__ import annotations

import math
import collections
from dataclasses import dataclass

import numpy as np

from ..errors import InvalidArgument


@dataclass(frozen=True)
class RigModel:
    """How the rig's input and measurement chain differs from the ideal one (all defaults: ideal).

    Attributes
    ----------
    input_gain : applied set point per commanded pressure, a scalar or one factor per input (m,)
    regulator_lag : time constant of the pressure regulator's first-order lag (s); 0: none
    input_delay : steps between a command and its arrival at the regulator
    measurement_delay : steps between a sample and its arrival at the controller
    noise_std : standard deviation of the noise on every sampled output (output units, mm)
    noise_seed : seed of the noise
    measurement_period : steps between samples (1: every step; 8: 12.5 Hz at dt = 10 ms)
    """

    input_gain: float | tuple = 1.0
    regulator_lag: float = 0.0
    input_delay: int = 0
    measurement_delay: int = 0
    noise_std: float = 0.0
    noise_seed: int = 0
    measurement_period: int = 1

    def __post_init__(self):
        if self.regulator_lag < 0 or self.noise_std < 0:
            raise InvalidArgument("regulator_lag and noise_std must be non-negative")
        if self.input_delay < 0 or self.measurement_delay < 0 or self.measurement_period < 1:
            raise InvalidArgument("delays must be non-negative and measurement_period at least 1")

    @property
    def ideal(self) -> bool:
        """True when the rig passes inputs and outputs unchanged."""
        return self == RigModel(noise_seed=self.noise_seed)

    def lag_factor(self, dt: float) -> float:
        """``a = exp(-dt / tau)`` of the regulator (0 without a lag).

        Returns
        -------
        float

        Examples
        --------
        >>> round(RigModel(regulator_lag=0.05).lag_factor(0.01), 6)
        0.818731
        """
        return math.exp(-dt / self.regulator_lag) if self.regulator_lag > 0 else 0.0


class Rig:
    """A plant seen through a rig (module docstring): ``step(u)`` and ``output()`` as the plant has,
    plus :meth:`measure`.

    Parameters
    ----------
    plant : the robot, with ``output() -> (p,)`` and ``step(u (m,))``
    model : RigModel
    dt : the step (s)
    n_inputs : m

    Examples
    --------
    >>> from eelrom.control.loop import LinearPlant
    >>> from eelrom.rom import LinearROM
    >>> rig = Rig(LinearPlant(LinearROM([[0.0]], [[1.0]], [[1.0]], [[0.0]], 0.01)), RigModel(input_delay=2), 0.01, 1)
    >>> [float(rig.step(np.array([1.0])) or rig.output()[0]) for _ in range(4)]
    [0.0, 0.0, 1.0, 1.0]
    """

    def __init__(self, plant, model: RigModel, dt: float, n_inputs: int):
        self.plant, self.model, self.dt = plant, model, float(dt)
        gain = np.broadcast_to(np.asarray(model.input_gain, float), (n_inputs,)) if np.ndim(model.input_gain) == 0 \
            else np.asarray(model.input_gain, float)
        if gain.shape != (n_inputs,):
            raise InvalidArgument(f"the rig's input_gain has {gain.size} factors but the robot has {n_inputs} inputs")
        self.gain = gain.copy()
        self._a = model.lag_factor(self.dt)
        self._rng = np.random.default_rng(model.noise_seed)
        self._commands = collections.deque([np.zeros(n_inputs)] * model.input_delay)
        self._pressure = np.zeros(n_inputs)
        self._k = 0
        first = self._sample()
        self._samples = collections.deque([first] * (model.measurement_delay + 1), maxlen=model.measurement_delay + 1)

    @property
    def pressure(self) -> np.ndarray:
        """The pressure (m,) that drove the robot's last step."""
        return self._pressure.copy()

    def _sample(self) -> np.ndarray:
        y = np.asarray(self.plant.output(), float)
        if self.model.noise_std:
            y = y + self.model.noise_std * self._rng.standard_normal(y.shape)
        return y

    def output(self) -> np.ndarray:
        """The robot's true output (p,) now.

        Returns
        -------
        (p,) ndarray
        """
        return self.plant.output()

    def measure(self) -> np.ndarray:
        """The output (p,) the controller receives now: held, noisy, delayed.

        Returns
        -------
        (p,) array
        """
        return self._samples[0].copy()

    def step(self, u: np.ndarray) -> None:
        """Command ``u`` (m,) for one step; the robot steps under the regulator's pressure."""
        self._commands.append(np.asarray(u, float))
        arrived = self._commands.popleft()
        self._pressure = self._a * self._pressure + (1.0 - self._a) * (self.gain * arrived)
        self.plant.step(self._pressure)
        self._k += 1
        held = self._samples[-1]
        self._samples.append(self._sample() if self._k % self.model.measurement_period == 0 else held)
