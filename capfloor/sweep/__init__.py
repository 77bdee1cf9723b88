"""A sweep: fixed variants trained and evaluated side by side, and the comparison between them."""

from capfloor.sweep.config import (
    SweepConfig,
    SweepPlan,
    apply_sweep_overrides,
    build_plan,
    format_plan,
    load_sweep,
    select_variants,
    sweep_from_dict,
)
from capfloor.sweep.report import build_sweep_report, report_sweep
from capfloor.sweep.runner import (
    finished_jobs,
    is_sweep_study,
    load_sweep_results,
    run_sweep,
    run_sweep_worker,
    trained_steps,
)

__all__ = [
    "SweepConfig",
    "SweepPlan",
    "apply_sweep_overrides",
    "build_plan",
    "build_sweep_report",
    "finished_jobs",
    "format_plan",
    "is_sweep_study",
    "load_sweep",
    "load_sweep_results",
    "report_sweep",
    "run_sweep",
    "run_sweep_worker",
    "select_variants",
    "sweep_from_dict",
    "trained_steps",
]
