"""The robot file: a soft robot described in YAML, for the mesh stage to build (docs/robot-file.md).

A plan's ``mesh.robot`` names the file; paths inside it are relative to it. Lengths are in
``units`` (mm or m) and converted to mm; moduli in kPa, masses in kg, densities in kg/m^3.
The body is either a list of ``parts`` (CAD solids or closed surfaces, each a region with its
material) or one ``volume_mesh`` whose cell groups are the regions. ``chambers`` are solids or
closed surfaces; ``inputs`` say which chambers each input pressurizes.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Annotated, Literal

from pydantic import AfterValidator, Field, ValidationError, model_validator

from ..schema import Strict, canonical_json, format_validation_error, load_yaml
from ..errors import ConfigError
from ..fem.params import CalibrationTarget, frozen

Name = Field(pattern=r"^[A-Za-z0-9_.-]+$")
Point = tuple[float, float, float]
Axis = Literal["x", "y", "z"]

CAD_SUFFIXES = (".step", ".stp", ".iges", ".igs", ".brep", ".brp")
SURFACE_SUFFIXES = (".stl", ".obj", ".ply", ".off")
VOLUME_SUFFIXES = (".msh", ".vtu", ".vtk", ".mesh", ".med", ".xdmf")
def _suffix_in(suffixes: tuple[str, ...], what: str):
    def check(v: str) -> str:
        if Path(v).suffix.lower() not in suffixes:
            raise ValueError(f"{v}: {what} ({', '.join(suffixes)})")
        return v
    return AfterValidator(check)


SolidFile = Annotated[str, _suffix_in(CAD_SUFFIXES + SURFACE_SUFFIXES, "need a CAD solid or a closed surface")]
VolumeFile = Annotated[str, _suffix_in(VOLUME_SUFFIXES, "need a volume mesh")]
#: length of one file unit in mm
UNIT_MM = {"mm": 1.0, "m": 1000.0}
AXES_INDEX = {"x": 0, "y": 1, "z": 2}


class MaterialSpec(Strict):
    """Linear elastic material of a region and its mass: give ``mass`` or ``density``."""

    young: float = Field(gt=0, description="Young's modulus (kPa)")
    poisson: float = Field(gt=-1.0, lt=0.5, description="Poisson ratio")
    mass: float | None = Field(None, gt=0, description="total mass of the region (kg)")
    density: float | None = Field(None, gt=0, description="density (kg/m^3)")

    @model_validator(mode="after")
    def _one_mass(self) -> "MaterialSpec":
        if (self.mass is None) == (self.density is None):
            raise ValueError("give exactly one of mass (kg) and density (kg/m^3)")
        return self


#: the solids of a CAD file with several (an exported assembly) that a part or chamber takes: names
#: as the STEP file gives them, or indices in the file's order (eelrom mesh --list-solids FILE); None: all
Solids = Annotated[list[Annotated[str, Field(min_length=1)] | Annotated[int, Field(ge=0)]] | None,
                   Field(None, min_length=1, description="the file's solids it takes, by name or index "
                         "(eelrom mesh --list-solids FILE); default all")]


class Part(Strict):
    """A body part: a CAD solid (STEP, IGES, BREP) or a closed surface (STL, OBJ, PLY, OFF)."""

    file: SolidFile
    region: str = Name
    material: MaterialSpec
    solids: Solids = None


class VolumeMesh(Strict):
    """A ready tetrahedral mesh (read by meshio) whose cell groups are the regions."""

    file: VolumeFile
    regions: dict[str, MaterialSpec] = Field(description="material per cell group (gmsh physical name, or "
                                         "'all' for a mesh without groups)")
    remesh: bool = Field(False, description="mesh the volume anew (gmsh, elements of mesh.size, optimized) "
                         "inside the file's own boundary and chamber faces, kept as they are; one region only")


class Chamber(Strict):
    """A pressure chamber: the cavity as a solid or a closed surface, or a cavity the parts already
    have (the one the solid overlaps most, or the one containing ``point``)."""

    name: str = Name
    file: SolidFile | None = None
    solids: Solids = None
    point: Point | list[Point] | None = Field(
        None, description="instead of a file: the parts' cavity that contains this point, or the cavities "
        "that contain these (a chamber of several slots; file units)")

    @model_validator(mode="after")
    def _file_or_point(self) -> "Chamber":
        if (self.file is None) == (self.point is None):
            raise ValueError(f"chamber {self.name} needs a file or a point inside a part's cavity (one of them)")
        if self.solids is not None and self.file is None:
            raise ValueError(f"chamber {self.name}: solids choose from a file")
        return self


class Input(Strict):
    """One control input: the pressure (kPa) in each of its chambers."""

    chambers: list[str] = Field(min_length=1)
    min_pressure: float | None = Field(None, description="lowest pressure (kPa) the input may take, e.g. 0 "
                                       "for a chamber that takes no vacuum; default: -u_max")


class Box(Strict):
    min: Point
    max: Point

    @model_validator(mode="after")
    def _ordered(self) -> "Box":
        if any(a > b for a, b in zip(self.min, self.max)):
            raise ValueError("box min must not exceed max in any coordinate")
        return self


class FaceSpec(Strict):
    """Nodes on a face of the body: those within ``tolerance`` of its extreme along ``axis``."""

    axis: Axis
    side: Literal["min", "max"]
    tolerance: float = Field(1e-3, ge=0, description="distance from the extreme (file units)")


class FixedSet(Strict):
    """Nodes held fixed: inside a box, nearest named points (within ``radius``), or on a face."""

    box: Box | None = None
    points: list[Point] = Field(default=[], description="the nearest node to each, or all within radius")
    radius: float | None = Field(None, gt=0, description="with points: every node this close (file units)")
    plane: FaceSpec | None = None

    @model_validator(mode="after")
    def _something(self) -> "FixedSet":
        if self.box is None and not self.points and self.plane is None:
            raise ValueError("give a box, points or a plane")
        return self


class Snap(Strict):
    """Move each centerline point to the body's extreme along ``axis`` (e.g. the dorsal surface)."""

    axis: Axis
    side: Literal["min", "max"]


class Centerline(Strict):
    """``n`` points from one end of the body to the other along ``axis``, each the centre of its slice."""

    n: int = Field(ge=2)
    axis: Axis
    start: Literal["min", "max"] = Field(description="the end that is point 0 (the head)")
    snap: Snap | None = None


class Outputs(Strict):
    """The output points and which of their coordinates are measured."""

    centerline: Centerline | None = None
    points: list[Point] = []
    coordinates: list[Axis] = Field(default=["x", "z"], min_length=1)
    nodes_per_point: int = Field(20, ge=1, description="nearest nodes averaged per point")

    @model_validator(mode="after")
    def _one(self) -> "Outputs":
        if (self.centerline is None) == (not self.points):
            raise ValueError("give either a centerline or points")
        if len(set(self.coordinates)) != len(self.coordinates):
            raise ValueError("coordinates must be distinct")
        return self


class MeshSizesSpec(Strict):
    """Element sizes and the assembly tolerance (file units)."""

    size: float = Field(gt=0, description="target element size away from the chambers")
    size_chamber: float | None = Field(None, gt=0, description="size on the chamber walls (default: size)")
    refine_distance: float = Field(0.0, ge=0, description="distance over which the size grows back")
    tolerance: float = Field(1e-3, gt=0, description="faces closer than this are fused (parts touching "
                             "within tolerance); a larger gap is an error")
    optimize: bool = True


class Calibration(Strict):
    """What A_H (the high amplitude) must do at static equilibrium, on one input.

    Either ``bend_deg``: the nodes near ``between[1]`` turn by this angle relative to those near
    ``between[0]`` in the plane of ``plane``; or ``displacement``: the nodes near ``point`` move
    this far along ``axis`` (file units).
    """

    input: int = Field(0, ge=0)
    bend_deg: float | None = Field(None, gt=0, lt=180)
    between: tuple[Point, Point] | None = None
    plane: tuple[Axis, Axis] = ("x", "z")
    displacement: float | None = Field(None, gt=0)
    point: Point | None = None
    axis: Axis = "z"
    radius: float | None = Field(None, gt=0, description="nodes this close to a point (file units; "
                                 "default: 2 mesh sizes)")

    def params(self) -> CalibrationTarget:
        """This target with axis names as indices, for :func:`eelrom.fem.trials.robot_calibration`.

        Returns
        -------
        CalibrationTarget
        """
        values = frozen(self.model_dump())
        return CalibrationTarget(**{**values, "plane": tuple(AXES_INDEX[a] for a in self.plane),
                                    "axis": AXES_INDEX[self.axis]})

    @model_validator(mode="after")
    def _one_target(self) -> "Calibration":
        if (self.bend_deg is None) == (self.displacement is None):
            raise ValueError("give exactly one of bend_deg (with between) and displacement (with point)")
        if self.bend_deg is not None and self.between is None:
            raise ValueError("bend_deg needs between: [point, point]")
        if self.displacement is not None and self.point is None:
            raise ValueError("displacement needs point")
        return self


class RobotFile(Strict):
    """A soft robot: body, chambers, inputs, fixed set, outputs, units and mesh sizes."""

    name: str = Name
    units: Literal["mm", "m"]
    parts: list[Part] = []
    volume_mesh: VolumeMesh | None = None
    chambers: list[Chamber] = Field(min_length=1)
    inputs: list[Input] = Field(min_length=1)
    antagonistic: list[tuple[int, int]] = Field(default=[], description="input pairs (a, b) with u_b = -u_a")
    fixed: FixedSet
    outputs: Outputs
    mesh: MeshSizesSpec
    calibration: Calibration | None = None

    @model_validator(mode="after")
    def _consistent(self) -> "RobotFile":
        if bool(self.parts) == (self.volume_mesh is not None):
            raise ValueError("give either parts or volume_mesh")
        if self.volume_mesh is not None and any(c.file is None for c in self.chambers):
            raise ValueError("with a volume_mesh every chamber needs its closed surface (file)")
        names = [c.name for c in self.chambers]
        if len(set(names)) != len(names):
            raise ValueError(f"chamber names must be unique, got {names}")
        used = [c for i in self.inputs for c in i.chambers]
        unknown = sorted(set(used) - set(names))
        if unknown:
            raise ValueError(f"inputs name chambers {unknown} that are not in chambers ({', '.join(names)})")
        unused = [n for n in names if n not in used]
        if unused:
            raise ValueError(f"chambers {unused} are on no input")
        flat = [i for pair in self.antagonistic for i in pair]
        if any(not 0 <= i < len(self.inputs) for i in flat) or len(set(flat)) != len(flat):
            raise ValueError(f"antagonistic pairs must be distinct inputs in 0..{len(self.inputs) - 1}")
        for a, b in self.antagonistic:
            if self.inputs[a].min_pressure is not None or self.inputs[b].min_pressure is not None:
                raise ValueError(f"inputs {a} and {b} are an antagonistic pair, so each takes minus the other's "
                                 "pressure: they cannot have a min_pressure")
        if self.calibration is not None and self.calibration.input >= len(self.inputs):
            raise ValueError(f"calibration.input {self.calibration.input} is not an input (0..{len(self.inputs) - 1})")
        return self

    @property
    def n_inputs(self) -> int:
        return len(self.inputs)

    @property
    def n_independent_inputs(self) -> int:
        return len(self.inputs) - len(self.antagonistic)

    @property
    def n_outputs(self) -> int:
        o = self.outputs
        return (o.centerline.n if o.centerline else len(o.points)) * len(o.coordinates)

    def named_files(self) -> list[tuple[str, str]]:
        """(role, path as written) of every file the robot file names, in a fixed order."""
        out = [(f"part:{p.region}:{i}", p.file) for i, p in enumerate(self.parts)]
        if self.volume_mesh is not None:
            out.append(("volume_mesh", self.volume_mesh.file))
        return out + [(f"chamber:{c.name}", c.file) for c in self.chambers if c.file is not None]


def load_robot_file(path: str | Path) -> RobotFile:
    """Read and validate a robot file; every problem is a :class:`ConfigError` naming the file.

    Returns
    -------
    RobotFile
        The same object while the file is unchanged (a plan's jobs read it many times).
    """
    path = Path(path)
    return _load(path.resolve(), *_stamp(path))


def _stamp(path: Path) -> tuple[int, int]:
    try:
        st = path.stat()
    except OSError:
        return (0, 0)  # _load names the missing file
    return (st.st_mtime_ns, st.st_size)


@lru_cache(maxsize=16)
def _load(path: Path, *stamp: int) -> RobotFile:
    data = load_yaml(path)
    try:
        robot = RobotFile.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(f"robot file {path}: {format_validation_error(exc, RobotFile)}") from None
    for role, name in robot.named_files():
        f = path.parent / name
        if not f.is_file():
            raise ConfigError(f"robot file {path}: {role.split(':')[0]} file {name} does not exist "
                              f"(looked for {f})")
    return robot


def robot_digest(path: str | Path) -> str:
    """A hash of the robot file's settings with each named file replaced by a hash of its bytes.

    Moving or renaming the files (same bytes) keeps the digest, and so do comments and layout;
    changing a setting or any byte of a named file changes it.

    Returns
    -------
    str
        32 hex digits.
    """
    path = Path(path).resolve()
    robot = load_robot_file(path)
    files = [path.parent / name for _, name in robot.named_files()]
    return _digest(path, tuple(_stamp(f) for f in [path] + files))


@lru_cache(maxsize=16)
def _digest(path: Path, stamps: tuple) -> str:
    import blake3

    from ..store import file_digest

    data = load_robot_file(path).model_dump(mode="json")
    for entry in data["parts"] + data["chambers"] + ([data["volume_mesh"]] if data["volume_mesh"] else []):
        if entry["file"] is not None:
            entry["file"] = file_digest(path.parent / entry["file"])
    return blake3.blake3(canonical_json(data).encode()).hexdigest()[:32]
