"""How linear is the testbench? Smooth against ribbed chambers at their calibrated A_H.

For each chamber design: calibrate A_H to the target static bend, then run a trial
at full amplitude and at a small fraction of it (scaled back up); the relative
difference of the z outputs is how far the response is from linear, i.e. the
model error a linear ROM cannot remove. Also prints the small-load bend gain and
the largest displacement of any node (skin ballooning).

    python benchmarks/bench_linearity.py [--trial 36] [--steps 300] [--target 5,15]

Described in docs/differences.md (ribbed chambers).
"""

from __future__ import annotations

import argparse
import os
import platform

import numpy as np

from eelrom.errors import EelromError
from eelrom.mesh.geometry import build_mesh
from eelrom.fem.robot_mesh import output_matrix
from eelrom.fem.params import Dataset, EelGeometry, MeshSizes
from eelrom.fem.trials import build_simulator, calibrate_high_amplitude, trial_inputs


def run(mesh, u: np.ndarray, scale: float):
    """Centered outputs (p, K) divided by ``scale`` and the largest nodal displacement (mm)."""
    sim = build_simulator(mesh)
    c_out = output_matrix(mesh)
    y0 = c_out @ sim.state.x
    ys, moved = [np.zeros(len(y0))], 0.0
    for k in range(u.shape[1] - 1):
        sim.step(scale * u[:, k])
        ys.append((c_out @ sim.state.x - y0) / scale)
        moved = max(moved, float(np.abs(sim.state.x - mesh.nodes.ravel()).max()))
    return np.array(ys).T, moved


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trial", type=int, default=36)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--target", default="5,15", help="calibration targets (deg)")
    ap.add_argument("--small", type=float, default=0.02, help="fraction of the inputs for the linear reference")
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores; trial {args.trial}, "
          f"{args.steps} steps, linear reference at {args.small:g} x the inputs")
    designs = {"smooth": EelGeometry(chamber_ribs=0), "ribbed": EelGeometry()}
    for name, geometry in designs.items():
        mesh = build_mesh(geometry, MeshSizes(size=75.0, size_chamber=30.0 if name == "ribbed" else 38.0))
        for target in (float(t) for t in args.target.split(",")):
            try:
                cal = calibrate_high_amplitude(build_simulator(mesh), mesh, geometry, target)
            except EelromError as exc:
                print(f"{name:6s} {mesh.n_dof:6d} DOF, target {target:4.1f} deg: {exc}")
                continue
            u = trial_inputs(args.trial, cal["amplitude_high"], Dataset(), args.steps, 0.01)
            try:
                y_full, moved = run(mesh, u, 1.0)
            except EelromError as exc:
                print(f"{name:6s} target {target:4.1f} deg, A_H {cal['amplitude_high']:.1f} kPa: trial fails ({exc})")
                continue
            y_lin, _ = run(mesh, u, args.small)
            z = slice(1, None, 2)
            dev = np.linalg.norm(y_full[z] - y_lin[z]) / np.linalg.norm(y_lin[z])
            print(f"{name:6s} {mesh.n_dof:6d} DOF, target {target:4.1f} deg: A_H {cal['amplitude_high']:6.1f} kPa, "
                  f"small-load gain {cal['small_load_gain']:.3f} deg/kPa, largest nodal motion "
                  f"{moved:5.1f} mm, departure from linear {dev:.3f}", flush=True)


if __name__ == "__main__":
    main()
