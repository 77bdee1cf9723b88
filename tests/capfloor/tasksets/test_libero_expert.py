"""The scripted LIBERO expert in the real simulator (marker ``libero``) and its demo source.

Envs here run with the cameras off (physics only) except the replay check, which renders two frames at
32 px: the expert does not depend on the cameras, and it keeps the module near a minute on two cores.
"""

from __future__ import annotations

import contextlib
import importlib

import numpy as np
import pytest

from capfloor.tasksets import get_taskset, taskset_names
from capfloor.tasksets.base import OBS_STATE, image_key
from capfloor.tasksets.libero.expert.scene import Goal

taskset_names()  # register the built-in task sets in their own order before importing libero directly
scene_module = importlib.import_module("capfloor.tasksets.libero.expert.scene")
libero = pytest.mark.libero


def test_yaw_error_treats_the_two_finger_directions_alike():
    x, y = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    assert abs(scene_module.yaw_error(x, y)) == pytest.approx(np.pi / 2)  # either way round
    assert scene_module.yaw_error(x, -x) == pytest.approx(0.0, abs=1e-12)
    diagonal = np.array([1.0, 1.0, 0.0]) / np.sqrt(2)
    assert scene_module.yaw_error(x, diagonal) == pytest.approx(np.pi / 4)
    assert scene_module.yaw_error(x, -diagonal) == pytest.approx(np.pi / 4)  # the same grasp, turned less
    assert scene_module.yaw_error(-x, np.array([1.0, -1.0, 0.0]) / np.sqrt(2)) == pytest.approx(-np.pi / 4)


def test_a_phase_machine_steps_each_phase_it_moves_to_within_one_step():
    phases = importlib.import_module("capfloor.tasksets.libero.expert.phases")

    class Counter(phases.PhaseMachine):
        """Waits two steps in "wait", then moves to "go", which answers at once; "loop" never answers."""

        def _wait(self, tag):
            if self.count > 2:
                self._enter("go")
                return None
            return "waiting", tag

        def _go(self, tag):
            return "going", tag, self.count

        def _loop(self, tag):
            self._enter("loop")

        PHASES = {"wait": _wait, "go": _go, "loop": _loop}

    machine = Counter()
    machine.history = []
    machine._enter("wait")
    steps = [machine._advance(4, None, k) for k in range(3)]
    assert steps == [("waiting", 0), ("waiting", 1), ("going", 2, 1)]  # "go" stepped in the third step
    assert machine.history == ["wait", "go"]
    machine._enter("loop")
    assert machine._advance(3, "idle", 0) == "idle" and machine.history[-4:] == ["loop"] * 4
    machine._enter("nowhere")
    with pytest.raises(AssertionError, match="unknown phase nowhere"):
        machine._advance(1, None)


def _run(env, expert, task) -> tuple[bool, int]:
    expert.reset()
    for step in range(1, task.max_steps + 1):
        _, success, done = env.step(expert.act())
        if done:
            return success, step
    return False, task.max_steps


@contextlib.contextmanager
def _solved_from_eval_init_0(suite: str, task_index: int):
    """Run the expert on eval init 0 of a task, check that the goal does not hold at reset and that
    the run succeeds with every goal predicate holding, and yield ``(env, expert, steps)`` with the
    env still open."""
    ts = get_taskset(suite)
    task = ts.tasks[task_index]
    env = ts.make_env(task, cameras=False)
    expert = ts.make_expert(env)
    try:
        env.reset(0)
        problem = env.raw_env.env
        assert not all(problem._eval_predicate(s) for s in problem.parsed_problem["goal_state"])
        success, steps = _run(env, expert, task)
        assert success, f"eval init 0 of {task.name}: phases {expert.history}"
        assert all(problem._eval_predicate(s) for s in problem.parsed_problem["goal_state"])
        yield env, expert, steps
    finally:
        env.close()


@libero
@pytest.mark.parametrize(
    "suite, task_index",
    [
        ("libero_object", 0),  # alphabet soup into the basket
        ("libero_spatial", 1),  # the bowl from the table centre onto the plate
    ],
)
def test_expert_solves_a_task_from_an_eval_and_a_demo_init_state(suite, task_index):
    task = get_taskset(suite).tasks[task_index]
    with _solved_from_eval_init_0(suite, task_index) as (env, expert, steps):
        assert steps < task.max_steps
        env.reset_demo(0)
        success, _ = _run(env, expert, task)
        assert success, f"demo init 0 of {task.name}: phases {expert.history}"


@libero
def test_expert_works_through_a_two_object_goal():
    # put both the alphabet soup and the tomato sauce in the basket
    with _solved_from_eval_init_0("libero_10", 0) as (_, expert, _):
        assert [g.obj for g in expert.goals] == ["alphabet_soup_1", "tomato_sauce_1"]
        # it picked both up, one after the other (success can fire before the second release)
        assert expert.goal.obj == "tomato_sauce_1" and expert.history.count("close") >= 2


@libero
@pytest.mark.parametrize(
    "task_index, mode",
    [
        (0, "pull"),  # open the middle drawer of the cabinet: grasp the handle, pull along the slide
        (7, "twist"),  # turn on the stove: grasp the knob's grip, turn it about its axis
    ],
)
def test_expert_moves_the_joint_an_articulated_goal_reads(task_index, mode):
    task = get_taskset("libero_goal").tasks[task_index]
    with _solved_from_eval_init_0("libero_goal", task_index) as (env, expert, steps):
        (_,) = env.raw_env.env.parsed_problem["goal_state"]  # one predicate, false at reset, true now
        assert expert.skill.mode == mode and steps < task.max_steps
        art = expert.scene.articulation(expert.goal)
        # the joint the predicate reads moved past LIBERO's threshold, read from the model and the object
        assert abs(art.qpos) > 0.1


@libero
def test_expert_chains_an_articulated_goal_with_a_placement():
    with _solved_from_eval_init_0("libero_10", 2) as (_, expert, _):  # turn on the stove, the moka pot on it
        assert [g.relation for g in expert.goals] == ["turnon", "on"]
        # the knob first, then the pick and place of the pot
        assert expert.history[0] == "turnon flat_stove_1" and "close" in expert.history[1:]


@libero
def test_expert_pushes_a_plate_too_wide_to_pick_into_its_region():
    # LIBERO-Goal: push the plate to the front of the stove (13.7 cm across: wider than the open fingers)
    with _solved_from_eval_init_0("libero_goal", 5) as (_, expert, steps):
        (goal,) = expert.goals
        assert goal.obj == "plate_1" and expert.history[0] == "push plate_1"
        skill, scene = expert.skill, expert.scene
        # slid, not picked: no grasp was tried, and the plate's underside is still on the table
        assert "close" not in expert.history and "push" in skill.history
        lo, hi = scene.site_region(goal.target)
        assert scene.box("plate_1")[0][2] < hi[2]
        assert np.all(lo[:2] <= skill.dest) and np.all(skill.dest <= hi[:2])
        assert steps < get_taskset("libero_goal").tasks[5].max_steps


@libero
def test_a_goal_predicate_the_expert_cannot_do_is_a_one_line_error_naming_it():
    from capfloor.common.errors import CapfloorError

    ts = get_taskset("libero_object")
    env = ts.make_env(ts.tasks[0], cameras=False)
    try:
        env.reset(0)
        problem = env.raw_env.env
        # a real scene with a goal predicate no LIBERO suite's expert skill covers
        problem.parsed_problem["goal_state"] = [["stack", "alphabet_soup_1", "basket_1"]]
        with pytest.raises(CapfloorError) as err:
            ts.make_expert(env).reset()
        message = str(err.value)
        assert "(stack alphabet_soup_1 basket_1)" in message and "\n" not in message
    finally:
        env.close()


@libero
def test_demo_init_states_are_fresh_reproducible_placements():
    ts = get_taskset("libero_object")
    env = ts.make_env(ts.tasks[0], cameras=False)
    try:
        env.reset_demo(3)
        first = env.reset_state.copy()
        env.reset_demo(4)
        other = env.reset_state.copy()
        env.reset_demo(3)
        again = env.reset_state.copy()
        env.reset(3)
        evaluation = env.reset_state.copy()
    finally:
        env.close()
    np.testing.assert_array_equal(first[1:], again[1:])  # [0] is the sim time
    assert not np.allclose(first[1:], other[1:])
    assert not np.allclose(first[1:], evaluation[1:])


@libero
def test_recorded_episode_replays_to_the_same_states_in_a_camera_env():
    ts = get_taskset("libero_spatial")
    task = ts.tasks[1]
    source = ts.make_demo_source(task, resolution=32, noise=0.1, seed=0)
    try:
        recording = source.rollout(0)
        assert recording.success and len(recording.states) == len(recording.actions) == len(
            recording.observed
        )
        assert np.abs(recording.actions).max() <= 1.0
        for t in (0, len(recording.states) - 1):
            obs = source.camera.render_state(recording.states[t], recording.fixture_poses)
            # (the env samples its observation one 2 ms physics substep before the stored state)
            np.testing.assert_allclose(obs[OBS_STATE], recording.observed[t], atol=2e-3)
            assert obs[image_key("image")].shape == (32, 32, 3)
            assert obs[image_key("wrist_image")].std() > 0
        # the cabinet and stove stand where the rollout placed them, not where the camera env's reset did
        problem = source.camera.raw_env.env
        np.testing.assert_allclose(source.camera.fixture_poses(), recording.fixture_poses)
        assert len(problem.fixtures_dict) == len(recording.fixture_poses) == 2
    finally:
        source.close()


@libero
def test_capfloor_demos_writes_the_lerobot_libero_schema(tmp_path, monkeypatch):
    import json
    import sys

    from capfloor import cli
    from capfloor.data import load_demos

    monkeypatch.setenv("CAPFLOOR_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "demos"
    one_task = "_libero_one_task:libero_object_first"  # the alphabet soup task alone
    argv = [
        "capfloor",
        "demos",
        one_task,
        "--episodes-per-task",
        "1",
        "--resolution",
        "32",
        "--out",
        str(out),
    ]
    monkeypatch.setattr(sys, "argv", argv)
    cli.main()
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["fps"] == 20 and info["total_episodes"] == 1
    assert info["features"]["observation.state"]["names"]["motors"][:3] == ["x", "y", "z"]
    assert info["features"]["action"]["shape"] == [7]
    summary = json.loads((out / "meta" / "capfloor_demos.json").read_text())
    assert summary["episodes"] == 1 and summary["attempts"] >= 1
    ts = get_taskset("libero")  # the pooled set: the instruction resolves to the object suite's first task
    data = load_demos(out, ts, image_size=32, progress=False)
    assert data.tasks_present == [10] and data.frames.shape[1:] == (2, 3, 32, 32)
    assert data.frames.std() > 0 and np.abs(data.action).max() <= 1.0
    assert data.state.shape[1] == 8 and set(np.unique(data.action[:, 6])) <= {-1.0, 0.0, 1.0}


@libero
@pytest.mark.parametrize(
    "task_index, kind",
    [
        (1, "top"),  # the flat cream cheese box and the butter into the basket (an off-centre top grasp
        # where the hand's bar would hit the milk carton beside the cheese)
        (4, "rim"),  # both mugs onto their plates, by the rims (a mug's box includes its handle)
        (8, "top"),  # both moka pots onto the stove, side by side in its cook region
    ],
)
def test_expert_places_both_objects_of_a_libero_10_task(task_index, kind):
    with _solved_from_eval_init_0("libero_10", task_index) as (_, expert, _):
        first, second = (g.obj for g in expert.goals[:2])
        assert expert.goal.obj == second and expert.grasp.kind == kind
        if task_index == 8:  # the second pot stands beside the first, not on it
            lo, hi = expert.scene.box(first)
            assert expert.scene.box(second)[0][2] < hi[2] - 0.05
            apart = np.linalg.norm(expert.scene.pos(first)[:2] - expert.scene.pos(second)[:2])
            assert apart > 0.07


@libero
def test_expert_turns_a_book_to_fit_a_narrow_compartment():
    # pick up the book and place it in the back compartment of the caddy
    with _solved_from_eval_init_0("libero_10", 5) as (_, expert, _):
        # carried with the closing axis (across the book's spine) along the compartment's narrow side
        assert expert.fit is not None
        assert abs(scene_module.yaw_error(expert.scene.closing_axis(), expert.fit)) < 0.15


@libero
def test_expert_pushes_a_drawer_shut_after_placing_into_it():
    # put the black bowl in the bottom drawer of the cabinet and close it
    with _solved_from_eval_init_0("libero_10", 3) as (_, expert, steps):
        # the drawer starts open (its Open holds at first); the Close comes after the placement into it
        assert [g.relation for g in expert.goals] == ["open", "in", "close"]
        assert expert.history[-1] == "close white_cabinet_1_bottom_region"
        # pushed with the fingers tilted into the cabinet, not pointing straight down
        assert expert.skill.mode == "push" and expert.skill.tilted
        assert float(expert.scene.eef_mat()[:, 2] @ expert.skill.motion0) > 0.4
        assert steps < get_taskset("libero_10").tasks[3].max_steps


@libero
def test_expert_pushes_a_bowl_out_from_under_a_drawer_before_opening_it():
    # LIBERO-Goal: open the top drawer and put the bowl inside. Opened, the drawer hangs over the bowl
    # and no grasp of its rim is clear, so the bowl is pushed aside first, then the drawer opened.
    task = get_taskset("libero_goal").tasks[3]
    with _solved_from_eval_init_0("libero_goal", 3) as (env, expert, steps):
        assert [g.relation for g in expert.goals] == ["open", "in"]
        assert expert.history[:2] == ["clear akita_black_bowl_1", "open wooden_cabinet_1_top_region"]
        # picked straight down afterwards: no slide in under the drawer
        assert "lower_in" not in expert.history and steps < task.max_steps


@libero
@pytest.mark.parametrize("init", [13, 36])
def test_expert_keeps_the_wrist_off_the_opened_drawer_when_it_picks_the_bowl(init):
    # LIBERO-Goal: open the top drawer and put the bowl inside. From these inits, the pushed bowl's
    # best-ranked rim grasps put the arm's wrist link, 20 cm over the fingers, onto the opened drawer's
    # wall (13), and turning the hand down and about the vertical at once, after the drawer's front
    # grasp, folded the elbow onto its joint limit (36): each ran out of the 300 steps.
    task = get_taskset("libero_goal").tasks[3]
    with _expert_at_eval_init("libero_goal", 3, init=init) as (env, expert):
        m = expert.scene.m
        wrist = [g for g in range(m.ngeom) if m.body(m.geom_bodyid[g]).name == "robot0_link6"]
        touched, success = False, False
        for _ in range(task.max_steps):
            _, success, done = env.step(expert.act())
            pairs = np.asarray(expert.scene.d.contact.geom)[: expert.scene.d.ncon]
            touched |= bool(np.isin(pairs, wrist).any())
            if done:
                break
        assert success, f"phases {expert.history}"
        assert "back_off" not in expert.history and not touched


@libero
def test_expert_slides_a_mug_into_the_microwave_by_its_handle_and_shuts_the_door():
    # LIBERO-10: put the yellow and white mug in the microwave and close it. The cavity's ceiling is
    # 14 cm over its floor: the hand holds the handle and stays out of the opening.
    ts = get_taskset("libero_10")
    task = ts.tasks[9]
    env = ts.make_env(task, cameras=False)
    expert = ts.make_expert(env)
    try:
        env.reset(0)
        expert.reset()
        skill = expert.skill
        assert expert.history[0] == "insert white_yellow_mug_1"
        deepest, held_handle, success = -np.inf, False, False
        _, _, handle = expert.scene.ring("white_yellow_mug_1")
        fingers = set().union(*expert.scene.fingers)
        for _ in range(task.max_steps):
            _, success, done = env.step(expert.act())
            if expert.skill is skill:
                deepest = max(deepest, float(expert.scene.eef() @ skill.inward))
                pairs = np.asarray(expert.scene.d.contact.geom)[: expert.scene.d.ncon]
                held_handle |= any(
                    (a in fingers and b in handle) or (b in fingers and a in handle) for a, b in pairs
                )
            if done:
                break
        assert success, f"phases {expert.history}"
        assert expert.history[-1] == "close microwave_1" and held_handle
        near = min(skill.region[0] @ skill.inward, skill.region[1] @ skill.inward)
        assert deepest < near  # the grip site never entered the region
    finally:
        env.close()


@contextlib.contextmanager
def _expert_at_eval_init(suite: str, task_index: int, init: int = 0):
    """A cameras-off env at an eval init of a task and its expert, reset; yields ``(env, expert)``."""
    ts = get_taskset(suite)
    env = ts.make_env(ts.tasks[task_index], cameras=False)
    try:
        env.reset(init)
        expert = ts.make_expert(env)
        expert.reset()
        yield env, expert
    finally:
        env.close()


@libero
def test_a_grasped_object_under_an_overhang_slides_out_from_under_it_first():
    clear = importlib.import_module("capfloor.tasksets.libero.expert.clear")
    # LIBERO-Goal, eval init 1: pushed clear, the bowl still sits partly under the opened top drawer's
    # front; grasped, it is slid out from under it before the lift
    with _expert_at_eval_init("libero_goal", 3, init=1) as (env, expert):
        scene = expert.scene
        for _ in range(get_taskset("libero_goal").tasks[3].max_steps):
            env.step(expert.act())
            if expert.phase == "lift" and expert.count == 1:
                break
        assert expert.goal.obj == "akita_black_bowl_1" and expert.escape is not None
        lo, hi = scene.box("akita_black_bowl_1")
        shift = expert.escape - scene.pos("akita_black_bowl_1")[:2]
        assert 0 < np.abs(shift).sum() <= clear.ESCAPE_MAX
        drawer = scene.articulation(expert.goals[0])
        opened = scene.corners(drawer.geoms).reshape(-1, 3)
        d_lo, d_hi = opened.min(axis=0)[:2], opened.max(axis=0)[:2]
        assert np.all((lo[:2] < d_hi) & (hi[:2] > d_lo))  # under it now...
        assert not np.all((lo[:2] + shift < d_hi) & (hi[:2] + shift > d_lo))  # ...and not once slid
    # LIBERO-Spatial, eval init 5: the bowl inside the open top drawer of a turned cabinet, the cabinet's
    # fixed top 1 cm over part of it. It slides along the drawer's own axis, a few mm off the floor, and
    # then comes out (lifted straight up, it caught on the top and slipped; slid along a world axis, with
    # world-aligned boxes, it was driven into the drawer's wall)
    task = get_taskset("libero_spatial").tasks[4]
    with _expert_at_eval_init("libero_spatial", 4, init=5) as (env, expert):
        scene, name = expert.scene, expert.goal.obj
        escape = clear.escape_point(scene, name, lift=0.1)
        assert escape is not None
        point, rise = escape
        assert 0 < rise <= clear.SLIDE_LIFT
        shift = point - scene.pos(name)[:2]
        joint = scene.articulation(Goal("open", "wooden_cabinet_1_top_region")).axis[:2]
        assert abs(shift @ joint) == pytest.approx(np.linalg.norm(shift) * np.linalg.norm(joint))
        success, _ = _run(env, expert, task)
        assert success and "back_off" not in expert.history, f"phases {expert.history}"
