"""The HTML report: figures and tables from the complete artifacts of a plan.

Every section names the store keys of the artifacts it used. Sections whose
artifacts are missing say so instead of failing, so a partial run still gives
a report of what exists.
"""

from __future__ import annotations

import html
import re
import time
from pathlib import Path

import numpy as np

from .. import __version__, stages
from ..config import Plan
from ..estimation import OUTSIDE, input_span, outside_fraction
from ..parallel import format_duration
from ..store import ArtifactRef, ArtifactStore
from . import figures as fg

PAPER = [
    ("LOpInf e_r, feasible test references, r = 18, 1-3 training trials (Fig. 5b)", "0.45 +- 0.08"),
    ("DMDc and ERA e_r, feasible test references, r = 18, 1 training trial (Fig. 5b)", "about 1"),
    ("best-case LOpInf e_r,0 (head) / e_r,19 (tail), references from its training trials (Fig. 5d.i)",
     "0.60 / 0.28"),
    ("DMDc open-loop e_y, 3 trials, r = 2 / r = 4", "2946.6 +- 3601.7 / 2150.3 +- 2665.9"),
    ("LOpInf open-loop e_y, 3 trials, r = 18 (all other ROMs: about 1 or above)", "below 1 (Fig. 4a.iii)"),
    ("beyond the paper: LOpInf e_r, feasible test references, r = 18, 4 training trials (the study's 3 and a "
     "single-segment trial, which adds the input direction they miss)", "not studied"),
]


def _label(c: dict) -> str:
    return f"{c['method']} r={c['r']} {c['trials']}"


def plant_name(job) -> str:
    """The name of the robot a control run ran against ("nominal" without a plant entry)."""
    return job.config.get("plant", {}).get("name", "nominal")


def plant_results(store: ArtifactStore, jobs: list) -> dict[str, dict[str, list[float]]]:
    """``e_r`` of the complete runs of ``jobs`` by controller label, then by plant, in plan order.

    Returns
    -------
    {controller: {plant: [e_r, ...]}}
    """
    out: dict[str, dict[str, list[float]]] = {}
    for job in jobs:
        plants = out.setdefault(_label(job.config["controller"]), {})
        values = plants.setdefault(plant_name(job), [])
        if store.exists(job.ref):
            values.append(float(store.open(job.ref).attrs["e_r"]))
    return out


def held_note(store: ArtifactStore, jobs: list) -> str:
    """A sentence naming the controllers of ``jobs``' complete runs that were held at zero input
    (their check on the nominal robot scored no better than ``control.check_threshold``), or "".

    Returns
    -------
    str
    """
    held: dict[str, tuple] = {}
    for job in jobs:
        if store.exists(job.ref) and (a := store.open(job.ref).attrs).get("held"):
            held[_label(a["controller"])] = (a["controller"]["trials"][0], a["check_e_r"],
                                             job.config["mpc"]["check_threshold"])
    if not held:
        return ""
    return ("Held at zero input in every run (each controller first tracks its ROM's first training trial on "
            "the nominal robot; these scored e_r at or above control.check_threshold there): "
            + "; ".join(f"{c} (trial {t}: e_r {e:.3f}, threshold {th:g})" for c, (t, e, th) in held.items()) + ".")


def centerline_plane(mesh, axis: str) -> fg.Plane:
    """The plane the centerline figures draw: the tracked ``axis`` across the body against the
    other output coordinate along which the output points spread most (the eel: z against x)."""
    across, n = stages.tracked_layout(mesh, axis)
    axes = [int(a) for a in mesh.output_axes]
    others = [i for i in range(n) if i != across]
    if not others:
        return fg.Plane(along=None, across=across, n=n, names=("point", axis))
    along = max(others, key=lambda i: np.ptp(mesh.output_points[:, axes[i]]))
    return fg.Plane(along=along, across=across, n=n, names=("xyz"[axes[along]], axis))


def input_channels(mesh, side: int = 1) -> list[int]:
    """The independent inputs: input ``side`` (0 or 1) of each antagonistic pair, then the unpaired."""
    paired = {int(i) for i in mesh.input_pairs.ravel()}
    return [int(p[side]) for p in mesh.input_pairs] + [i for i in range(mesh.n_inputs) if i not in paired]


def build_report(plan: Plan, store: ArtifactStore, out: Path) -> Path:
    """Write ``out/index.html`` and its figures from what the store holds of ``plan``.

    Returns
    -------
    Path
        The index page.
    """
    out.mkdir(parents=True, exist_ok=True)
    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    ours: dict[str, str] = {}
    sections = _testbench_sections(plan, store, fig_dir)
    sections += _estimation_sections(plan, store, fig_dir, ours)
    try:
        experiments = stages.control_experiments(plan)
    except Exception as exc:  # an impossible control config: say it in the report
        experiments = []
        sections.append(_section("Control", html.escape(str(exc))))
    sections += _control_sections(plan, store, fig_dir, experiments)
    sections.append(_compute_section(plan, store))
    ours.update(_paper_control_numbers(store, [j for _, jobs in experiments for j in jobs]))
    comp = _table(["quantity", "paper", "eelrom (this store)"], [[q, p, ours.get(q, "not run")] for q, p in PAPER])
    sections.insert(0, _section("Paper vs eelrom", "numbers the paper reports beside eelrom's from this store", [], comp))
    index = out / "index.html"
    index.write_text(_link_svgs(_page(plan, store, sections), fig_dir))
    return index


def _testbench_sections(plan: Plan, store: ArtifactStore, fig_dir: Path) -> list[str]:
    """The mesh and the first three trials.

    Returns
    -------
    list of str
    """
    sections = []
    mesh_jobs = stages.mesh_jobs(plan)  # none for a recorded dataset
    mesh_ref = mesh_jobs[0].ref if mesh_jobs else None
    plane, channels = (None, None) if plan.simulate.recorded else (fg.EEL, None)
    if mesh_ref is not None and store.exists(mesh_ref):
        m = store.open(mesh_ref)
        mesh = stages.load_mesh(m)
        plane, channels = centerline_plane(mesh, plan.control.tracked_axis), input_channels(mesh, 0)
        fg.mesh_figure(mesh, fig_dir / "mesh.png")
        s = m.attrs["summary"]
        quality = ("" if s.get("quality_mean") is None else f", quality (minSICN) min {s['quality_min']:.2g}, "
                   f"mean {s['quality_mean']:.3f}, {s['quality_below_0.1']} tetrahedra below 0.1")
        quality += "".join(f"; chamber {n}: its solid {f['volume_solid']:.4g} mm³ and {f['area_solid']:.4g} mm² "
                           f"against the part's cavity {f['volume_cavity']:.4g} mm³ and {f['area_cavity']:.4g} mm² "
                           "(the walls are the cavity's)" for n, f in s.get("cavity_fit", {}).items())
        sections.append(_section("The testbench mesh", f"mesh {mesh_ref.key}: {s['nodes']} nodes, {s['dof']} DOF, "
                                 f"{s['tets']} tetrahedra" + quality, ["mesh.png"]))
    trial_imgs, trial_keys = [], []
    for job in stages.simulate_jobs(plan)[:3]:
        if store.exists(job.ref):
            a = store.open(job.ref)
            name = f"trial{a.attrs['trial']}.png"
            title = (f"trial {a.attrs['trial']}: recorded, {Path(a.attrs['recorded_from']).name}"
                     if "recorded_from" in a.attrs else
                     f"trial {a.attrs['trial']}: f = {a.attrs['frequency']} Hz, pattern {a.attrs['pattern']}, "
                     f"A_H = {a.attrs['amplitude_high']:.3g} kPa ({a.attrs['amplitude_high_source']})")
            u = a.load("inputs")
            fg.trial_figure(a.load("time"), u, a.load("outputs"), a.load("neutral_output"), title,
                            fig_dir / name, plane, range(len(u)) if plan.simulate.recorded else channels)
            trial_imgs.append(name)
            trial_keys.append(job.ref.key)
    if trial_imgs:
        sections.append(_section("Dataset trials", "simulate artifacts " + ", ".join(trial_keys), trial_imgs))
    return sections


def _estimation_sections(plan: Plan, store: ArtifactStore, fig_dir: Path, ours: dict[str, str]) -> list[str]:
    """Fig. 4 and the training-span coverage; the paper's estimation numbers go into ``ours``.

    Returns
    -------
    list of str
    """
    rows = stages.estimation_rows(plan, store)
    if not rows:
        return [_section("Estimation error (Fig. 4)", "no estimate artifacts yet (run `eelrom estimate`)")]
    summary = stages.estimation_summary(rows)
    fg.estimation_figure(summary, fig_dir / "estimation.png")
    table = _table(["method", "training trials", "r", "law", "e_y mean", "e_y std", "n"],
                   [[s["method"], s["n_trials"], s["r"], s["law"], f"{s['mean']:.3g}", f"{s['std']:.2g}", s["count"]]
                    for s in summary])
    keys = sorted({r["key"] for r in rows})
    sections = [_section("Estimation error (Fig. 4)", f"{len(keys)} estimate artifacts", ["estimation.png"], table),
                _coverage_section(plan, rows, fig_dir)]
    d3 = [s for s in summary if s["method"] == "dmdc" and s["n_trials"] == 3 and s["law"] == "open" and s["r"] in (2, 4)]
    if d3:
        ours[PAPER[3][0]] = " / ".join(f"{s['mean']:.3g} +- {s['std']:.2g}" for s in d3)
    lop = [r for r in rows if r["method"] == "lopinf" and len(r["trials"]) == 3 and r["r"] == 18 and r["law"] == "open"]
    if lop:
        parts = [f"{np.nanmean([r['e_y'] for r in lop]):.3g} +- {np.nanstd([r['e_y'] for r in lop]):.2g}"]
        for part in ("inside", "outside"):
            v = [r["e_y"] for r in lop if r["inputs"] == part]
            if v:
                parts.append(f"{np.nanmean(v):.3g} on the {len(v)} test trials {part} the training input span")
        ours[PAPER[4][0]] = "; ".join(parts)
    return sections


def _control_sections(plan: Plan, store: ArtifactStore, fig_dir: Path, experiments: list) -> list[str]:
    """One section per control experiment, then the comparison across feasible-reference experiments.

    Returns
    -------
    list of str
    """
    sections: list[str] = []
    feasible_means: dict[str, dict[str, float]] = {}
    for name, jobs in experiments:
        runs = [j for j in jobs if store.exists(j.ref)]
        if not runs:
            sections.append(_section(f"Control: {name}", "no control artifacts yet (run `eelrom control`)"))
        elif len({plant_name(j) for j in jobs}) > 1:
            sections.append(_robustness_section(store, jobs, fig_dir, name))
        else:
            sections.append(_control_section(plan, store, runs, fig_dir, name, feasible_means,
                                             animate=not any(".gif" in x for x in sections), planned=jobs))
    if len(feasible_means) > 1:
        fg.grouped_bars(feasible_means, "mean e_r on feasible references, per experiment",
                        fig_dir / "control_experiments.png")
        sections.append(_section("Control: experiments compared", "controllers that appear in several "
                                 "feasible-reference experiments", ["control_experiments.png"]))
    return sections


def _paper_control_numbers(store: ArtifactStore, planned: list) -> dict[str, str]:
    """The paper's control numbers (rows 0-2 and 5 of :data:`PAPER`) from the runs they are about, over all
    experiments: feasible references with equal weighting, test references being trials the
    controller's ROM was not trained on. Each value says over how many of its planned runs it is."""
    jobs = {j.ref.key: j for j in planned}

    def selected(method: str, r: int, n_trials: tuple[int, ...], training_refs: bool) -> tuple[list, str]:
        keys = [k for k, j in jobs.items()
                if (c := j.config["controller"])["method"] == method and c["r"] == r and len(c["trials"]) in n_trials
                and j.config["reference"]["kind"] == "feasible" and j.config["mpc"]["weighting"] == "equal"
                and (j.config["reference"]["trial"] in c["trials"]) == training_refs]
        arts = [store.open(jobs[k].ref) for k in keys if store.exists(jobs[k].ref)]
        arts = [a for a in arts if not a.attrs.get("controller_error")]
        count = f"{len(arts)} of {len(keys)}" if len(arts) < len(keys) else str(len(arts))
        return arts, f"{count} run{'s' if len(keys) > 1 else ''}"

    out = {}
    arts, runs = selected("lopinf", 18, (1, 2, 3), False)  # the paper's training sets, not span_completed's
    if arts:
        v = [a.attrs["e_r"] for a in arts]
        sets = sorted({len(a.attrs["controller"]["trials"]) for a in arts})
        out[PAPER[0][0]] = f"{np.nanmean(v):.2f} +- {np.nanstd(v):.2f} ({runs}, {'/'.join(map(str, sets))} training trials)"
    other = []
    for method in ("dmdc", "era"):
        arts, runs = selected(method, 18, (1,), False)
        if arts:
            other.append(f"{method} {np.nanmean([a.attrs['e_r'] for a in arts]):.2f} ({runs})")
    if other:
        out[PAPER[1][0]] = ", ".join(other)
    arts, runs = selected("lopinf", 18, (3,), True)
    if arts:
        pts = np.array([a.attrs["e_r_point"] for a in arts])
        out[PAPER[2][0]] = f"{np.nanmean(pts[:, 0]):.2f} / {np.nanmean(pts[:, -1]):.2f} ({runs})"
    arts, runs = selected("lopinf", 18, (4,), False)
    if arts:
        v = [a.attrs["e_r"] for a in arts]
        sets = sorted({"/".join(map(str, a.attrs["controller"]["trials"])) for a in arts})
        out[PAPER[5][0]] = f"{np.nanmean(v):.3f} +- {np.nanstd(v):.3f} ({runs}, trials {', '.join(sets)})"
    return out


def _link_svgs(page: str, fig_dir: Path) -> str:
    """Each PNG that has an SVG beside it becomes a link to the SVG."""
    def link(m):
        svg = Path(m.group(1)).with_suffix(".svg").name
        return f'<a href="figures/{svg}">{m.group(0)}</a>' if (fig_dir / svg).is_file() else m.group(0)

    return re.sub(r'<img src="figures/([^"]+\.png)"[^>]*>', link, page)


def _coverage_section(plan: Plan, rows: list[dict], fig_dir: Path) -> str:
    """Fig. 4 split by whether a test trial's inputs lie in the span of its ROM's training inputs."""
    outside = [r for r in rows if r["inputs"] == "outside"]
    sets = sorted({tuple(r["trials"]) for r in outside})
    text = (f"A linear ROM learns nothing about input directions its training inputs do not excite. "
            f"{len({(r['key'], r['test_trial']) for r in outside})} of "
            f"{len({(r['key'], r['test_trial']) for r in rows})} (ROM, test trial) pairs have more than "
            f"{OUTSIDE:.0%} of the test input's norm outside the span of the ROM's training inputs"
            + (f" (training sets {', '.join(map(str, sets))})" if sets else "") + ". "
            "The study's training trials drive all three segments with equal amplitudes at phases 0, 120 and 240 "
            "degrees, so their segment inputs sum to zero: a single-segment trial has 1/sqrt(3) = 58% of its input "
            "outside their span.")
    imgs, table = [], []
    for part in ("inside", "outside"):
        summary = stages.estimation_summary(rows, inputs=part)
        if summary:
            fg.estimation_figure(summary, fig_dir / f"estimation_{part}.png", f"test inputs {part} the training span")
            imgs.append(f"estimation_{part}.png")
    for c in plan.control.controllers:  # the plan's controllers, the ROMs control uses
        cells = []
        for law in ("open", "closed"):
            for part in ("inside", "outside"):
                v = [r["e_y"] for r in rows if r["method"] == c.method and r["r"] == c.r and r["law"] == law
                     and r["trials"] == list(c.trials) and r["inputs"] == part]
                cells.append(f"{stages.finite_stats(v)[0]:.3g} ({len(v)})" if v else "")
        if any(cells):
            table.append([_label(c.model_dump())] + cells)
    extra = _table(["controller's ROM", "open, inside", "open, outside", "closed, inside", "closed, outside"],
                   table) if table else ""
    return _section("Estimation error by input coverage (beyond the paper)", text + " Table: mean e_y (test trials).",
                    imgs, extra)


def _reference_frequency(store: ArtifactStore, art) -> float | None:
    """The frequency (Hz) of a control run's reference: its spec's (bio, physical) or its trial's
    (feasible); None for references without one (marker files)."""
    spec = art.attrs["reference_spec"]
    if spec.get("frequency"):
        return float(spec["frequency"])
    key = art.attrs.get("upstream", {}).get("reference")
    if spec["kind"] == "feasible" and key:
        trial = ArtifactRef("simulate", key)
        return float(store.open(trial).attrs["frequency"]) if store.exists(trial) else None
    return None


def _sweep_images(arts, fig_dir: Path, name: str) -> list[str]:
    """e_r vs r and vs the number of training trials, where the experiment varies them for a method."""
    out = []
    for xlabel, axis in (("ROM dimension r", lambda c: c["r"]), ("training trials", lambda c: len(c["trials"]))):
        points: dict[str, list] = {}
        for method in sorted({a.attrs["controller"]["method"] for a in arts}):
            groups: dict[float, list] = {}
            for a in arts:
                if a.attrs["controller"]["method"] == method:
                    groups.setdefault(axis(a.attrs["controller"]), []).append(a.attrs["e_r"])
            if len(groups) > 1:
                points[method] = [(x, float(np.nanmean(v)), float(np.nanstd(v))) for x, v in groups.items()]
        if points:
            file = f"{name}_sweep_{'r' if xlabel.startswith('ROM') else 'trials'}.png"
            fg.sweep_figure(points, xlabel, f"{name}: e_r vs {xlabel}", fig_dir / file)
            out.append(file)
    return out


def _control_section(plan, store, runs, fig_dir: Path, name: str = "control",
                     feasible_means: dict | None = None, animate: bool = True, planned: list | None = None) -> str:
    """One control experiment from its complete ``runs`` of the ``planned`` jobs (all of them when None)."""
    planned = runs if planned is None else planned

    all_arts = [store.open(j.ref) for j in runs]
    failed = [a for a in all_arts if a.attrs.get("controller_error")]
    arts = [a for a in all_arts if not a.attrs.get("controller_error")]
    fail_rows = [[_label(a.attrs["controller"]), str(a.attrs["reference_spec"]), a.attrs["controller_error"]]
                 for a in failed]
    fail_table = _table(["controller", "reference", "no controller because"], fail_rows) if failed else ""
    if not arts:
        return _section(f"Control: {name}", "no controller could be built", [], fail_table)
    kind = arts[0].attrs["reference_spec"]["kind"]
    synthetic = any(a.attrs.get("synthetic_reference") for a in arts)
    specs = [{k: v for k, v in a.attrs["reference_spec"].items() if k not in ("kind", "path", "sha256")} for a in arts]
    varying = [k for k in specs[0] if len({str(sp.get(k)) for sp in specs}) > 1]

    def run_labels(keys=None):  # controller | reference spec (only ``keys`` of it, if given)
        return [f"{_label(a.attrs['controller'])} | "
                + ",".join(f"{k}={sp.get(k)}" for k in (sp if keys is None else keys)) for a, sp in zip(arts, specs)]

    labels = run_labels()
    colors = [fg.COLORS[a.attrs["controller"]["method"]] for a in arts]
    # the bars name only the reference keys that vary within the experiment
    fg.control_bars(run_labels(varying), [a.attrs["e_r"] for a in arts], colors,
                    f"{name}: e_r per run ({kind} references)", fig_dir / f"{name}_er.png")
    imgs = [f"{name}_er.png"] + _sweep_images(arts, fig_dir, name)
    by_ctrl: dict[str, list] = {}
    for a in arts:
        by_ctrl.setdefault(_label(a.attrs["controller"]), []).append(a)
    if kind == "feasible" and feasible_means is not None:
        feasible_means[name] = {c: float(np.nanmean([a.attrs["e_r"] for a in v])) for c, v in by_ctrl.items()}
    key = "e_rms_point" if kind.startswith("physical") else "e_r_point"
    fg.pointwise_figure({c: np.mean([a.attrs[key] for a in v], axis=0) for c, v in by_ctrl.items()},
                        "e_RMS,j (mm)" if key == "e_rms_point" else "e_r,j", "pointwise error along the body (mean)",
                        fig_dir / f"{name}_pointwise.png")
    imgs.append(f"{name}_pointwise.png")
    first_ref = arts[0].attrs["reference_spec"]
    same = {c: next(a for a in v if a.attrs["reference_spec"] == first_ref) for c, v in by_ctrl.items()
            if any(a.attrs["reference_spec"] == first_ref for a in v)}
    imgs += _run_figures(plan, store, runs[0], same, first_ref, fig_dir, name, animate)
    if kind == "bio":
        imgs += _grid_maps(arts, planned, fig_dir, ("frequency", "alpha"), "wavenumber", name)
    if kind.startswith("physical"):
        imgs += _grid_maps(arts, planned, fig_dir, ("profile",), "wavenumber", name)
    table = _runs_table(store, labels, arts, kind)
    note = ("References labeled physical are SYNTHETIC: generated by the study's recipe (square-wave bends, "
            "first-order lag, constant-curvature arcs, 12 Hz, x3 scale), not the physical robot's tracking data. "
            if synthetic else "")
    done = f"{len(all_arts)} of {len(planned)} planned runs complete" + (
        "" if len(all_arts) >= len(planned) else " (the figures and numbers cover these only)")
    held = held_note(store, runs)
    return _section(f"Control: {name} ({kind} references)", note + done + (f". {held}" if held else ""), imgs,
                    table + fail_table)


def _run_figures(plan, store, run, same: dict, first_ref: dict, fig_dir: Path, name: str, animate: bool) -> list[str]:
    """The outputs over time, the centerline overlay, the inputs and (with ``animate``) the animation of
    the runs ``same`` ({controller label: artifact}) on the reference ``first_ref``; ``run`` is one of the
    experiment's jobs (its dataset gives the neutral output).

    Returns
    -------
    list of str
        The images' file names in ``fig_dir``.
    """
    a0 = next(iter(same.values()))
    dt = plan.simulate.integrator.dt
    t = np.arange(a0.load("outputs").shape[1]) * dt
    ref = a0.load("reference")
    mesh = stages.load_mesh(store.open(stages.mesh_jobs(plan)[0].ref))
    axis = plan.control.tracked_axis
    plane, channels = centerline_plane(mesh, axis), input_channels(mesh)
    names = _point_names(plan, mesh)
    fg.timeseries_figure(t, ref, {c: a.load("outputs") for c, a in same.items()}, fig_dir / f"{name}_z.png",
                         f"{axis} at {', '.join(names.values())}: reference "
                         + ", ".join(f"{k} {v}" for k, v in first_ref.items()), plane, names)
    data = store.open(run.upstream["dataset"])
    neutral = data.load("neutral_output")
    steps, freq = None, _reference_frequency(store, a0)
    if freq:  # snapshots over the last cycle (Fig. 6): equally spaced over the run, they would all share a phase
        period = min(int(round(1.0 / (freq * dt))), ref.shape[1] - 1)
        steps = np.linspace(ref.shape[1] - 1 - period, ref.shape[1] - 1, 6).astype(int)
    fg.overlay_figure(neutral, ref, {c: a.load("outputs") for c, a in same.items()}, fig_dir / f"{name}_overlay.png",
                      "centerlines: reference (black) and controllers" + (" over the last cycle" if steps is not None
                                                                        else ""), steps=steps, plane=plane)
    fg.inputs_figure(t[:-1], {c: a.load("inputs") for c, a in same.items()}, float(a0.attrs["u_max"]),
                     fig_dir / f"{name}_inputs.png",
                     f"inputs {', '.join(f'u{i}' for i in channels)} (dotted: u_max)", channels)
    imgs = [f"{name}_z.png", f"{name}_overlay.png", f"{name}_inputs.png"]
    lop = [c for c in same if c.startswith("lopinf")]
    if lop and animate:
        fg.animation(neutral, ref, same[lop[0]].load("outputs"), fig_dir / f"{name}.gif", lop[0], plane=plane)
        imgs.append(f"{name}.gif")
    return imgs


def _runs_table(store: ArtifactStore, labels: list[str], arts: list, kind: str) -> str:
    """The table of an experiment's runs: e_r, QP failures, solve time, divergence, the artifact, and
    for feasible references the share of the reference's input outside the training span.

    Returns
    -------
    str
        HTML.
    """
    rows = [[lab, f"{a.attrs['e_r']:.3f}", a.attrs["failures"],
             f"{1e3 * np.nanmedian(a.load('solve_seconds')):.2f}",
             "" if a.attrs.get("diverged_at") is None else f"diverged at step {a.attrs['diverged_at']}",
             a.ref.key] for lab, a in zip(labels, arts)]
    head = ["run", "e_r", "QP failures", "median solve (ms)", "robot", "artifact"]
    if kind == "feasible":  # how much of the reference trial's input the controller's ROM never saw in training
        head.insert(2, "reference input outside training span")
        for row, a in zip(rows, arts):
            row.insert(2, f"{_reference_outside(store, a):.0%}")
    return _table(head, rows)


def _robustness_section(store: ArtifactStore, jobs: list, fig_dir: Path, name: str) -> str:
    """An experiment over robots as built: mean e_r per plant and controller, as bars and a table."""
    results = plant_results(store, jobs)
    plants = list(next(iter(results.values())))
    means = {c: {p: float(np.mean(v)) if v else float("nan") for p, v in by_plant.items()}
             for c, by_plant in results.items()}
    fg.grouped_bars(means, f"{name}: mean e_r per robot as built (controllers designed on the nominal model)",
                    fig_dir / f"{name}_plants.png", order=plants)
    rows = [[p] + [f"{means[c][p]:.3f} ({len(results[c][p])})" if results[c][p] else "" for c in results]
            for p in plants]
    done = sum(store.exists(j.ref) for j in jobs)
    held = held_note(store, jobs)
    return _section(f"Control: {name} (the robot as built)",
                    f"{done} of {len(jobs)} planned runs complete; each cell: mean e_r over the references (runs)"
                    + (f". {held}" if held else ""),
                    [f"{name}_plants.png"], _table(["plant"] + list(results), rows))


def _compute_section(plan: Plan, store: ArtifactStore) -> str:
    """What the plan's complete artifacts cost: per stage the count and the summed and median
    job wall time (each job in one worker), and the machines that made them."""
    progress = stages.stage_progress(plan, store)
    rows = [[p["stage"], f"{p['complete']} of {p['complete'] + p['partial'] + p['missing']}",
             format_duration(p["total_seconds"]), "" if p["median_seconds"] is None
             else format_duration(p["median_seconds"])] for p in progress]
    machines = sorted(set().union(*(p["machines"] for p in progress)))
    text = (f"The complete artifacts took {format_duration(sum(p['total_seconds'] for p in progress))} of job "
            "wall time, each job in one worker (jobs run side by side take less elapsed time). Made on: "
            + ("; ".join(machines) or "nothing yet") + ".")
    return _section("Compute", text, [], _table(["stage", "complete", "job time, total", "median"], rows))


def _reference_outside(store: ArtifactStore, run) -> float:
    """The share of a feasible-reference control run's reference inputs outside its ROM's training span."""
    rom = store.open(ArtifactRef("train", run.upstream_key("rom")))
    span = input_span(t.load("inputs") for t in stages.training_trials(store, rom))
    return outside_fraction(store.open(ArtifactRef("simulate", run.upstream_key("reference"))).load("inputs"), span)


def _grid_maps(arts, planned: list, fig_dir: Path, row_keys: tuple, col_key: str, tag: str) -> list[str]:
    """One e_r heat map per controller over the reference grid its ``planned`` jobs span
    (cells of runs not yet complete stay empty)."""
    out = []
    by_ctrl: dict[str, list] = {}
    for a in arts:
        by_ctrl.setdefault(_label(a.attrs["controller"]), []).append(a)
    for i, (c, v) in enumerate(by_ctrl.items()):
        specs = [j.config["reference"] for j in planned if _label(j.config["controller"]) == c]
        specs += [a.attrs["reference_spec"] for a in v]
        rows = sorted({tuple(sp[k] for k in row_keys) for sp in specs})
        cols = sorted({sp[col_key] for sp in specs})
        mat = np.full((len(rows), len(cols)), np.nan)
        for a in v:
            sp = a.attrs["reference_spec"]
            mat[rows.index(tuple(sp[k] for k in row_keys)), cols.index(sp[col_key])] = a.attrs["e_r"]
        name = f"{tag}_map_{i}.png"
        fg.heatmap_figure(mat, [", ".join(f"{k}={x}" for k, x in zip(row_keys, r)) for r in rows],
                          [f"{col_key}={x}" for x in cols], f"e_r: {c}", fig_dir / name)
        out.append(name)
    return out


def _point_names(plan: Plan, mesh) -> dict[int, str]:
    """{point: name} of the points a time-series figure shows: the eel's head, middle and tail; a
    robot file's points by their rest position (mm)."""
    points = fg.shown_points(len(mesh.output_nodes))
    if plan.mesh.robot is None:
        return dict(zip(points, ("head", "middle", "tail") if len(points) == 3 else ("head", "tail")))
    rest = mesh.nodes[mesh.output_nodes].mean(axis=1)
    return {j: "(" + ", ".join(str(int(round(v))) for v in rest[j]) + ") mm" for j in points}


def _table(head: list[str], rows: list[list]) -> str:
    h = "".join(f"<th>{html.escape(str(x))}</th>" for x in head)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(x))}</td>" for x in r) + "</tr>" for r in rows)
    return f"<table><tr>{h}</tr>{body}</table>"


def _section(title: str, text: str, images: list[str] = (), extra: str = "") -> str:
    imgs = "".join(f'<img src="figures/{html.escape(i)}" alt="{html.escape(i)}">' for i in images)
    return f"<section><h2>{html.escape(title)}</h2><p>{html.escape(text)}</p>{imgs}{extra}</section>"


def _page(plan: Plan, store: ArtifactStore, sections: list[str]) -> str:
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}img{max-width:100%;"
             "display:block;margin:.5em 0}table{border-collapse:collapse;font-size:.85em;margin:.5em 0}"
             "td,th{border:1px solid #ccc;padding:2px 6px}section{margin-bottom:2em}")
    head = (f"<h1>eelrom report: plan '{html.escape(plan.name)}'</h1><p>{html.escape(plan.description)}</p>"
            f"<p>store {html.escape(str(store.root))}, eelrom {__version__}, {time.strftime('%Y-%m-%d %H:%M')}</p>")
    return f"<!doctype html><html><head><meta charset='utf-8'><title>eelrom report</title><style>{style}</style>" \
           f"</head><body>{head}{''.join(sections)}</body></html>"
