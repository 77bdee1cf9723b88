"""The floor decision on fast synthetic objectives, and resume after an interrupted search."""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
from collections import Counter
from pathlib import Path

import pytest

from capfloor.common.errors import CapfloorError
from capfloor.configs.study import DecisionConfig, EvalBudget, SpaceConfig, StudyConfig
from capfloor.search import (
    PAPER_CURVE,
    Counts,
    OracleBackend,
    Search,
    SequentialTest,
    open_storage,
    run_search,
)


def _paper_study(name: str, seed: int = 0, **decision) -> StudyConfig:
    base = OracleBackend().base_params
    width = (math.sqrt(PAPER_CURVE[0][0] / base), math.sqrt(PAPER_CURVE[-1][0] / base))
    return StudyConfig(
        name=name,
        tasks="oracle",
        target=0.95,
        space=SpaceConfig(base="oracle", width=width),
        eval=EvalBudget(batch_inits=5, max_inits=50),
        decision=DecisionConfig(**decision),
        seed=seed,
    )


class CountingOracle(OracleBackend):
    """Counts train calls per trial dir; optionally raises Ctrl-C in the n-th training."""

    def __init__(self, interrupt_at: int | None = None, **kw):
        super().__init__(**kw)
        self.calls: Counter = Counter()
        self.interrupt_at = interrupt_at

    def train(self, candidate, seed, trial_dir: Path):
        self.calls[trial_dir.name] += 1
        if self.interrupt_at is not None and sum(self.calls.values()) == self.interrupt_at:
            (trial_dir / "partial.ckpt").write_text("half-trained")
            raise KeyboardInterrupt
        return super().train(candidate, seed, trial_dir)


class RolloutOracle(OracleBackend):
    """The oracle's counts, reported rollout by rollout as an Evaluator does."""

    @contextlib.contextmanager
    def evaluator(self, model):
        with super().evaluator(model) as draw:

            def run(inits, on_rollout=None):
                counts = draw(inits)
                won = 0
                for k in range(1, counts.rollouts + 1):
                    won = min(counts.successes, k)
                    if on_rollout is not None:
                        on_rollout(k, counts.rollouts, won)
                return counts

            yield run


def test_a_trials_evaluation_reports_its_rollouts_as_they_finish(tmp_path):
    # a LIBERO evaluation of one init per task takes 30-50 minutes here: the search's line counts them
    cfg = _paper_study("rollouts", seed=3)
    events = []
    search = Search(
        cfg,
        RolloutOracle(),
        tmp_path,
        open_storage(":memory:", tmp_path),
        on_event=lambda e, _: events.append(e),
    )
    search.work()
    lines = [e for e in events if e.startswith("evaluate 0000: ")]
    n = RolloutOracle().tasks_per_suite * len(RolloutOracle().suites) * cfg.eval.batch_inits
    assert lines[0].startswith(f"evaluate 0000: 1/{n} rollouts of inits 0-4, ")
    assert f"evaluate 0000: {n}/{n} rollouts of inits 0-4, " in lines[n - 1]
    # a second batch (the sequential test went on) counts on from the first's rollouts
    assert len(lines) > n and lines[n].startswith(f"evaluate 0000: 1/{n} rollouts of inits 5-9, ")
    assert lines[n].endswith(f"/{n + 1} successes so far")


def test_sequential_test_stops_early_on_clear_cases():
    t = SequentialTest(target=0.9, indifference=0.05)
    assert t.check(30, 30) == ("pass", "sprt")
    assert t.check(5, 20) == ("fail", "ucb")  # Wilson upper bound far below the zone
    assert t.check(17, 20) is None  # inside the zone: keep sampling
    assert t.final(185, 200)[0] == "pass" and t.final(170, 200)[0] == "fail"


@pytest.mark.parametrize("target", [0.95, 0.99, 0.999])
def test_sequential_test_keeps_h1_below_one_near_the_top(target):
    # The quick study's zone is 0.1; at 0.95 it used to put H1 at 1, where one failure fails anyone.
    t = SequentialTest(target=target, indifference=0.1)
    assert t.p0 < target < t.p1 < 1
    assert t.p1 - target == pytest.approx((1 - target) / 2)
    assert t.check(39, 40) != ("fail", "sprt")
    with pytest.raises(ValueError, match="must be in"):
        SequentialTest(target=1.0)


@pytest.mark.parametrize("target", [0.95, 0.99])
@pytest.mark.parametrize("oracle_seed", [0, 1, 2])
def test_a_candidate_clearly_above_a_high_target_passes(tmp_path, target, oracle_seed):
    # `capfloor search --target 0.95` on the quick study: its zone (0.1 at 0.3) is carried to the target.
    from capfloor.configs.study import resolve_study

    # Seeds that agree (SD 0.002, assumed and drawn): the zone is the subject here, not seed noise.
    cfg = resolve_study(None, "tabletop").with_overrides(
        target=target, name=f"high-{oracle_seed}", seed_sd=0.002
    )
    above = 1 - (1 - target) / 3  # 0.983 for 0.95, 0.997 for 0.99: a third of the target's failures
    spec = {
        "kind": "oracle",
        "curve": [[1e3, above], [1e8, above]],
        "oracle_seed": oracle_seed,
        "seed_sd": 0.002,
    }
    state = run_search(cfg, run_dir=tmp_path / "run", backend_spec=spec, progress=False)
    assert state.done and state.floor is not None, state.reason
    assert state.floor.status == "pass" and all(r.verdict == "pass" for r in state.floor.records)


def test_target_one_is_refused_before_a_search_starts(tmp_path):
    from capfloor.configs.study import resolve_study

    with pytest.raises(CapfloorError, match="cannot be shown by any finite number of rollouts"):
        resolve_study(None, "tabletop").with_overrides(target=1.0)


def test_counts_overall_is_the_mean_of_suite_means():
    c = Counts({"a": [9, 10]}).merge(Counts({"a": [1, 10], "b": [5, 5]}))
    assert c.per_suite == {"a": [10, 20], "b": [5, 5]}
    assert c.overall == pytest.approx(0.75) and c.rollouts == 25


def test_floor_on_a_step_objective_is_bracketed_within_resolution(tmp_path):
    # Success jumps from 30% to 100% between 1.00e5 and 1.01e5 parameters; no seed noise.
    curve = ((1e4, 0.3), (1.0e5, 0.3), (1.01e5, 1.0), (1e7, 1.0))
    backend = OracleBackend(curve=curve, base_params=1e5, seed_sd=0.0)
    cfg = StudyConfig(
        name="step",
        tasks="oracle",
        target=0.9,
        space=SpaceConfig(base="oracle", width=(math.sqrt(0.1), math.sqrt(100))),
        eval=EvalBudget(batch_inits=1, max_inits=20),
        decision=DecisionConfig(indifference=0.05, seeds=2, resolution=1.25),
    )
    search = Search(cfg, backend, tmp_path, open_storage(":memory:", tmp_path))
    state = search.work()
    assert state.done and state.reason == "floor"
    assert 1.01e5 <= state.floor.params <= 1.25 * 1.01e5
    assert state.lo.params <= 1.0e5 and state.ratio() <= 1.25
    assert state.floor.confirmed and state.floor.seeds == [0, 1]
    records = [r for r in search.records() if r.state == "complete"]
    # clear failures (30%) stop after one batch of 10 rollouts (UCB), clear passes after a few
    # (seeds after the first, and a first seed extended before seeds combine, run every batch)
    assert all(r.rollouts <= 40 for r in records if r.role not in ("confirm", "extend"))
    assert len(records) <= cfg.decision.max_trainings
    # constraints and the dashboard attrs are on every finished trial
    for t in search.study.get_trials():
        assert {"success", "success_low", "success_high", "rollouts"} <= set(t.user_attrs)
        assert t.system_attrs  # set_constraint stores the constraint there


def test_floor_on_the_papers_curve_meets_the_target(tmp_path):
    backend = OracleBackend(oracle_seed=1)
    state = Search(
        _paper_study("paper", seed=1), backend, tmp_path, open_storage(":memory:", tmp_path)
    ).work()
    crossing = backend.crossing(0.95)
    assert state.done
    assert crossing / 1.25 <= state.floor.params <= crossing * 1.25
    assert backend.true_success(state.floor.params) >= 0.94
    d = _paper_study("paper").decision
    assert d.seeds <= len(state.floor.records) <= d.max_seeds


def test_trial_budget_stops_the_search_with_a_best_candidate(tmp_path):
    # 8 trainings for the whole study, 5 of them kept for the budget check: the bracket gets 3.
    search = Search(
        _paper_study("budget", max_trainings=8), OracleBackend(), tmp_path, open_storage(":memory:", tmp_path)
    )
    state = search.work()
    assert not state.done and state.reason == "trial budget spent"
    assert state.floor is not None
    assert len(search.study.get_trials()) == 8 - search.cfg.decision.check_reserve == 3


def test_no_candidate_meets_an_unreachable_target(tmp_path):
    cfg = _paper_study("unreachable").with_overrides(target=0.999)
    state = Search(cfg, OracleBackend(seed_sd=0.0), tmp_path, open_storage(":memory:", tmp_path)).work()
    assert state.done and state.floor is None and "no candidate" in state.reason


def test_resume_after_ctrl_c_redoes_no_finished_trial(tmp_path):
    cfg = _paper_study("resume", seed=2)
    storage = str(tmp_path / "study.journal")
    first = CountingOracle(interrupt_at=4)
    with pytest.raises(KeyboardInterrupt):
        Search(cfg, first, tmp_path, open_storage(storage, tmp_path)).work()
    interrupted = [k for k, n in first.calls.items() if (tmp_path / "trials" / k / "partial.ckpt").exists()]
    assert len(interrupted) == 1 and sum(first.calls.values()) == 4

    second = CountingOracle()
    search = Search(cfg, second, tmp_path, open_storage(storage, tmp_path))
    state = search.work()
    assert state.done
    finished_before = set(first.calls) - set(interrupted)
    # An ``extend`` trial evaluates a finished training further: it loads that training (a finished
    # run returns at once), under the same key, so only those keys may be seen again.
    records = [r for r in search.records() if r.state == "complete"]
    extended = {r.key for r in records if r.role == "extend"}
    assert not (finished_before & set(second.calls)) - extended, "a finished trial was trained again"
    assert second.calls[interrupted[0]] == 1 + (interrupted[0] in extended), (
        "the interrupted trial resumes in its own trial dir"
    )
    keys = [r.key for r in records if r.role != "extend"]
    assert len(keys) == len(set(keys))
    # the whole search equals an uninterrupted one with the same seeds
    fresh = Search(
        cfg.with_overrides(name="fresh"), OracleBackend(), tmp_path / "f", open_storage(":memory:", tmp_path)
    ).work()
    assert fresh.floor.params == state.floor.params


def test_repeated_ctrl_c_does_not_use_up_the_retry_limit(tmp_path):
    cfg = _paper_study("ctrl-c", seed=2)
    storage = str(tmp_path / "study.journal")
    for _ in range(5):  # more than the crash-retry limit, all in the same trial
        oracle = CountingOracle(interrupt_at=1)
        with pytest.raises(KeyboardInterrupt):
            Search(cfg, oracle, tmp_path, open_storage(storage, tmp_path)).work()
    assert list(oracle.calls) == ["0000"]
    state = Search(cfg, CountingOracle(), tmp_path, open_storage(storage, tmp_path)).work()
    assert state.done


def test_run_search_writes_a_resumable_run_dir(tmp_path):
    cfg = _paper_study("cli", seed=3)
    state = run_search(
        cfg, run_dir=tmp_path, backend_spec={"kind": "oracle", "oracle_seed": 3}, progress=False
    )
    assert (tmp_path / "study.journal").exists() and (tmp_path / "study.json").exists()
    again = run_search(
        cfg, run_dir=tmp_path, backend_spec={"kind": "oracle", "oracle_seed": 3}, progress=False
    )
    assert again.floor.params == state.floor.params
    eval_logs = sorted((tmp_path / "trials").glob("*/eval.jsonl"))
    assert len(eval_logs) == sum(len(g.records) for g in again.all_groups)  # the budget check's too


def test_killed_worker_trial_is_retried_on_the_journal_storage(tmp_path):
    # The journal has no heartbeat: the survivor sees the victim's pid is gone, fails and re-queues its trial.
    from _kill import kill_scenario

    kill_scenario(str(tmp_path / "run" / "study.journal"), tmp_path / "run", "journal-kill")


def test_two_local_workers_share_one_journal_study(tmp_path):
    # Seeds that agree (SD 0.002, assumed and drawn): the sharing is the subject, not seed noise. Two
    # workers bisect speculatively, so how many trainings the bracket takes depends on their timing; on
    # a loaded machine it passed the default 16 (trial budget spent). The budget is not the subject.
    cfg = _paper_study("two-workers", seed=6, seed_sd=0.002, max_trainings=40)
    spec = {
        "kind": "oracle",
        "oracle_seed": 6,
        "train_seconds": 0.5,
        "seed_sd": 0.002,
    }  # trials outlast start-up
    state = run_search(cfg, run_dir=tmp_path, workers=2, backend_spec=spec, progress=False)
    assert state.done
    import optuna

    study = optuna.load_study(study_name="two-workers", storage=open_storage(None, tmp_path))
    workers = {t.user_attrs["worker"] for t in study.get_trials()}
    assert len(workers) == 2, "both processes ran trials"
    trials = [t for t in study.get_trials() if t.user_attrs.get("role") != "extend"]
    keys = [(tuple(sorted(t.params.items())), t.user_attrs["seed"], t.user_attrs["budget"]) for t in trials]
    assert len(keys) == len(set(keys)), "no candidate/seed/budget was trained twice"


def test_cpu_training_threads_split_the_cores_among_local_workers(monkeypatch):
    from capfloor.search import train_threads

    cores = len(os.sched_getaffinity(0))
    monkeypatch.delenv("CAPFLOOR_TORCH_THREADS", raising=False)
    monkeypatch.delenv("CAPFLOOR_LOCAL_WORKERS", raising=False)
    assert train_threads() == cores
    monkeypatch.setenv("CAPFLOOR_LOCAL_WORKERS", str(cores))
    assert train_threads() == 1
    monkeypatch.setenv("CAPFLOOR_LOCAL_WORKERS", str(4 * cores))
    assert train_threads() == 1  # never zero
    monkeypatch.setenv("CAPFLOOR_TORCH_THREADS", "3")
    assert train_threads() == 3


def test_unknown_task_set_fails_before_the_run_dir_is_written(tmp_path):
    cfg = dataclasses.replace(_paper_study("bad-tasks", seed=1), tasks="no_such_taskset")
    with pytest.raises(CapfloorError, match="unknown task set 'no_such_taskset'"):
        run_search(cfg, run_dir=tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()


def test_a_study_run_on_another_task_list_is_not_resumed(tmp_path):
    from capfloor.search import check_task_list

    cfg = _paper_study("tasks-changed", seed=2)
    names = ["red_to_blue", "both_to_yellow"]
    storage = open_storage(None, tmp_path)
    check_task_list(storage, cfg, names, tmp_path)  # no study yet: nothing to compare
    Search(cfg, OracleBackend(), tmp_path, storage).save_config({"kind": "oracle"}, names)
    check_task_list(open_storage(None, tmp_path), cfg, names, tmp_path)  # same tasks: resumes
    with pytest.raises(CapfloorError, match="both_to_yellow no longer in it") as info:
        check_task_list(open_storage(None, tmp_path), cfg, ["red_to_blue", "green_to_blue"], tmp_path)
    assert "use another --study name, or delete" in str(info.value) and "\n" not in str(info.value)
    # The same names, but the task set's scenes changed (it stored no version: it ran on version 1).
    check_task_list(open_storage(None, tmp_path), cfg, names, tmp_path, version=1)
    with pytest.raises(CapfloorError, match="version 1 of its scenes, now 2"):
        check_task_list(open_storage(None, tmp_path), cfg, names, tmp_path, version=2)
    versioned = _paper_study("tasks-versioned", seed=2)
    Search(versioned, OracleBackend(), tmp_path, storage).save_config({"kind": "oracle"}, names, 2)
    check_task_list(open_storage(None, tmp_path), versioned, names, tmp_path, version=2)
    with pytest.raises(CapfloorError, match="version 2 of its scenes, now 3"):
        check_task_list(open_storage(None, tmp_path), versioned, names, tmp_path, version=3)


def test_ctrl_c_on_the_cli_exits_130_with_the_resume_hint_and_resumes(tmp_path):
    import json
    import signal
    import subprocess
    import sys
    import time

    study = tmp_path / "oracle.yaml"
    study.write_text(
        "name: cli-ctrl-c\ntasks: oracle\ntarget: 0.95\n"
        "space: {base: oracle, width: [0.4, 4.2]}\n"
        "eval: {batch_inits: 5, max_inits: 50}\n"
    )
    run_dir = tmp_path / "run"
    cmd = [
        sys.executable,
        "-c",
        "from capfloor.cli import main; main()",
        "search",
        "--study",
        str(study),
        "--run-dir",
        str(run_dir),
        "--backend",
        json.dumps({"kind": "oracle", "train_seconds": 2}),
    ]
    # A shell that starts jobs in the background (nohup ... &, some CI runners) leaves SIGINT ignored,
    # and Python then installs no KeyboardInterrupt handler: give the child a terminal's default.
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    progress = run_dir / "trials" / "0000" / "oracle_train.json"
    deadline = time.time() + 120
    while time.time() < deadline and not (progress.exists() and proc.poll() is None):
        time.sleep(0.1)
    assert progress.exists(), "the first training never started"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "resume" in err
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "floor" in done.stdout.lower()


def test_real_backend_rounds_cnn_widths_to_the_spaces_channel_multiple():
    from capfloor.configs.study import resolve_study
    from capfloor.search import TrainEvalBackend

    cfg = resolve_study(None, "tabletop")
    widths = TrainEvalBackend(cfg).describe({"width": 0.66}).config["cnn_widths"]
    assert all(c % 8 == 0 for c in widths), widths
    four = dataclasses.replace(cfg, space=dataclasses.replace(cfg.space, channel_multiple=4))
    assert list(TrainEvalBackend(four).describe({"width": 0.66}).config["cnn_widths"]) == [20, 44, 72, 104]


@pytest.mark.libero
def test_a_search_without_its_demos_fails_before_anything_is_written(tmp_path, monkeypatch):
    # `capfloor search --tasks libero --target 0.95` with lerobot/libero in no cache: it used to write
    # runs/libero/ and start trial 0000 before the training found no dataset.
    import huggingface_hub.constants
    import lerobot.utils.constants

    from capfloor.configs.study import resolve_study

    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_CACHE", str(tmp_path / "hub"))
    monkeypatch.setattr(lerobot.utils.constants, "HF_LEROBOT_HOME", tmp_path / "lerobot")
    cfg = resolve_study(None, "libero").with_overrides(target=0.95)
    with pytest.raises(CapfloorError, match="huggingface-cli download lerobot/libero") as err:
        run_search(cfg, run_dir=tmp_path / "runs" / "libero", progress=False)
    assert "\n" not in str(err.value) and "has no demos here" in str(err.value)
    # ...and the way without the hub: the scripted expert's recording, passed with --set
    assert "`capfloor demos libero --out data/libero` and add `--set train.dataset=data/libero`" in str(
        err.value
    )
    assert not (tmp_path / "runs").exists()
