"""Closed-loop rollouts on the tabletop simulator under ONNX Runtime match the PyTorch runtime's.

A tabletop-shaped checkpoint (random weights, small widths so that the export is quick) is rolled out
under both runtimes from the same init states with the same executor seeds: every action of the
ONNX runtime on the real rendered observations stays within 1e-4 of PyTorch's, and the evaluation
workers report the same episodes. ``benchmarks/onnx_rollouts.py`` does the same for a trained
checkpoint on all 50 init states of every task.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from capfloor.export import export
from minerva_models import MinervaConfig, MinervaPolicy, make_executor, save_checkpoint
from minerva_models.onnx_policy import OnnxPolicy

TASKSET = "tabletop_spatial"


@pytest.fixture(scope="module")
def tabletop_export(tmp_path_factory):
    """(checkpoint dir, ONNX export dir) of a small random policy shaped for the tabletop task set."""
    from capfloor.tasksets import get_taskset
    from capfloor.train import default_image_sizes

    ts = get_taskset(TASKSET)
    image_size, crop_size = default_image_sizes(ts.resolution)  # 64 px camera -> 72 px, crop 64
    cfg = MinervaConfig(
        image_size=image_size,
        crop_size=crop_size,
        views=tuple(ts.views),
        n_tasks=len(ts.tasks),
        state_dim=ts.state_dim,
        action_dim=ts.action_dim,
        head="l1",
        cnn_widths=(8, 8, 16, 16),
        cnn_blocks=(1, 1, 1, 1),
        n_keypoints=8,
        view_feature_dim=8,
        task_embed_dim=8,
        state_hidden_dim=8,
        head_width=16,
        head_depth=2,
    )
    policy = MinervaPolicy(cfg, seed=0)
    g = torch.Generator().manual_seed(2)
    with torch.no_grad():
        for p in policy.parameters():
            if not p.any():  # zero-initialised layers: give the actions something to follow
                p.copy_(torch.randn(p.shape, generator=g) * 0.3)
    root = tmp_path_factory.mktemp("tabletop_onnx")
    task_map = {t.task_id: t.instruction for t in ts.tasks}
    ckpt = save_checkpoint(root / "ck", policy, task_map=task_map, extra={"data_resolution": ts.resolution})
    return ckpt, export(ckpt, "onnx", root / "onnx")


def test_onnx_actions_on_rendered_tabletop_frames_match_pytorch(tabletop_export):
    from capfloor.tasksets import get_taskset
    from minerva_models import load_checkpoint

    ckpt, out = tabletop_export
    ts = get_taskset(TASKSET)
    policy, _ = load_checkpoint(ckpt)
    onnx_policy = OnnxPolicy(out, threads=1)
    for task_id, init in ((0, 0), (3, 7)):
        task = ts.tasks[task_id]
        env = ts.make_env(task)
        try:
            obs = env.reset(init)
            torch_ex = make_executor("temporal_ensembling", policy, seed=11)
            onnx_ex = make_executor("temporal_ensembling", onnx_policy, seed=11)
            torch_ex.reset(task_id)
            onnx_ex.reset(task_id)
            worst, actions = 0.0, []
            for _ in range(task.max_steps):
                a, b = torch_ex.act(obs), onnx_ex.act(obs)
                worst = max(worst, float(np.abs(a - b).max()))
                actions.append(a)
                obs, success, done = env.step(np.asarray(a, dtype=np.float32))
                if success or done:
                    break
        finally:
            env.close()
        assert worst <= 1e-4, (task_id, init, worst)
        assert np.std(actions, axis=0).max() > 1e-3  # the policy reacts to what it sees


def test_evaluation_workers_give_the_same_episodes_under_both_runtimes(tabletop_export):
    from capfloor import evaluate as ev

    ckpt, out = tabletop_export
    episodes = {}
    for runtime, onnx_dir in (("torch", None), ("onnx", str(out))):
        ev._worker_init(str(ckpt), TASKSET, "temporal_ensembling", None, onnx_dir)
        try:
            assert isinstance(ev._WORKER["policy"], OnnxPolicy) == (runtime == "onnx")
            episodes[runtime] = [ev._run_episode(job) for job in ((1, 0), (2, 5))]
        finally:
            for env in ev._WORKER["envs"].values():
                env.close()
            ev._WORKER.clear()
    assert episodes["onnx"] == episodes["torch"]
