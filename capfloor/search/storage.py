"""Where a study lives: the planning lock and the study's stored attributes.

The storage itself is :func:`capfloor.common.storage.open_storage`. :class:`PlanLock` serialises planning
across workers. :func:`records_from_study` reads a study's trials into
:class:`~capfloor.search.records.TrialRecord` rows, and :func:`check_task_list` refuses to resume a
study on a task set that changed.
"""

from __future__ import annotations

import fcntl
import threading
from pathlib import Path
from typing import Any

from capfloor.common.errors import CapfloorError
from capfloor.configs.study import StudyConfig
from capfloor.search.records import TrialRecord
from capfloor.search.statistics import stable_seed
from capfloor.tasksets.base import task_list_change

__all__ = [
    "ATTR_BACKEND",
    "ATTR_CONFIG",
    "ATTR_TASKS",
    "ATTR_TASKSET_VERSION",
    "PlanLock",
    "check_task_list",
    "has_heartbeat",
    "records_from_study",
]

ATTR_CONFIG = "capfloor_study"
ATTR_BACKEND = "capfloor_backend"
ATTR_TASKS = "capfloor_tasks"
ATTR_TASKSET_VERSION = "capfloor_taskset_version"


class PlanLock:
    """Serialises planning across workers: an advisory lock on PostgreSQL, else a file lock in the run dir."""

    def __init__(self, storage: Any, run_dir: Path, study_name: str):
        self._engine = None
        self._conn = None
        self._fh = None
        self._thread_lock = threading.Lock()
        url = getattr(storage, "url", None)
        self._key = stable_seed("capfloor-plan", study_name) % (2**62)
        if isinstance(url, str) and url.startswith("postgresql"):
            import sqlalchemy

            self._engine = sqlalchemy.create_engine(url, poolclass=sqlalchemy.pool.NullPool)
        elif url is not None or not _is_memory(storage):
            run_dir.mkdir(parents=True, exist_ok=True)
            self._path = run_dir / ".plan.lock"
        else:
            self._path = None
        self.held = False

    def acquire(self) -> None:
        self._thread_lock.acquire()
        if self._engine is not None:
            import sqlalchemy

            self._conn = self._engine.connect()
            self._conn.execute(sqlalchemy.text("SELECT pg_advisory_lock(:k)"), {"k": self._key})
        elif self._path is not None:
            self._fh = open(self._path, "a")  # noqa: SIM115 - held across calls
            fcntl.flock(self._fh, fcntl.LOCK_EX)
        self.held = True

    def release(self) -> None:
        if not self.held:
            return
        self.held = False
        if self._conn is not None:
            import sqlalchemy

            self._conn.execute(sqlalchemy.text("SELECT pg_advisory_unlock(:k)"), {"k": self._key})
            self._conn.close()
            self._conn = None
        if self._fh is not None:
            fcntl.flock(self._fh, fcntl.LOCK_UN)
            self._fh.close()
            self._fh = None
        self._thread_lock.release()


def has_heartbeat(storage: Any) -> bool:
    """Whether the storage beats for its running trials (an RDB storage opened with an interval)."""
    interval = getattr(storage, "get_heartbeat_interval", None)
    return callable(interval) and interval() is not None


def _is_memory(storage: Any) -> bool:
    import optuna

    return isinstance(storage, optuna.storages.InMemoryStorage)


def records_from_study(study: Any) -> list[TrialRecord]:
    """One :class:`TrialRecord` per trial, in trial-number order."""
    out = []
    for t in study.get_trials(deepcopy=False):
        fixed = t.system_attrs.get("fixed_params", {}) if hasattr(t, "system_attrs") else {}
        knobs = {k: float(v) for k, v in {**fixed, **t.params}.items()}
        a = t.user_attrs
        out.append(
            TrialRecord(
                number=t.number,
                state=t.state.name.lower(),
                key=a.get("resume_key"),
                knobs=knobs,
                seed=int(a.get("seed", 0)),
                role=a.get("role", "search"),
                params=a.get("params"),
                vision_params=a.get("vision_params"),
                head_params=a.get("head_params"),
                successes=int(a.get("successes", 0)),
                rollouts=int(a.get("rollouts", 0)),
                success=a.get("success"),
                low=a.get("success_low"),
                high=a.get("success_high"),
                per_suite=a.get("per_suite", {}),
                per_task=a.get("per_task", {}),
                verdict=a.get("verdict"),
                rule=a.get("rule"),
                worker=a.get("worker"),
                budget=float(a.get("budget", 1.0)),
                steps=a.get("steps"),
            )
        )
    return out


def check_task_list(
    storage: Any, cfg: StudyConfig, task_names: list[str], run_dir: Path, version: int = 1
) -> None:
    """Refuse to resume a study that was run on another task list or version of its task set (a task
    set that changed between releases): its trials' successes would not mean the same. Studies from
    before the task names were stored are not checked; those that stored names but no version ran on
    version 1."""
    import optuna

    try:
        attrs = optuna.load_study(study_name=cfg.name, storage=storage).user_attrs
    except KeyError:
        return
    known = attrs.get(ATTR_TASKS)
    if known is None:
        return
    change = task_list_change(known, task_names, attrs.get(ATTR_TASKSET_VERSION, 1), version)
    if change:
        raise CapfloorError(
            f"study {cfg.name!r} was run on another {cfg.tasks} task list ({change}), "
            f"so its floor does not carry over "
            f"(use another --study name, or delete {run_dir} to start it again)"
        )
