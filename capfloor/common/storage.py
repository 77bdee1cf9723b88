"""Optuna storages, shared by the search and the sweep.

:func:`open_storage` opens a journal file in the run directory (the default; several local processes
can share it), an RDB URL (``postgresql+psycopg2://...`` for several machines, with a heartbeat and
``RetryHeartbeatStaleTrialCallback``) or an in-memory storage.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from capfloor.common.errors import CapfloorError

__all__ = ["MAX_RETRY", "open_storage", "pid_alive", "quiet_optuna"]

MAX_RETRY = 3


def open_storage(spec: str | None, run_dir: Path, heartbeat_s: int | None = None, create: bool = True) -> Any:
    """An Optuna storage: ``None`` -> a journal in ``run_dir``; an RDB URL; ``:memory:``; a .journal path.
    ``create=False`` (joining a study) refuses a journal file that does not exist instead of making an
    empty one."""
    import optuna
    from optuna.storages import JournalStorage, RDBStorage, RetryHeartbeatStaleTrialCallback
    from optuna.storages.journal import JournalFileBackend

    quiet_optuna()
    if spec == ":memory:":
        return optuna.storages.InMemoryStorage()
    if spec is None or spec.endswith(".journal") or spec.startswith("journal:"):
        path = Path(spec.removeprefix("journal:")) if spec else run_dir / "study.journal"
        if not create and not path.is_file():
            raise CapfloorError(
                f"no study journal at {path} (start the study with capfloor search, or pass the --storage "
                "it was started with)"
            )
        path.parent.mkdir(parents=True, exist_ok=True)
        return JournalStorage(JournalFileBackend(str(path)))
    if "://" in spec:
        # A worker that stops beating for 3 intervals is dead; its trial is retried (Optuna's callback).
        heartbeat_s = heartbeat_s or int(os.environ.get("CAPFLOOR_HEARTBEAT_S", "10"))
        try:
            return RDBStorage(
                spec,
                heartbeat_interval=heartbeat_s,
                grace_period=3 * heartbeat_s,
                heartbeat_stale_trial_callback=RetryHeartbeatStaleTrialCallback(max_retry=MAX_RETRY),
            )
        except ModuleNotFoundError as exc:
            raise CapfloorError(
                f"storage {spec.split('://')[0]} needs {exc.name} (pip install 'capfloor[distributed]')"
            ) from exc
        except Exception as exc:  # noqa: BLE001 - SQLAlchemy raises many connection error types
            raise CapfloorError(
                f"cannot open storage {_redact(spec)}: {type(exc).__name__} (check the URL and server)"
            ) from exc
    raise CapfloorError(
        f"unknown storage {spec!r} (use postgresql+psycopg2://..., sqlite:///..., or a .journal path)"
    )


def _redact(url: str) -> str:
    if "@" in url and "://" in url:
        scheme, rest = url.split("://", 1)
        return f"{scheme}://***@{rest.split('@', 1)[1]}"
    return url


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def quiet_optuna() -> None:
    """Optuna logs every trial (and, at WARNING, a traceback for a trial stopped by Ctrl-C) and warns
    that fail_stale_trials is experimental; our bar and the CLI's one-line errors say it all."""
    import warnings

    import optuna

    optuna.logging.set_verbosity(optuna.logging.ERROR)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    warnings.filterwarnings("ignore", message=".*heartbeat_interval.*")
