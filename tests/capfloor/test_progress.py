import io
import time

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, TextColumn

from capfloor.progress import Progress


def _progress(console: Console, **kwargs) -> Progress:
    return Progress(
        TextColumn("[bold]train"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("loss {task.fields[loss]}"),
        console=console,
        **kwargs,
    )


def _wait_for(predicate, timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.01)


def test_off_a_terminal_progress_is_logged_as_plain_lines_while_running():
    out = io.StringIO()
    with _progress(Console(file=out, force_terminal=False, width=200), log_every=0.02) as bar:
        job = bar.add_task("train", total=10, loss="-")
        bar.update(job, advance=3, loss="0.250")
        _wait_for(lambda: "3/10" in out.getvalue())
        logged = out.getvalue()  # before the bar stops (rich itself prints only then)
        bar.update(job, completed=10)
    assert "train 3/10 loss 0.250" in logged.splitlines()
    assert "\x1b[" not in logged and "━" not in logged  # no markup, styles or bar glyphs


def test_no_plain_lines_on_a_terminal_or_when_switched_off(monkeypatch):
    for console, kwargs in (
        (Console(file=io.StringIO(), force_terminal=True, width=200), {"log_every": 0.02}),
        (Console(file=io.StringIO(), force_terminal=False, width=200), {"log_every": 0}),
    ):
        with _progress(console, **kwargs) as bar:
            job = bar.add_task("train", total=10, loss="-")
            bar.update(job, advance=3, loss="0.250")
            time.sleep(0.15)
            assert "train 3/10 loss 0.250" not in console.file.getvalue().splitlines()
            assert bar._log_thread is None
    monkeypatch.setenv("CAPFLOOR_LOG_EVERY", "0")
    assert _progress(Console(file=io.StringIO(), force_terminal=False)).log_every == 0
