"""capfloor <-> lerobot: ``capfloor export --format lerobot``, ``capfloor import``, and MINERVA trained by
``lerobot-train --policy.type=minerva`` on demos that ``capfloor demos`` wrote, loaded by ``make_policy``
and run on the tabletop env. lerobot's own loaders and processors run; nothing is mocked."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from _minerva_tiny import tiny_config

pytest.importorskip(
    "lerobot_policy_minerva", reason="install the plugin: pip install -e plugins/lerobot_policy_minerva"
)

from capfloor.deploy.lerobot import export_lerobot, import_lerobot, is_lerobot_pretrained  # noqa: E402
from capfloor.tasksets.tabletop import TabletopTaskSet  # noqa: E402
from minerva_models import (  # noqa: E402
    MinervaPolicy,
    load_checkpoint,
    make_executor,
    save_checkpoint,
)

TASKS = ["red_to_blue", "red_on_green"]
STEPS = 25


def two_tasks() -> TabletopTaskSet:
    """``--tasks test_export_lerobot:two_tasks``: the demos' two tabletop tasks."""
    return TabletopTaskSet(suites=["tabletop_goal"], tasks=TASKS)


def _checkpoint(path: Path, head: str) -> Path:
    """A capfloor checkpoint with random weights and non-trivial normalisation statistics."""
    taskset = two_tasks()
    policy = MinervaPolicy(tiny_config(image_size=64, crop_size=56, n_tasks=2, head=head))
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for p in policy.parameters():  # AdaLN-Zero's zero init would make every action the same
            p.copy_(torch.randn(p.shape, generator=g) * 0.3)
    policy.set_normalization(
        {
            "observation.state": {
                "mean": torch.randn(8, generator=g),
                "std": torch.rand(8, generator=g) + 0.1,
            },
            "action": {"min": -torch.rand(7, generator=g) - 0.5, "max": torch.rand(7, generator=g) + 0.5},
        }
    )
    task_map = {t.task_id: t.instruction for t in taskset.tasks}
    return save_checkpoint(path, policy, task_map=task_map, extra={"data_resolution": 64})


def _lerobot_observation(obs: dict, instruction: str, cameras: dict[str, str]) -> dict:
    """An env observation as lerobot's env wrappers give it: (3, H, W) frames in [0, 1], the task string;
    camera keys renamed by ``cameras``."""
    out = {
        cameras.get(k, k): torch.from_numpy(np.ascontiguousarray(v)).permute(2, 0, 1).float() / 255.0
        for k, v in obs.items()
        if k.startswith("observation.images.")
    }
    out["observation.state"] = torch.from_numpy(np.asarray(obs["observation.state"], np.float32))
    out["task"] = instruction
    return out


def _rollout(act, task, steps: int = STEPS, actions: list | None = None) -> list[np.ndarray]:
    """The actions ``act(obs)`` gives over ``steps`` control steps of ``task`` from init state 0.

    With ``actions`` the env executes those instead, so two policies see the same observations.
    """
    env = two_tasks().make_env(task)
    try:
        obs, out = env.reset(0), []
        for i in range(steps):
            out.append(np.asarray(act(obs), np.float32).reshape(-1))
            obs, _, done = env.step(out[-1] if actions is None else actions[i])
            if done:
                break
        return out
    finally:
        env.close()


def _lerobot_actor(
    pretrained: Path, instruction: str, make_policy_kwargs: dict | None = None, cameras: dict | None = None
):
    """lerobot's loading path: config, policy class by type, the saved pre/post processors with the
    overrides ``lerobot-eval`` passes (device, and a rename map: here ``cameras`` renamed back)."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_policy, make_pre_post_processors

    cfg = PreTrainedConfig.from_pretrained(pretrained)
    cfg.pretrained_path = pretrained
    if make_policy_kwargs is None:
        policy = get_policy_class(cfg.type).from_pretrained(pretrained, config=cfg)
    else:
        policy = make_policy(cfg, **make_policy_kwargs)
    cameras = cameras or {}
    overrides = {
        "device_processor": {"device": str(policy.config.device)},
        "rename_observations_processor": {"rename_map": {v: k for k, v in cameras.items()}},
    }
    pre, post = make_pre_post_processors(
        cfg, pretrained_path=str(pretrained), preprocessor_overrides=overrides
    )
    policy.reset()

    def act(obs):
        with torch.inference_mode():
            return post(policy.select_action(pre(_lerobot_observation(obs, instruction, cameras)))).numpy()

    return policy, act


@pytest.mark.parametrize("head", ["l1", "flow"])
def test_exported_policy_acts_as_the_checkpoint_does(tmp_path, head):
    checkpoint = _checkpoint(tmp_path / "ckpt", head)
    out = export_lerobot(checkpoint, tmp_path / "pretrained_model")
    assert is_lerobot_pretrained(out) and not is_lerobot_pretrained(checkpoint)
    names = {p.name for p in out.iterdir()}
    assert {
        "config.json",
        "model.safetensors",
        "policy_preprocessor.json",
        "policy_postprocessor.json",
    } <= names
    assert any(n.endswith("normalizer_processor.safetensors") for n in names)

    task = two_tasks().tasks[1]
    model, _ = load_checkpoint(checkpoint)
    executor = make_executor("temporal_ensembling", model)
    executor.reset(task.task_id)
    torch.manual_seed(0)  # the flow head draws its initial noise from the global generator
    reference = _rollout(executor.act, task)
    # the env names its cameras differently; the rename step that lerobot-eval configures maps them back
    cameras = {"observation.images.image": "observation.images.front"}
    _, act = _lerobot_actor(out, task.instruction, cameras=cameras)
    torch.manual_seed(0)
    ours = _rollout(act, task, actions=reference)
    assert len(ours) == len(reference) == STEPS
    np.testing.assert_allclose(np.stack(ours), np.stack(reference), atol=1e-5, rtol=0)
    assert np.ptp(np.stack(reference), axis=0).max() > 1e-3  # the actions move, so the match means something


def test_import_gives_back_the_checkpoint(tmp_path):
    checkpoint = _checkpoint(tmp_path / "ckpt", "l1")
    back = import_lerobot(export_lerobot(checkpoint, tmp_path / "pretrained_model"), tmp_path / "back")
    original, info = load_checkpoint(checkpoint)
    restored, back_info = load_checkpoint(back)
    assert restored.config == original.config
    assert back_info.task_map == info.task_map and back_info.extra["data_resolution"] == 64
    ours, theirs = original.state_dict(), restored.state_dict()
    assert ours.keys() == theirs.keys()
    for key in ours:  # the state std comes back with lerobot's 1e-8 epsilon added
        torch.testing.assert_close(theirs[key], ours[key], atol=1e-7, rtol=1e-6, msg=key)


def test_import_numbers_tasks_as_the_task_set_does(tmp_path):
    from types import SimpleNamespace

    from capfloor.common.errors import CapfloorError
    from capfloor.tasksets.base import Task

    checkpoint = _checkpoint(tmp_path / "ckpt", "l1")
    pretrained = export_lerobot(checkpoint, tmp_path / "pretrained_model")
    original, info = load_checkpoint(checkpoint)
    # a task set listing the same two tasks the other way round (and spelled a little differently)
    swapped = SimpleNamespace(
        name="swapped",
        tasks=[
            Task(0, "goal", "b", info.task_map[1].upper() + ".", 10),
            Task(1, "goal", "a", info.task_map[0], 10),
        ],
    )
    restored, back = load_checkpoint(import_lerobot(pretrained, tmp_path / "back", taskset=swapped))
    assert back.task_map == {0: info.task_map[1], 1: info.task_map[0]}
    weights = original.task_embed.weight
    torch.testing.assert_close(restored.task_embed.weight, weights[[1, 0]])
    frames = torch.randint(0, 256, (1, 2, 2, 3, 64, 64), dtype=torch.uint8)
    state = torch.randn(1, 2, 8)
    ours = original.predict_chunk(frames, state, torch.tensor([1]))
    assert not torch.allclose(ours, original.predict_chunk(frames, state, torch.tensor([0])))
    torch.testing.assert_close(restored.predict_chunk(frames, state, torch.tensor([0])), ours)
    other = SimpleNamespace(name="other", tasks=[Task(0, "goal", "x", "juggle three cubes", 10)])
    with pytest.raises(CapfloorError, match="juggle three cubes"):
        import_lerobot(pretrained, tmp_path / "bad", taskset=other)


def _cli(monkeypatch, capsys, *args) -> tuple[int, str]:
    from capfloor import cli

    monkeypatch.setattr(sys, "argv", ["capfloor", *args])
    with pytest.raises(SystemExit) as exit_info:
        cli.main()
    return exit_info.value.code, capsys.readouterr().err


def test_cli_errors_are_one_line(tmp_path, monkeypatch, capsys):
    def check(needle, *args):
        code, err = _cli(monkeypatch, capsys, *args)
        assert code == 2 and err.startswith("error: ") and err.count("\n") == 1 and needle in err, err

    out = str(tmp_path / "out")
    check("is not a directory", "export", str(tmp_path / "missing"), "--format", "lerobot", "--out", out)
    checkpoint = _checkpoint(tmp_path / "ckpt", "l1")
    meta = json.loads((checkpoint / "config.json").read_text())
    (checkpoint / "config.json").write_text(json.dumps({**meta, "format_version": 99}))
    check("format_version=99", "export", str(checkpoint), "--format", "lerobot", "--out", out)
    check("unknown export format 'tflite'", "export", str(checkpoint), "--format", "tflite", "--out", out)
    check("not a lerobot pretrained_model dir", "import", str(checkpoint), "--out", out)
    check("is not a directory", "import", str(tmp_path / "missing"), "--out", out)
    act = tmp_path / "act"
    act.mkdir()
    (act / "config.json").write_text(json.dumps({"type": "act"}))
    check("lerobot 'act' policy", "import", str(act), "--out", out)
    assert not (tmp_path / "out").exists()


# --- lerobot-train on capfloor demos (slow: 85-120 s on 2 shared cores for the demos and the training
# subprocess, most of it the interpreter importing lerobot and torch) ---


@pytest.fixture(scope="module")
def lerobot_run(tmp_path_factory):
    """``capfloor demos`` (its recorder) writes 2 tabletop episodes; ``lerobot-train`` trains 20 steps."""
    from capfloor.demos import record_demos

    base = tmp_path_factory.mktemp("lerobot")
    demos = base / "demos"
    record_demos(two_tasks(), demos, episodes_per_task=1, progress=False)
    train = Path(sys.executable).with_name("lerobot-train")
    cmd = [
        str(train),
        "--dataset.repo_id=capfloor/tabletop",
        f"--dataset.root={demos}",
        "--dataset.video_backend=pyav",
        "--policy.type=minerva",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--policy.image_size=64",
        "--policy.crop_size=56",
        "--policy.cnn_widths=[8,8,16,16]",
        "--policy.cnn_blocks=[1,1,1,1]",
        "--policy.n_keypoints=8",
        "--policy.head_width=16",
        "--policy.head=l1",
        f"--output_dir={base / 'train'}",
        "--steps=20",
        "--batch_size=4",
        "--num_workers=0",
        "--save_freq=20",
        "--log_freq=10",
        "--eval_freq=0",
        "--wandb.enable=false",
        "--seed=0",
    ]
    # the child imports this checkout's minerva_models and finds the plugin by its distribution name
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path), "HF_HUB_OFFLINE": "1"}
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    return demos, base / "train" / "checkpoints" / "000020" / "pretrained_model", done.stderr + done.stdout


@pytest.mark.slow
def test_lerobot_train_runs_minerva_on_capfloor_demos(lerobot_run):
    _, pretrained, log = lerobot_run
    assert "step:20" in log and "num_learnable_params" in log
    config = json.loads((pretrained / "config.json").read_text())
    assert config["type"] == "minerva" and config["cnn_widths"] == [8, 8, 16, 16]
    assert config["task_instructions"] == [t.instruction for t in two_tasks().tasks]
    assert is_lerobot_pretrained(pretrained)


@pytest.mark.slow
def test_make_policy_loads_the_lerobot_run_and_acts_on_the_tabletop(lerobot_run, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    demos, pretrained, _ = lerobot_run
    task = two_tasks().tasks[0]
    meta = LeRobotDatasetMetadata("capfloor/tabletop", root=demos)
    policy, act = _lerobot_actor(pretrained, task.instruction, {"ds_meta": meta})
    assert type(policy).__name__ == "MinervaPolicy" and policy.config.type == "minerva"
    ours = np.stack(_rollout(act, task, steps=10))
    assert ours.shape == (10, 7) and np.isfinite(ours).all()

    # imported into capfloor, the same weights act the same through minerva_models' executor
    model, _ = load_checkpoint(import_lerobot(pretrained, tmp_path / "imported"))
    executor = make_executor("temporal_ensembling", model)
    executor.reset(task.task_id)
    reference = np.stack(_rollout(executor.act, task, steps=10, actions=list(ours)))
    np.testing.assert_allclose(reference, ours, atol=1e-5, rtol=0)


@pytest.mark.slow  # a spawned eval worker and two full-length rollouts: 45-60 s more
def test_capfloor_eval_reads_the_lerobot_run(lerobot_run, tmp_path, monkeypatch):
    _, pretrained, _ = lerobot_run
    out = tmp_path / "eval.json"
    args = ["eval", str(pretrained), "--tasks", "test_export_lerobot:two_tasks", "--episodes", "1"]
    from capfloor import cli

    monkeypatch.setattr(sys, "argv", ["capfloor", *args, "--out", str(out), "--quiet"])
    cli.main()  # returns on success
    result = json.loads(out.read_text())
    assert len(result["episodes"]) == 2
