"""The capacity-floor search: the smallest candidate of the MINERVA family that still meets a target.

One Optuna study per search, one objective: minimise ``log10(params)``; success enters as the
constraint ``target - success`` (feasible when <= 0). Where each job lives:

- :mod:`~capfloor.search.statistics`: the Wilson interval, per-suite :class:`Counts`, the
  sequential test (:class:`SequentialTest`, an SPRT with an indifference zone);
- :mod:`~capfloor.search.decision`: the floor decision and the planner, pure functions of the trials;
- :mod:`~capfloor.search.backend`: the protocol of what trains and evaluates a candidate, and the
  backends by kind: :mod:`~capfloor.search.train_eval` (the real pipeline) and
  :mod:`~capfloor.search.oracle` (a simulated scaling curve);
- :mod:`~capfloor.search.storage`: the planning lock, the study's stored attributes;
- :mod:`~capfloor.search.runner`: :class:`Search`, one study run trial by trial;
- :mod:`~capfloor.search.entry`: ``capfloor search`` / ``capfloor worker``;
- :mod:`~capfloor.search.bar`: its progress bar; :mod:`~capfloor.search.report`: the floor report.
"""

from capfloor.common.stats import wilson_interval
from capfloor.common.storage import open_storage
from capfloor.search.backend import Backend, Candidate, backend_kinds, make_backend, register_backend
from capfloor.search.decision import FloorState, decide_floor, plan
from capfloor.search.entry import run_search, run_worker
from capfloor.search.oracle import PAPER_CURVE, OracleBackend
from capfloor.search.records import Proposal, TrialRecord
from capfloor.search.runner import Search
from capfloor.search.seeds import Group
from capfloor.search.statistics import Counts, SequentialTest
from capfloor.search.storage import check_task_list, records_from_study
from capfloor.search.train_eval import TrainEvalBackend, train_threads

__all__ = [
    "PAPER_CURVE",
    "Backend",
    "Candidate",
    "Counts",
    "FloorState",
    "Group",
    "OracleBackend",
    "Proposal",
    "Search",
    "SequentialTest",
    "TrainEvalBackend",
    "TrialRecord",
    "backend_kinds",
    "check_task_list",
    "decide_floor",
    "make_backend",
    "open_storage",
    "plan",
    "records_from_study",
    "register_backend",
    "run_search",
    "run_worker",
    "train_threads",
    "wilson_interval",
]
