"""The embedded tabletop task set: registry, observation contract, deterministic resets, success
predicates, the scripted expert, and one-line errors for bad names."""

from __future__ import annotations

import dataclasses
import gc
import subprocess
import sys

import numpy as np
import pytest
from _fork_render import render_in_forked_child

from capfloor.common.errors import CapfloorError
from capfloor.tasksets import egl_display, get_taskset, taskset_names
from capfloor.tasksets.base import OBS_STATE, image_key
from capfloor.tasksets.tabletop.expert import run_expert_episode
from capfloor.tasksets.tabletop.taskset import (
    SUITES,
    Subgoal,
    TabletopEnv,
    TabletopTaskSet,
    init_jitter,
    init_state,
    nominal_layout,
)

IMAGE = image_key("image")
WRIST = image_key("wrist_image")


@pytest.fixture(scope="module")
def tabletop() -> TabletopTaskSet:
    return get_taskset("tabletop")


def _noop(gripper: float = -1.0) -> np.ndarray:
    return np.array([0, 0, 0, 0, 0, 0, gripper], dtype=np.float32)


def test_registry_has_the_full_set_and_each_suite_numbered_from_zero(tabletop):
    names = taskset_names()
    assert {"tabletop", *SUITES} <= set(names)
    assert [t.task_id for t in tabletop.tasks] == list(range(20))
    assert len({t.name for t in tabletop.tasks}) == 20
    for suite in SUITES:
        one = get_taskset(suite)
        assert [t.task_id for t in one.tasks] == list(range(5))
        assert {t.suite for t in one.tasks} == {suite}
    assert tabletop.views == ("image", "wrist_image") and tabletop.fps == 20
    assert (tabletop.state_dim, tabletop.action_dim, tabletop.resolution) == (8, 7, 64)


def test_observation_contract_and_action_clipping(tabletop):
    env = tabletop.make_env(tabletop.tasks[0])
    try:
        obs = env.reset(0)
        assert set(obs) == {IMAGE, WRIST, OBS_STATE}
        for key in (IMAGE, WRIST):
            assert obs[key].shape == (64, 64, 3) and obs[key].dtype == np.uint8
            assert obs[key].std() > 5  # a real render, not a blank buffer
        assert obs[OBS_STATE].shape == (8,) and obs[OBS_STATE].dtype == np.float32
        z0 = obs[OBS_STATE][2]
        obs, success, done = env.step(np.array([0, 0, 5.0, 0, 0, 0, -1]))  # clipped to +1
        assert not success and not done
        assert 0.01 < obs[OBS_STATE][2] - z0 < 0.031  # the welded hand follows at most one 3 cm step
    finally:
        env.close()


def test_resets_are_deterministic_per_init_state(tabletop):
    """Same index -> same observation (after a rollout in between); other indices and streams differ."""
    for task in tabletop.tasks[::4] + [tabletop.tasks[-1]]:
        env = tabletop.make_env(task)
        try:
            first = env.reset(3)
            for _ in range(5):
                env.step(np.random.default_rng(0).uniform(-1, 1, 7))
            again = env.reset(3)
            for key in first:
                np.testing.assert_array_equal(first[key], again[key])
            other = env.reset(4)
            assert not np.array_equal(first[IMAGE], other[IMAGE])
            demo = env.reset_demo(3)
            assert not np.array_equal(first[IMAGE], demo[IMAGE])
        finally:
            env.close()


def test_several_live_envs_render_independently(tabletop):
    """Envs of different scenes alive at once in one process each render their own scene."""
    envs = [tabletop.make_env(tabletop.tasks[i]) for i in (0, 5, 10)]
    try:
        alone = [e.reset(0)[IMAGE] for e in envs]
        again = [e.reset(0)[IMAGE] for e in reversed(envs)][::-1]
        for a, b in zip(alone, again, strict=True):
            np.testing.assert_array_equal(a, b)
        assert not np.array_equal(alone[0], alone[1])
    finally:
        for e in envs:
            e.close()


def test_a_process_whose_envs_closed_forks_a_child_that_renders(tabletop):
    """The thread's GL context and the EGL display's Mesa threads go with the last env, so a child
    forked afterwards renders (one forked while they lived hung on its first render)."""
    gc.collect()  # envs other tests dropped without closing
    held = egl_display.holders()
    envs = [tabletop.make_env(tabletop.tasks[i]) for i in (0, 5)]
    first = envs[0].reset(0)[IMAGE]
    envs[1].reset(0)
    envs[0].close()
    assert egl_display.holders() == held + 1  # the other env still renders
    envs[1].close()
    assert egl_display.holders() == held == 0
    assert render_in_forked_child() > 0
    again = tabletop.make_env(tabletop.tasks[0])  # a fresh context on the reset display: the same frame
    try:
        np.testing.assert_array_equal(again.reset(0)[IMAGE], first)
    finally:
        again.close()


def test_init_states_are_fixed_and_disjoint_between_eval_and_demo(tabletop):
    task = tabletop.tasks[7]
    a, b = init_state(task, 0), init_state(task, 0)
    for name in a.objects:
        np.testing.assert_array_equal(a.objects[name], b.objects[name])
    evals = {tuple(np.round(init_state(task, i).hand, 6)) for i in range(50)}
    demos = {tuple(np.round(init_state(task, i, stream=1).hand, 6)) for i in range(200)}
    assert len(evals) == 50 and not evals & demos


def test_init_states_vary_around_each_tasks_nominal_layout(tabletop):
    by_suite = {}
    for task in tabletop.tasks:
        nominal = nominal_layout(task)
        by_suite.setdefault(task.suite, []).append(nominal)
        moved = []
        for i in range(50):
            state = init_state(task, i, stream=i % 2)
            for name, xy in state.objects.items():
                offset = np.abs(xy - nominal.objects[name])
                assert offset.max() <= init_jitter(task) + 1e-12, (task.name, i, name)
                moved.append(offset.max())
        assert np.mean(moved) > init_jitter(task) / 4, task.name  # the states really vary
    goal = by_suite["tabletop_goal"]
    assert all(np.array_equal(g.objects["red_cube"], goal[0].objects["red_cube"]) for g in goal)
    spatial = [n.objects["cube_0"] for n in by_suite["tabletop_spatial"]]
    assert len({tuple(np.round(c, 6)) for c in spatial}) == len(spatial)  # each task its own layout


@pytest.mark.parametrize("layout", ["left", "middle", "right", "nearest", "farthest"])
def test_spatial_init_states_put_the_target_cube_where_the_instruction_says(tabletop, layout):
    task = next(t for t in tabletop.tasks if t.layout == layout)
    for i in range(20):
        objects = init_state(task, i).objects
        target, others = objects["cube_0"], [objects["cube_1"], objects["cube_2"]]
        ys, xs = [o[1] for o in others], [o[0] for o in others]
        check = {
            "left": target[1] > max(ys),
            "right": target[1] < min(ys),
            "middle": min(ys) < target[1] < max(ys),
            "nearest": target[0] < min(xs),
            "farthest": target[0] > max(xs),
        }[layout]
        assert check, (layout, i, objects)


def test_success_fires_on_the_expert_rollout_and_not_on_a_noop(tabletop):
    for task in tabletop.tasks:
        env = tabletop.make_env(task, render=False)
        expert = tabletop.make_expert(env)
        assert run_expert_episode(env, expert, 0), task.name
        assert env.steps < task.max_steps
        env.reset(0)
        for _ in range(task.max_steps):
            _, success, done = env.step(_noop())
            assert not success, task.name
        assert done
        env.close()


def test_holding_the_object_at_the_target_is_not_success(tabletop):
    """The predicate needs a release: carry the cube onto the plate, keep the gripper shut."""
    task = tabletop.tasks[5]  # red cube to the plate
    env = tabletop.make_env(task, render=False)
    expert = tabletop.make_expert(env)
    env.reset(1)
    expert.reset()
    while expert.phase != "release":
        action = expert.act()
        if expert.phase == "release":
            break
        env.step(action)
    for _ in range(10):
        _, success, _ = env.step(_noop(gripper=1.0))
        assert not success
    for _ in range(5):
        _, success, _ = env.step(_noop(gripper=-1.0))
    assert success


def test_expert_success_on_a_sample_of_eval_init_states(tabletop):
    """>= 98% on every task is the claim (full 50 states in benchmarks/tabletop_env.py); sample 4 each."""
    failures = []
    for task in tabletop.tasks:
        env = tabletop.make_env(task, render=False)
        expert = tabletop.make_expert(env)
        for i in range(0, 50, 13):
            if not run_expert_episode(env, expert, i):
                failures.append((task.name, i))
    assert len(failures) <= 1, failures


def test_expert_turns_the_gripper_when_a_placed_cube_is_in_the_fingers_sweep(tabletop):
    """Both cubes side by side on the yellow pad (a task the default set had until the policies could
    not tell its stages apart) leaves the red cube where open fingers would strike it while grasping
    the green one: init states 14, 25 and 26 failed before the expert learnt to grasp turned."""
    base = tabletop.tasks[19]  # the goal scene; init states are keyed by the task id, as they were
    task = dataclasses.replace(
        base,
        name="both_to_yellow",
        subgoals=(
            Subgoal("red_cube", "yellow_pad", offset=(0.028, 0.0)),
            Subgoal("green_cube", "yellow_pad", offset=(-0.028, 0.0)),
        ),
    )
    env = TabletopEnv(task, render=False)
    expert = tabletop.make_expert(env)
    yaws = []
    for i in (14, 25, 26):
        obs = env.reset(i)
        expert.reset()
        done = success = False
        while not done:
            obs, success, done = env.step(expert.act(obs))
            yaws.append(abs(env.physics.target_yaw))
        assert success, i
    assert max(yaws) > 1.4  # it really turned


def test_noisy_expert_recovers(tabletop):
    task = tabletop.tasks[15]  # a long task: two subgoals
    env = tabletop.make_env(task, render=False)
    expert = tabletop.make_expert(env, noise=0.2, seed=0)
    wins = 0
    for i in range(4):
        obs = env.reset_demo(i)
        expert.reset()
        done = success = False
        while not done:
            obs, success, done = env.step(expert.act(obs))
            assert np.all(np.abs(expert.label) <= 1.0)
        wins += success
    assert wins >= 3


@pytest.mark.parametrize(
    ("build", "needle"),
    [
        (lambda: TabletopTaskSet(suites=["tabletop_spatail"]), "valid: tabletop_spatial, tabletop_object"),
        (
            lambda: TabletopTaskSet(suites=["tabletop_goal"], tasks=["nope"]),
            "valid: red_to_blue, red_to_yellow",
        ),
        (lambda: get_taskset("tabletop_nope"), "valid: tabletop, tabletop_spatial"),
    ],
)
def test_bad_names_give_one_line_errors_listing_the_valid_ones(build, needle):
    with pytest.raises(CapfloorError) as info:
        build()
    message = str(info.value)
    assert needle in message and "\n" not in message


def test_cli_bad_suite_is_one_line_error(tmp_path):
    cmd = [sys.executable, "-c", "from capfloor.cli import main; main()", "demos", "tabletop"]
    out = subprocess.run(
        [*cmd, "--suites", "tabletop_bad", "--out", str(tmp_path / "d")], capture_output=True, text=True
    )
    assert out.returncode == 2
    assert out.stderr.startswith("error: unknown tabletop suite 'tabletop_bad' (valid: tabletop_spatial")
    assert out.stderr.count("\n") == 1


def test_cli_tasks_lists_task_sets_and_tasks():
    cmd = [sys.executable, "-c", "from capfloor.cli import main; main()", "tasks", "tabletop_long"]
    out = subprocess.run(cmd, capture_output=True, text=True, env={"COLUMNS": "200", "PATH": ""})
    assert out.returncode == 0, out.stderr
    assert "tabletop_long" in out.stdout and "red_yellow_then_green_blue" in out.stdout


def test_missing_gl_libraries_give_a_one_line_error(monkeypatch):
    import ctypes.util

    from capfloor.tasksets.tabletop import scene as tabletop_scene

    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(ctypes.util, "find_library", lambda name: None)
    with pytest.raises(CapfloorError, match=r"neither libEGL nor libOSMesa .*apt-get install"):
        tabletop_scene.select_gl_backend()
