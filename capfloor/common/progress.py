"""rich progress bars that still report when the output is not a terminal.

rich draws a live bar only on a terminal; under ``nohup``, a batch scheduler or a pipe it prints the
bars once, when they stop, so a 30-minute demo recording or training looks hung in its log.
:class:`Progress` is rich's, plus one plain line per unfinished task every ``log_every`` seconds
(default 60, or ``$CAPFLOOR_LOG_EVERY``; 0 turns the lines off) when its console is not a terminal::

    train 4100/12000 loss 0.142 98 samples/s elapsed 0:22:07 left 0:42:31

On a terminal the two clocks sit at fixed places; in a log line they are labelled, ``elapsed`` and
``left``, since a lone ``0:15:28`` could be either.
"""

from __future__ import annotations

import os
import threading

from rich.progress import BarColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.progress import Progress as _RichProgress
from rich.text import Text

__all__ = ["Progress", "DEFAULT_LOG_EVERY"]

DEFAULT_LOG_EVERY = 60.0  # seconds between plain progress lines off a terminal
_CLOCK_LABELS = ((TimeElapsedColumn, "elapsed"), (TimeRemainingColumn, "left"))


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
            label = next((name for kind, name in _CLOCK_LABELS if isinstance(column, kind)), None)
            if plain.strip():
                parts.append(f"{label} {plain.strip()}" if label else plain.strip())
        return " ".join(parts)

    def _log_loop(self) -> None:
        said: dict[int, str] = {}  # task id -> its last plain line
        while not self._log_stop.wait(self.log_every):
            # rich's public ``tasks`` copies the list under the progress's own lock
            for task in [t for t in self.tasks if t.visible]:
                line = self.plain_line(task)
                # a task at its total is done, unless its line still changes (a bar counting a budget
                # goes on working once the count is spent)
                if not task.finished or said.get(task.id) not in (None, line):
                    self.console.print(line, markup=False, highlight=False, soft_wrap=True)
                said[task.id] = line
