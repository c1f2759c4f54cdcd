"""Runners of the model stages: POD bases, ROMs, and their estimation error on the test trials."""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from ..config import Plan
from ..errors import EelromError
from ..store import Artifact, ArtifactRef, ArtifactStore
from ..rom.methods import METHODS
from .jobs import EstimateJob, Job, PodJob, RomJob, stage_jobs
from .mesh_simulate import centered_trial


def make_pod(store: ArtifactStore, job: Job, force: bool, log: Callable[[str], None]) -> None:
    """The POD runner: the streamed POD basis of the job's training trials' states."""
    from ..rom.basis import pod_basis

    cfg = PodJob.model_validate(job.config)
    arts = [store.open(job.upstream[f"trial{t}"]) for t in cfg.trials]
    loaders = [lambda a=a: centered_trial(a)["states"] for a in arts]
    basis = pod_basis(loaders, cfg.rank, cfg.per_trial_rank)
    with store.writer(job.ref, config=job.config, upstream={k: r.key for k, r in job.upstream.items()},
                      force=force) as w:
        w.write("vectors", basis.vectors, ("dof", "mode"))
        w.write("values", basis.values, ("mode",))


def make_rom(store: ArtifactStore, job: Job, force: bool, log: Callable[[str], None]) -> None:
    """The train stage's runner: one ROM (method, r, training trials) fitted to the centered trials,
    on the job's POD basis where the method projects."""
    from ..estimation import input_span
    from ..rom.basis import PODBasis

    cfg = RomJob.model_validate(job.config)
    method, r, opts = cfg.method, cfg.r, cfg.options
    arts = [store.open(job.upstream[f"trial{t}"]) for t in cfg.trials]
    data = [centered_trial(a, states=False) for a in arts]
    # states are loaded one trial at a time, when a fit projects them; output-only recordings give
    # their outputs instead (DMDc's snapshots; LOpInf was refused when the job was made)
    with_states = all("states" in a for a in arts)
    states = [lambda a=a: centered_trial(a)["states"] for a in arts] if with_states else [d["outputs"] for d in data]
    dt = float(arts[0].load("time")[1] - arts[0].load("time")[0])
    us, ys = [d["inputs"] for d in data], [d["outputs"] for d in data]
    basis = None
    if "pod" in job.upstream:
        pod = store.open(job.upstream["pod"])
        basis = PODBasis(pod.load("vectors"), pod.load("values"))
    t0 = time.perf_counter()
    try:
        rom = METHODS[method].fit(states, us, ys, dt, r, basis, opts)
    except ValueError as exc:
        raise EelromError(f"{method} r = {r} on trials {cfg.trials}: {exc}") from None
    seconds = time.perf_counter() - t0
    k = input_span(us).shape[1]
    if k < us[0].shape[0]:
        log(f"{method} r = {r} on trials {cfg.trials}: the training inputs span {k} input directions (of "
            f"{us[0].shape[0]} channels); the ROM learns no response to inputs outside them")
    write_rom(store, job, rom, force, {"train_seconds": seconds, "input_span_rank": k})


def write_rom(store: ArtifactStore, job: Job, rom, force: bool, meta: dict) -> None:
    with store.writer(job.ref, config=job.config, upstream={k: r.key for k, r in job.upstream.items()},
                      force=force) as w:
        w.write("A", rom.A, ("state", "state_in"))
        w.write("B", rom.B, ("state", "input"))
        w.write("C", rom.C, ("output", "state"))
        w.write("D", rom.D, ("output", "input"))
        w.attrs.update({"method": rom.method, "r": rom.r, "dt": rom.dt, "trials": job.config["trials"],
                        "rom": rom.metadata, "meta": meta})


def load_rom(art: Artifact):
    from ..rom import LinearROM

    return LinearROM(art.load("A"), art.load("B"), art.load("C"), art.load("D"), art.attrs["dt"],
                     art.attrs["method"], {**art.attrs.get("rom", {}), "trials": art.attrs["trials"],
                                           "key": art.ref.key})


def make_estimate(store: ArtifactStore, job: Job, force: bool, log: Callable[[str], None]) -> None:
    """The estimate stage's runner: a ROM's open- and closed-loop output error e_y (and per point) on
    every trial it was not trained on, with the share of each trial's input outside the training span."""
    from ..estimation import closed_loop, input_span, kalman_gain, luenberger_gain, open_loop, outside_fraction
    from ..estimation.evaluate import pointwise_error, relative_error
    from ..estimation.observer import default_poles

    cfg = EstimateJob.model_validate(job.config)
    rom_art = store.open(job.upstream["rom"])
    rom = load_rom(rom_art)
    tests = cfg.test_trials
    arts = [store.open(job.upstream[f"trial{t}"]) for t in tests]
    train_arts = training_trials(store, rom_art)
    _check_same_dataset(rom_art, train_arts, arts)
    span = input_span(a.load("inputs") for a in train_arts)
    gain, note = None, ""
    if "closed" in cfg.laws:
        try:
            if cfg.observer == "kalman":
                gain = kalman_gain(rom, cfg.process_noise, cfg.measurement_noise)
            else:
                gain = luenberger_gain(rom, default_poles(rom.r, *cfg.poles))
        except EelromError as exc:
            note = str(exc)  # recorded; the closed-loop errors are NaN for this ROM
    e_y = np.full((len(cfg.laws), len(tests)), np.nan)
    per_point = np.full((len(cfg.laws), len(tests), rom.p // 2), np.nan)
    outside = np.array([outside_fraction(a.load("inputs"), span) for a in arts])
    with np.errstate(over="ignore", invalid="ignore"):  # unstable ROMs overflow open loop: e_y = inf is a result
        for j, art in enumerate(arts):
            d = centered_trial(art, states=False)
            for i, law in enumerate(cfg.laws):
                if law == "open":
                    est = open_loop(rom, d["inputs"])
                elif gain is not None:
                    est = closed_loop(rom, d["inputs"], d["outputs"], gain)
                else:
                    continue
                e_y[i, j] = relative_error(d["outputs"], est)
                if rom.p % 2 == 0:  # (x, z) pairs per output point
                    per_point[i, j] = pointwise_error(d["outputs"], est)
    with store.writer(job.ref, config=job.config, upstream={k: r.key for k, r in job.upstream.items()},
                      force=force) as w:
        w.write("test_trials", np.array(tests), ("trial",))
        w.write("e_y", e_y, ("law", "trial"))
        w.write("e_y_point", per_point, ("law", "trial", "point"))
        w.write("input_outside", outside, ("trial",))
        w.attrs.update({"method": rom.method, "r": rom.r, "trials": rom_art.attrs["trials"], "laws": list(cfg.laws),
                        "rom_key": rom_art.ref.key, "observer_note": note, "input_span_rank": int(span.shape[1])})


def _dataset_identity(art: Artifact) -> str:
    """What makes trials of one dataset: the simulate config without the trial number (a recorded
    trial: without its file; a scheduled trial: without the schedule, whose entries are the trials'
    own inputs, so that a schedule can grow), and its upstream keys."""
    from ..config import canonical_json

    cfg = {k: (True if k == "recorded" else v) for k, v in art.config.items() if k != "trial"}
    if isinstance(cfg.get("trials"), dict) and cfg["trials"].get("schedule"):
        cfg["trials"] = {**cfg["trials"], "schedule": True}
    return canonical_json({"config": cfg, "upstream": art.attrs.get("upstream", {})})


def training_trials(store: ArtifactStore, rom_art: Artifact) -> list[Artifact]:
    """The simulate artifacts a ROM was trained on, in its training order."""
    return [store.open(ArtifactRef("simulate", rom_art.upstream_key(f"trial{t}"), "eelrom simulate"))
            for t in rom_art.attrs["trials"]]


def _check_same_dataset(rom_art: Artifact, train_arts: list[Artifact], test_arts: list[Artifact]) -> None:
    """Refuse to test a ROM on trials of another dataset, or on its own training trials."""
    train_keys = [a.ref.key for a in train_arts]
    ident = {_dataset_identity(a) for a in train_arts}
    for a in test_arts:
        if a.ref.key in train_keys:
            raise EelromError(f"ROM {rom_art.ref.key} was trained on trial {a.attrs['trial']}; it is not a test trial")
        if _dataset_identity(a) not in ident:
            raise EelromError(f"ROM {rom_art.ref.key} was trained on another dataset (mesh or simulation config) "
                              f"than trial {a.attrs['trial']} ({a.ref.key}); retrain it on this dataset")


def _estimate_rows(arts: list[Artifact]) -> list[dict]:
    from ..estimation import coverage

    rows = []
    for art in arts:
        e, outside = art.load("e_y"), art.load("input_outside")
        for i, law in enumerate(art.attrs["laws"]):
            for j, t in enumerate(art.load("test_trials")):
                rows.append({"method": art.attrs["method"], "r": art.attrs["r"], "trials": art.attrs["trials"],
                             "law": law, "test_trial": int(t), "e_y": float(e[i, j]),
                             "input_outside": float(outside[j]), "inputs": coverage(outside[j]), "key": art.ref.key})
    return rows


def estimation_rows(plan: Plan, store: ArtifactStore) -> list[dict]:
    """One row per (ROM, law, test trial) over the complete estimate artifacts of a plan."""
    return _estimate_rows([store.open(j.ref) for j in stage_jobs(plan, "estimate")["estimate"] if store.exists(j.ref)])


def make_estimate_table(store: ArtifactStore, job: Job, force: bool, log: Callable[[str], None]) -> None:
    """The whole estimation study as one table: columns (row,) that xarray opens as a Dataset."""
    rows = _estimate_rows([store.open(r) for r in job.upstream.values()])
    with store.writer(job.ref, config=job.config, upstream={k: r.key for k, r in job.upstream.items()},
                      force=force) as w:
        w.write("method", np.array([r["method"] for r in rows]), ("row",))
        w.write("r", np.array([r["r"] for r in rows]), ("row",))
        w.write("training_trials", np.array([",".join(map(str, r["trials"])) for r in rows]), ("row",))
        w.write("n_training_trials", np.array([len(r["trials"]) for r in rows]), ("row",))
        w.write("test_trial", np.array([r["test_trial"] for r in rows]), ("row",))
        w.write("law", np.array([r["law"] for r in rows]), ("row",))
        w.write("e_y", np.array([r["e_y"] for r in rows]), ("row",))
        w.write("input_outside", np.array([r["input_outside"] for r in rows]), ("row",))
        w.write("estimate_key", np.array([r["key"] for r in rows]), ("row",))
        w.attrs["summary"] = estimation_summary(rows)


def finite_stats(values) -> tuple[float, float, int]:
    """Mean and standard deviation of the finite ``values``, and their count; NaN, NaN, 0 when
    none is finite (an e_y is NaN where a ROM's prediction diverged).

    Returns
    -------
    (float, float, int)
    """
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    return (float(v.mean()), float(v.std()), len(v)) if len(v) else (float("nan"), float("nan"), 0)


def estimation_summary(rows: list[dict], inputs: str | None = None) -> list[dict]:
    """Mean and standard deviation of e_y per (method, number of training trials, r, law).

    ``inputs='inside'`` or ``'outside'`` keeps only the test trials whose inputs lie inside
    (or outside) the span of their ROM's training inputs (:func:`eelrom.estimation.coverage`).
    """
    if inputs not in (None, "inside", "outside"):
        raise ValueError(f"inputs must be None, 'inside' or 'outside', got {inputs!r}")
    groups: dict[tuple, list[float]] = {}
    for row in rows:
        if inputs in (None, row["inputs"]):
            groups.setdefault((row["method"], len(row["trials"]), row["r"], row["law"]), []).append(row["e_y"])
    out = []
    for (method, n, r, law), vals in sorted(groups.items()):
        mean, std, count = finite_stats(vals)
        out.append({"method": method, "n_trials": n, "r": r, "law": law, "mean": mean, "std": std, "count": count})
    return out
