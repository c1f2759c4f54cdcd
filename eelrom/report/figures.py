"""Figures of the report: plain functions from arrays to a saved PNG (matplotlib, Agg)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..rom.methods import METHODS  # noqa: E402

COLORS = {name: m.color for name, m in METHODS.items()}
REGION_COLORS = ("0.75", "tab:orange", "0.3", "tab:green", "tab:purple", "tab:brown")


@dataclass(frozen=True)
class Plane:
    """How a centerline output vector (p = P points x ``n`` coordinates) is drawn: ``along`` (the
    coordinate down the body; None: the point index) against ``across`` (the tracked one), both
    positions within a point, and their axis names. The default is the eel's (x, z)."""

    along: int | None = 0
    across: int = 1
    n: int = 2
    names: tuple[str, str] = ("x", "z")

    def split(self, neutral: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions along the body (P, ...) (neutral plus displacement) and displacements across
        (P, ...) of the centered outputs ``y`` (p, ...); ``neutral`` (p,)."""
        across = y[self.across::self.n]
        column = (-1,) + (1,) * (y.ndim - 1)  # a point's value against every instant
        if self.along is None:
            return np.broadcast_to(np.arange(len(across), dtype=float).reshape(column), across.shape), across
        return neutral[self.along::self.n].reshape(column) + y[self.along::self.n], across

    def length(self, neutral: np.ndarray) -> float:
        """The body's extent along the centerline (in points when ``along`` is None)."""
        return float(np.ptp(neutral[self.along::self.n])) if self.along is not None else len(neutral) / self.n - 1

    @property
    def along_label(self) -> str:
        return "output point" if self.along is None else f"{self.names[0]} (mm)"


EEL = Plane()


def _save(fig, path: Path, svg: bool = True) -> Path:
    """Write ``path`` (PNG) and, for line plots (``svg``), the same figure as an SVG beside it."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    if svg:
        fig.savefig(path.with_suffix(".svg"))
    plt.close(fig)
    return path


def mesh_figure(mesh, path: Path) -> Path:
    """Two views of a :class:`~eelrom.fem.robot_mesh.RobotMesh` along its longest axis: element
    centroids by region, chamber walls, output points and the fixed nodes."""
    nodes = mesh.nodes
    c = nodes[mesh.tets].mean(axis=1)
    order = np.argsort(-np.ptp(nodes, axis=0))  # longest axis first
    long_, views = int(order[0]), [(int(order[0]), int(order[1])), (int(order[0]), int(order[2]))]
    span = np.ptp(nodes, axis=0)
    height = 2 * 10 * max(span[order[1]], span[order[2]]) / max(span[long_], 1e-9) + 1.6
    fig, axes = plt.subplots(2, 1, figsize=(10, min(max(height, 3.5), 9)), sharex=True)
    tc = nodes[mesh.tris].mean(axis=1)
    for ax, (i, j) in zip(axes, views):
        for reg, name in enumerate(mesh.region_names):
            sel = mesh.region == reg
            ax.scatter(c[sel, i], c[sel, j], s=2, color=REGION_COLORS[reg % len(REGION_COLORS)], label=name)
        ax.scatter(tc[:, i], tc[:, j], s=2, c=mesh.tri_chamber, cmap="tab10", label="chamber walls")
        ax.scatter(mesh.output_points[:, i], mesh.output_points[:, j], s=18, color="red", label="output points")
        ax.scatter(nodes[mesh.fixed_nodes, i], nodes[mesh.fixed_nodes, j], s=30, marker="x", color="k",
                   label="fixed nodes")
        ax.set_ylabel(f"{'xyz'[j]} (mm)")
        ax.set_aspect("equal")
    axes[1].set_xlabel(f"{'xyz'[long_]} (mm)")
    axes[1].legend(loc="upper center", bbox_to_anchor=(0.5, -0.3), fontsize=7, ncol=6, markerscale=3)  # below, off the body
    axes[0].set_title("mesh: regions, chamber walls, output points and fixed nodes in two views")
    return _save(fig, path, svg=False)  # thousands of points: PNG only


def trial_figure(t, inputs, outputs, neutral, title: str, path: Path, plane: Plane | None = EEL,
                 channels=None) -> Path:
    """Inputs ``channels`` (default every other one: the eel's pairs) of a trial (m, K) and
    centerline snapshots: the tracked displacement from the neutral output (p,) along the body
    (absolute positions would show mostly the mesh's few-mm neutral offsets). ``plane`` None (a
    recorded trial, whose outputs are not known to be points): each output's change over time."""
    fig, (a0, a1) = plt.subplots(1, 2, figsize=(11, 3.5))
    for i in range(0, inputs.shape[0], 2) if channels is None else channels:
        a0.plot(t, inputs[i], label=f"u{i}")
    a0.set_xlabel("t (s)")
    a0.set_ylabel("pressure (kPa)")
    a0.legend(fontsize=7)
    if plane is None:
        for i, row in enumerate(outputs - neutral[:, None]):
            a1.plot(t, row, lw=1, label=f"y{i}" if i < 10 else None)
        a1.set_xlabel("t (s)")
        a1.set_ylabel("output - first sample")
        a1.set_title("outputs")
        a1.legend(fontsize=6, ncol=2)
        fig.suptitle(title)
        return _save(fig, path)
    x, z = plane.split(neutral, outputs - neutral[:, None])
    for k in np.linspace(0, outputs.shape[1] - 1, 8).astype(int):
        a1.plot(x[:, k], z[:, k], "-o", ms=2, lw=1, color=plt.cm.viridis(k / outputs.shape[1]), label=f"t = {t[k]:.3g} s")
    a1.set_xlabel(plane.along_label)
    a1.set_ylabel(f"{plane.names[1]} - neutral {plane.names[1]} (mm)")
    a1.set_title("centerline snapshots")
    a1.legend(fontsize=6, ncol=2)
    fig.suptitle(title)
    return _save(fig, path)


def estimation_figure(summary: list[dict], path: Path, subtitle: str = "") -> Path:
    """The paper's Fig. 4: mean +- std of e_y vs r, per method and training-set size, open and closed loop."""
    sizes = sorted({s["n_trials"] for s in summary})
    laws = ("open", "closed")
    fig, axes = plt.subplots(len(laws), max(len(sizes), 1), figsize=(4 * max(len(sizes), 1), 6), squeeze=False)
    for i, law in enumerate(laws):
        for j, n in enumerate(sizes):
            ax = axes[i, j]
            for method, color in COLORS.items():
                rows = sorted((s for s in summary if s["method"] == method and s["n_trials"] == n and s["law"] == law),
                              key=lambda s: s["r"])
                if rows:
                    r = [s["r"] for s in rows]
                    ax.errorbar(r, [s["mean"] for s in rows], yerr=[s["std"] for s in rows], color=color, marker="o",
                                ms=3, capsize=2, label=method)
            ax.axhline(1.0, color="k", ls=":", lw=1)
            ax.set_yscale("log")
            ax.set_title(f"{law} loop, {n} training trial{'s' if n > 1 else ''}" + (f"\n{subtitle}" if subtitle else ""),
                         fontsize=10)
            ax.set_xlabel("r")
            ax.set_ylabel("e_y")
    axes[0, 0].legend(fontsize=8)
    return _save(fig, path)


def control_bars(labels: list[str], values: list[float], colors: list[str], title: str, path: Path) -> Path:
    """One bar per run; the figure grows with the number of bars and the longest (45-degree) label."""
    longest = max((len(x) for x in labels), default=0)
    fig, ax = plt.subplots(figsize=(max(5, 0.25 * len(labels) + 2), 2.8 + 0.045 * longest))
    ax.bar(range(len(labels)), values, color=colors)
    ax.axhline(1.0, color="k", ls=":", lw=1)
    ax.set_xticks(range(len(labels)), labels, rotation=45, ha="right", fontsize=7)
    ax.set_ylabel("e_r")
    ax.set_title(title)
    return _save(fig, path)


def pointwise_figure(curves: dict[str, np.ndarray], ylabel: str, title: str, path: Path) -> Path:
    """Per-point error along the body (point 0 at the head), one line per controller."""
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for name, v in curves.items():
        ax.plot(np.arange(len(v)), v, "-o", ms=3, color=COLORS.get(name.split()[0], None), label=name)
    ax.axhline(1.0, color="k", ls=":", lw=1) if ylabel.startswith("e_r") else None
    ax.set_xticks(range(0, max(len(v) for v in curves.values()), 2))
    n = max(len(v) for v in curves.values())
    ax.set_xlabel(f"output point (0 = head, {n - 1} = tail)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=7)
    return _save(fig, path)


def shown_points(n_points: int) -> list[int]:
    """The distinct output points a time-series figure shows: the first, the middle and the last.

    Returns
    -------
    list of int

    Examples
    --------
    >>> shown_points(20), shown_points(2), shown_points(1)
    ([0, 10, 19], [0, 1], [0])
    """
    last = n_points - 1
    return sorted({0, (last + 1) // 2, last})


def timeseries_figure(t, reference, runs: dict[str, np.ndarray], path: Path, title: str,
                      plane: Plane = EEL, names: dict[int, str] | None = None) -> Path:
    """The tracked coordinate over time at the points of :func:`shown_points`: the reference
    (black) and each controller. ``names`` says what each point is (the eel's head, middle and
    tail; a robot file's point by its position)."""
    coord, n = plane.across, plane.n
    points = shown_points(reference.shape[0] // n)
    names = names or {}
    fig, axes = plt.subplots(1, len(points), figsize=(4 * len(points), 3), sharey=False, squeeze=False)
    for ax, j in zip(axes[0], points):
        ax.plot(t, reference[n * j + coord], "k", lw=1.5, label="reference")
        for lab, y in runs.items():
            ax.plot(t, y[n * j + coord], lw=1, color=COLORS.get(lab.split()[0], None), label=lab)
        ax.set_title(f"point {j}" + (f": {names[j]}" if j in names else ""))
        ax.set_xlabel("t (s)")
    axes = axes[0]
    axes[0].set_ylabel(f"{plane.names[1]} (mm, centered)")
    axes[0].legend(fontsize=7)
    fig.suptitle(title)
    return _save(fig, path)


def sweep_figure(points: dict[str, list[tuple[float, float, float]]], xlabel: str, title: str, path: Path) -> Path:
    """e_r mean +- std over references against a swept setting; ``points[method] = [(x, mean, std)]``."""
    fig, ax = plt.subplots(figsize=(5, 3.5))
    for method, pts in points.items():
        pts = sorted(pts)
        x, m, sd = (np.array(v, float) for v in zip(*pts))
        ax.errorbar(x, m, yerr=sd, fmt="-o", capsize=3, color=COLORS.get(method), label=method)
    ax.axhline(1.0, color="k", ls=":", lw=1)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("e_r (mean +- std over references)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    return _save(fig, path)


def grouped_bars(values: dict[str, dict[str, float]], title: str, path: Path, order: list[str] | None = None) -> Path:
    """``values[group][label]``: bars per label (sorted, or in ``order``), one colour per group (e.g.
    experiment or weighting)."""
    labels = order if order is not None else sorted({lab for v in values.values() for lab in v})
    width = 0.8 / max(len(values), 1)
    fig, ax = plt.subplots(figsize=(max(5, 0.9 * len(labels) + 2), 3.5))
    for i, (group, v) in enumerate(values.items()):
        ax.bar(np.arange(len(labels)) + i * width, [v.get(lab, np.nan) for lab in labels], width, label=group)
    ax.axhline(1.0, color="k", ls=":", lw=1)
    ax.set_xticks(np.arange(len(labels)) + 0.4 - width / 2, labels, rotation=30, ha="right", fontsize=7)
    ax.set_ylabel("mean e_r")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    return _save(fig, path)


def z_exaggeration(neutral: np.ndarray, reference: np.ndarray, plane: Plane = EEL) -> float:
    """The amplification of a centerline plot across the body: the largest of 5, 2, 1 that keeps
    the reference's tracked coordinate (p, K) within half the body length (neutral (p,)). The
    eel's trials move the tail 6-84 mm (x5); the physical-robot references up to 800 mm (x1)."""
    z = max(float(np.abs(reference[plane.across::plane.n]).max()), 1e-9)
    return next((f for f in (5.0, 2.0) if f * z <= 0.5 * plane.length(neutral)), 1.0)


def _z_label(exaggerate: float, plane: Plane) -> str:
    z = plane.names[1]
    return f"{z} amplified x{exaggerate:g}" if exaggerate != 1 else f"{z} not amplified"


def overlay_figure(neutral, reference, runs: dict[str, np.ndarray], path: Path, title: str,
                   exaggerate: float | None = None, steps: np.ndarray | None = None, plane: Plane = EEL):
    """Centerlines at a few instants (default: 6 over the run; amplified across the body by
    :func:`z_exaggeration` unless given), reference black, controllers in color."""
    exaggerate = z_exaggeration(neutral, reference, plane) if exaggerate is None else exaggerate
    k_all = np.linspace(0, reference.shape[1] - 1, 6).astype(int) if steps is None else np.asarray(steps)
    fig, axes = plt.subplots(len(k_all), 1, figsize=(8, 1.2 * len(k_all)), sharex=True)
    xr, zr = plane.split(neutral, reference)
    lines = {lab: plane.split(neutral, y) for lab, y in runs.items()}
    for ax, k in zip(axes, k_all):
        ax.plot(xr[:, k], exaggerate * zr[:, k], "k-o", ms=2, lw=1.5, label="reference")
        for lab, (x, z) in lines.items():
            ax.plot(x[:, k], exaggerate * z[:, k], "-o", ms=2, lw=1, color=COLORS.get(lab.split()[0]), label=lab)
        ax.set_ylabel(f"step {k}", fontsize=7)
    axes[0].legend(fontsize=6, ncol=len(runs) + 1, loc="upper center")
    head_left = xr[0, 0] < xr[-1, 0]
    axes[-1].set_xlabel(f"{plane.along_label}, head at the {'left' if head_left else 'right'}; "
                        f"{_z_label(exaggerate, plane)}")
    axes[0].set_title(title)
    return _save(fig, path)


def heatmap_figure(matrix: np.ndarray, rows: list[str], cols: list[str], title: str, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(1.0 * len(cols) + 2.5, 0.5 * len(rows) + 1.5))
    im = ax.imshow(matrix, cmap="viridis_r", aspect="auto")
    for i in range(matrix.shape[0]):
        for j in range(matrix.shape[1]):
            if np.isfinite(matrix[i, j]):
                ax.text(j, i, f"{matrix[i, j]:.2f}", ha="center", va="center", fontsize=7, color="w")
    ax.set_xticks(range(len(cols)), cols, fontsize=7, rotation=30)
    ax.set_yticks(range(len(rows)), rows, fontsize=7)
    fig.colorbar(im, ax=ax, label="e_r")
    ax.set_title(title, fontsize=9)
    return _save(fig, path)


def inputs_figure(t, runs: dict[str, np.ndarray], u_max: float, path: Path, title: str,
                  channels=(1, 3, 5)) -> Path:
    """The inputs ``channels`` over time, one panel each, with the bound u_max dotted."""
    fig, axes = plt.subplots(len(channels), 1, figsize=(8, 1.2 + 1.3 * len(channels)), sharex=True, squeeze=False)
    axes = axes[:, 0]
    for ax, i in zip(axes, channels):
        for lab, u in runs.items():
            ax.plot(t, u[i], lw=1, color=COLORS.get(lab.split()[0]), label=lab)
        ax.axhline(u_max, color="k", ls=":", lw=0.8)
        ax.axhline(-u_max, color="k", ls=":", lw=0.8)
        ax.set_ylabel(f"u{i} (kPa)")
    axes[-1].set_xlabel("t (s)")
    axes[0].legend(fontsize=7)
    axes[0].set_title(title)
    return _save(fig, path)


def animation(neutral, reference, outputs, path: Path, title: str, frames: int = 30,
              exaggerate: float | None = None, plane: Plane = EEL) -> Path:
    """A GIF of a controlled centerline (green) against its reference (black); amplified as in
    :func:`overlay_figure`."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    exaggerate = z_exaggeration(neutral, reference, plane) if exaggerate is None else exaggerate

    fig, ax = plt.subplots(figsize=(7, 2.6))
    xr, zr = plane.split(neutral, reference)
    xc, zc = plane.split(neutral, outputs)
    (lr,) = ax.plot([], [], "k-o", ms=2, lw=1.5, label="reference")
    (lc,) = ax.plot([], [], "-o", ms=2, lw=1.2, color="tab:green", label="controlled")
    zmax = exaggerate * max(np.abs(zr).max(), np.abs(zc).max(), 1e-6)
    pad = 0.1 * max(plane.length(neutral), 1e-6)
    ax.set_xlim(min(xr.min(), xc.min()) - pad, max(xr.max(), xc.max()) + pad)
    ax.set_ylim(-1.1 * zmax, 1.1 * zmax)
    ax.set_xlabel(f"{plane.along_label}; {_z_label(exaggerate, plane)}")
    ax.legend(fontsize=7, loc="upper left")
    ks = np.linspace(0, outputs.shape[1] - 1, frames).astype(int)

    def draw(i):
        k = ks[i]
        lr.set_data(xr[:, k], exaggerate * zr[:, k])
        lc.set_data(xc[:, k], exaggerate * zc[:, k])
        ax.set_title(f"{title}  (step {k})", fontsize=8)
        return lr, lc

    FuncAnimation(fig, draw, frames=len(ks), blit=False).save(path, writer=PillowWriter(fps=6), dpi=80)
    plt.close(fig)
    return path
