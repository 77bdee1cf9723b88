import io
import time

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, TextColumn

from capfloor.common.progress import Progress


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


def test_a_plain_line_labels_its_clocks_as_elapsed_and_left():
    # "demos 40/100 0:15:28" in a log: the reader could not tell the time spent from the time left.
    from rich.progress import TimeElapsedColumn, TimeRemainingColumn

    console = Console(file=io.StringIO(), force_terminal=False, width=200)
    bar = Progress(
        TextColumn("demos"),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        log_every=0,
    )
    job = bar.add_task("demos", total=100)
    bar.update(job, completed=40)
    line = bar.plain_line(bar.tasks[job])
    assert line.startswith("demos 40/100 elapsed 0:00:0")
    assert " left " in line and line.count(":") == 4


def test_a_task_at_its_total_is_still_logged_while_its_line_changes():
    # The search's bar counts trainings against the budget; the last one spent, it still evaluates.
    out = io.StringIO()
    with _progress(Console(file=out, force_terminal=False, width=200), log_every=0.02) as bar:
        job = bar.add_task("train", total=2, loss="-")
        bar.update(job, completed=2, loss="0.250")
        time.sleep(0.1)
        bar.update(job, loss="0.125")
        _wait_for(lambda: "loss 0.125" in out.getvalue())
        time.sleep(0.1)
        logged = out.getvalue().splitlines()
    assert "train 2/2 loss 0.125" in logged
    assert logged.count("train 2/2 loss 0.125") == 1 and "train 2/2 loss 0.250" not in logged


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


def test_a_rollout_step_updates_the_search_line_without_rereading_the_study():
    # The search reports every finished rollout; a full refresh reads every trial from the storage (a
    # database query on PostgreSQL) and decides the floor again, so rollout steps reuse what it read.
    import dataclasses

    from capfloor.configs.study import resolve_study
    from capfloor.search.bar import SearchBar

    @dataclasses.dataclass
    class CountingSearch:
        reads: int = 0

        def records(self):
            self.reads += 1
            return []

    cfg = resolve_study(None, "tabletop")
    with Progress(TextColumn("{task.description}"), console=Console(file=io.StringIO())) as progress:
        bar, search = SearchBar(cfg, progress), CountingSearch()
        bar.attach(search)
        bar.event("evaluate 0001", None)
        assert search.reads == 2
        bar.event("evaluate 0001: 3/40 rollouts of inits 0-0, 1/3 successes so far", None)
        bar.event("evaluate 0001: 4/40 rollouts of inits 0-0, 1/4 successes so far", None)
        assert search.reads == 2
        task = progress.tasks[0]
        assert (
            task.description
            == "search tabletop | evaluate 0001: 4/40 rollouts of inits 0-0, 1/4 successes so far"
        )
        bar.event("train 0002", None)  # anything else is a full refresh
        assert search.reads == 3 and progress.tasks[0].description == "search tabletop | train 0002"


def test_the_search_line_says_where_the_floor_can_still_lie():
    # "fail>=0.033M" read as if every size from 0.033M up failed; the line names the floor's interval.
    from capfloor.configs.study import resolve_study
    from capfloor.search.bar import SearchBar
    from capfloor.search.records import TrialRecord

    def rec(n, params, seed, k, rollouts):
        verdict = "pass" if k / rollouts >= 0.3 else "fail"
        width = 0.1 if params < 100_000 else 1.0
        return TrialRecord(
            number=n, state="complete", key=f"{n:04d}", knobs={"width": width}, seed=seed, role="search",
            params=params, successes=k, rollouts=rollouts, success=k / rollouts, verdict=verdict,
            rule="budget", steps=1500,
        )  # fmt: skip

    class Records:
        def __init__(self, recs):
            self.recs = recs

        def records(self):
            return self.recs

    cfg = resolve_study(None, "tabletop")
    small = [rec(0, 33_000, 0, 0, 100), rec(1, 33_000, 1, 1, 100)]
    large = [rec(2, 538_000, 0, 90, 100), rec(3, 538_000, 1, 88, 100)]
    lines = []
    for recs in (small, small + large):
        with Progress(TextColumn("{task.description}"), console=Console(file=io.StringIO())) as progress:
            SearchBar(cfg, progress).attach(Records(recs))
            lines.append(progress.tasks[0].description)
    assert lines == ["search tabletop floor>0.033M", "search tabletop floor in (0.033M, 0.538M]"]


def test_the_search_bar_counts_trainings_not_trials():
    # An extend trial evaluates a finished training again: it is not a training of the budget.
    import dataclasses

    from capfloor.configs.study import resolve_study
    from capfloor.search.bar import SearchBar
    from capfloor.search.records import TrialRecord

    first = TrialRecord(
        number=0, state="complete", key="0000", knobs={"width": 0.1}, seed=0, role="anchor",
        params=33_213, successes=3, rollouts=10, success=0.3, verdict="fail", rule="sprt", steps=1500,
    )  # fmt: skip
    extend = dataclasses.replace(first, number=1, role="extend", successes=18, rollouts=50, success=0.36)
    running = dataclasses.replace(first, number=2, state="running", key="0002", knobs={"width": 1.0})

    class Records:
        def records(self):
            return [first, extend, running]

    with Progress(TextColumn("{task.description}"), console=Console(file=io.StringIO())) as progress:
        SearchBar(resolve_study(None, "tabletop"), progress).attach(Records())
        assert progress.tasks[0].completed == 1


def test_a_finished_trial_is_one_line_in_a_log():
    # Off a terminal rich wraps at 80 columns: "... n=10 fail" and "(sprt)" came out on two lines.
    from capfloor.configs.study import resolve_study
    from capfloor.search.bar import SearchBar
    from capfloor.search.records import TrialRecord

    rec = TrialRecord(
        number=0, state="complete", key="0000", knobs={"width": 0.1}, seed=0, role="anchor",
        params=33_213, successes=3, rollouts=10, success=0.3, low=0.108, high=0.603, verdict="fail",
        rule="sprt", steps=2000,
    )  # fmt: skip

    class Records:
        def records(self):
            return [rec]

    console = Console(file=io.StringIO(), force_terminal=False, width=80)
    with Progress(TextColumn("{task.description}"), console=console) as progress:
        bar = SearchBar(resolve_study(None, "tabletop"), progress)
        bar.attach(Records())
        bar.event("trial", rec)
    lines = [x for x in console.file.getvalue().splitlines() if x.startswith("trial")]
    assert lines == ["trial   0 anchor  params=  0.033M seed=0 success=0.300 [0.108, 0.603] n=10 fail (sprt)"]
