"""Reference centerlines in the robot's output coordinates: feasible, bio-inspired, physical-robot.

Every reference is an array (p, n) = ``[x_0, z_0, ..., x_19, z_19]`` per column
sampled every ``dt`` from t = 0, in the same absolute frame as the simulated
outputs (head tip at the origin, body toward -x); subtract the neutral output to
center it. Point j rests at arc length ``s_j = j L / 19`` from the head tip.

* feasible: outputs of dataset trials (they were realized, so they are feasible);
* bio: Tytell's anguilliform kinematics ``z(s,t) = A e^{alpha (s/L - 1)} sin(2 pi k s/L - 2 pi f t)``
  with k in waves per body length (the study's script passes ``6.28 k`` into ``sin(k s/L - w t)``;
  ``wavenumber_unit`` also takes radians per body length or per mm), with points at equal arc
  length along the curve;
* physical: a synthetic stand-in for the 20 thrust experiments of the physical robot,
  built by the same recipe the study used on its tracking data (see
  :func:`physical_reference`), or from real marker CSV files (:func:`load_marker_csv`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InvalidArgument

#: amplitude profiles (deg per actuated segment) of the physical experiments
PROFILES = {"AF": (50.0, 30.0, 10.0), "B": (30.0, 30.0, 30.0), "MF": (20.0, 50.0, 20.0), "PF": (10.0, 30.0, 50.0)}
#: nominal wavenumbers (waves per body length) and their wavelengths (body lengths)
WAVENUMBERS = (1.5, 1.0, 0.75, 0.6, 0.5)


def _interleave(x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """(P, n) x and z -> (2P, n) output layout."""
    out = np.empty((2 * x.shape[0], x.shape[1]))
    out[0::2], out[1::2] = x, z
    return out


def _curve_points(z_of_s, s_eval: np.ndarray, length: float, n_fine: int = 2001) -> tuple[np.ndarray, np.ndarray]:
    """Points at arc lengths ``s_eval`` (P,) of a curve with lateral offset z(s) (vectorized over time).

    ``z_of_s(s)`` returns (len(s), n_t). x(s) = -int_0^s sqrt(1 - z'(s)^2) ds so that s is arc length.
    """
    s = np.linspace(0.0, length, n_fine)
    z = z_of_s(s)  # (n_fine, n_t)
    dz = np.gradient(z, s, axis=0)
    dx = np.sqrt(np.clip(1.0 - dz**2, 0.0, None))
    x = -np.concatenate([np.zeros((1, z.shape[1])), np.cumsum(0.5 * (dx[1:] + dx[:-1]) * np.diff(s)[:, None], axis=0)])
    xi = np.stack([np.interp(s_eval, s, x[:, k]) for k in range(z.shape[1])], axis=1)
    return xi, z_of_s(np.asarray(s_eval, float))  # z exactly at the points


def neutral_output(length: float = 1117.0, n_points: int = 20) -> np.ndarray:
    """The straight body at rest as outputs (2 n_points,): points at equal arc length from the head
    tip along -x, z = 0. Bio and physical references are displacements from it (their zero amplitude).

    Returns
    -------
    (2 n_points,) ndarray
    """
    s = np.linspace(0.0, length, n_points)
    return _interleave(-s[:, None], np.zeros((n_points, 1)))[:, 0]


def bio_reference(n_steps: int, dt: float, *, amplitude: float = 30.0, alpha: float = 1.0, frequency: float = 0.5,
                  wavenumber: float = 1.0, length: float = 1117.0, n_points: int = 20,
                  wavenumber_unit: str = "waves_per_body_length", s_points: np.ndarray | None = None) -> np.ndarray:
    """Tytell's traveling wave as outputs.

    Parameters
    ----------
    wavenumber : k in ``wavenumber_unit``: waves_per_body_length (phase ``2 pi k s / L``; the crest
        travels head to tail at ``f L / k`` mm/s), rad_per_body_length (``k s / L``) or rad_per_mm (``k s``)
    s_points : (n_points,) the points' arc lengths from the head tip; None: equal spacing over ``length``

    Returns
    -------
    (2 n_points, n_steps) outputs ``[x_0, z_0, ...]`` at the points' arc lengths along the curve
    """
    t = np.arange(n_steps) * dt
    radians_per_mm = {"waves_per_body_length": 2 * np.pi / length, "rad_per_body_length": 1.0 / length,
                      "rad_per_mm": 1.0}.get(wavenumber_unit)
    if radians_per_mm is None:
        raise InvalidArgument(f"wavenumber_unit '{wavenumber_unit}' is not waves_per_body_length, "
                          f"rad_per_body_length or rad_per_mm")
    phase_s = lambda s: wavenumber * radians_per_mm * s  # noqa: E731

    def z_of_s(s):
        return amplitude * np.exp(alpha * (s[:, None] / length - 1)) * np.sin(phase_s(s)[:, None] - 2 * np.pi * frequency * t[None, :])

    s_pts = np.linspace(0.0, length, n_points) if s_points is None else np.asarray(s_points, float)
    x, z = _curve_points(z_of_s, s_pts, length)
    return _interleave(x, z)


@dataclass(frozen=True)
class BodyPlan:
    """Arc-length layout (mm from the head tip) of the parts the physical recipe bends."""

    length: float = 1117.0
    segments: tuple = ((135.0, 335.0), (349.0, 549.0), (563.0, 763.0))  # (s_start, s_end) of each arc

    def scaled(self, length: float) -> "BodyPlan":
        """The same plan on a body of ``length``: each arc at the same share of the body.

        Returns
        -------
        BodyPlan
        """
        f = length / self.length
        return BodyPlan(length=length, segments=tuple((a * f, b * f) for a, b in self.segments))

    @classmethod
    def from_geometry(cls, g) -> "BodyPlan":
        """The body plan of an eel geometry.

        Returns
        -------
        BodyPlan
            The segments, couples and length of the eel geometry ``g`` (:class:`~eelrom.fem.params.EelGeometry`).
        """
        segs = []
        for lo, hi in g.segments:
            # the bending part of segment i: between its anterior end and its posterior couple
            s0 = -hi
            s1 = min(-lo, min(-c[1] for c in g.couples if -c[1] > s0))
            segs.append((s0, s1))
        return cls(length=g.length, segments=tuple(segs))


def centerline_from_bends(bends_deg: np.ndarray, body: BodyPlan, s_eval: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Constant-curvature arcs per actuated segment, straight elsewhere; head clamped along -x.

    Parameters
    ----------
    bends_deg : (3, n_t) bend of each segment
    s_eval : (P,) arc lengths

    Returns
    -------
    x, z : (P, n_t)
    """
    n_fine = 4001
    s = np.linspace(0.0, body.length, n_fine)
    kappa = np.zeros((n_fine, bends_deg.shape[1]))
    for i, (s0, s1) in enumerate(body.segments):
        inside = (s >= s0) & (s < s1)
        kappa[inside] = np.radians(bends_deg[i])[None, :] / (s1 - s0)
    ds = np.diff(s)[:, None]
    heading = np.concatenate([np.zeros((1, kappa.shape[1])), np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * ds, axis=0)])
    dx, dz = -np.cos(heading), np.sin(heading)
    x = np.concatenate([np.zeros((1, kappa.shape[1])), np.cumsum(0.5 * (dx[1:] + dx[:-1]) * ds, axis=0)])
    z = np.concatenate([np.zeros((1, kappa.shape[1])), np.cumsum(0.5 * (dz[1:] + dz[:-1]) * ds, axis=0)])
    xi = np.stack([np.interp(s_eval, s, x[:, k]) for k in range(kappa.shape[1])], axis=1)
    zi = np.stack([np.interp(s_eval, s, z[:, k]) for k in range(kappa.shape[1])], axis=1)
    return xi, zi


def physical_bends(t: np.ndarray, wavenumber: float, profile: str, frequency: float = 0.5, lag: float = 0.15,
                   body: BodyPlan = BodyPlan()) -> np.ndarray:
    """Segment bends (3, n_t) in deg: square-wave commands through a first-order actuator lag.

    Segment i's command is ``A_i sign(sin(2 pi f t - 2 pi k s_i / L))`` with ``s_i`` its
    mid arc length (a wave traveling tailward with k waves per body length).

    Returns
    -------
    (3, n_t) ndarray
    """
    if profile not in PROFILES:
        raise InvalidArgument(f"amplitude profile '{profile}' is not one of {', '.join(PROFILES)}")
    amps = np.array(PROFILES[profile])
    mids = np.array([(a + b) / 2 for a, b in body.segments])
    phase = 2 * np.pi * wavenumber * mids / body.length
    cmd = amps[:, None] * np.sign(np.sin(2 * np.pi * frequency * t[None, :] - phase[:, None]))
    out = np.zeros_like(cmd)
    for k in range(1, len(t)):  # exact first-order lag for a piecewise constant command
        out[:, k] = cmd[:, k - 1] + (out[:, k - 1] - cmd[:, k - 1]) * math.exp(-(t[k] - t[k - 1]) / lag)
    return out


def resample_centerlines(frame_times: np.ndarray, x: np.ndarray, z: np.ndarray, n_steps: int,
                         dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Point trajectories (P, n_frames) sampled at ``frame_times`` -> (P, n_steps) every ``dt`` (linear).

    Returns
    -------
    x, z : (P, n_steps) ndarray
    """
    t = np.arange(n_steps) * dt
    return (np.stack([np.interp(t, frame_times, row) for row in x]),
            np.stack([np.interp(t, frame_times, row) for row in z]))


def physical_reference(n_steps: int, dt: float, *, wavenumber: float, profile: str, frequency: float = 0.5,
                       lag: float = 0.15, camera_hz: float = 12.0, body: BodyPlan = BodyPlan(),
                       n_points: int = 20, s_points: np.ndarray | None = None) -> np.ndarray:
    """A SYNTHETIC physical-robot reference (2 n_points, n_steps), by the study's recipe.

    Square-wave bend commands and a first-order actuator lag give segment bends,
    sampled at ``camera_hz`` like the marker tracking; each frame is a chain of
    constant-curvature arcs (head clamped, tail straight from the last couple),
    cut into 17 equal-arc pieces for points 2..19 (the physical robot is 1/3 scale:
    the recipe is applied to the 3x lengths directly); frames are interpolated
    linearly in time to ``dt``. Points 0 and 1 stay at rest (clamped head). ``s_points``
    (n_points,): the points' arc lengths instead (points 2.. at their own).

    Returns
    -------
    (2 n_points, n_steps) ndarray
    """
    frames = np.arange(0.0, n_steps * dt + 1.0 / camera_hz, 1.0 / camera_hz)
    fine = np.arange(0.0, frames[-1] + dt, dt / 4)
    bends_fine = physical_bends(fine, wavenumber, profile, frequency, lag, body)
    bends = np.stack([np.interp(frames, fine, b) for b in bends_fine])
    return reference_from_bends(frames, bends, n_steps, dt, body, n_points, s_points)


def reference_from_bends(frame_times: np.ndarray, bends_deg: np.ndarray, n_steps: int, dt: float,
                         body: BodyPlan = BodyPlan(), n_points: int = 20,
                         s_points: np.ndarray | None = None) -> np.ndarray:
    """Shared path of synthetic and measured references: bends per frame -> outputs (2 n_points, n_steps).

    Points 2..19 come from the arcs (17 equal-arc pieces from point 2's rest arc length
    to the tail tip, or the arc lengths ``s_points``); points 0 and 1 stay at rest (the physical
    robot's head is clamped).

    Returns
    -------
    (2 n_points, n_steps) ndarray
    """
    if s_points is None:
        s_rest = np.linspace(0.0, body.length, n_points)
        s_arc = np.linspace(s_rest[2], body.length, n_points - 2)
    else:
        s_rest = np.asarray(s_points, float)
        s_arc, n_points = s_rest[2:], len(s_rest)
    x, z = centerline_from_bends(bends_deg, body, s_arc)
    xs, zs = resample_centerlines(frame_times, x, z, n_steps, dt)
    full_x = np.concatenate([np.repeat(-s_rest[:2, None], n_steps, axis=1), xs])
    full_z = np.concatenate([np.zeros((2, n_steps)), zs])
    return _interleave(full_x, full_z)


def bends_from_markers(markers_xy: np.ndarray, body: BodyPlan = BodyPlan(), scale: float = 3.0) -> np.ndarray:
    """Segment bends (3, n_frames) from one marker per couple, (n_frames, 3, 2), head clamped at the origin.

    Each marker sits at the posterior end of its segment's arc. Constant curvature:
    the chord of segment i leaves the heading it starts with by half its bend; the
    straight couple between arcs continues that heading.
    Marker coordinates are in the physical robot's frame (x along the body, y lateral), scaled by ``scale``.

    Returns
    -------
    (3, n_frames) ndarray
    """
    m = np.asarray(markers_xy, float) * scale
    n = m.shape[0]
    bends = np.zeros((3, n))
    start = np.zeros((n, 2))
    start[:, 0] = -body.segments[0][0]
    heading = np.zeros(n)
    for i in range(3):
        chord = m[:, i] - start
        chord_angle = np.arctan2(chord[:, 1], -chord[:, 0])
        bends[i] = np.degrees(2 * (chord_angle - heading))
        heading = heading + np.radians(bends[i])
        if i + 1 < 3:  # straight piece (couple) up to the next segment, along the new heading
            gap = body.segments[i + 1][0] - body.segments[i][1]
            start = m[:, i] + gap * np.stack([-np.cos(heading), np.sin(heading)], axis=1)
    return bends


def load_marker_csv(path: str | Path, n_steps: int, dt: float, body: BodyPlan = BodyPlan()) -> np.ndarray:
    """A measured physical-robot reference from a CSV: ``time, m1_x, m1_y, m2_x, m2_y, m3_x, m3_y``.

    Returns
    -------
    (40, n_steps) ndarray
    """
    path = Path(path)
    if not path.is_file():
        raise InvalidArgument(f"marker file {path} does not exist")
    try:
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except ValueError as exc:
        raise InvalidArgument(f"marker file {path} is not numeric CSV with a header row: {exc}") from None
    if data.shape[1] != 7:
        raise InvalidArgument(f"marker file {path} needs 7 columns (time and x, y of three couple markers), got {data.shape[1]}")
    bends = bends_from_markers(data[:, 1:].reshape(-1, 3, 2), body)
    return reference_from_bends(data[:, 0] - data[0, 0], bends, n_steps, dt, body)


def chain_axis(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The direction of a chain of output points (P, 3) and their positions along it.

    The direction is the coordinate axis the chain extends furthest along, pointing from its first
    point to its last (a centerline's own axis, whatever the body's taper does to the points).

    Returns
    -------
    axis : (3,) unit vector
    s : (P,) distance of each point from the first along ``axis``

    Examples
    --------
    >>> axis, s = chain_axis(np.array([[0.0, 8, 0], [-10.0, 7, 0], [-20.0, 5, 0]]))
    >>> axis.tolist(), s.tolist()
    ([-1.0, 0.0, 0.0], [0.0, 10.0, 20.0])
    """
    points = np.asarray(points, float)
    i = int(np.argmax(np.ptp(points, axis=0)))
    axis = np.zeros(3)
    axis[i] = np.sign(points[-1, i] - points[0, i])
    return axis, (points - points[0]) @ axis


def on_robot_points(y: np.ndarray, points: np.ndarray, lateral: int, output_axes) -> np.ndarray:
    """A centerline reference of the eel's frame placed on another robot's chain of output points.

    ``y`` (2P, n) is ``[x_0, z_0, ...]`` with the body along -x and its lateral motion in z, at the
    points' distances along the chain (:func:`chain_axis`): the gait's displacement from the straight
    rest body is carried to the robot, the body's direction becoming the chain's axis and z the
    robot's axis ``lateral``.

    Parameters
    ----------
    points : (P, 3) the robot's output points at rest
    lateral : 0, 1 or 2, the robot's axis the gait moves the points along
    output_axes : the robot's output coordinates per point (indices into x, y, z)

    Returns
    -------
    (P len(output_axes), n) displacements of the robot's outputs from rest

    Raises
    ------
    InvalidArgument
        When the lateral axis is the chain's.

    Examples
    --------
    >>> pts = np.array([[0.0, 0, 0], [10.0, 0, 0], [20.0, 0, 0]])  # a chain along +x
    >>> y = np.array([[0.0], [0.0], [-10.0], [1.0], [-19.0], [2.0]])  # points 1 and 2 moved in z
    >>> on_robot_points(y, pts, 2, [0, 2])[:, 0].tolist()  # its tip drawn in by 1 mm
    [0.0, 0.0, 0.0, 1.0, -1.0, 2.0]
    """
    axis, s = chain_axis(points)
    if axis[lateral] != 0:
        raise InvalidArgument(f"the gait moves the points along {'xyz'[lateral]}, the axis of the robot's chain of "
                              "output points; track another axis (control.tracked_axis)")
    side = np.eye(3)[lateral]
    along, across = y[0::2] + s[:, None], y[1::2]  # displacement from the straight body: -x is the body's direction
    disp = -along[:, None, :] * axis[None, :, None] + across[:, None, :] * side[None, :, None]  # (P, 3, n)
    return disp[:, list(output_axes), :].reshape(-1, y.shape[1])
