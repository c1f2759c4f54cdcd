"""Wiring: each stage as "plan section + upstream artifacts -> artifacts".

``jobs``: what a plan makes (artifact keys from configs alone, so ``status`` knows every
artifact before anything runs); ``mesh_simulate``, ``train_estimate``, ``control_runs``: the runners
that load a job's inputs from the store, call the numerical packages (which never see
the store) and write the artifact; ``execute``: running jobs through an executor and
reporting what is complete, running or missing.
"""

from .control_runs import (FullOrderPlant, control_reference, control_weights, deployed_controller, measured_plant,
                          select_control_run, tracked_layout)
from .execute import (RUNNERS, RunSummary, execute_job, job_seconds, plan_status, run_jobs, run_plan, run_stage,
                      stage_progress)
from .jobs import (SCHEMA, STAGE_ORDER, Job, available_stages, calibration_job, control_experiments,
                   control_jobs, estimate_jobs, mesh_jobs, plan_jobs, pod_job, reference_specs, rom_job,
                   simulate_jobs, stage_jobs, train_jobs, trial_job)
from ..rom.methods import METHODS
from .train_estimate import estimation_rows, estimation_summary, finite_stats, load_rom, training_trials, write_rom
from .mesh_simulate import amplitude_high, centered_trial, load_mesh, mesh_summary, write_mesh

__all__ = ["FullOrderPlant", "control_reference", "control_weights", "deployed_controller", "measured_plant",
           "select_control_run", "tracked_layout", "RUNNERS", "RunSummary", "execute_job",
           "job_seconds", "plan_status", "run_jobs", "run_plan", "run_stage", "stage_progress", "METHODS", "SCHEMA",
           "STAGE_ORDER", "Job", "available_stages", "calibration_job", "control_experiments", "control_jobs",
           "estimate_jobs", "mesh_jobs", "plan_jobs", "pod_job", "reference_specs", "rom_job", "simulate_jobs",
           "stage_jobs", "train_jobs", "trial_job", "estimation_rows", "estimation_summary", "finite_stats", "load_rom",
           "training_trials", "write_rom", "amplitude_high", "centered_trial", "load_mesh", "mesh_summary",
           "write_mesh"]
