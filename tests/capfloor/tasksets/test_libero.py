"""LIBERO task sets against the real simulator (marker ``libero``: needs ``pip install -e '.[libero]'``).

The tests without the marker (install hint, axis-angle, missing dataset) run everywhere. Envs render at
64 px unless a test is about the resolution: the protocol does not depend on it and it keeps the
module's run time near two minutes on two shared cores.
"""

from __future__ import annotations

import dataclasses
import gc
import importlib.util

import numpy as np
import pytest
from _fork_render import render_in_forked_child

from capfloor.common.errors import CapfloorError
from capfloor.tasksets import egl_display, get_taskset, taskset_names
from capfloor.tasksets.base import OBS_STATE, image_key

taskset_names()  # register the built-in task sets in their own order before importing libero directly
lib = importlib.import_module("capfloor.tasksets.libero.taskset")
sim = importlib.import_module("capfloor.tasksets.libero.sim")
lib_env = importlib.import_module("capfloor.tasksets.libero.env")
libero = pytest.mark.libero
IMAGE, WRIST = image_key("image"), image_key("wrist_image")


def _fresh_availability(monkeypatch, missing: str | None):
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == missing else real(name, *a)
    )
    sim.availability.cache_clear()


def test_every_libero_taskset_is_registered():
    names = taskset_names()
    plain = ["libero", *lib.STANDARD_SUITES, "libero_90"]
    pro = [f"{s}_{p}" for s in lib.STANDARD_SUITES for p in ("lan", "object", "swap", "task")]
    expected = plain + pro + [f"{n}_noaa" for n in plain]
    assert [n for n in names if n.startswith("libero")] == expected
    noaa = lib.make_libero("libero_object_noaa")
    assert not noaa.msaa and noaa.suites == ("libero_object",) and noaa.dataset is None
    assert lib.make_libero("libero_object").msaa
    with pytest.raises(CapfloorError, match="unknown LIBERO task set"):
        lib.make_libero("libero_spatial_env")  # LIBERO-PRO ships no scenes for the _env suites


def test_without_the_extra_tasksets_are_listed_and_fail_with_the_install_hint(monkeypatch):
    _fresh_availability(monkeypatch, missing="robosuite")
    try:
        ts = get_taskset("libero_object")  # still constructible, so `capfloor tasks` can list it
        assert ts.available() == (False, "pip install 'capfloor[libero]'")
        for use in (lambda: ts.tasks, lambda: ts.make_env(None), sim.import_libero.__wrapped__):
            with pytest.raises(CapfloorError, match=r"pip install 'capfloor\[libero\]'") as err:
                use()
            assert "\n" not in str(err.value)
    finally:
        monkeypatch.undo()
        sim.availability.cache_clear()


def test_quat_to_axis_angle_matches_scipy_rotvec():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    quats = rng.normal(size=(64, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    quats[quats[:, 3] < 0] *= -1  # scipy canonicalises to w >= 0; LIBERO's map does not
    for q in quats:
        np.testing.assert_allclose(lib.quat_to_axis_angle(q), Rotation.from_quat(q).as_rotvec(), atol=1e-9)
    assert np.array_equal(lib.quat_to_axis_angle(np.array([0.0, 0.0, 0.0, 1.0])), np.zeros(3))
    # w < 0 is not folded back: the angle exceeds pi, as in the dataset's states
    assert np.linalg.norm(lib.quat_to_axis_angle(np.array([0.0, 0.0, np.sin(0.1), -np.cos(0.1)]))) > np.pi


def test_missing_dataset_names_the_download_command_and_flag(tmp_path, monkeypatch):
    # huggingface_hub and lerobot read their cache variables at import: an empty cache is set there.
    import huggingface_hub.constants
    import lerobot.utils.constants

    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_CACHE", str(tmp_path / "hf" / "hub"))
    monkeypatch.setattr(lerobot.utils.constants, "HF_LEROBOT_HOME", tmp_path / "hf" / "lerobot")
    for path in (None, tmp_path / "nowhere"):
        with pytest.raises(CapfloorError) as err:
            lib.find_libero_dataset(path)
        msg = str(err.value)
        assert "huggingface-cli download lerobot/libero --repo-type dataset --local-dir DIR" in msg
        assert "--dataset DIR" in msg and "\n" not in msg
    with pytest.raises(CapfloorError, match="huggingface-cli download lerobot/libero") as err:
        lib.make_libero("libero_object").find_dataset()
    assert "record them without the hub: `capfloor demos libero_object --out DIR`" in str(err.value)
    with pytest.raises(CapfloorError, match="no default dataset.*pass --dataset"):
        lib.make_libero("libero_90").find_dataset()


@libero
def test_task_lists_ids_and_instructions():
    pooled = get_taskset("libero")
    assert len(pooled.tasks) == 40 and [t.task_id for t in pooled.tasks] == list(range(40))
    assert [t.suite for t in pooled.tasks[::10]] == list(lib.STANDARD_SUITES)
    obj = get_taskset("libero_object")
    assert [t.instruction for t in obj.tasks] == [t.instruction for t in pooled.tasks[10:20]]
    assert obj.tasks[0].instruction == "pick up the alphabet soup and place it in the basket"
    assert {t.max_steps for t in get_taskset("libero_10").tasks} == {520}

    l90 = get_taskset("libero_90")
    assert len(l90.tasks) == 90 and l90.n_task_ids == 74 and l90.dataset is None
    by_id: dict[int, set[str]] = {}
    for t in l90.tasks:
        by_id.setdefault(t.task_id, set()).add(t.instruction)
    assert sorted(by_id) == list(range(74)) and all(len(v) == 1 for v in by_id.values())
    assert {t.max_steps for t in l90.tasks} == {400}

    lan = get_taskset("libero_object_lan")
    assert [t.task_id for t in lan.tasks] == list(range(10))
    assert [t.instruction for t in lan.tasks] == [t.instruction for t in obj.tasks]
    assert all(t.prompt != t.instruction for t in lan.tasks)
    assert lan.task_id_for_instruction("  GRAB alphabet soup and put it into basket ") == 0
    assert lan.task_id_for_instruction(obj.tasks[3].instruction.upper()) == 3
    swapped = get_taskset("libero_goal_swap")
    assert [t.prompt for t in swapped.tasks] == [t.instruction for t in swapped.tasks]


def test_no_msaa_turns_the_offscreen_multisampling_off_and_keeps_the_rest():
    from xml.etree import ElementTree

    xml = '<mujoco><visual><map znear="0.001"/><quality shadowsize="2048"/></visual><worldbody/></mujoco>'
    root = ElementTree.fromstring(lib_env.no_msaa(xml))
    assert root.find("visual/quality").attrib == {"shadowsize": "2048", "offsamples": "0"}
    assert root.find("visual/map").get("znear") == "0.001" and root.find("worldbody") is not None
    bare = ElementTree.fromstring(lib_env.no_msaa("<mujoco><worldbody/></mujoco>"))
    assert bare.find("visual/quality").get("offsamples") == "0"


@libero
def test_a_noaa_env_renders_without_multisampling_from_its_first_frame():
    # The same scene and init state, with and without MSAA: same state, other pixels. The no-MSAA
    # env is built without it before any reset, so a demo re-rendered without a reset is too.
    frames = {}
    for name in ("libero_object", "libero_object_noaa"):
        ts = get_taskset(name)
        env = ts.make_env(ts.tasks[0], resolution=64)
        try:
            assert env.raw_env.sim.model.vis.quality.offsamples == (4 if ts.msaa else 0)
            obs = env.reset(0)
            assert env.raw_env.sim.model.vis.quality.offsamples == (4 if ts.msaa else 0)
            frames[name] = obs
        finally:
            env.close()
    a, b = frames["libero_object"], frames["libero_object_noaa"]
    np.testing.assert_array_equal(a[OBS_STATE], b[OBS_STATE])
    assert a[IMAGE].shape == b[IMAGE].shape and not np.array_equal(a[IMAGE], b[IMAGE])
    assert np.abs(a[IMAGE].astype(int) - b[IMAGE].astype(int)).mean() < 20  # the same scene


@pytest.fixture(scope="module")
def object_env():
    ts = get_taskset("libero_object")
    env = ts.make_env(ts.tasks[0], resolution=64)
    yield env
    env.close()


@libero
@pytest.mark.parametrize("suite", ["libero_spatial", "libero_goal", "libero_10"])
def test_env_resets_to_init_state_and_steps(suite):
    ts = get_taskset(suite)
    env = ts.make_env(ts.tasks[1], resolution=64)
    try:
        _check_reset_and_step(env)
    finally:
        env.close()


@libero
def test_object_env_resets_to_init_state_and_steps(object_env):
    _check_reset_and_step(object_env)
    object_env.reset(3)
    np.testing.assert_array_equal(object_env.reset_state, object_env._init_states[3])


@libero
def test_mujoco_handles_are_the_structs_under_robosuites_wrappers_or_a_one_line_error(object_env):
    import types

    import mujoco

    wrapped = object_env.raw_env.sim
    model, data = sim.mujoco_handles(wrapped)
    assert isinstance(model, mujoco.MjModel) and isinstance(data, mujoco.MjData)
    assert model.nq == wrapped.model.nq and np.shares_memory(data.qpos, wrapped.data.qpos)
    with pytest.raises(CapfloorError, match=r"robosuite \S+'s MjSim no longer holds") as err:
        sim.mujoco_handles(types.SimpleNamespace(model=object(), data=object()))  # a renamed private
    assert "\n" not in str(err.value)


def _check_reset_and_step(env):
    obs = env.reset(0)
    np.testing.assert_array_equal(env.reset_state, env._init_states[0])
    assert len(env._init_states) == 50
    # the ten settle steps leave the arm where the init state put it
    sim = env.raw_env.sim
    nq = sim.model.nq
    np.testing.assert_allclose(sim.data.qpos[:7], env.reset_state[1 : 1 + 7], atol=0.1)
    assert not np.allclose(sim.data.qpos[:nq], env._init_states[1][1 : 1 + nq])
    assert obs[IMAGE].shape == obs[WRIST].shape == (64, 64, 3) and obs[IMAGE].dtype == np.uint8
    assert obs[OBS_STATE].shape == (8,) and obs[OBS_STATE].dtype == np.float32
    before = obs[OBS_STATE].copy()
    for _ in range(3):
        obs, success, done = env.step(np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0]))
        assert not success and not done
    assert obs[OBS_STATE][2] > before[2] + 0.005  # +z delta action lifted the end effector


@libero
def test_images_are_the_raw_cameras_rotated_180_degrees(object_env):
    obs = object_env.reset(0)
    raw = object_env.last_raw_obs
    for key, camera in ((IMAGE, "agentview_image"), (WRIST, "robot0_eye_in_hand_image")):
        np.testing.assert_array_equal(obs[key], raw[camera][::-1, ::-1])
        assert not np.array_equal(obs[key], raw[camera])
        assert obs[key].flags["C_CONTIGUOUS"]


@libero
def test_reset_skips_the_frames_it_throws_away_and_returns_the_protocols_frames(object_env, monkeypatch):
    from robosuite.utils.binding_utils import MjSim

    _ = object_env.raw_env  # built (and its construction's renders done) before counting
    renders = []
    real_render = MjSim.render
    monkeypatch.setattr(MjSim, "render", lambda *a, **k: renders.append(1) or real_render(*a, **k))
    obs = object_env.reset(2)
    skipping = len(renders)
    # the protocol rendered every step: set_init_state, then NUM_WAIT_STEPS no-op steps
    env = object_env.raw_env
    np.random.seed(lib.eval_seed(object_env.task, 2))
    env.reset()
    env.set_init_state(object_env._init_states[2])
    for _ in range(lib.NUM_WAIT_STEPS):
        raw, _, _, _ = env.step(np.asarray(lib.NOOP_ACTION))
    rendering_all = len(renders) - skipping
    assert rendering_all - skipping == 2 * lib.NUM_WAIT_STEPS  # two cameras, ten frames skipped
    for key, camera in ((IMAGE, "agentview_image"), (WRIST, "robot0_eye_in_hand_image")):
        np.testing.assert_array_equal(obs[key], raw[camera][::-1, ::-1])
        assert obs[key].any()
    np.testing.assert_array_equal(obs[OBS_STATE], lib.libero_state(raw))


@libero
def test_state_is_eef_pos_axis_angle_and_finger_positions(object_env):
    from scipy.spatial.transform import Rotation

    obs = object_env.reset(0)
    env = object_env.raw_env
    sim = env.sim
    robot = env.robots[0]
    site = sim.model.site_name2id(robot.gripper.important_sites["grip_site"])
    state = obs[OBS_STATE]
    # (observables are sampled inside the last substep, so allow a little sim drift)
    np.testing.assert_allclose(state[:3], sim.data.site_xpos[site], atol=1e-3)
    # robosuite's eef quaternion is the orientation of the arm's hand body
    hand = sim.data.body_xmat[sim.model.body_name2id(robot.robot_model.eef_name)].reshape(3, 3)
    np.testing.assert_allclose(Rotation.from_rotvec(state[3:6]).as_matrix(), hand, atol=1e-3)
    fingers = [sim.model.get_joint_qpos_addr(j) for j in robot.gripper.joints]
    np.testing.assert_allclose(state[6:], sim.data.qpos[fingers], atol=1e-4)
    assert state[6] > 0 > state[7]  # two fingers, opposite signs


@libero
def test_object_placed_in_the_basket_succeeds_and_noop_episode_fails(object_env):
    # "pick up the alphabet soup and place it in the basket": (In alphabet_soup_1 basket_1_contain_region)
    object_env.reset(0)
    scene = object_env.raw_env.env  # the LIBERO problem class inside the OffScreenRenderEnv wrapper
    sim = scene.sim
    soup = scene.objects_dict["alphabet_soup_1"]
    basket = sim.data.body_xpos[sim.model.body_name2id(scene.objects_dict["basket_1"].root_body)].copy()
    start, _ = sim.model.get_joint_qpos_addr(soup.joints[-1])
    sim.data.qpos[start : start + 3] = basket + np.array([0.0, 0.0, 0.06])
    sim.data.qvel[:] = 0.0
    sim.forward()
    success = done = False
    for _ in range(20):
        _, success, done = object_env.step(np.array(lib.NOOP_ACTION))
        if done:
            break
    assert success and done

    # An untouched scene never succeeds; the episode ends at max_steps (shortened here to save time).
    object_env.reset(0)
    full = object_env.task
    object_env.task = dataclasses.replace(full, max_steps=25)
    try:
        for step in range(1, 26):
            _, success, done = object_env.step(np.array(lib.NOOP_ACTION))
            assert not success
            assert done == (step == 25)
    finally:
        object_env.task = full
    assert full.max_steps == 280


def _write_libero_schema_dataset(root, episodes, wrist_key="wrist_image", resolution=32):
    """A few episodes in the schema of ``lerobot/libero`` (frames stored as images in the parquet files,
    8-D state named as there, 7-D action, fps 10), with that dataset's task strings."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    image = {"dtype": "image", "shape": (resolution, resolution, 3), "names": ["height", "width", "channel"]}
    features = {
        "observation.images.image": image,
        f"observation.images.{wrist_key}": image,
        "observation.state": {
            "dtype": "float32",
            "shape": (8,),
            "names": {"motors": ["x", "y", "z", "rx", "ry", "rz", "rw", "gripper"]},
        },
        "action": {
            "dtype": "float32",
            "shape": (7,),
            "names": {"motors": ["x", "y", "z", "roll", "pitch", "yaw", "gripper"]},
        },
    }
    ds = LeRobotDataset.create("lerobot/libero", fps=10, features=features, root=root, use_videos=False)
    for e, (task, length) in enumerate(episodes):
        for f in range(length):
            level = 10 * e + f
            ds.add_frame(
                {
                    "observation.images.image": np.full((resolution, resolution, 3), level, np.uint8),
                    f"observation.images.{wrist_key}": np.full(
                        (resolution, resolution, 3), 255 - level, np.uint8
                    ),
                    "observation.state": np.full(8, e, np.float32),
                    "action": np.full(7, f / 10, np.float32),
                    "task": task,
                }
            )
        ds.save_episode()
    ds.finalize()
    return root


@libero
@pytest.mark.parametrize("wrist_key", ["wrist_image", "image2"])
def test_lerobot_libero_schema_loads_with_task_ids_resolved(tmp_path, monkeypatch, wrist_key):
    from capfloor.data import load_demos

    monkeypatch.setenv("CAPFLOOR_CACHE", str(tmp_path / "cache"))
    ts = get_taskset("libero")
    soup, bowl, stove = ts.tasks[10], ts.tasks[0], ts.tasks[38]  # object, spatial and libero_10 tasks
    root = _write_libero_schema_dataset(
        tmp_path / "libero",
        [(soup.instruction, 4), (bowl.instruction.upper() + " ", 3), (stove.instruction, 5)],
        wrist_key=wrist_key,
    )
    assert lib.find_libero_dataset(root) == root
    data = load_demos(root, ts, image_size=16, progress=False)
    assert data.view_keys == {
        "image": "observation.images.image",
        "wrist_image": f"observation.images.{wrist_key}",
    }
    assert data.task_id.tolist() == [10] * 4 + [0] * 3 + [38] * 5
    assert data.tasks_present == [0, 10, 38]
    assert data.frames.shape == (12, 2, 3, 16, 16)
    assert data.frames[5, 0, 0, 0, 0] == 11 and data.frames[5, 1, 0, 0, 0] == 255 - 11  # episode 1, frame 1


@libero
def test_checkpoint_round_trips_through_capfloor_eval(tmp_path, monkeypatch):
    import json
    import sys

    from capfloor import cli
    from minerva_models import MinervaPolicy, get_preset, save_checkpoint

    one_task = "_libero_one_task:libero_object_first_short"
    ts = get_taskset(one_task)
    assert [t.name for t in ts.tasks] == ["pick_up_the_alphabet_soup_and_place_it_in_the_basket"]
    assert ts.tasks[0].max_steps == 40
    policy = MinervaPolicy(get_preset("minerva-0.09m", head="l1", n_tasks=1, image_size=72, crop_size=64))
    policy.set_normalization(
        {
            OBS_STATE: {"mean": [0.0] * 8, "std": [1.0] * 8},
            "action": {"min": [-0.2] * 6 + [-1.0], "max": [0.2] * 6 + [1.0]},
        }
    )
    checkpoint = save_checkpoint(
        tmp_path / "checkpoint", policy, task_map={0: ts.tasks[0].instruction}, extra={"data_resolution": 64}
    )
    out = tmp_path / "eval.json"
    argv = ["capfloor", "eval", str(checkpoint), "--tasks", one_task, "--episodes", "1", "--out", str(out)]
    monkeypatch.setattr(sys, "argv", [*argv, "--quiet"])
    cli.main()
    result = json.loads(out.read_text())
    assert result["n_rollouts"] == 1 and result["successes"] == 0
    assert result["checkpoint"] == str(checkpoint) and result["per_suite"]["libero_object"]["n"] == 1
    (episode,) = result["episodes"]
    assert episode["suite"] == "libero_object" and episode["init_index"] == 0
    assert episode["success"] is False and episode["length"] == 40  # an untrained policy runs out of time


@libero
def test_pro_language_suite_and_fork_safety_after_close():
    ts = get_taskset("libero_object_lan")
    env = ts.make_env(ts.tasks[0], resolution=64)
    assert env.language_instruction == ts.tasks[0].prompt == "grab alphabet soup and put it into basket"
    assert ts.task_id_for_instruction(env.language_instruction) == 0
    env.reset(0)
    lib_env._close_live_envs()  # this and the module's shared env: no LIBERO env is left open
    gc.collect()  # tabletop envs other tests dropped without closing
    assert egl_display.holders() == 0
    # With every env closed the display was reset, so a forked process renders.
    assert render_in_forked_child() > 0


@libero
def test_tabletop_and_libero_envs_in_turn_share_one_display():
    """Closing a LIBERO env no longer terminates the EGL display under tabletop (mujoco.egl and
    robosuite open the same one): tabletop rendered after it, and a forked child did not (it got
    EGL_NOT_INITIALIZED), which made the fork test above depend on the test order."""
    lib_env._close_live_envs()  # the module's shared env, if a test before this one opened it
    gc.collect()
    tabletop = get_taskset("tabletop")
    first = tabletop.make_env(tabletop.tasks[0])
    frame = first.reset(0)[IMAGE]
    first.close()
    ts = get_taskset("libero_object")
    env = ts.make_env(ts.tasks[0], resolution=64)
    env.reset(0)
    env.close()
    assert egl_display.holders() == 0
    again = tabletop.make_env(tabletop.tasks[0])
    try:
        np.testing.assert_array_equal(again.reset(0)[IMAGE], frame)
    finally:
        again.close()
    assert render_in_forked_child() > 0


@libero
def test_evaluation_resets_place_the_fixtures_the_same_way_every_time():
    """Two evaluations of one init state see the same first frame: the cabinet and stove that LIBERO
    places afresh at every hard reset are drawn from a per-rollout seed (EVAL_SEED, suite, task, init)."""
    ts = get_taskset("libero_goal")
    env = ts.make_env(ts.tasks[0], resolution=64)
    other = ts.make_env(ts.tasks[0], resolution=64)
    try:
        first = env.reset(2)
        poses = env.fixture_poses()
        env.reset(5)  # another rollout and any global numpy draw in between change nothing
        np.random.seed(12345)
        again = env.reset(2)
        np.testing.assert_array_equal(env.fixture_poses(), poses)
        np.testing.assert_array_equal(again[IMAGE], first[IMAGE])
        np.testing.assert_array_equal(again[WRIST], first[WRIST])
        fresh = other.reset(2)  # another env (another worker) too
        np.testing.assert_array_equal(fresh[IMAGE], first[IMAGE])
        assert lib.eval_seed(ts.tasks[0], 2) != lib.eval_seed(ts.tasks[0], 3)
    finally:
        env.close()
        other.close()


def test_libero_90_is_evaluated_with_its_instruction_ids():
    """74 embedding rows for 90 tasks; each task runs with the row its instruction trained."""
    from capfloor.evaluate import policy_task_ids
    from capfloor.train import model_config_for
    from minerva_models import get_preset

    l90 = get_taskset("libero_90")
    assert model_config_for(l90, get_preset("minerva-1m")).n_tasks == 74
    task_map = {t.task_id: t.instruction for t in l90.tasks}  # what training saves
    ids, left_out = policy_task_ids(l90, 74, task_map, tasks_present=sorted(set(task_map) - {73}))
    lost = [t.name for t in l90.tasks if t.task_id == 73]
    assert ids == [None if t.task_id == 73 else t.task_id for t in l90.tasks]
    assert sorted(left_out) == sorted(lost) and len(lost) >= 1


def test_a_pooled_checkpoint_maps_a_pro_suite_by_its_base_instruction():
    from capfloor.evaluate import policy_task_ids

    pooled = get_taskset("libero")
    task_map = {t.task_id: t.instruction for t in pooled.tasks}
    for name in ("libero_object_swap", "libero_object_lan", "libero_object"):
        ids, left_out = policy_task_ids(get_taskset(name), 40, task_map)
        assert ids == list(range(10, 20)) and not left_out, name
    goal_only = {t.task_id: t.instruction for t in get_taskset("libero_goal").tasks}
    with pytest.raises(CapfloorError, match="never saw 10 task"):
        policy_task_ids(get_taskset("libero_spatial_task"), 10, goal_only)
