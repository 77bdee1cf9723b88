"""``torch.compile`` on the policy's hot paths: no graph breaks, the eager results, unchanged checkpoints.

Tracing alone (``torch._dynamo.explain``) takes seconds and is in the default suite. The ``aot_eager``
backend (AOTAutograd's forward and backward graphs, run without generated code) took 3-6 minutes a
test on the loaded 2-core machine, and a real inductor compile longer, so those tests are ``slow``.
"""

from __future__ import annotations

import pytest
import torch
from _minerva_tiny import STATS, tiny_batch, tiny_config

from minerva_models import MinervaPolicy, load_checkpoint, save_checkpoint

# the presets' two variants in the default suite; the other head designs only in the slow one
# (tracing takes ~10 s a variant here, several times that on a loaded machine)
VARIANTS = [
    dict(head="flow"),
    dict(head="l1"),
    pytest.param(dict(head="flow", token_mixer="attention", adaln="per_block"), marks=pytest.mark.slow),
    pytest.param(dict(head="l1", conditioning="concat"), marks=pytest.mark.slow),
]


def _policy(variant: dict, train: bool = True) -> MinervaPolicy:
    policy = MinervaPolicy(tiny_config(**variant), seed=0)
    policy.set_normalization(STATS)
    return policy.train(train)


def _core_args(policy: MinervaPolicy, batch: dict) -> tuple:
    """The arguments compute_loss hands its tensor core (captured from a real call)."""
    captured = {}
    core = policy._loss_core

    def grab(*args):
        captured["args"] = args
        return core(*args)

    policy._loss_core = grab
    try:
        policy.compute_loss(batch)
    finally:
        del policy._loss_core
    return captured["args"]


@pytest.mark.parametrize("variant", VARIANTS, ids=["flow", "l1", "flow-attention-per_block", "l1-concat"])
def test_hot_paths_trace_without_graph_breaks(variant):
    policy = _policy(variant)
    batch = tiny_batch(policy.config)
    explained = torch._dynamo.explain(policy._loss_core)(*_core_args(policy, batch))
    assert (explained.graph_count, explained.graph_break_count) == (1, 0), explained.break_reasons

    policy.eval()
    cfg = policy.config
    task = batch["task_index"][:1]
    with torch.inference_mode():
        newest = policy._check_images(batch["observation.images"][:1, -1:])
        explained = torch._dynamo.explain(policy._encode_frames_core)(newest, task, None, True)
        assert (explained.graph_count, explained.graph_break_count) == (1, 0), explained.break_reasons
        feats = torch.randn(1, cfg.n_obs_steps, cfg.n_views, cfg.view_feature_dim)
        state = torch.randn(1, cfg.n_obs_steps, cfg.state_dim)
        x0 = policy.head.initial_noise(1, policy.device)
        explained = torch._dynamo.explain(policy._chunk_core)(feats, state, task, x0)
        assert (explained.graph_count, explained.graph_break_count) == (1, 0), explained.break_reasons


def _train_and_infer(policy: MinervaPolicy, batch: dict) -> dict:
    """Two training steps (the second sees updated weights and BatchNorm statistics), then inference."""
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-2)
    losses = []
    torch.manual_seed(3)
    for _ in range(2):
        out = policy.compute_loss(batch)
        opt.zero_grad()
        out["loss"].backward()
        opt.step()
        losses.append(float(out["loss"].detach()))
    grads = torch.cat([p.grad.flatten() for p in policy.parameters() if p.grad is not None])
    policy.eval()
    g = torch.Generator().manual_seed(1)
    with torch.inference_mode():
        feats = policy.encode_frames(batch["observation.images"], batch["task_index"])
        chunk = policy.predict_chunk_from_features(
            feats, batch["observation.state"], batch["task_index"], generator=g
        )
    return {"losses": losses, "grads": grads, "feats": feats, "chunk": chunk}


@pytest.mark.slow
@pytest.mark.parametrize("head", ["flow", "l1"])
def test_compiled_training_and_inference_match_eager(head):
    """fullgraph=True: a graph break would raise. aot_eager runs the traced forward and backward graphs,
    and every random draw stays in eager code, so both runs see the same numbers."""
    batch = tiny_batch(tiny_config(head=head))
    eager = _train_and_infer(_policy({"head": head}), batch)
    compiled_policy = _policy({"head": head}).compile_hot_paths(backend="aot_eager", fullgraph=True)
    assert compiled_policy.compiled
    compiled = _train_and_infer(compiled_policy, batch)
    assert compiled["losses"] == pytest.approx(eager["losses"], rel=1e-5, abs=1e-6)
    assert torch.allclose(compiled["grads"], eager["grads"], rtol=1e-4, atol=1e-6)
    assert torch.allclose(compiled["feats"], eager["feats"], atol=1e-5)
    assert torch.allclose(compiled["chunk"], eager["chunk"], atol=1e-5)


def test_compiled_policy_saves_and_loads_like_an_eager_one(tmp_path):
    batch = tiny_batch(tiny_config(head="l1"))
    # backend="eager": dynamo traces and runs the captured graph (what could touch the module tree)
    # without AOTAutograd's minutes-long compile here
    policy = _policy({"head": "l1"}).compile_hot_paths(backend="eager", fullgraph=True)
    policy.compute_loss(batch)["loss"].backward()
    assert list(policy.state_dict()) == list(_policy({"head": "l1"}).state_dict())
    save_checkpoint(tmp_path / "ckpt", policy, task_map={0: "a", 1: "b", 2: "c"})
    loaded, _ = load_checkpoint(tmp_path / "ckpt")
    assert not loaded.compiled
    for (k, v), (k2, v2) in zip(policy.state_dict().items(), loaded.state_dict().items(), strict=True):
        assert k == k2 and torch.equal(v, v2), k


@pytest.mark.slow
def test_inductor_compiled_policy_matches_eager():
    """The default backend (inductor: generated C++ kernels) on CPU, training step and inference."""
    batch = tiny_batch(tiny_config(head="flow"))
    eager = _train_and_infer(_policy({"head": "flow"}), batch)
    compiled = _train_and_infer(_policy({"head": "flow"}).compile_hot_paths(fullgraph=True), batch)
    assert compiled["losses"] == pytest.approx(eager["losses"], rel=1e-4, abs=1e-5)
    assert torch.allclose(compiled["chunk"], eager["chunk"], atol=1e-4)
