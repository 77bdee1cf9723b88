"""rich progress bars that still report when the output is not a terminal.

rich draws a live bar only on a terminal; under ``nohup``, a batch scheduler or a pipe it prints the
bars once, when they stop, so a 30-minute demo recording or training looks hung in its log.
:class:`Progress` is rich's, plus one plain line per unfinished task every ``log_every`` seconds
(default 60, or ``$CAPFLOOR_LOG_EVERY``; 0 turns the lines off) when its console is not a terminal::

    train 4100/12000 loss 0.142 98 samples/s 0:22:07 0:42:31

:func:`search_bar` is the capacity-floor search's bar: trainings used of the budget, the bracket so
far and what the current trial is doing, plus a line per finished trial.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

from rich.progress import BarColumn
from rich.progress import Progress as _RichProgress
from rich.text import Text

if TYPE_CHECKING:
    from capfloor.search.decision import TrialRecord
    from capfloor.search.runner import Search
    from capfloor.study import StudyConfig

__all__ = ["Progress", "DEFAULT_LOG_EVERY", "SearchBar", "search_bar"]

DEFAULT_LOG_EVERY = 60.0  # seconds between plain progress lines off a terminal


def _log_every_from_env() -> float:
    raw = os.environ.get("CAPFLOOR_LOG_EVERY")
    if raw is None:
        return DEFAULT_LOG_EVERY
    try:
        return max(float(raw), 0.0)
    except ValueError:
        return DEFAULT_LOG_EVERY


class Progress(_RichProgress):
    """:class:`rich.progress.Progress` that also prints plain lines when not on a terminal."""

    def __init__(self, *columns, log_every: float | None = None, **kwargs):
        super().__init__(*columns, **kwargs)
        self.log_every = _log_every_from_env() if log_every is None else float(log_every)
        self._log_stop = threading.Event()
        self._log_thread: threading.Thread | None = None

    def start(self) -> None:
        super().start()
        if self.disable or self.console.is_terminal or self.log_every <= 0 or self._log_thread:
            return
        self._log_stop.clear()
        self._log_thread = threading.Thread(target=self._log_loop, name="capfloor-progress", daemon=True)
        self._log_thread.start()

    def stop(self) -> None:
        if self._log_thread is not None:
            self._log_stop.set()
            self._log_thread.join()
            self._log_thread = None
        super().stop()

    def plain_line(self, task) -> str:
        """The task's columns as one line of plain text (bars left out)."""
        parts = []
        for column in self.columns:
            if isinstance(column, BarColumn):
                continue
            rendered = column.format(task=task) if isinstance(column, str) else column(task)
            text = Text.from_markup(rendered) if isinstance(rendered, str) else rendered
            plain = text.plain if isinstance(text, Text) else str(text)
            if plain.strip():
                parts.append(plain.strip())
        return " ".join(parts)

    def _log_loop(self) -> None:
        while not self._log_stop.wait(self.log_every):
            with self._lock:
                tasks = [t for t in self._tasks.values() if t.visible and not t.finished]
            for task in tasks:
                self.console.print(self.plain_line(task), markup=False, highlight=False, soft_wrap=True)


class SearchBar:
    """Search progress: trainings used of the budget, plus what the current trial is doing."""

    def __init__(self, cfg: StudyConfig, progress: Any | None):
        self.cfg = cfg
        self.progress = progress
        self.task = progress.add_task("search", total=cfg.decision.max_trainings) if progress else None
        self.search: Search | None = None
        self._base = f"search {cfg.name}"  # with the bracket, as the last full refresh read it
        self._doing: str | None = None

    def attach(self, search: Search) -> None:
        self.search = search
        self.refresh()

    def refresh(self, doing: str | None = None) -> None:
        if self.progress is None or self.search is None:
            return
        from capfloor.search.decision import decide_floor

        recs = self.search.records()
        done = sum(1 for r in recs if r.state == "complete")
        state = decide_floor(recs, self.cfg)
        bracket = ""
        if state.hi is not None:
            bracket = f" floor<={state.hi.params / 1e6:.3g}M"
        if state.lo is not None:
            bracket += f" fail>={state.lo.params / 1e6:.3g}M"
        self._base, self._doing = f"search {self.cfg.name}{bracket}", doing
        desc = self._base + (f" | {doing}" if doing else "")
        self.progress.update(self.task, completed=done, description=desc)

    def event(self, kind: str, rec: TrialRecord | None) -> None:
        if self.progress is None:
            return
        if rec is None and self._doing is not None and kind.startswith(f"{self._doing}: "):
            # a step within what the line already says (a rollout of the evaluation it names): the
            # bracket stays as read, without reading every trial from the storage again
            self.progress.update(self.task, description=f"{self._base} | {kind}")
            return
        if rec is not None:
            self.progress.console.print(
                f"trial {rec.number:>3} {rec.role:<7} params={rec.params / 1e6:7.3f}M seed={rec.seed} "
                f"success={rec.success:.3f} [{rec.low:.3f}, {rec.high:.3f}] n={rec.rollouts} "
                f"{rec.verdict} ({rec.rule})"
            )
            self.refresh()
        else:
            self.refresh(kind)


@contextlib.contextmanager
def search_bar(cfg: StudyConfig, enabled: bool) -> Iterator[SearchBar]:
    if not enabled:
        yield SearchBar(cfg, None)
        return
    from rich.progress import MofNCompleteColumn, TextColumn, TimeElapsedColumn

    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        transient=False,
    ) as progress:
        yield SearchBar(cfg, progress)
