"""Plain settings of the robot code, with the study's defaults.

The numerical robot code takes these frozen dataclasses; a plan file's pydantic
sections (:mod:`eelrom.config`) validate user input, take their defaults from these
dataclasses and convert with ``.params()``. Lengths in mm, pressures and moduli in kPa,
masses in kg, times in s.

Examples
--------
>>> from eelrom.fem.params import Integrator
>>> Integrator().dt, Integrator(dt=0.005).linear_solver
(0.01, 'pcg')
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["EelGeometry", "MeshSizes", "Material", "Integrator", "ScheduledTrial", "Dataset", "frozen"]


@dataclass(frozen=True)
class EelGeometry:
    """The parametric eel: head tip at x = 0, body toward -x, y dorsal, z lateral (mm).

    ``segments`` and ``couples`` are ``(x_min, x_max)`` of the actuated segments and the
    rigid couples behind them; each segment holds two antagonistic chambers
    (``|z| >= chamber_z_min``, inset ``wall`` from the skin, split by ``chamber_ribs``
    ribs) either side of a strain-limiting layer ``|z| < layer_half_thickness``. The two
    pivot nodes sit at ``x = pivot_x`` on the dorsal and ventral skin.

    Examples
    --------
    >>> EelGeometry().length, len(EelGeometry().segments)
    (1117.0, 3)
    """

    length: float = 1117.0
    height: float = 166.6
    width: float = 100.0
    corner_radius: float = 40.0
    tail_tip_scale: float = 0.4
    tail_taper_start: float = -792.0
    segments: tuple[tuple[float, float], ...] = ((-335.0, -135.0), (-549.0, -349.0), (-763.0, -563.0))
    couples: tuple[tuple[float, float], ...] = ((-364.0, -320.0), (-578.0, -534.0), (-792.0, -748.0))
    chamber_length: float = 150.0
    chamber_z_min: float = 3.0
    wall: float = 4.0
    layer_half_thickness: float = 3.0
    chamber_ribs: int = 3
    rib_thickness: float = 15.0
    pivot_x: float = -142.0


@dataclass(frozen=True)
class MeshSizes:
    """Target element sizes (mm) and the output map of the parametric eel.

    ``size`` away from the chambers, ``size_chamber`` on their walls, growing back over
    ``refine_distance``; ``n_control_points`` dorsal output points from head to tail tip,
    each the mean of its ``nodes_per_point`` nearest nodes.

    Examples
    --------
    >>> MeshSizes(size=90.0).size_chamber
    20.0
    """

    size: float = 40.0
    size_chamber: float = 20.0
    refine_distance: float = 30.0
    n_control_points: int = 20
    nodes_per_point: int = 20
    optimize: bool = True


@dataclass(frozen=True)
class Material:
    """Young's moduli per region (kPa), one Poisson ratio, and the mass: ``total_mass`` (kg)
    lumped uniformly over the nodes, or ``density`` (kg/mm^3) when ``total_mass`` is None.

    Examples
    --------
    >>> Material().young_layer / Material().young_silicone
    12.5
    """

    young_silicone: float = 2.0e3
    young_layer: float = 25.0e3
    young_couple: float = 400.0e3
    poisson: float = 0.35
    total_mass: float | None = 9.685
    density: float | None = None


@dataclass(frozen=True)
class Integrator:
    """Backward Euler and its linear solves (:class:`eelrom.fem.simulator.Simulator`).

    Attributes
    ----------
    dt : step (s)
    rayleigh_mass, rayleigh_stiffness : damping ``C = rayleigh_mass M + rayleigh_stiffness K``
        (1/s and s); 0, 0 as the study's scene, whose only damping is backward Euler's own
    rotation : ``"polar"`` (rotation-invariant, moment-free) or ``"large"`` (SOFA's edge frame)
    tangent : ``"projected"`` (``R K0 R^T`` with the element's rigid motions projected out) or
        ``"corotational"`` (``R K0 R^T`` as SOFA)
    newton_iterations, newton_tol : re-linearizations per step and their stopping residual
    linear_solver : ``"direct"`` (factor every step), ``"pcg"`` (CG preconditioned by a reused
        factor) or ``"sofa_cg"`` (unpreconditioned CG truncated at ``cg_max_iterations``)
    tol : relative residual of each linear solve
    factorization : ``"auto"``, ``"pardiso"`` or ``"superlu"``
    factor_precision : ``"single"`` or ``"double"``: the PARDISO factor that preconditions CG
    guess_history : recent velocities whose Galerkin combination starts CG
    refactor_iterations : pcg refactors when CG needs more iterations than this
    refactor_cost : a factorization's cost in CG iterations (None: the backend's default)
    warp_preconditioner : rotate the stored factor to the current nodal frames
    cg_max_iterations : sofa_cg's iteration cap
    gravity : (3,) acceleration (mm/s^2)

    Examples
    --------
    >>> Integrator(tol=1e-6).tol, Integrator().rayleigh_mass
    (1e-06, 0.0)
    """

    dt: float = 0.01
    rayleigh_mass: float = 0.0
    rayleigh_stiffness: float = 0.0
    rotation: str = "polar"
    tangent: str = "projected"
    newton_iterations: int = 1
    newton_tol: float = 1e-6
    linear_solver: str = "pcg"
    tol: float = 1e-8
    factorization: str = "auto"
    factor_precision: str = "single"
    guess_history: int = 12
    refactor_iterations: int = 25
    refactor_cost: float | None = None
    warp_preconditioner: bool = True
    cg_max_iterations: int = 25
    gravity: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class ScheduledTrial:
    """One trial of a schedule: ``u_j(t) = A_H (offset_j + amplitude_j sin(2 pi frequency t +
    phase_j))`` (amplitudes and offsets in units of A_H, phases in deg), or the inputs read from
    the CSV file ``csv`` (``time, u_0, u_1, ...`` in s and kPa, a header row).

    Examples
    --------
    >>> ScheduledTrial(frequency=0.5, amplitude=(1.0, -1.0)).phase_deg is None
    True
    """

    frequency: float | None = None
    amplitude: tuple[float, ...] | None = None
    phase_deg: tuple[float, ...] | None = None
    offset: tuple[float, ...] | None = None
    csv: str | None = None


@dataclass(frozen=True)
class Dataset:
    """The dataset's inputs: Table I (``frequencies`` x 8 amplitude patterns on three
    antagonistic pairs, segment phases ``phases_deg``, A_L = ``low_ratio`` A_H), or a
    ``schedule``, one trial per entry.

    Examples
    --------
    >>> len(Dataset().frequencies) * 8  # Table I's trials
    40
    """

    schedule: tuple[ScheduledTrial, ...] | None = None
    frequencies: tuple[float, ...] = (0.1, 0.3, 0.5, 1.0, 1.5)
    phases_deg: tuple[float, float, float] = (0.0, -120.0, -240.0)
    low_ratio: float = 0.25


@dataclass(frozen=True)
class CalibrationTarget:
    """What A_H must do at static equilibrium on input ``input`` (its antagonistic partner at minus
    the pressure): ``bend_deg``, the turn of the nodes near ``between[1]`` relative to those near
    ``between[0]`` in the coordinate ``plane`` (two axis indices), or ``displacement``, the move of
    the nodes near ``point`` along axis ``axis`` (file units). Points are in file units; nodes count
    within ``radius`` of a point (None: 2 mesh sizes).

    Examples
    --------
    >>> CalibrationTarget(bend_deg=15.0, between=((0, 0, 0), (1, 0, 0))).plane
    (0, 2)
    """

    input: int = 0
    bend_deg: float | None = None
    between: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    plane: tuple[int, int] = (0, 2)
    displacement: float | None = None
    point: tuple[float, float, float] | None = None
    axis: int = 2
    radius: float | None = None


def frozen(value):
    """``value`` with every list turned into a tuple, recursively (for the dataclasses above).

    Returns
    -------
    The same structure, hashable where its leaves are.

    Examples
    --------
    >>> frozen({"segments": [[-335.0, -135.0]]})
    {'segments': ((-335.0, -135.0),)}
    """
    if isinstance(value, dict):
        return {k: frozen(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return tuple(frozen(v) for v in value)
    return value
