"""The results of a store as one Markdown page (``eelrom report --markdown FILE``).

Every number on the page is read from the store's complete artifacts when the page is made:
the paper's numbers beside eelrom's, the mean e_r of every controller in every control
experiment, and the mean held-out e_y of every ROM. The page names the plan, the store, the
date and the eelrom version, so a results page in the docs says where it came from.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .. import __version__, stages
from ..config import Plan
from ..control.metrics import bound_share
from ..store import ArtifactStore
from .build import PAPER, _label, _paper_control_numbers, held_note, plant_name, plant_results


def _md_table(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _fmt(values: list[float]) -> str:
    v = np.array(values, float)
    if not np.isfinite(v).any():
        return "no controller" if len(v) else ""
    mean, std = np.nanmean(v), np.nanstd(v)
    return f"{mean:.3f} ± {std:.3f}" if len(v) > 1 else f"{mean:.3f}"


def control_table(plan: Plan, store: ArtifactStore) -> str:
    """Mean ± std of e_r per (experiment, controller) over the experiment's complete runs, and the
    share of their applied inputs at ``±u_max``.

    Returns
    -------
    a Markdown table; a controller without a controller (an unstable ROM) shows "no controller"
    """
    rows = []
    for name, jobs in stages.control_experiments(plan):
        by_ctrl: dict[str, list] = {}
        at_bound: dict[str, list] = {}
        planned: dict[str, int] = {}
        for job in jobs:
            label = _label(job.config["controller"])
            if plant_name(job) != "nominal":
                label += f" on {plant_name(job)}"
            planned[label] = planned.get(label, 0) + 1
            if store.exists(job.ref):
                art = store.open(job.ref)
                by_ctrl.setdefault(label, []).append(art.attrs["e_r"])
                if "inputs" in art:  # a run whose ROM gave no controller has none
                    at_bound.setdefault(label, []).append(bound_share(art.load("inputs"), art.attrs["u_max"]))
        kind = jobs[0].config["reference"]["kind"] if jobs else ""
        for label, n in planned.items():
            vals, share = by_ctrl.get(label, []), at_bound.get(label)
            rows.append([name, kind, label, f"{len(vals)} of {n}", _fmt(vals),
                         f"{100 * np.mean(share):.0f}%" if share else ""])
    held = held_note(store, [j for _, jobs in stages.control_experiments(plan) for j in jobs])
    return _md_table(["experiment", "references", "controller", "runs complete", "e_r mean ± std",
                      "inputs at ±u_max"], rows) + (f"\n\n{held}" if held else "")


def robustness_table(plan: Plan, store: ArtifactStore) -> str:
    """Mean e_r per robot as built (rows) and controller (columns), for each experiment over several
    plants; empty when the plan has none.

    Returns
    -------
    Markdown: one table per such experiment
    """
    parts = []
    for name, jobs in stages.control_experiments(plan):
        if len({plant_name(j) for j in jobs}) < 2:
            continue
        results = plant_results(store, jobs)
        plants = list(next(iter(results.values())))
        rows = [[p] + [f"{_fmt(results[c][p])} ({len(results[c][p])})" if results[c][p] else "not run"
                       for c in results] for p in plants]
        kind = jobs[0].config["reference"]["kind"]
        held = held_note(store, jobs)
        parts += [f"Experiment `{name}` ({kind} references; mean ± std over the references, the number of complete "
                  "runs in brackets):", "",
                  _md_table(["plant"] + list(results), rows), "", *([held, ""] if held else [])]
    return "\n".join(parts)


def estimation_table(plan: Plan, store: ArtifactStore) -> str:
    """Mean ± std of held-out e_y per (method, training trials, r, law)."""
    summary = stages.estimation_summary(stages.estimation_rows(plan, store))
    rows = [[s["method"], s["n_trials"], s["r"], s["law"], f"{s['mean']:.3g} ± {s['std']:.2g}", s["count"]]
            for s in summary]
    return _md_table(["method", "training trials", "r", "law", "e_y mean ± std", "test trials"], rows)


def results_markdown(plan: Plan, store: ArtifactStore) -> str:
    """The whole page (see the module docstring)."""
    status = stages.plan_status(plan, store)
    done = sum(1 for _, _, state, _ in status if state == "complete")
    all_jobs = [j for _, jobs in stages.control_experiments(plan) for j in jobs]
    ours = _paper_control_numbers(store, all_jobs)
    rows = stages.estimation_rows(plan, store)
    d3 = [s for s in stages.estimation_summary(rows) if s["method"] == "dmdc" and s["n_trials"] == 3
          and s["law"] == "open" and s["r"] in (2, 4)]
    if d3:
        ours[PAPER[3][0]] = " / ".join(f"{s['mean']:.3g} ± {s['std']:.2g}" for s in d3)
    lop = [r["e_y"] for r in rows if r["method"] == "lopinf" and len(r["trials"]) == 3 and r["r"] == 18
           and r["law"] == "open"]
    if lop:
        ours[PAPER[4][0]] = f"{np.nanmean(lop):.3g} ± {np.nanstd(lop):.2g}"
    parts = [
        f"# Results: plan `{plan.name}` (profile `{plan.profile}`)",
        "",
        f"Made by `eelrom report --markdown` with eelrom {__version__} on {time.strftime('%Y-%m-%d')} from the "
        f"store `{Path(str(store.root)).name}`, in which {done} of the plan's {len(status)} artifacts are complete. "
        f"Physical-robot references are synthetic (built from the study's recipe).",
        "",
        "## The paper's numbers beside eelrom's",
        "",
        _md_table(["quantity", "paper", "eelrom"], [[q, p, ours.get(q, "not run")] for q, p in PAPER]),
        "",
        "## Closed-loop tracking error e_r per experiment",
        "",
        "e_r = ‖Y* − Y‖_F / ‖Y*‖_F on z (1: the do-nothing policy); feasible references over the run, bio and "
        "physical over the last 5 s (physical without the two clamped head points). The last column is the "
        "share of the applied inputs at a pressure bound over the whole run: near 100%, the controller is "
        "saturated throughout, and its e_r hardly depends on the reference.",
        "",
        control_table(plan, store),
        "",
        *(["## The robot as built", "",
            "The same controllers, designed on the nominal model, against robots that differ from it "
            "(configs/plants/; docs/design.md, \"Controllers for the robot as built\").", "",
            robust, ""] if (robust := robustness_table(plan, store)) else []),
        "## Held-out estimation error e_y (Fig. 4)",
        "",
        estimation_table(plan, store),
        "",
    ]
    return "\n".join(parts)
