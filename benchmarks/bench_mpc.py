"""MPC per-step solve time: eelrom's condensed QP and active-set solver against DAQP and cvxpy, same run.

r = 18, p = 40, six antagonistic inputs (three independent), |u| <= u_max, a
receding-horizon loop on the ROM itself tracking a feasible reference, and one
whose reference is too large, so most planned inputs sit at a bound (as ERA's
controllers do on the eel). The same QPs go to DAQP set up once and warm-started
by its own working set. cvxpy is
written with parameters (x0, reference, previous input) so it is compiled once,
then solved with Clarabel and with OSQP (polished, tight tolerances). The same
condensed QPs also go through qpsolvers' backends (DAQP cold, ProxSuite, OSQP
polished, Clarabel, HiGHS) to show which are exact on this problem and how fast.

    python benchmarks/bench_mpc.py [--steps 200] [--cvxpy-steps 10] [--horizons 50,499]
        [--first auto|active-set|daqp] [--backends daqp,proxqp,...]

``--first active-set --horizons 50,100,150,300 --backends '' --cvxpy-steps 0`` times the
active-set method against DAQP where the MPC would pick DAQP, the measurement behind
``MPC.DAQP_MAX_VARIABLES``.

At small T the dense H stays in cache and is used as it is; above ``MPC.DENSE_H_BYTES`` the
products ``H v`` go through the model and ``-H^-1 f`` through a Riccati recursion. The script
prints both beside DAQP on the same QPs.
eelrom's first time is its whole step (the QP's linear term, the QP, the mapping to inputs);
the second line per loop times its QP alone, in the loop and replayed back to back as DAQP's
time is.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
import warnings

import numpy as np

from eelrom.control import MPC, antagonistic_map
from eelrom.rom import LinearROM


def test_rom(r=18, p=40, seed=0) -> LinearROM:
    """A lightly damped second-order ROM like a LOpInf model of the eel (r/2 modes, position outputs)."""
    rng = np.random.default_rng(seed)
    k = r // 2
    freqs = np.linspace(0.5, 6.0, k) * 2 * np.pi
    ac = np.block([[np.zeros((k, k)), np.eye(k)], [-np.diag(freqs**2), -np.diag(0.05 * freqs)]])
    bc = np.vstack([np.zeros((k, 6)), rng.standard_normal((k, 6))])
    from eelrom.rom import zero_order_hold

    ad, bd = zero_order_hold(ac, bc, 0.01)
    c = np.hstack([rng.standard_normal((p, k)), np.zeros((p, k))])
    return LinearROM(ad, bd, c, np.zeros((p, 6)), 0.01)


def reference(rom, steps, amp, seed=1):
    t = np.arange(steps) * 0.01
    w = amp * np.stack([np.sin(2 * np.pi * 1.0 * t + ph) for ph in (0, 2.1, 4.2)])
    return rom.simulate(antagonistic_map(6) @ w)


def run_eelrom(rom, horizon, steps, u_max, weights, amp=1.5, dense=False, first="auto"):
    """A receding-horizon loop on the ROM: per-solve seconds, setup seconds, failures, the QPs' f, the plans.

    ``dense``: the active-set solver's products ``H v`` and ``H^-1 f`` with the assembled H and
    H^-1 instead of through the model. ``first``: the QP method that goes first ("auto": the
    MPC's choice by size, or "active-set" or "daqp")."""
    t0 = time.perf_counter()
    mpc = MPC(rom, horizon=horizon, output_weights=weights[0], input_weight=weights[1], rate_weight=weights[2],
              u_max=u_max)
    if first != "auto":
        mpc.qp.method = first
    if dense:
        mpc.qp.use_dense_products()
    setup = time.perf_counter() - t0
    solve, qp_seconds = mpc.qp.solve, []

    def timed(f, guess):  # the QP alone, as DAQP is timed: the step's f and the mapping left out
        t1 = time.perf_counter()
        out = solve(f, guess)
        qp_seconds.append(time.perf_counter() - t1)
        return out

    mpc.qp.solve = timed
    yref = reference(rom, steps + horizon + 1, amp * u_max)
    x, u_prev, fs, ws = np.zeros(rom.r), np.zeros(6), [], []
    for k in range(steps):
        fs.append(mpc.gradient(x, yref[:, k + 1:k + 1 + horizon], u_prev))
        u = mpc.solve(x, yref[:, k + 1:k + 1 + horizon], u_prev)
        ws.append(np.linalg.lstsq(mpc.input_map, u, rcond=None)[0].T.ravel())  # the plan in the QP variables
        u_prev = u[:, 0]
        x = rom.A @ x + rom.B @ u_prev
    mpc.qp_seconds = np.array(qp_seconds)
    return np.array(mpc.stats.seconds), setup, mpc.stats.failures, mpc, fs, ws


def run_daqp_warm(mpc, fs, ws, u_max):
    """The previous solver: one DAQP model, set up once, ``update(f)`` and solve each step (its own warm start).

    Returns per-solve seconds and the worst relative objective gap to eelrom's plans."""
    import daqp

    h, n = mpc.H, mpc.H.shape[0]
    lim = np.full(n, u_max)
    model = daqp.Model()
    model.setup(h, fs[0], np.zeros((0, n)), lim, -lim)
    times, gaps = [], []
    for f, w_ref in zip(fs, ws):
        t0 = time.perf_counter()
        model.update(f=f)
        w = np.asarray(model.solve()[0])
        times.append(time.perf_counter() - t0)
        ref, val = 0.5 * w_ref @ h @ w_ref + f @ w_ref, 0.5 * w @ h @ w + f @ w
        gaps.append((ref - val) / max(abs(val), 1e-12))  # > 0: eelrom worse than DAQP
    return np.array(times), float(np.max(gaps))


def replay_eelrom(mpc, fs):
    """eelrom's QP solver on the loop's QPs replayed back to back, as DAQP warm is timed (caches
    hot, nothing else between solves), warm-started as the loop does: per-solve seconds."""
    mpc.reset()
    qp, nw, active, times = mpc.qp, mpc.nw, None, []
    for f in fs:
        guess = None if active is None else np.concatenate([active[nw:], active[-nw:]])
        t0 = time.perf_counter()
        active = qp.solve(f, guess).active
        times.append(time.perf_counter() - t0)
    return np.array(times)


def run_backends(rom, horizon, steps, u_max, weights, solvers):
    """The same condensed QPs (eelrom's H and per-step f along its closed loop) through qpsolvers' backends.

    Reports median time per solve and the worst objective gap to eelrom's warm-started
    answer (relative), i.e. whether a backend is exact on this problem."""
    if not solvers:
        return {}
    import qpsolvers

    _, _, _, mpc, fs, ws = run_eelrom(rom, horizon, steps, u_max, weights)
    h, n = mpc.H, mpc.H.shape[0]
    lim = np.full(n, u_max)

    def obj(w, f):
        return 0.5 * w @ h @ w + f @ w

    out = {}
    opts = {"osqp": dict(eps_abs=1e-9, eps_rel=1e-9, polish=True, max_iter=200000),
            "proxqp": dict(eps_abs=1e-9), "clarabel": {}, "daqp": {}, "highs": {}, "piqp": {}}
    for name in solvers:
        if name not in qpsolvers.available_solvers:
            out[name] = None
            continue
        times, gaps = [], []
        for f, w_ref in zip(fs, ws):
            t0 = time.perf_counter()
            w = qpsolvers.solve_qp(h, f, lb=-lim, ub=lim, solver=name, **opts.get(name, {}))
            times.append(time.perf_counter() - t0)
            ref = obj(w_ref, f)
            gaps.append(np.inf if w is None else abs(obj(w, f) - ref) / max(abs(ref), 1e-12))
        out[name] = (float(np.median(times)), float(np.max(gaps)))
    return out


def run_cvxpy(rom, horizon, steps, u_max, weights, solver):
    import cvxpy as cp

    w_y, c_u, c_du = weights
    x0, yr, up = cp.Parameter(rom.r), cp.Parameter((rom.p, horizon)), cp.Parameter(rom.m)
    u = cp.Variable((rom.m, horizon))
    x = cp.Variable((rom.r, horizon + 1))
    cons = [x[:, 0] == x0, cp.abs(u) <= u_max, x[:, 1:] == rom.A @ x[:, :-1] + rom.B @ u]
    cons += [u[2 * j + 1, :] == -u[2 * j, :] for j in range(3)]
    du = cp.hstack([cp.reshape(u[:, 0] - up, (rom.m, 1), order="F"), u[:, 1:] - u[:, :-1]])
    err = rom.C @ x[:, 1:] - yr
    cost = cp.sum(cp.multiply(np.tile(w_y[:, None], (1, horizon)), cp.square(err))) \
        + c_u * cp.sum_squares(u) + c_du * cp.sum_squares(du)
    prob = cp.Problem(cp.Minimize(cost), cons)
    yref = reference(rom, steps + horizon + 1, 1.5 * u_max)
    xs, u_prev = np.zeros(rom.r), np.zeros(6)
    times = []
    kwargs = {"solver": solver}
    if solver == "OSQP":
        kwargs.update(eps_abs=1e-8, eps_rel=1e-8, polishing=True, max_iter=100000)
    for k in range(steps):
        x0.value, yr.value, up.value = xs, yref[:, k + 1:k + 1 + horizon], u_prev
        t0 = time.perf_counter()
        prob.solve(**kwargs)
        times.append(time.perf_counter() - t0)
        u_prev = u.value[:, 0]
        xs = rom.A @ xs + rom.B @ u_prev
    return np.array(times)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--cvxpy-steps", type=int, default=10)
    ap.add_argument("--horizons", default="50,499")
    ap.add_argument("--backends", default="daqp,proxqp,osqp,clarabel,highs", help="qpsolvers backends to compare")
    ap.add_argument("--backend-steps", type=int, default=10)
    ap.add_argument("--first", default="auto", choices=["auto", "active-set", "daqp"],
                    help="the QP method eelrom tries first (auto: by size, MPC.DAQP_MAX_VARIABLES)")
    ap.add_argument("--saturated-amplitude", type=float, default=3000.0,
                    help="reference amplitude (in units of u_max) of the saturated loop")
    args = ap.parse_args()
    warnings.filterwarnings("ignore", message="Converted matrix")  # qpsolvers: dense H given to sparse backends
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}")
    rom = test_rom()
    # the study's weights: c_z = 0.6 on z only, c_u = 1500 and c_du = 1600 on inputs whose bound is 0.1;
    # the bound is 1, so the input weights scale by (0.1 / 1)^2
    u_max = 1.0
    weights = (np.tile([0.0, 0.6], 20), 1500 * (0.1 / u_max) ** 2, 1600 * (0.1 / u_max) ** 2)
    for horizon in (int(h) for h in args.horizons.split(",")):
        for label, amp in (("tracking", 1.5), ("saturated", args.saturated_amplitude)):
            t, setup, fails, mpc, fs, ws = run_eelrom(rom, horizon, args.steps, u_max, weights, amp, first=args.first)
            t_dense = run_eelrom(rom, horizon, args.steps, u_max, weights, amp, dense=True, first=args.first)[0]
            td, gap = run_daqp_warm(mpc, fs, ws, u_max)
            at_bound = np.mean([np.mean(np.abs(w) >= u_max * (1 - 1e-9)) for w in ws])
            print(f"T = {horizon:3d} {label:9s} ({100 * at_bound:3.0f}% of inputs at a bound): eelrom median "
                  f"{1e3 * np.median(t):7.3f} ms, p99 {1e3 * np.percentile(t, 99):7.3f} ms (setup {setup:.2f} s, "
                  f"{fails} failures, {mpc.qp.fallbacks} DAQP fallbacks, {args.steps} steps); with dense H, H^-1 "
                  f"{1e3 * np.median(t_dense):7.3f} ms; DAQP warm median "
                  f"{1e3 * np.median(td):7.3f} ms -> {np.median(td) / np.median(t):5.1f}x; objective gap {gap:.1e}",
                  flush=True)
            qp, tr = mpc.qp_seconds, replay_eelrom(mpc, fs)
            print(f"{'':26s} the QP alone: eelrom median {1e3 * np.median(qp):7.3f} ms in the loop, "
                  f"{1e3 * np.median(tr):7.3f} ms replayed as DAQP is; DAQP warm {1e3 * np.median(td):7.3f} ms "
                  f"-> {np.median(td) / np.median(tr):5.1f}x ({mpc.qp.method} first)", flush=True)
            if label == "tracking":
                t_tracking = t
        # the same QPs through qpsolvers, each backend set up from scratch every step (no reuse)
        backends = [b for b in args.backends.split(",") if b]
        for name, res in run_backends(rom, horizon, args.backend_steps, u_max, weights, backends).items():
            print(f"          qpsolvers/{name:9s} " + ("not installed" if res is None else
                  f"median {1e3 * res[0]:9.2f} ms, worst objective gap to eelrom {res[1]:.1e}"), flush=True)
        # OSQP at tight tolerances takes tens of seconds per solve already at T = 50; skip it beyond
        for solver in (() if not args.cvxpy_steps else ("CLARABEL", "OSQP") if horizon <= 100 else ("CLARABEL",)):
            try:
                tc = run_cvxpy(rom, horizon, args.cvxpy_steps, u_max, weights, solver)
            except Exception as exc:  # a missing solver is reported, not fatal
                print(f"          cvxpy/{solver}: not run ({exc})")
                continue
            print(f"          cvxpy/{solver:8s} median {1e3 * np.median(tc):9.2f} ms  -> eelrom is "
                  f"{np.median(tc) / np.median(t_tracking):7.0f}x faster", flush=True)


if __name__ == "__main__":
    main()
