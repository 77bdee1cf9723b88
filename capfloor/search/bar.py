"""The capacity-floor search's bar: trainings used of the budget, the bracket so far and what the
current trial is doing, plus a line per finished trial."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

from rich.progress import BarColumn

from capfloor.common.progress import Progress
from capfloor.search.decision import decide_floor
from capfloor.search.records import trainings_used

if TYPE_CHECKING:
    from capfloor.configs.study import StudyConfig
    from capfloor.search.records import TrialRecord
    from capfloor.search.runner import Search

__all__ = ["SearchBar", "search_bar"]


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
        recs = self.search.records()
        # trainings finished, as the budget counts them: an ``extend`` trial evaluates a training
        # again (counting trials, the LIBERO study's bar read 10/10 with its last training to go)
        done = trainings_used([r for r in recs if r.state not in ("running", "waiting")])
        state = decide_floor(recs, self.cfg)
        # where the floor can still lie: above the largest failure, at or below the smallest pass
        lo = None if state.lo is None else f"{state.lo.params / 1e6:.3g}M"
        hi = None if state.hi is None else f"{state.hi.params / 1e6:.3g}M"
        if lo and hi:
            bracket = f" floor in ({lo}, {hi}]"
        else:
            bracket = f" floor>{lo}" if lo else f" floor<={hi}" if hi else ""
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
                f"{rec.verdict} ({rec.rule})",
                soft_wrap=True,  # one line per trial in a log too (rich wraps at 80 columns off a terminal)
                markup=False,
                highlight=False,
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
