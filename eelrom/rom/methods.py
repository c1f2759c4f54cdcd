"""The ROM methods, registered in one place: how each is fitted from its named options, whether
it needs the shared POD basis, which requests it refuses before any work starts, and its colour.

Adding a method is a module in this package with its ``fit_*`` function, a sweep section in
``config.TrainConfig`` named like the method, and an entry in :data:`METHODS`. The entries take
plain values and an options object with the sweep's attributes; nothing in this module reads a plan.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from ..errors import InvalidArgument


@dataclass(frozen=True)
class Method:
    """A ROM method of the training sweep.

    Attributes
    ----------
    name : the config section and the artifacts' ``method``
    color : its colour in every figure
    fit : ``fit(states, inputs, outputs, dt, r, basis, options)`` -> LinearROM; ``states`` a list
        of callables that load each trial's centered states, ``options`` the sweep's settings
    uses_basis : ``uses_basis(sweep)``: whether the fit projects on the training set's POD basis
    refuse : ``refuse(r, trials, steps, sweep, n_inputs)``: raises for a request that cannot be met
        (``steps`` samples per trial, ``n_inputs`` independent input channels)
    needs_states : whether the fit needs the trials' states; the others train on output-only data
        (DMDc then takes the outputs as its snapshots)
    """

    name: str
    color: str
    fit: Callable
    uses_basis: Callable
    refuse: Callable
    needs_states: bool


def _fit_lopinf(states, us, ys, dt, r, basis, o):
    from .lopinf import fit_lopinf

    return fit_lopinf(states, us, ys, dt=dt, r=r, basis=basis, eps=o["eps"], tol=o["tol"],
                      max_iterations=o["max_iterations"])


def _fit_dmdc(states, us, ys, dt, r, basis, o):
    from .dmdc import fit_dmdc

    return fit_dmdc(states, us, ys, r=r, q=o["q"], dt=dt, basis=basis, snapshots=o["snapshots"])


def _fit_era(states, us, ys, dt, r, basis, o):
    from .era import fit_era

    return fit_era(us, ys, r=r, dt=dt, hankel_size=o["hankel_size"], order=o["order"], markov=o["markov"],
                   ridge=o["ridge"])


def _refuse_lopinf(r, trials, steps, sweep, n_inputs):
    from .lopinf import check_dimension

    check_dimension(r)
    if r // 2 > len(trials) * steps:
        raise InvalidArgument(f"lopinf r = {r} needs {r // 2} POD vectors but {len(trials)} trial(s) of {steps} "
                          f"samples have at most {len(trials) * steps}")


def _refuse_dmdc(r, trials, steps, sweep, n_inputs):
    if r > len(trials) * (steps - 1):
        raise InvalidArgument(f"dmdc r = {r} exceeds the {len(trials) * (steps - 1)} snapshot pairs of trials {trials}")


def _refuse_era(r, trials, steps, sweep, n_inputs):
    th = sweep.hankel_size or steps // 2 - 1
    if 2 * th + 1 > steps:
        raise InvalidArgument(f"era hankel_size = {th} needs {2 * th + 1} samples per trial, trials have {steps}")
    if r > th * n_inputs:
        raise InvalidArgument(f"era r = {r} exceeds what a Hankel size of {th} with {n_inputs} independent inputs "
                          "can realize")
    if sweep.markov == "direct" and len(trials) > 1:
        raise InvalidArgument(f"era markov = 'direct' uses one trial; trial set {trials} has {len(trials)}")


METHODS: dict[str, Method] = {m.name: m for m in (
    Method("lopinf", "tab:green", _fit_lopinf, lambda sweep: True, _refuse_lopinf, needs_states=True),
    Method("dmdc", "tab:blue", _fit_dmdc, lambda sweep: bool(sweep.projection_rank), _refuse_dmdc, needs_states=False),
    Method("era", "tab:red", _fit_era, lambda sweep: False, _refuse_era, needs_states=False),
)}
