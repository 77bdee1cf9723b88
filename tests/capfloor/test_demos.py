"""capfloor.demos: scripted-expert demos written with lerobot's LeRobotDataset and read back through it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from capfloor.common.errors import CapfloorError
from capfloor.demos import LeRobotWriter, demo_features, record_demos
from capfloor.tasksets.base import ACTION, OBS_STATE, image_key
from capfloor.tasksets.tabletop import TabletopTaskSet

TASKS = ["red_to_blue", "red_on_green"]
FPS = 20


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    taskset = TabletopTaskSet(suites=["tabletop_goal"], tasks=TASKS)
    root = tmp_path_factory.mktemp("demos") / "tabletop"
    summary = record_demos(taskset, root, episodes_per_task=2, progress=False)
    return taskset, root, summary


def _load(root, **kwargs):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("capfloor/test", root=root, video_backend="pyav", **kwargs)


def test_dataset_loads_back_with_obs_history_and_action_chunk(written):
    taskset, root, summary = written
    obs_steps = [-1 / FPS, 0.0]
    delta = {
        image_key("image"): obs_steps,
        image_key("wrist_image"): obs_steps,
        OBS_STATE: obs_steps,
        ACTION: [i / FPS for i in range(16)],
    }
    ds = _load(root, delta_timestamps=delta)
    assert ds.num_episodes == 4 == summary.episodes and len(ds) == summary.frames
    assert ds.fps == FPS
    assert set(ds.meta.tasks.index) == {t.instruction for t in taskset.tasks}
    item = ds[0]  # first frame: the history step before it is padding
    assert item[image_key("image")].shape == (2, 3, 64, 64)
    assert item[image_key("wrist_image")].shape == (2, 3, 64, 64)
    assert item[OBS_STATE].shape == (2, 8) and item[ACTION].shape == (16, 7)
    assert item["observation.state_is_pad"].tolist() == [True, False]
    assert item["task"] == taskset.tasks[0].instruction
    last = ds[int(ds.meta.episodes["dataset_to_index"][0]) - 1]  # last frame of episode 0
    assert last["action_is_pad"][1:].all() and not last["action_is_pad"][0]
    assert float(item[ACTION].abs().max()) <= 1.0


def test_frames_match_the_env_they_came_from(written):
    """Frame 0 of episode 0 is demo init state 0 of the first task: same state, same picture."""
    taskset, root, _ = written
    env = taskset.make_env(taskset.tasks[0])
    obs = env.reset_demo(0)
    env.close()
    frame = _load(root)[0]
    np.testing.assert_allclose(frame[OBS_STATE].numpy(), obs[OBS_STATE], atol=1e-6)
    decoded = (frame[image_key("image")].permute(1, 2, 0).numpy() * 255).astype(np.float32)
    assert np.abs(decoded - obs[image_key("image")]).mean() < 12  # AV1 at crf 30 is lossy, not wrong
    other = taskset.make_env(taskset.tasks[0])
    moved = other.reset_demo(1)[image_key("image")]
    other.close()
    assert np.abs(decoded - obs[image_key("image")]).mean() < np.abs(decoded - moved).mean()


def test_summary_is_saved_and_counts_only_successes(written):
    _, root, summary = written
    saved = json.loads((root / "meta" / "capfloor_demos.json").read_text())
    assert saved["per_task"] == {name: 2 for name in TASKS}
    assert saved["attempts"] >= saved["episodes"] == 4
    assert not (root / "meta" / "capfloor_demos.partial").exists()


def _goal_study(root):
    """A study on ``tabletop_goal`` whose demos (one per task) are recorded into ``root``."""
    from capfloor.configs.study import study_from_dict

    return study_from_dict(
        {
            "name": "t",
            "tasks": "tabletop_goal",
            "target": 0.5,
            "train": {"dataset": str(root)},
            "demos": {"episodes_per_task": 1, "progress": False},
        }
    )


def test_a_cut_off_recording_is_refused_and_recorded_again(tmp_path):
    from capfloor.common.dataset_root import resolve_dataset_root
    from capfloor.demos import ensure_demos

    root = tmp_path / "demos"
    taskset = TabletopTaskSet(suites=["tabletop_goal"], tasks=["red_to_blue"])
    taskset.make_expert = lambda env, noise=0.0, seed=0: _IdleExpert()
    with pytest.raises(CapfloorError):  # stands for a crash or Ctrl-C mid-recording
        record_demos(taskset, root, episodes_per_task=1, max_attempts_per_episode=1, progress=False)
    with pytest.raises(CapfloorError, match="cut off"):
        resolve_dataset_root(root)
    cfg = _goal_study(root)
    ensure_demos(cfg)
    assert resolve_dataset_root(root) == root
    assert json.loads((root / "meta" / "capfloor_demos.json").read_text())["episodes"] == 5


def test_a_recording_of_an_older_task_list_is_recorded_again_and_a_users_dataset_is_left_alone(
    tmp_path, capsys
):
    from capfloor.demos import ensure_demos

    root = tmp_path / "demos"
    record_demos(
        TabletopTaskSet(suites=["tabletop_goal"], tasks=["red_to_blue"]),
        root,
        episodes_per_task=1,
        progress=False,
    )
    summary = root / "meta" / "capfloor_demos.json"
    saved = json.loads(summary.read_text())
    saved["per_task"] = {"red_to_blue": 1, "a_task_since_removed": 1}  # as an older version wrote it
    summary.write_text(json.dumps(saved))
    cfg = _goal_study(root)
    ensure_demos(cfg)
    assert "a_task_since_removed no longer in it" in capsys.readouterr().out
    again = json.loads(summary.read_text())
    assert list(again["per_task"]) == [t.name for t in TabletopTaskSet(suites=["tabletop_goal"]).tasks]
    assert again["taskset_version"] == TabletopTaskSet.version
    ensure_demos(cfg)  # the current tasks and version: kept
    assert capsys.readouterr().out == ""
    del again["taskset_version"]  # the same names, recorded before the scenes changed (version 1)
    summary.write_text(json.dumps(again))
    ensure_demos(cfg)
    assert f"version 1 of its scenes, now {TabletopTaskSet.version}" in capsys.readouterr().out
    assert json.loads(summary.read_text())["taskset_version"] == TabletopTaskSet.version
    summary.unlink()  # no capfloor summary: somebody else's dataset, never overwritten
    before = sorted(p.relative_to(root) for p in root.rglob("*"))
    ensure_demos(cfg)
    assert sorted(p.relative_to(root) for p in root.rglob("*")) == before


class _IdleExpert:
    """Never moves: every episode fails, so nothing may be written."""

    label = np.array([0, 0, 0, 0, 0, 0, -1], dtype=np.float32)

    def reset(self):
        pass

    def act(self, obs):
        return self.label


def test_failed_episodes_are_not_kept(tmp_path):
    taskset = TabletopTaskSet(suites=["tabletop_goal"], tasks=["red_to_blue"])
    taskset.make_expert = lambda env, noise=0.0, seed=0: _IdleExpert()
    with pytest.raises(CapfloorError, match="succeeded on only 0 of 2"):
        record_demos(taskset, tmp_path / "d", episodes_per_task=1, max_attempts_per_episode=2, progress=False)


def test_writer_refuses_to_overwrite_unless_asked(tmp_path):
    root = tmp_path / "ds"
    root.mkdir()
    (root / "keep.txt").write_text("x")
    features = demo_features(("image",), 32, 8, 7)
    with pytest.raises(CapfloorError, match="already exists"):
        LeRobotWriter(root, 10, features)
    writer = LeRobotWriter(root, 10, features, overwrite=True)
    frame = {image_key("image"): np.zeros((32, 32, 3), np.uint8), OBS_STATE: np.zeros(8, np.float32)}
    writer.add_episode([{**frame, ACTION: np.zeros(7, np.float32)}] * 3, "hold still")
    writer.finalize()
    assert not (root / "keep.txt").exists()
    assert _load(root).num_episodes == 1


def test_the_dropped_frame_check_reads_lerobots_count_and_fails_loudly_without_it(tmp_path):
    from capfloor.demos.record import _dropped_frames

    writer = LeRobotWriter(tmp_path / "ds", 10, demo_features(("image",), 32, 8, 7))
    frame = {image_key("image"): np.zeros((32, 32, 3), np.uint8), OBS_STATE: np.zeros(8, np.float32)}
    writer.add_episode([{**frame, ACTION: np.zeros(7, np.float32)}] * 3, "hold still")
    assert _dropped_frames(writer.dataset) == 0  # the installed lerobot keeps the count where we read it
    writer.finalize()
    with pytest.raises(CapfloorError, match=r"lerobot \S+ no longer keeps") as err:
        _dropped_frames(object())  # a lerobot without the private names: no silent zero
    assert "\n" not in str(err.value)


def test_writer_rejects_frames_too_small_for_the_av1_encoder(tmp_path):
    with pytest.raises(CapfloorError, match="at least 32 px"):
        LeRobotWriter(tmp_path / "small", 10, demo_features(("image",), 16, 8, 7))


def test_dimension_names_come_from_the_task_set_only():
    from capfloor.tasksets.base import ACTION, OBS_STATE

    plain = demo_features(("image",), 16, 8, 7)
    assert plain[OBS_STATE]["names"] is None and plain[ACTION]["names"] is None
    named = demo_features(("image",), 16, 8, 7, {OBS_STATE: {"motors": list("abcdefgh")}})
    assert named[OBS_STATE]["names"] == {"motors": list("abcdefgh")} and named[ACTION]["names"] is None


@pytest.mark.parametrize("taskset", ["tabletop", "libero_goal"])
@pytest.mark.parametrize(
    ("option", "message"),
    [
        (["--episodes-per-task", "0"], "--episodes-per-task must be an integer >= 1, got 0"),
        (["--resolution", "0"], "--resolution must be an integer >= 8 pixels, got 0"),
    ],
)
def test_a_zero_count_or_resolution_is_refused_not_read_as_the_default(
    taskset, option, message, tmp_path, monkeypatch, capsys
):
    """``--episodes-per-task 0`` recorded the default 30 per task (600 tabletop episodes, minutes of
    rendering), and ``--resolution 0`` the task set's resolution: both read 0 as "not given"."""
    import sys

    from capfloor import cli

    out = tmp_path / "demos"
    monkeypatch.setattr(sys, "argv", ["capfloor", "demos", taskset, "--out", str(out), *option])
    with pytest.raises(SystemExit) as exit_info:
        cli.main()
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: {message}") and "\n" not in err
    assert not out.exists()
