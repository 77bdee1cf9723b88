"""capfloor.evaluate: Wilson intervals, result bookkeeping, and real closed-loop rollouts on tabletop."""

from __future__ import annotations

import json

import pytest

from capfloor.errors import CapfloorError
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
    with Evaluator("expert", SUITE, workers=2, progress=False) as ev:
        first = ev.run(range(0, 2), tasks=[0, 3])
        second = ev.run(range(2, 4), tasks=[0, 3])  # the same workers serve the next batch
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
    from capfloor import evaluate as ev

    ev._worker_init(ev.EXPERT, "_capped:tabletop_one_live_env", "temporal_ensembling", None)
    try:
        first = ev._run_episode((0, 3))
        ev._run_episode((1, 3))
        assert list(ev._WORKER["envs"]) == [1]  # task 0's env was closed to make room
        again = ev._run_episode((0, 3))  # rebuilt, and the rollout is the same
        assert list(ev._WORKER["envs"]) == [0]
        assert again == first
    finally:
        for env in ev._WORKER["envs"].values():
            env.close()
        ev._WORKER.clear()


def test_with_few_live_envs_rollouts_run_task_by_task():
    with Evaluator("expert", "_capped:tabletop_one_live_env", workers=1, progress=False) as evaluator:
        result = evaluator.run([0, 1, 2], tasks=[0, 1])
    assert [(e.task_id, e.init_index) for e in result.episodes] == [(t, i) for t in (0, 1) for i in (0, 1, 2)]
    assert all(e.success for e in result.episodes)
