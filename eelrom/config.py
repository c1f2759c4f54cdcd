"""Configuration: pydantic models for every stage, YAML plans, ``--set`` overrides, hashing.

A *plan* (``pipelines/*.yaml``) has one section per stage. A section may name a
building block from ``configs/`` with ``base: <stage-dir>/<name>`` (for example
``base: mesh/quick``); the block is loaded first and the section's other keys are
merged on top. Every model forbids unknown keys, so a typo is an error that names
the field.

Units: mm, s, kg, mN, kPa (docs/design.md).
"""

from __future__ import annotations

import copy
import hashlib
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import AfterValidator, BaseModel, BeforeValidator, Field, ValidationError, field_validator, model_validator

from .errors import ConfigError
from .schema import Strict, canonical_json, format_validation_error, load_yaml
from .fem import params
from .fem.params import Dataset, EelGeometry, Integrator, Material, MeshSizes


# --------------------------------------------------------------------------- mesh


class GeometryConfig(Strict):
    """Parametric eel geometry (mm). Head tip at x = 0, body toward -x, y dorsal, z lateral."""

    length: float = Field(EelGeometry.length, gt=0, description="head tip to tail tip along -x")
    height: float = Field(EelGeometry.height, gt=0, description="section extent in y (dorsal-ventral)")
    width: float = Field(EelGeometry.width, gt=0, description="section extent in z (lateral)")
    corner_radius: float = Field(EelGeometry.corner_radius, ge=0, description="rounding of the rectangular section")
    tail_tip_scale: float = Field(EelGeometry.tail_tip_scale, gt=0, le=1, description="tail tip section / body section")
    tail_taper_start: float = Field(EelGeometry.tail_taper_start, description="x where the tail starts to taper")
    segments: list[tuple[float, float]] = Field(EelGeometry.segments,
        description="actuated body segments as (x_min, x_max)",
    )
    couples: list[tuple[float, float]] = Field(EelGeometry.couples,
        description="rigid couples as (x_min, x_max)",
    )
    chamber_length: float = Field(
        EelGeometry.chamber_length, gt=0, description="chamber extent in x, centred in its segment")
    chamber_z_min: float = Field(
        EelGeometry.chamber_z_min, gt=0, description="chambers span |z| >= this (the layer side)")
    wall: float = Field(EelGeometry.wall, gt=0, description="skin thickness: the chamber section is the body section "
                        "inset by this (so a chamber spans |z| up to width/2 - wall, height - 2*wall in y)")
    layer_half_thickness: float = Field(
        EelGeometry.layer_half_thickness, gt=0, description="strain-limiting layer is |z| < this")
    chamber_ribs: int = Field(
        EelGeometry.chamber_ribs, ge=0, description="solid ribs across each chamber, splitting it into "
        "chamber_ribs + 1 slots (PneuNet-like); 0 = one smooth cavity")
    rib_thickness: float = Field(EelGeometry.rib_thickness, gt=0, description="rib extent in x")
    pivot_x: float = Field(EelGeometry.pivot_x, description="x of the head base where the two pivot nodes sit")

    def params(self) -> EelGeometry:
        """The geometry as the robot code takes it.

        Returns
        -------
        EelGeometry
        """
        return self.to(EelGeometry)

    @model_validator(mode="after")
    def _consistent(self) -> "GeometryConfig":
        if not (self.layer_half_thickness <= self.chamber_z_min < self.width / 2 - self.wall):
            raise ValueError("need layer_half_thickness <= chamber_z_min < width/2 - wall")
        if 2 * self.corner_radius > min(self.height, self.width):
            raise ValueError("corner_radius must be at most half the smaller section extent")
        for lo, hi in list(self.segments) + list(self.couples):
            if not (-self.length < lo < hi < 0):
                raise ValueError(f"part ({lo}, {hi}) must lie inside the body (-length, 0)")
        if self.chamber_ribs * self.rib_thickness >= self.chamber_length:
            raise ValueError("chamber_ribs * rib_thickness must be less than chamber_length")
        for lo, hi in self.segments:
            if hi - lo < self.chamber_length:
                raise ValueError(f"segment ({lo}, {hi}) is shorter than chamber_length")
        return self


class MeshConfig(Strict):
    """The robot to mesh: a robot file, or the parametric eel with its mesh sizes (mm) and output map."""

    name: str = Field("custom", description="preset name, for display only")
    robot: str | None = Field(None, description="robot file (docs/robot-file.md), relative to the plan; "
                              "when given, the robot file alone describes the robot and its mesh")
    geometry: GeometryConfig = GeometryConfig()
    size: float = Field(MeshSizes.size, gt=0, description="target element size away from the chambers")
    size_chamber: float = Field(MeshSizes.size_chamber, gt=0, description="target element size on the chamber walls")
    refine_distance: float = Field(MeshSizes.refine_distance, ge=0, description="distance over which size grows back")
    n_control_points: int = Field(MeshSizes.n_control_points, ge=2)
    nodes_per_point: int = Field(
        MeshSizes.nodes_per_point, ge=1, description="nearest nodes averaged per control point")
    optimize: bool = Field(MeshSizes.optimize, description="run gmsh's tetrahedral optimizer")

    def params(self) -> MeshSizes:
        """The mesh sizes and output map as the robot code takes them.

        Returns
        -------
        MeshSizes
        """
        return self.to(MeshSizes)


# --------------------------------------------------------------------------- simulate


class MaterialConfig(Strict):
    """Linear elastic material per region (kPa) and mass (kg)."""

    young_silicone: float = Field(Material.young_silicone, gt=0)
    young_layer: float = Field(Material.young_layer, gt=0)
    young_couple: float = Field(Material.young_couple, gt=0)
    poisson: float = Field(Material.poisson, gt=-1.0, lt=0.5)
    total_mass: float | None = Field(Material.total_mass, gt=0, description="lumped uniformly over the nodes")
    density: float | None = Field(Material.density, gt=0, description="kg/mm^3; used when total_mass is null")

    def params(self) -> Material:
        """The material as the robot code takes it.

        Returns
        -------
        Material
        """
        return self.to(Material)

    @model_validator(mode="after")
    def _mass(self) -> "MaterialConfig":
        if (self.total_mass is None) == (self.density is None):
            raise ValueError("give exactly one of total_mass and density")
        return self


class IntegratorConfig(Strict):
    """Backward Euler with one linearized solve per step (SOFA's EulerImplicitSolver)."""

    dt: float = Field(Integrator.dt, gt=0, le=0.1)
    rayleigh_mass: float = Field(
        Integrator.rayleigh_mass, ge=0, description="Rayleigh damping alpha (1/s) of C = alpha M + beta K; "
        "0 as the study's scene, whose only damping is backward Euler's own")
    rayleigh_stiffness: float = Field(
        Integrator.rayleigh_stiffness, ge=0, description="Rayleigh damping beta (s); 0 as the study's scene")
    rotation: Literal["large", "polar"] = Field(
        Integrator.rotation, description="polar: rotation-invariant, moment-free (default); large: SOFA's edge frame")
    tangent: Literal["projected", "corotational"] = Field(
        Integrator.tangent, description="projected: R K0 R^T with the element's rigid motions projected out, so the "
        "step and the stiffness damping conserve angular momentum about the pivot line (default); "
        "corotational: R K0 R^T as SOFA, whose damping forces spin the body about the pivots")
    newton_iterations: int = Field(
        Integrator.newton_iterations, ge=1, le=50, description="1 = one linearized solve per step")
    newton_tol: float = Field(Integrator.newton_tol, gt=0)
    linear_solver: Literal["direct", "pcg", "sofa_cg"] = Field(
        Integrator.linear_solver, description="direct: factor every step; pcg: CG preconditioned by a reused factor; "
        "sofa_cg: unpreconditioned CG truncated at cg_max_iterations (SOFA-like)"
    )
    tol: float = Field(Integrator.tol, gt=0, lt=1, description="relative residual of each linear solve")
    factorization: Literal["auto", "pardiso", "superlu"] = Field(
        Integrator.factorization, description="sparse factorization of direct and pcg: MKL PARDISO "
        "(multithreaded Cholesky, symbolic analysis reused) where pypardiso is installed, else SciPy's SuperLU")
    factor_precision: Literal["double", "single"] = Field(
        Integrator.factor_precision, description="pcg with PARDISO: precision of the factor that preconditions "
        "CG (single: half the memory traffic per solve, CG still converges to tol in double; falls back to "
        "double if the float32 factorization breaks down)")
    guess_history: int = Field(
        Integrator.guess_history, ge=1, le=64, description="CG starts from the Galerkin solution over this "
        "many recent velocities (2 contains linear extrapolation)")
    refactor_iterations: int = Field(
        Integrator.refactor_iterations, ge=1, description="pcg: refactor when CG needs more")
    refactor_cost: float | None = Field(
        Integrator.refactor_cost, gt=0, description="pcg: a factorization's cost in CG iterations; "
        "refactor once a solve costs more than the average since the last "
        "factorization, and stop CG with an old factor once it predicts more than twice this "
        "(null: the backend's default)")
    warp_preconditioner: bool = Field(
        Integrator.warp_preconditioner, description="pcg: rotate the stored factor to the current "
        "nodal frames (fewer refactorizations under large motion)")
    cg_max_iterations: int = Field(Integrator.cg_max_iterations, ge=1, description="sofa_cg: iteration cap")
    gravity: tuple[float, float, float] = Integrator.gravity

    def params(self) -> Integrator:
        """The integrator settings as the robot code takes them.

        Returns
        -------
        Integrator
        """
        return self.to(Integrator)


class ScheduledTrialConfig(Strict):
    """One trial of a schedule: a sinusoid per input, ``u_j(t) = A_H (offset_j + amplitude_j
    sin(2 pi f t + phase_j))``, or the inputs read from a CSV file (``time, u_0, u_1, ...`` in s
    and kPa, with a header row; linear between its samples)."""

    frequency: float | None = Field(None, gt=0, description="Hz")
    amplitude: list[float] | None = Field(None, min_length=1, description="per input, in units of A_H "
                                          "(1: the calibrated amplitude)")
    phase_deg: list[float] | None = Field(None, description="per input (deg); default 0")
    offset: list[float] | None = Field(None, description="per input, in units of A_H; default 0 (e.g. equal to "
                                       "the amplitude for a chamber that takes no vacuum)")
    csv: str | None = Field(None, description="inputs from this file instead, relative to the plan")

    @model_validator(mode="after")
    def _one_kind(self) -> "ScheduledTrialConfig":
        if self.csv is not None:
            if any(v is not None for v in (self.frequency, self.amplitude, self.phase_deg, self.offset)):
                raise ValueError("a trial read from csv takes no frequency, amplitude, phase_deg or offset")
            return self
        if self.frequency is None or self.amplitude is None:
            raise ValueError("a sinusoidal trial needs frequency and amplitude (or give csv)")
        for name in ("phase_deg", "offset"):
            v = getattr(self, name)
            if v is not None and len(v) != len(self.amplitude):
                raise ValueError(f"{name} has {len(v)} entries, amplitude {len(self.amplitude)}")
        return self


class TrialsConfig(Strict):
    """The dataset's inputs: Table I of the paper (5 frequencies x 8 amplitude patterns on the eel's
    three antagonistic pairs), or a ``schedule`` of sinusoids, one trial per entry."""

    schedule: list[ScheduledTrialConfig] | None = Field(None, description="trial n is entry n (1-based); null: Table I")
    frequencies: list[float] = Field(Dataset.frequencies)
    phases_deg: tuple[float, float, float] = Field(
        Dataset.phases_deg, description="input phase of each segment (deg); the study's dataset (a wave "
        "running head to tail); the paper's text prints 0, 120, 240 (profile 'paper')")
    amplitude_high: float | Literal["auto"] = Field(
        "auto", description="A_H in kPa, or 'auto' to calibrate it to target_bend_deg"
    )
    target_bend_deg: float = Field(15.0, gt=0, lt=120, description="static bend of one segment at A_H (deg)")
    low_ratio: float = Field(Dataset.low_ratio, gt=0, le=1, description="A_L / A_H")
    umax_ratio: float = Field(1.25, gt=0, description="u_max / A_H")
    pressure_limit: float = Field(1000.0, gt=0, description="largest u_max (kPa) a run may use")

    def params(self) -> Dataset:
        """The dataset's inputs as the robot code takes them.

        Returns
        -------
        Dataset
        """
        schedule = None if self.schedule is None else tuple(e.to(params.ScheduledTrial) for e in self.schedule)
        return Dataset(schedule=schedule, frequencies=tuple(self.frequencies), phases_deg=tuple(self.phases_deg),
                       low_ratio=self.low_ratio)

    @field_validator("amplitude_high")
    @classmethod
    def _positive(cls, v: Any) -> Any:
        if v != "auto" and v <= 0:
            raise ValueError("must be a positive pressure in kPa or 'auto'")
        return v

    @model_validator(mode="after")
    def _limit(self) -> "TrialsConfig":
        if self.amplitude_high != "auto" and self.amplitude_high * self.umax_ratio > self.pressure_limit:
            raise ValueError(f"u_max = umax_ratio * amplitude_high = {self.amplitude_high * self.umax_ratio:g} kPa "
                             f"exceeds pressure_limit = {self.pressure_limit:g} kPa")
        return self


class RecordedTrial(Strict):
    """A trial recorded elsewhere, read by ``eelrom import`` (docs/recorded-data.md): an NPZ or HDF5 file
    with arrays ``inputs`` (m, K), ``outputs`` (p, K), optionally ``states`` (n, K), and ``dt`` (s) or
    ``time`` (K,); or a CSV with a header row, a time column and named input and output columns."""

    file: str = Field(description="the recording, relative to the plan (.npz, .h5/.hdf5 or .csv)")
    time: str = Field("time", description="CSV: the time column (s)")
    inputs: list[str] | None = Field(None, min_length=1, description="CSV: the input columns (kPa), in order")
    outputs: list[str] | None = Field(None, min_length=1, description="CSV: the output columns (mm), in order")
    nonuniform: Literal["refuse", "resample"] = Field(
        "refuse", description="time steps that differ from simulate.integrator.dt: refuse the file, or "
        "resample it linearly onto t = 0, dt, 2 dt, ...")


class SimulateConfig(Strict):
    """Full-order simulation of the dataset trials."""

    material: MaterialConfig = MaterialConfig()
    integrator: IntegratorConfig = IntegratorConfig()
    trials: TrialsConfig = TrialsConfig()
    steps: int = Field(1000, ge=1)
    run_trials: list[int] | None = Field(None, description="trial numbers to simulate (1..40 for Table I, "
                                         "1..len(schedule) for a schedule); null: all")
    recorded: list[RecordedTrial] | None = Field(None, description="trials recorded elsewhere instead of "
                                                 "simulated: trial n is entry n (eelrom import)")

    @property
    def n_trials(self) -> int:
        """How many trials the dataset defines (40 for Table I)."""
        if self.recorded:
            return len(self.recorded)
        return len(self.trials.schedule) if self.trials.schedule else 8 * len(self.trials.frequencies)

    @property
    def trial_numbers(self) -> list[int]:
        """The trials to simulate."""
        return list(range(1, self.n_trials + 1)) if self.run_trials is None else list(self.run_trials)

    @model_validator(mode="after")
    def _trial_numbers(self) -> "SimulateConfig":
        v = self.run_trials or []
        bad = [t for t in v if not 1 <= t <= self.n_trials]
        if bad:
            raise ValueError(f"trial numbers must be in 1..{self.n_trials}, got {bad}")
        if len(set(v)) != len(v):
            raise ValueError("trial numbers must be unique")
        return self


# --------------------------------------------------------------------------- train


TrialSet = list[int]


class _MethodSweep(Strict):
    r: list[int] = Field(default=[2, 4, 6, 8, 10, 12, 14, 16, 18, 20], description="ROM dimensions")
    trial_sets: list[TrialSet] = Field(default=[[40], [40, 17], [40, 17, 36]], description="training trials")

    @field_validator("r")
    @classmethod
    def _positive_r(cls, v: list[int]) -> list[int]:
        if any(x < 1 for x in v):
            raise ValueError("ROM dimensions must be positive")
        return v

    @field_validator("trial_sets")
    @classmethod
    def _sets(cls, v: list[TrialSet]) -> list[TrialSet]:
        for s in v:
            if not s or any(t < 1 for t in s) or len(set(s)) != len(s):
                raise ValueError(f"trial set {s} must be distinct positive trial numbers")
        return v


class LopinfSweep(_MethodSweep):
    """LOpInf: r/2 POD vectors, SPD stiffness and damping."""

    eps: float = Field(1e-8, gt=0, description="eigenvalue floor of K and D")
    tol: float = Field(1e-10, gt=0, description="optimality tolerance of the constrained fit")
    max_iterations: int = Field(20000, ge=1)
    per_trial_rank: int = Field(200, ge=1, description="POD: columns kept per trial before merging")

    @field_validator("r")
    @classmethod
    def _even(cls, v: list[int]) -> list[int]:
        from .rom.lopinf import check_dimension

        for r in v:
            check_dimension(r)
        return v


class DmdcSweep(_MethodSweep):
    """DMDc on position snapshots (the study's setting)."""

    q: int | None = Field(None, ge=1, description="input-space rank; default min(1000, K-1), clipped to the "
                           "numerical rank of Omega. The fit divides by the q-th singular value: at the default "
                           "it amplifies round-off (docs/differences.md)")
    snapshots: Literal["positions", "velocity", "delay"] = Field(
        "positions", description="positions (the study's), or augmented [x; dx/dt] or [x_k; x_{k-1}]")
    projection_rank: int | None = Field(1000, ge=1, description="run on the coordinates of a streamed POD "
                                        "basis of this many vectors (bounded memory); null: full states")


class EraSweep(_MethodSweep):
    """ERA on OKID Markov parameters."""

    trial_sets: list[TrialSet] = Field(default=[[40], [40, 17, 36]], description="training trials (pooled OKID)")
    hankel_size: int | None = Field(None, ge=1, description="T_H; default floor(K/2) - 1")
    order: int | None = Field(None, ge=1, description="OKID observer order; default max(2r, 10)")
    markov: Literal["auto", "okid", "direct"] = Field(
        "auto", description="Markov parameters: direct (the paper's Y U^+, one trial), okid (pools trials), or "
        "auto: direct for one trial unless its realization is unstable, else okid")
    ridge: float = Field(0.0, ge=0)


class TrainConfig(Strict):
    """The training sweep: one artifact per (method, r, trial set)."""

    lopinf: LopinfSweep = LopinfSweep()
    dmdc: DmdcSweep = DmdcSweep()
    era: EraSweep = EraSweep()


# --------------------------------------------------------------------------- estimate


def _poles_inside(v: tuple[float, float]) -> tuple[float, float]:
    if not (-1 < v[0] <= v[1] < 1):
        raise ValueError("observer poles must lie inside the unit circle, low <= high")
    return v


#: a range [low, high] of real observer poles inside the unit circle
Poles = Annotated[tuple[float, float], AfterValidator(_poles_inside)]


class EstimateConfig(Strict):
    """Open/closed-loop prediction error of every ROM on the trials it was not trained on."""

    laws: list[Literal["open", "closed"]] = Field(default=["open", "closed"])
    observer: Literal["luenberger", "kalman"] = "luenberger"
    poles: Poles = Field((-0.5, 0.5), description="Luenberger: r real poles evenly in this range")
    process_noise: float = Field(1e-4, gt=0, description="Kalman: Q = this * I")
    measurement_noise: float = Field(1e-2, gt=0, description="Kalman: R = this * I")


# --------------------------------------------------------------------------- control


class ControllerSpec(Strict):
    """A ROM to control with: method, dimension, training trials."""

    method: Literal["lopinf", "dmdc", "era"]
    r: int = Field(ge=1)
    trials: TrialSet


BEST_CASE = [ControllerSpec(method="era", r=10, trials=[40]), ControllerSpec(method="dmdc", r=2, trials=[40]),
             ControllerSpec(method="lopinf", r=18, trials=[40, 17, 36])]


#: spellings of the bio wavenumber's unit accepted in a plan, and the unit each names
WAVENUMBER_UNITS = {"waves_per_body_length": "waves_per_body_length", "per_body_length": "waves_per_body_length",
                    "rad_per_body_length": "rad_per_body_length", "rad_per_mm": "rad_per_mm",
                    "per_mm": "rad_per_mm"}


class BioGrid(Strict):
    """Tytell's gait ``z = A e^{alpha (s/L - 1)} sin(2 pi k s/L - 2 pi f t)``: one reference per (f, alpha, k)."""

    amplitude: float = Field(30.0, gt=0, description="tail-beat amplitude A (mm)")
    alpha: list[float] = Field(default=[1.0, 3.5], description="amplitude growth rate along the body")
    frequency: list[float] = Field(default=[0.5, 1.0], description="tail-beat frequency f (Hz)")
    wavenumber: list[float] = Field(default=[0.5, 1.0, 1.5], description="body wavenumber k, in wavenumber_unit")
    wavenumber_unit: Literal["waves_per_body_length", "rad_per_body_length", "rad_per_mm"] = Field(
        "waves_per_body_length", description="waves_per_body_length (k = 1: one wavelength head to tail; "
        "also spelt per_body_length), rad_per_body_length (the study's script passes 6.28 k), or rad_per_mm "
        "(also spelt per_mm)")

    @field_validator("wavenumber_unit", mode="before")
    @classmethod
    def _unit_spelling(cls, v: Any) -> Any:
        return WAVENUMBER_UNITS.get(v, v)


class PhysicalGrid(Strict):
    wavenumber: list[float] = Field(default=[1.5, 1.0, 0.75, 0.6, 0.5], description="waves per body length")
    profile: list[Literal["AF", "B", "MF", "PF"]] = Field(default=["AF", "B", "MF", "PF"])
    frequency: float = Field(0.5, gt=0)
    actuator_lag: float = Field(0.15, gt=0, description="first-order lag of the bend (s)")
    marker_csv: list[str] = Field(default=[], description="real tracking files (time, 3 markers x/y) to use instead")


class PlantConfig(Strict):
    """The robot as built: how a control run's FEM robot differs from the one its ROM was fitted to.

    Only the loop's plant changes: the ROM, the observer and the MPC are designed on the nominal
    model whatever this says (:mod:`eelrom.control.rig` gives the input and measurement chain).
    """

    name: str = Field("nominal", pattern=r"^[A-Za-z0-9_.+-]+$", description="a label for the report")
    moduli_scale: float | dict[str, float] = Field(
        1.0, description="factor on Young's moduli: one for every region, or one per region name "
        "(the eel's silicone, layer, couple; a robot file's regions); regions not named keep 1")
    mass_scale: float = Field(1.0, gt=0, description="factor on the robot's mass")
    input_gain: float | list[float] = Field(1.0, description="applied per commanded pressure: one factor, "
                                            "or one per input (a regulator's calibration)")
    regulator_lag: float = Field(0.0, ge=0, description="time constant of the pressure regulator's "
                                 "first-order lag (s)")
    input_delay: int = Field(0, ge=0, description="steps between a command and the regulator")
    measurement_delay: int = Field(0, ge=0, description="steps between a measurement and the controller")
    noise_std: float = Field(0.0, ge=0, description="standard deviation of the noise on every measured output (mm)")
    noise_seed: int = Field(0, ge=0)
    measurement_period: int = Field(1, ge=1, description="steps between measurements, held in between "
                                    "(8 at dt = 10 ms: a 12.5 Hz motion capture)")

    @field_validator("moduli_scale", "input_gain")
    @classmethod
    def _positive(cls, v: Any) -> Any:
        values = list(v.values()) if isinstance(v, dict) else v if isinstance(v, list) else [v]
        if not values or min(values) <= 0:
            raise ValueError("scales and gains must be positive")
        return v

    def perturbation(self) -> dict:
        """The settings that differ from the nominal robot (JSON values; empty for the nominal one)."""
        nominal = PlantConfig().model_dump(mode="json")
        mine = self.model_dump(mode="json")
        out = {k: v for k, v in mine.items() if k not in ("name", "noise_seed") and v != nominal[k]}
        if out.get("noise_std"):
            out["noise_seed"] = self.noise_seed
        return out

    def region_scale(self, region_names) -> tuple[float, ...]:
        """The moduli factor of each of ``region_names``; a name the robot lacks is an error."""
        if not isinstance(self.moduli_scale, dict):
            return tuple(float(self.moduli_scale) for _ in region_names)
        unknown = sorted(set(self.moduli_scale) - set(region_names))
        if unknown:
            raise ConfigError(f"plant '{self.name}': moduli_scale names region(s) {unknown}; the robot's regions "
                              f"are {list(region_names)}")
        return tuple(float(self.moduli_scale.get(n, 1.0)) for n in region_names)

    def rig(self):
        """The input and measurement chain as :class:`eelrom.control.rig.RigModel`."""
        from .control.rig import RigModel

        return self.to(RigModel)


def _plant_set(v: Any) -> Any:
    """A list of plants as given, or the name of a bundled set (``configs/plants/<name>.yaml``)."""
    if not isinstance(v, str):
        return v
    path = package_data_dir("configs") / "plants" / f"{v}.yaml"
    if not path.is_file():
        sets = sorted(q.stem for q in path.parent.glob("*.yaml"))
        raise ValueError(f"no plant set named '{v}' (bundled: {', '.join(sets)})")
    return yaml.safe_load(path.read_text())


PlantSet = Annotated[list[PlantConfig], BeforeValidator(_plant_set)]


class ControlExperiment(Strict):
    """One experiment of the control section: its settings with some of them replaced."""

    name: str = Field(pattern=r"^[A-Za-z0-9_-]+$")
    reference: Literal["feasible", "bio", "physical"] | None = None
    controllers: list[ControllerSpec] | None = None
    weighting: Literal["equal", "posterior"] | None = None
    feasible_trials: list[int] | None = None
    bio: BioGrid | None = None
    plants: PlantSet | None = Field(None, description="the experiment's robots: a list, or a bundled set's name")


class KalmanNoise(Strict):
    """Noise levels of the joint Kalman predictor; only their ratios matter."""

    input_noise: float = Field(0.02, ge=0, description="process noise entering through the inputs (std, as a "
                               "fraction of u_max)")
    disturbance_noise: float = Field(0.1, ge=0, description="step of the output disturbance's random walk (std, mm); "
                                     "0: no disturbance estimate")
    measurement_noise: float = Field(1.0, gt=0, description="measurement noise on every output (std, mm)")
    decay: float = Field(0.995, gt=0, le=1, description="factor per step on the disturbance model: below 1 it "
                         "stays apart from a ROM mode at 1 (a body free to pivot about its fixed line)")


class ControlConfig(Strict):
    """Reduced-order MPC of the full-order robot."""

    reference: Literal["feasible", "bio", "physical"] = "feasible"
    controllers: list[ControllerSpec] = Field(default=BEST_CASE)
    feasible_trials: list[int] = Field(default=[4, 6, 12, 19, 22, 26, 33, 39])
    bio: BioGrid = BioGrid()
    physical: PhysicalGrid = PhysicalGrid()
    steps: int = Field(1000, ge=1, description="steps of a bio or physical run")
    feasible_steps: int | None = Field(
        None, ge=1, description="steps of a feasible-reference run; null: the longest run whose horizon stays "
        "inside the reference trial (at most steps). A longer run holds the trial's last sample")
    horizon: int = Field(499, ge=1)
    previous_input: Literal["applied", "zero"] = Field(
        "applied", description="u_{-1} of each MPC solve: the input applied last step (the paper's equations), "
        "or zero (the study's loop: the rate penalty then pulls the first input toward zero)")
    observer_timing: Literal["predictor", "current"] = Field(
        "current", description="predictor: the estimate seeding step k uses outputs up to k-1; current: "
        "also y_k, by the Kalman filter's measurement update (observer kalman) or by the study's loop's "
        "x_k = A x_{k-1} + B u_{k-1} + L (y_k - C x_{k-1} - D u_{k-1}) (observer luenberger)")
    weights: Literal["relative", "study"] = Field(
        "relative", description="relative: c_z = output_weight_relative / sigma^2 (sigma: RMS of the tracked "
        "coordinate over the ROM's training trials), c_u and c_du the relative weights over u_max^2, the same "
        "rule for any robot; study: output_weight and the study's input weights rescaled by study_input_scale")
    output_weight_relative: float = Field(130.0, ge=0, description="relative weights: c_z sigma^2 (the eel's "
                                          "training trials give c_z = 0.6, the study's)")
    input_weight_relative: float = Field(15.0, ge=0, description="relative weights: c_u u_max^2 (the study's "
                                         "c_u = 1500 on inputs of bound 0.1)")
    rate_weight_relative: float = Field(16.0, ge=0, description="relative weights: c_du u_max^2 (the study's 1600)")
    input_weight: float = Field(1500.0, ge=0, description="c_u on the study's input scale")
    rate_weight: float = Field(1600.0, ge=0, description="c_du on the study's input scale")
    tracked_axis: Literal["x", "y", "z"] = Field("z", description="the output coordinate the MPC tracks "
                                                  "and e_r scores (the eel's lateral z); one of the robot's outputs")
    output_weight: float = Field(0.6, ge=0, description="c_z on the tracked coordinate of every scored point")
    weighting: Literal["equal", "posterior"] = "equal"
    posterior_weight: float = Field(1.2, ge=0, description="posterior weighting: c_z on the 10 posterior points")
    study_input_scale: float = Field(0.08, gt=0, description="A_H on the study's (SOFA) input scale: weights "
                                     "c on that scale become c (scale / A_H)^2 on kPa")
    poles: Poles = Field(
        (-0.5, 0.5), description="observer poles: r real poles evenly in this range (the study's)")
    disturbance_gain: float = Field(0.0, ge=0, lt=1, description="offset-free MPC: how fast the "
                                    "output-disturbance estimate follows the residual (its error poles at "
                                    "1 - gain; 0: none, the study's loop)")
    observer: Literal["luenberger", "kalman"] = Field(
        "kalman", description="luenberger: poles placed in `poles` (the study's), with the disturbance "
        "estimate's own gain `disturbance_gain`; kalman: the ROM and the disturbance model estimated together by "
        "one steady-state Kalman predictor (`kalman`)")
    kalman: "KalmanNoise" = Field(default_factory=lambda: KalmanNoise(), description="the joint Kalman "
                                  "predictor's noise levels")
    disturbance_model: Literal["constant", "periodic"] = Field(
        "periodic", description="constant: a constant output disturbance; periodic: a constant and a sinusoid "
        "at the reference's dominant frequency (a constant where the reference has none)")
    max_spectral_radius: float | None = Field(
        0.999, gt=0, le=1, description="a controller's ROM with an eigenvalue outside the unit circle is "
        "stabilized first: its spectrum projected into the disc of this radius and its B, D refitted on the "
        "training trials (eelrom.rom.stabilize); null: the fit as trained (an unstable ROM gives no controller)")
    back_off: bool = Field(True, description="on a feasible reference, raise the input and rate weights "
                           "tenfold (at most four times) while the controller's own closed-loop prediction, its ROM "
                           "as the plant with its inputs 0, 1 or 2 steps late, tracks with e_r >= back_off_threshold "
                           "in any; the run records the factor")
    guard_window: float = Field(0.3, ge=0, description="do no harm (eelrom.control.guard): while running, "
                                "when the measured outputs over the last this many seconds are further from the "
                                "reference than zero input would leave them, the input and rate weights grow "
                                "tenfold; 0: no guard")
    guard_start_factor: Annotated[float, Field(ge=1)] | Literal["auto"] = Field(
        "auto", description="the guard's factor on the input and rate weights at the start: a controller earns its "
        "nominal weights (each window that tracks with e_r <= 0.5 divides the factor by 10, never below a factor "
        "that did harm); auto: 100 for a ROM that follows its training trials with e_y above guard_trusted_fit "
        "(closed loop, the estimate stage's default observer), else 1")
    guard_trusted_fit: float = Field(0.05, gt=0, description="the training e_y up to which guard_start_factor: "
                                     "auto trusts a ROM from the start")
    back_off_threshold: float = Field(1.0, gt=0, description="the predicted e_r that makes a controller back off "
                                      "(1: no better than zero input)")
    check_threshold: float | None = Field(
        0.9, gt=0, description="before it is deployed, each controller tracks its ROM's first training trial on "
        "the nominal robot (a check run, one per controller); a controller whose check scores e_r at or above this "
        "is held at zero input in every run (1: no better than zero input); null: no check")
    u_max: float | None = Field(None, gt=0, description="recorded plans: the input bound (null: the largest "
                                "|u| of the ROM's training trials); a simulated robot's bound is its trials'")
    input_pairs: list[tuple[int, int]] = Field(
        default=[], description="recorded plans: antagonistic input pairs [a, b] with u_b = -u_a (default "
        "none); a simulated robot's come from its robot")
    plants: PlantSet = Field(
        default=[PlantConfig()], description="the robots every controller runs against: the nominal one, "
        "or robots as built, as a list or a bundled set's name (robustness, rig, tuning); each run designs "
        "its controller on the nominal model")
    experiments: list[ControlExperiment] = Field(
        default=[], description="the study's sweeps, each the settings above with some replaced; "
        "empty: one experiment with the settings above")

    @model_validator(mode="after")
    def _disturbance_needs_predictor(self) -> "ControlConfig":
        if self.disturbance_gain and self.observer_timing != "predictor":
            raise ValueError("disturbance_gain > 0 needs observer_timing 'predictor'")
        return self

    @field_validator("experiments")
    @classmethod
    def _unique_names(cls, v: list[ControlExperiment]) -> list[ControlExperiment]:
        names = [e.name for e in v]
        if len(set(names)) != len(names):
            raise ValueError(f"experiment names must be unique, got {names}")
        return v

    @field_validator("plants")
    @classmethod
    def _unique_plants(cls, v: list[PlantConfig]) -> list[PlantConfig]:
        names = [p.name for p in v]
        if not v or len(set(names)) != len(names):
            raise ValueError(f"plants must be at least one, with unique names; got {names}")
        return v

    def experiment_configs(self) -> list[tuple[str, "ControlConfig"]]:
        """(name, settings) of each experiment; one named after the reference if none are listed."""
        if not self.experiments:
            return [(self.reference, self)]
        return [(e.name, self.model_copy(update={**e.model_dump(exclude={"name", "bio", "plants"}, exclude_none=True),
                                                 "controllers": e.controllers or self.controllers,
                                                 "bio": e.bio or self.bio, "plants": e.plants or self.plants,
                                                 "experiments": []}))
                for e in self.experiments]


# --------------------------------------------------------------------------- plan


class ExecutionConfig(Strict):
    """How work is spread; not part of any artifact key."""

    executor: Literal["sequential", "local", "distributed"] = "sequential"
    workers: int = Field(2, ge=1)
    scheduler: str | None = None
    order: Literal["cost", "plan"] = Field("cost", description="the order a stage's jobs start in: cost, longest "
                                           "first by the store's measured seconds per step (eelrom.stages.cost); "
                                           "plan, the plan's order")


class Plan(Strict):
    """An experiment plan: one section per stage."""

    name: str = "custom"
    description: str = ""
    profile: Literal["eelrom", "paper", "study-code"] = Field(
        "eelrom", description="where the paper's text and the study's code differ: eelrom's defaults, the "
        "paper's text, or the study's code (configs/profile/<name>.yaml; docs/differences.md)")
    execution: ExecutionConfig = ExecutionConfig()
    mesh: MeshConfig = MeshConfig()
    simulate: SimulateConfig = SimulateConfig()
    train: TrainConfig = TrainConfig()
    estimate: EstimateConfig = EstimateConfig()
    control: ControlConfig = ControlConfig()

    @model_validator(mode="after")
    def _recorded_only_settings(self) -> "Plan":
        if not self.simulate.recorded:
            given = [k for k in ("u_max", "input_pairs") if getattr(self.control, k)]
            if given:
                raise ValueError(f"control.{given[0]} is for recorded plans (simulate.recorded); a simulated "
                                 "robot's input bound and pairs come from its robot and trials")
        return self


STAGE_SECTIONS = ("mesh", "simulate", "train", "estimate", "control")
PLAN_KEYS = set(Plan.model_fields)


# --------------------------------------------------------------------------- files


def package_data_dir(kind: str) -> Path:
    """The ``configs``, ``pipelines`` or ``examples`` directory: bundled in a wheel, else the repo's."""
    bundled = Path(__file__).parent / "_bundled" / kind
    if bundled.is_dir():
        return bundled
    return Path(__file__).resolve().parent.parent / kind


def deep_merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def resolve_bases(section: dict) -> dict:
    """Expand ``base: <dir>/<name>`` references to ``configs/<dir>/<name>.yaml`` (recursively)."""
    section = dict(section)
    base = section.pop("base", None)
    if base is None:
        return section
    path = package_data_dir("configs") / f"{base}.yaml"
    if not path.is_file():
        available = sorted(p.relative_to(path.parent.parent).with_suffix("").as_posix()
                           for p in package_data_dir("configs").glob("*/*.yaml"))
        raise ConfigError(f"base '{base}' is not a config block; available: {', '.join(available)}")
    return deep_merge(resolve_bases(load_yaml(path)), section)


def parse_set(assignment: str) -> tuple[list[str], Any]:
    """``a.b.c=value`` -> (["a", "b", "c"], value parsed as YAML)."""
    if "=" not in assignment:
        raise ConfigError(f"--set '{assignment}' must look like key.path=value")
    key, raw = assignment.split("=", 1)
    parts = [p for p in key.strip().split(".") if p]
    if not parts:
        raise ConfigError(f"--set '{assignment}' has an empty key")
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError:
        value = raw
    return parts, value


def apply_set(data: dict, parts: list[str], value: Any) -> None:
    node = data
    for p in parts[:-1]:
        nxt = node.get(p)
        if nxt is None:
            nxt = node[p] = {}
        if not isinstance(nxt, dict):
            raise ConfigError(f"--set {'.'.join(parts)}: '{p}' is a value, not a section")
        node = nxt
    node[parts[-1]] = value


def one_rom_sets(method: str | None, r: int | None = None, trials: str | None = None) -> list[str]:
    """The ``--set`` overrides that make a plan's train stage fit one ROM (``eelrom train --method``):
    ``method``'s sweep cut to ``r`` and the training trials ``trials`` ("40,17,36"), the other methods'
    emptied; none without a method.

    Returns
    -------
    list of str

    Raises
    ------
    ConfigError
        For an unknown method, or ``r`` or ``trials`` without one.

    Examples
    --------
    >>> one_rom_sets("era", 10, "40")
    ['train.lopinf.r=[]', 'train.dmdc.r=[]', 'train.era.r=[10]', 'train.era.trial_sets=[[40]]']
    """
    from .rom.methods import METHODS

    if method is None:
        if r is not None or trials:
            raise ConfigError("--r and --trials need --method")
        return []
    if method not in METHODS:
        raise ConfigError(f"--method '{method}' is not one of {', '.join(METHODS)}")
    sets = [f"train.{other}.r=[]" for other in METHODS if other != method]
    if r is not None:
        sets.append(f"train.{method}.r=[{r}]")
    if trials:
        sets.append(f"train.{method}.trial_sets=[[{trials}]]")
    return sets


def apply_profile(data: dict) -> dict:
    """Merge the plan's ``profile`` (``configs/profile/<name>.yaml``) beneath its own sections.

    A profile sets the choices where the paper's text and the study's code differ; what the
    plan states itself, and ``--set``, win over it.
    """
    name = data.get("profile", "eelrom")
    path = package_data_dir("configs") / "profile" / f"{name}.yaml"
    if not isinstance(name, str) or not path.is_file():
        return data  # the schema names the allowed profiles
    profile = load_yaml(path)
    out = dict(data)
    for section, values in profile.items():
        out[section] = deep_merge(values, out.get(section) or {})
    return out


#: plan entries that name files, resolved against the plan's directory
PLAN_PATHS = (("mesh", "robot"),)


def _relative_to(data: dict, base: Path) -> None:
    """Make the plan's file paths (:data:`PLAN_PATHS`, schedule CSVs) absolute, relative ones from ``base``."""
    def fix(d, key):
        if isinstance(d, dict) and isinstance(d.get(key), str) and not Path(d[key]).is_absolute():
            d[key] = str((base / d[key]).resolve())

    for section, key in PLAN_PATHS:
        fix(data.get(section), key)
    sim = data.get("simulate")
    trials = sim.get("trials") if isinstance(sim, dict) else None
    schedule = trials.get("schedule") if isinstance(trials, dict) else None
    for entry in schedule if isinstance(schedule, list) else []:
        fix(entry, "csv")
    recorded = sim.get("recorded") if isinstance(sim, dict) else None
    for entry in recorded if isinstance(recorded, list) else []:
        fix(entry, "file")


def embedded_plan_path(name: str = "quick") -> Path:
    return package_data_dir("pipelines") / f"{name}.yaml"


def load_plan(path: str | Path | None = None, sets: list[str] | None = None,
              stage: str | None = None) -> Plan:
    """Load a plan (default: the embedded quick plan) and apply ``--set`` overrides.

    ``path`` may be a plan or a building block for ``stage`` (a file whose keys are
    not plan sections), which then replaces that stage's section. A ``--set`` key
    whose first part is not a plan section is taken relative to ``stage``.
    """
    if path is not None and not Path(path).exists() and embedded_plan_path(str(path)).is_file():
        path = embedded_plan_path(str(path))  # a plan name: `eelrom run paper`
    data = load_yaml(embedded_plan_path() if path is None else path)
    if path is not None and stage is not None and not (set(data) & PLAN_KEYS) and data:
        base = load_yaml(embedded_plan_path())
        base[stage] = data
        data = base
    if path is not None:
        _relative_to(data, Path(path).parent)
    # overrides first, bases second: `--set mesh.base=mesh/tiny --set mesh.size=9` works
    for s in sets or []:
        parts, value = parse_set(s)
        if parts[0] not in PLAN_KEYS:
            if stage is None:
                raise ConfigError(f"--set {s}: '{parts[0]}' is not a plan section "
                                  f"(sections: {', '.join(sorted(PLAN_KEYS))})")
            parts = [stage] + parts
        apply_set(data, parts, value)
    data = apply_profile(data)
    _relative_to(data, Path.cwd())  # a --set path is relative to where eelrom runs
    data = {k: (resolve_bases(v) if isinstance(v, dict) and k in STAGE_SECTIONS + ("execution",) else v)
            for k, v in data.items()}
    try:
        return Plan.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, Plan)) from None


# --------------------------------------------------------------------------- hashing


def artifact_key(stage: str, schema_version: int, config: Any, upstream: dict[str, str] | None = None) -> str:
    """Short content hash of a stage's identity: name, schema, config and upstream keys."""
    payload = canonical_json({
        "stage": stage,
        "schema": schema_version,
        "config": config.model_dump(mode="json") if isinstance(config, BaseModel) else config,
        "upstream": dict(sorted((upstream or {}).items())),
    })
    return hashlib.sha256(payload.encode()).hexdigest()[:16]
