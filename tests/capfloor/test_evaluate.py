"""capfloor.evaluate: Wilson intervals, result bookkeeping, and real closed-loop rollouts on tabletop."""

from __future__ import annotations

import json

import pytest

from capfloor.common.errors import CapfloorError
from capfloor.evaluate import Episode, EvalResult, Evaluator, evaluate, wilson_interval

SUITE = "tabletop_spatial"


@pytest.mark.parametrize(
    ("k", "n", "lo", "hi"),
    [
        # Newcombe (1998), Table I: 81/263 -> 0.2553-0.3662; 0/10 and 10/10 are the textbook edge cases.
        (81, 263, 0.2553, 0.3662),
        (0, 10, 0.0, 0.2775),
        (10, 10, 0.7225, 1.0),
        (5, 10, 0.2366, 0.7634),
        (47, 50, 0.8378, 0.9794),
    ],
)
def test_wilson_interval_matches_published_values(k, n, lo, hi):
    got = wilson_interval(k, n)
    assert got == pytest.approx((lo, hi), abs=5e-5)


def test_wilson_interval_edge_cases():
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def _result(episodes, checkpoint="ck") -> EvalResult:
    return EvalResult(
        "ts", checkpoint, "temporal_ensembling", [Episode(*e) for e in episodes], {0: "a", 1: "b", 2: "c"}
    )


def test_overall_is_the_mean_of_suite_means_and_results_merge():
    # suite "s" (tasks 0, 1): 3/4; suite "l" (task 2): 0/2 -> overall (0.75 + 0) / 2, pooled 3/6
    first = _result([(0, "s", 0, True, 10), (1, "s", 0, True, 12), (2, "l", 0, False, 50)])
    second = _result([(0, "s", 1, True, 8), (1, "s", 1, False, 40), (2, "l", 1, False, 50)])
    both = first.merge(second)
    assert both.n_rollouts == 6 and both.successes == 3
    assert both.per_suite()["s"]["success"] == 0.75 and both.per_suite()["l"]["success"] == 0.0
    assert both.overall == pytest.approx(0.375)
    assert both.per_task()[0] == {
        "suite": "s",
        "name": "a",
        "successes": 2,
        "n": 2,
        "success": 1.0,
        "ci95": list(wilson_interval(2, 2)),
        "mean_length": 9.0,
    }
    assert both.interval == wilson_interval(3, 6)
    again = EvalResult.from_json(json.loads(json.dumps(both.to_json())))
    assert (
        again.episodes == both.episodes
        and again.overall == both.overall
        and again.task_names == both.task_names
    )
    with pytest.raises(CapfloorError, match=r"rollout \(task, init\) \(0, 0\)"):
        both.merge(first)
    with pytest.raises(CapfloorError, match="different checkpoints"):
        first.merge(_result([], checkpoint="other"))


def _expert_directly(taskset_name, task_ids, inits):
    """The scripted expert run in this process, with the same episode loop semantics."""
    from capfloor.tasksets import get_taskset

    ts = get_taskset(taskset_name)
    out = []
    for t in task_ids:
        task = ts.tasks[t]
        env = ts.make_env(task)
        for i in inits:
            obs = env.reset(i)
            expert = ts.make_expert(env)
            expert.reset()
            success, length = False, 0
            for _ in range(task.max_steps):
                obs, success, done = env.step(expert.act(obs))
                length += 1
                if success or done:
                    break
            out.append(Episode(t, task.suite, i, bool(success), length))
        env.close()
    return out


def test_evaluating_the_scripted_expert_reports_its_true_success():
    """The pool over two workers and two batches reproduces the expert's own rollouts exactly."""
    calls = []
    with Evaluator("expert", SUITE, workers=2, progress=False) as ev:
        first = ev.run(range(0, 2), tasks=[0, 3], on_rollout=lambda *c: calls.append(c))
        second = ev.run(range(2, 4), tasks=[0, 3])  # the same workers serve the next batch
    # each finished rollout is counted as it comes in (a search's progress line shows them)
    assert [(done, total) for done, total, _ in calls] == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert calls[-1][2] == first.successes
    result = first.merge(second)
    assert result.episodes == sorted(
        _expert_directly(SUITE, [0, 3], range(4)), key=lambda e: (e.task_id, e.init_index)
    )
    assert result.successes >= 6  # the expert solves these tasks (its demos succeed)


def test_evaluation_errors_are_one_line(tmp_path):
    for call, match in [
        (lambda: evaluate(tmp_path / "nope", SUITE, episodes=1, progress=False), "checkpoint .* not found"),
        (lambda: evaluate("expert", SUITE, episodes=0, progress=False), "episodes=0"),
        (lambda: Evaluator("expert", SUITE, workers=0), "workers=0"),
        (lambda: evaluate("expert", "no_such_set", episodes=1), "unknown task set"),
    ]:
        with pytest.raises(CapfloorError, match=match) as err:
            call()
        assert "\n" not in str(err.value)
    with Evaluator("expert", SUITE, workers=1, progress=False) as ev:
        with pytest.raises(CapfloorError, match=r"init states must lie in 0..49"):
            ev.run([50])
        with pytest.raises(CapfloorError, match="task ids"):
            ev.run([0], tasks=[99])


def test_a_worker_keeps_no_more_envs_alive_than_the_task_set_allows():
    from capfloor.evaluate import worker as ew

    ew.worker_init(ew.EXPERT, "_capped:tabletop_one_live_env", "temporal_ensembling", None)
    try:
        first = ew.run_episode((0, 3))
        ew.run_episode((1, 3))
        assert list(ew.WORKER["envs"]) == [1]  # task 0's env was closed to make room
        again = ew.run_episode((0, 3))  # rebuilt, and the rollout is the same
        assert list(ew.WORKER["envs"]) == [0]
        assert again == first
    finally:
        for env in ew.WORKER["envs"].values():
            env.close()
        ew.WORKER.clear()


def test_with_few_live_envs_rollouts_run_task_by_task():
    with Evaluator("expert", "_capped:tabletop_one_live_env", workers=1, progress=False) as evaluator:
        result = evaluator.run([0, 1, 2], tasks=[0, 1])
    assert [(e.task_id, e.init_index) for e in result.episodes] == [(t, i) for t in (0, 1) for i in (0, 1, 2)]
    assert all(e.success for e in result.episodes)


# --- task-id mapping, the permutation probe and the inference knobs -----------------------------------


def _checkpoint(path, task_map, head="l1", extra=None, n_tasks=None):
    """An untrained 0.09M policy for tabletop's 64 px cameras with ``task_map`` as its task ids."""
    from minerva_models import MinervaPolicy, get_preset, save_checkpoint

    n = n_tasks or (max(task_map) + 1)
    policy = MinervaPolicy(get_preset("minerva-0.09m", head=head, n_tasks=n, image_size=72, crop_size=64))
    policy.set_normalization(
        {
            "observation.state": {"mean": [0.0] * 8, "std": [1.0] * 8},
            "action": {"min": [-1.0] * 7, "max": [1.0] * 7},
        }
    )
    return save_checkpoint(path, policy, task_map=task_map, extra={"data_resolution": 64, **(extra or {})})


def test_tasks_sharing_an_instruction_run_with_their_shared_id(tmp_path, monkeypatch):
    """LIBERO-90's case: 3 tasks, 2 ids. The evaluation must use ``task.task_id`` and a 2-row table."""
    import minerva_models
    from capfloor.evaluate import worker as ew
    from capfloor.tasksets import get_taskset
    from capfloor.train import model_config_for
    from minerva_models import get_preset

    name = "_shared_ids:tabletop_shared_instruction"
    ts = get_taskset(name)
    assert model_config_for(ts, get_preset("minerva-0.09m")).n_tasks == 2  # not one row per task
    checkpoint = _checkpoint(tmp_path / "ck", {0: ts.tasks[0].instruction, 1: ts.tasks[1].instruction})
    with Evaluator(checkpoint, name, progress=False) as evaluator:
        assert evaluator.policy_ids == [0, 1, 0]
    rows = []
    real = minerva_models.make_executor

    def spy(*args, **kwargs):
        executor = real(*args, **kwargs)
        reset = executor.reset
        executor.reset = lambda task: (rows.append(int(task)), reset(task))[1]
        return executor

    monkeypatch.setattr(minerva_models, "make_executor", spy)
    ew.worker_init(str(checkpoint), name, "temporal_ensembling", None, evaluator.policy_ids)
    try:
        for task in range(3):
            ew.run_episode((task, 0))
    finally:
        for env in ew.WORKER["envs"].values():
            env.close()
        ew.WORKER.clear()
    assert rows == [0, 1, 0]


def test_each_worker_runs_the_evaluators_worker_setup_on_its_loaded_state(tmp_path):
    """``worker_setup`` reaches every worker after the policy is loaded: one that drops the policy
    turns the untrained checkpoint's rollouts into the scripted expert's, episode for episode."""
    import operator

    from capfloor.tasksets import get_taskset

    full = get_taskset("tabletop")
    checkpoint = _checkpoint(tmp_path / "ck", {t.task_id: t.instruction for t in full.tasks})
    drop_policy = operator.methodcaller("__setitem__", "policy", None)  # picklable for spawn
    runs = {}
    for name, setup in (("plain", None), ("dropped", drop_policy)):
        with Evaluator(checkpoint, "tabletop", workers=2, progress=False, worker_setup=setup) as ev:
            runs[name] = ev.run(range(2), tasks=[0]).episodes
    assert runs["dropped"] == _expert_directly("tabletop", [0], range(2))
    assert runs["plain"] != runs["dropped"]  # the untrained policy does not roll out as the expert


def test_a_pooled_checkpoint_runs_on_one_suite_by_instruction(tmp_path):
    from capfloor.tasksets import get_taskset

    full = get_taskset("tabletop")
    checkpoint = _checkpoint(tmp_path / "ck", {t.task_id: t.instruction for t in full.tasks})
    goal = get_taskset("tabletop_goal")
    expected = [next(f.task_id for f in full.tasks if f.name == t.name) for t in goal.tasks]
    assert expected[0] > 0  # the goal suite is not the first of the pooled set
    with Evaluator(checkpoint, "tabletop_goal", progress=False) as evaluator:
        assert evaluator.policy_ids == expected
        result = evaluator.run([0], tasks=[0])
    assert result.n_rollouts == 1 and result.episodes[0].suite == "tabletop_goal"
    # a checkpoint that saw two goal tasks refuses the tasks it never saw, in one line
    two = get_taskset("_shared_ids:tabletop_goal_two")
    small = _checkpoint(tmp_path / "small", {t.task_id: t.instruction for t in two.tasks})
    with pytest.raises(CapfloorError, match=r"never saw \d+ task\(s\) of 'tabletop_goal'") as err:
        Evaluator(small, "tabletop_goal", progress=False)
    assert "\n" not in str(err.value)


def test_tasks_without_demos_are_left_out_and_named(tmp_path):
    from capfloor.tasksets import get_taskset

    two = get_taskset("_shared_ids:tabletop_goal_two")
    task_map = {t.task_id: t.instruction for t in two.tasks}
    checkpoint = _checkpoint(tmp_path / "ck", task_map, extra={"tasks_present": [0]})
    result = evaluate(checkpoint, "_shared_ids:tabletop_goal_two", episodes=1, progress=False)
    assert [e.task_id for e in result.episodes] == [0]
    assert result.left_out == {two.tasks[1].name: "no demos in the training dataset"}
    assert EvalResult.from_json(result.to_json()).left_out == result.left_out


def test_permutation_probe_rewrites_ids_within_each_suite():
    from capfloor.evaluate import permute_task_ids

    ids = [0, 1, 2, 3, 4, None, 5]
    suites = ["a", "a", "a", "b", "b", "b", "b"]
    assert permute_task_ids(ids, suites, "rotate") == [1, 2, 0, 4, 5, None, 3]
    assert permute_task_ids(ids, suites, "first") == [0, 0, 0, 3, 3, None, 3]
    seeded = permute_task_ids(ids, suites, "7")
    assert seeded == permute_task_ids(ids, suites, "7")  # a seed is one fixed permutation
    assert sorted(seeded[:3]) == [0, 1, 2] and sorted(x for x in seeded[3:] if x is not None) == [3, 4, 5]
    # shared ids (LIBERO-90) rotate as one row
    assert permute_task_ids([0, 1, 0], ["s"] * 3, "rotate") == [1, 0, 1]


def test_eval_knobs_and_probe_are_recorded_in_eval_json(tmp_path, monkeypatch):
    import sys

    from capfloor import cli
    from capfloor.tasksets import get_taskset

    two = get_taskset("_shared_ids:tabletop_goal_two")
    checkpoint = _checkpoint(tmp_path / "ck", {t.task_id: t.instruction for t in two.tasks}, head="flow")
    out = tmp_path / "eval.json"
    argv = [
        "capfloor",
        "eval",
        str(checkpoint),
        "--tasks",
        "_shared_ids:tabletop_goal_two",
        "--episodes",
        "1",
    ]
    argv += ["--strategy", "bid", "--horizon", "4", "--candidates", "3", "--temperature", "0.5"]
    monkeypatch.setattr(sys, "argv", [*argv, "--permute-tasks", "rotate", "--out", str(out), "--quiet"])
    cli.main()
    result = json.loads(out.read_text())
    assert result["options"] == {
        "strategy": "bid",
        "horizon": 4,
        "temperature": 0.5,
        "ensemble_decay": None,
        "candidates": 3,
        "permute_tasks": "rotate",
    }
    assert result["n_rollouts"] == 2


def test_eval_knobs_that_do_not_fit_the_strategy_are_refused_in_one_line(tmp_path):
    from capfloor.evaluate import EvalOptions

    for kwargs, match in [
        (dict(horizon=4), "horizon does not apply to strategy 'temporal_ensembling'"),
        (dict(strategy="chunking", ensemble_decay=0.1), "ensemble_decay does not apply"),
        (dict(strategy="chunking", candidates=4), "candidates does not apply"),
        (dict(permute_tasks="shuffle"), "permute_tasks='shuffle'"),
        (dict(strategy="nope"), "unknown strategy"),
    ]:
        with pytest.raises(CapfloorError, match=match) as err:
            EvalOptions(**kwargs)
        assert "\n" not in str(err.value)
    from capfloor.tasksets import get_taskset

    checkpoint = _checkpoint(tmp_path / "ck", {t.task_id: t.instruction for t in get_taskset(SUITE).tasks})
    for options, match in [
        (EvalOptions("chunking", horizon=99), "horizon=99"),
        (EvalOptions(temperature=0.5), "temperature scales the flow head"),
    ]:
        with pytest.raises(CapfloorError, match=match):
            Evaluator(checkpoint, SUITE, options=options, progress=False)


def test_a_sigterm_stops_an_evaluation_like_ctrl_c_and_leaves_no_temporary_export(tmp_path):
    """``kill``/``timeout``/a scheduler's preemption send SIGTERM, which by default kills Python before
    any clean-up: the ONNX export in the temporary directory stayed behind. The CLI turns it into an
    interrupt: the pool and the export are cleaned up, and the status is 143."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from capfloor.tasksets import get_taskset

    checkpoint = _checkpoint(tmp_path / "ck", {t.task_id: t.instruction for t in get_taskset(SUITE).tasks})
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    argv = [sys.executable, "-c", "from capfloor.cli import main; main()", "eval", str(checkpoint)]
    argv += ["--tasks", SUITE, "--episodes", "50", "--runtime", "onnx", "--out", str(tmp_path / "e.json")]
    proc = subprocess.Popen(argv, env={**os.environ, "TMPDIR": str(tmp)}, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    while not list(tmp.glob("capfloor-eval-onnx-*/onnx/manifest.json")) and time.time() < deadline:
        assert proc.poll() is None, proc.stderr.read()
        time.sleep(0.2)
    assert list(tmp.glob("capfloor-eval-onnx-*")), "the evaluation never exported its checkpoint"
    time.sleep(3.0)  # into the worker pool's start or its first rollouts
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    assert "interrupted" in err and "Traceback" not in err, err
    assert not list(tmp.glob("capfloor-eval-onnx-*")), "the temporary ONNX export was left behind"
    assert not (tmp_path / "e.json").exists()
