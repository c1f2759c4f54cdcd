"""Expected job costs: the order a stage's jobs run in (longest first) and the time `eelrom status` says is left.

A job's cost is its steps times a rate in seconds per step, measured on the complete artifacts
the store already holds: the median over the artifacts of the same kind, the most specific kind
first (a control run: the same stage, mesh, ROM method, dimension and kind of reference; then
without the reference's kind; then the same stage and mesh; then the same stage). A controller that drives its inputs between their bounds makes the
plant refactor often and its steps cost more: its own earlier runs carry that. Without any
measurement a job's cost is its steps, so longer runs still go first. Jobs that take no steps
(a mesh, a ROM fit) count one step.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from ..store import ArtifactStore
from .jobs import Job


def job_steps(stage: str, config: dict) -> int:
    """The time steps a job of ``stage`` with ``config`` takes (1 for a job without a time loop).

    Returns
    -------
    int
    """
    if stage in ("check", "control"):
        return int(config["mpc"]["steps"])
    if stage == "simulate" and "recorded" not in config:
        return int(config["steps"])
    return 1


def cost_kinds(stage: str, config: dict, upstream: dict[str, str]) -> list[tuple]:
    """The kinds a job belongs to, most specific first; ``upstream`` maps names to keys.

    Returns
    -------
    list of tuple
    """
    mesh = upstream.get("mesh")
    kinds = [(stage,), (stage, mesh)]
    if stage in ("check", "control", "train"):
        spec = config.get("controller", config)
        kinds.append((stage, mesh, spec.get("method"), spec.get("r")))
    if stage in ("check", "control"):  # a reference of another kind drives the robot (and its refactoring) otherwise
        kinds.append((*kinds[-1], config.get("reference", {}).get("kind")))
    return kinds[::-1]


class CostModel:
    """Seconds per step of each kind of job, from the complete artifacts of ``store`` in ``stages``.

    Examples
    --------
    >>> import tempfile
    >>> from eelrom.store import ArtifactRef
    >>> short, long = (Job(ArtifactRef("control", k), {"mpc": {"steps": n}, "controller": {"method": "era", "r": 10}})
    ...                for k, n in (("a", 300), ("b", 1000)))
    >>> model = CostModel(ArtifactStore(tempfile.mkdtemp()), ["control"])  # an empty store: no measurement
    >>> model.seconds(short) is None, [j.ref.key for j in model.order([short, long])]
    (True, ['b', 'a'])
    """

    def __init__(self, store: ArtifactStore, stages: list[str]):
        from .execute import job_seconds

        rates: dict[tuple, list[float]] = defaultdict(list)
        for ref in store.complete_refs():
            if ref.stage not in stages:
                continue
            art = store.open(ref, verify=False)
            upstream = {k: art.upstream_key(k) for k in ("mesh",)}
            rate = job_seconds(art) / job_steps(ref.stage, art.config)
            for kind in cost_kinds(ref.stage, art.config, upstream):
                rates[kind].append(rate)
        self.rates = {k: float(np.median(v)) for k, v in rates.items()}

    def seconds(self, job: Job) -> float | None:
        """The expected wall time of ``job`` in one worker, or None without a measurement of its stage.

        Returns
        -------
        float or None
        """
        upstream = {k: r.key for k, r in job.upstream.items()}
        for kind in cost_kinds(job.ref.stage, job.config, upstream):
            if kind in self.rates:
                return self.rates[kind] * job_steps(job.ref.stage, job.config)
        return None

    def order(self, jobs: list[Job]) -> list[Job]:
        """``jobs`` longest first (by :meth:`seconds`, or by steps where nothing is measured); equal
        costs keep their order.

        Returns
        -------
        list of Job
        """
        def cost(job: Job) -> float:
            s = self.seconds(job)
            return job_steps(job.ref.stage, job.config) if s is None else s

        measured = all(self.seconds(j) is not None for j in jobs)
        return sorted(jobs, key=lambda j: -cost(j) if measured else -job_steps(j.ref.stage, j.config))
