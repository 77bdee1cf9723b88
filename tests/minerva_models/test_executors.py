from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from _minerva_tiny import STATS, tiny_config

from minerva_models import EXECUTORS, MinervaError, MinervaPolicy, TemporalEnsembler, make_executor
from minerva_models.executors import ChunkingExecutor, rtc_prefix_weights


def _policy(head="flow", seed=0):
    policy = MinervaPolicy(tiny_config(head=head), seed=seed)
    policy.set_normalization(STATS)
    with torch.no_grad():  # a non-trivial head (AdaLN-Zero starts as a constant map)
        for p in policy.parameters():
            p.add_(torch.randn_like(p) * 0.1)
    return policy.eval()


def _obs(t, size=32, batch=None):
    rng = np.random.default_rng(t)
    lead = () if batch is None else (batch,)
    return {
        "observation.images.image": rng.integers(0, 256, (*lead, size, size, 3), dtype=np.uint8),
        "observation.images.wrist_image": rng.integers(0, 256, (*lead, size, size, 3), dtype=np.uint8),
        "observation.state": rng.normal(size=(*lead, 8)).astype(np.float32),
    }


def test_temporal_ensembling_weights_by_hand():
    ens = TemporalEnsembler(chunk_size=3, coeff=0.5)
    chunks = [torch.tensor([[[1.0], [2.0], [3.0]]]), torch.tensor([[[10.0], [20.0], [30.0]]])]
    chunks.append(torch.tensor([[[100.0], [200.0], [300.0]]]))
    chunks.append(torch.tensor([[[7.0], [8.0], [9.0]]]))
    a0 = ens.update(chunks[0])
    assert a0.item() == pytest.approx(1.0)
    # step 1: chunk 0 predicts 2 (oldest, weight 1), chunk 1 predicts 10 (weight e^-0.5)
    w1 = math.exp(-0.5)
    assert ens.update(chunks[1]).item() == pytest.approx((2 + 10 * w1) / (1 + w1))
    # step 2: 3 (w 1), 20 (w e^-0.5), 100 (w e^-1)
    w2 = math.exp(-1.0)
    assert ens.update(chunks[2]).item() == pytest.approx((3 + 20 * w1 + 100 * w2) / (1 + w1 + w2))
    # step 3: chunk 0 has expired; 30 (oldest), 200, 7
    assert ens.update(chunks[3]).item() == pytest.approx((30 + 200 * w1 + 7 * w2) / (1 + w1 + w2))


def test_temporal_ensembling_gathers_and_weighs_exactly_as_the_definition():
    """Batched, several action dims, past the window: bit for bit the weighted mean written out
    (the chunk made ``age`` steps ago predicts the current step at its index ``age``)."""
    ens = TemporalEnsembler(chunk_size=5, coeff=0.3)
    gen = torch.Generator().manual_seed(0)
    chunks = [torch.randn(2, 5, 3, generator=gen) for _ in range(8)]
    for t, chunk in enumerate(chunks):
        window = chunks[max(0, t - 4) : t + 1]  # oldest first
        n = len(window)
        preds = torch.stack([c[:, n - 1 - i] for i, c in enumerate(window)], dim=1)
        w = torch.exp(-0.3 * torch.arange(n, dtype=torch.float64)).to(preds)
        assert torch.equal(ens.update(chunk), (preds * w[None, :, None]).sum(1) / w.sum())
    ens.reset()
    assert torch.equal(ens.update(chunks[3]), chunks[3][:, 0])


def test_views_may_come_in_either_layout():
    """Frames as (H, W, 3) or (3, H, W), per view and batched: the same frames, the same actions."""
    policy = _policy("l1")
    for batch in (None, 2):
        runs = []
        for chw in (
            (),
            ("observation.images.image",),
            ("observation.images.image", "observation.images.wrist_image"),
        ):
            ex = make_executor("temporal_ensembling", policy, seed=0)
            ex.reset(1)
            actions = []
            for t in range(3):
                obs = _obs(t, batch=batch)
                for key in chw:
                    obs[key] = np.moveaxis(obs[key], -1, -3)
                actions.append(ex.act(obs))
            runs.append(np.stack(actions))
        assert all(np.array_equal(r, runs[0]) for r in runs[1:])


def test_rtc_prefix_weights_by_hand():
    w = rtc_prefix_weights(chunk_size=8, horizon=2, delay=1).tolist()
    assert w[0] == 1.0 and w[6:] == [0.0, 0.0]
    c = [(6 - i) / 6 for i in range(1, 6)]
    assert w[1:6] == pytest.approx([ci * (math.exp(ci) - 1) / (math.e - 1) for ci in c])
    assert all(a > b for a, b in zip(w[1:6], w[2:7], strict=False))


@pytest.mark.parametrize("name", list(EXECUTORS))
def test_every_executor_acts_and_is_reproducible(name):
    policy = _policy("flow")
    runs = []
    for _ in range(2):
        ex = make_executor(name, policy, seed=3)
        ex.reset(1)
        runs.append(np.stack([ex.act(_obs(t)) for t in range(6)]))
    assert runs[0].shape == (6, 7) and np.isfinite(runs[0]).all()
    np.testing.assert_array_equal(runs[0], runs[1])
    ex = make_executor(name, policy, seed=3)
    ex.reset(np.array([1, 2]))
    batched = ex.act(_obs(0, size=48, batch=2))  # other resolutions are resized inside the policy
    assert batched.shape == (2, 7)


@pytest.mark.parametrize("name", ["temporal_ensembling", "chunking"])
def test_incremental_encoding_matches_full_reencoding(name):
    policy = _policy("l1")
    acts = {}
    for incremental in (True, False):
        ex = make_executor(name, policy, incremental=incremental, horizon=2) if name == "chunking" else None
        ex = ex or make_executor(name, policy, incremental=incremental)
        ex.reset(0)
        acts[incremental] = np.stack([ex.act(_obs(t)) for t in range(5)])
    np.testing.assert_allclose(acts[True], acts[False], rtol=0, atol=1e-5)


def test_incremental_encoding_encodes_one_frame_per_step(monkeypatch):
    policy = _policy("l1")
    seen = []
    original = policy.encode_frames

    def spy(images, task_index, generator=None):
        seen.append(images.shape[1])
        return original(images, task_index, generator)

    monkeypatch.setattr(policy, "encode_frames", spy)
    ex = make_executor("temporal_ensembling", policy)
    ex.reset(0)
    for t in range(4):
        ex.act(_obs(t))
    assert seen == [1, 1, 1, 1]  # the reset padding is encoded once, then only the newest frame
    seen.clear()
    ex = make_executor("temporal_ensembling", policy, incremental=False)
    ex.reset(0)
    ex.act(_obs(0))
    ex.act(_obs(1))
    assert seen == [2, 2]


def test_chunking_replans_every_horizon_steps(monkeypatch):
    policy = _policy("l1")
    ex = make_executor("chunking", policy, horizon=3)
    calls = []
    original = ex._predict_normalized

    def spy(inpaint=None):
        calls.append(ex.t)
        return original(inpaint)

    monkeypatch.setattr(ex, "_predict_normalized", spy)
    ex.reset(0)
    acts = [ex.act(_obs(t)) for t in range(7)]
    assert calls == [0, 3, 6]
    plan = policy.unnormalize_action(ex._plan)[0].numpy()
    np.testing.assert_allclose(acts[6], plan[0], rtol=1e-6)


def test_an_executor_registered_by_name_is_built_like_the_built_in_ones(monkeypatch):
    monkeypatch.setattr(EXECUTORS, "_entries", dict(EXECUTORS._entries))  # undone after the test

    class EveryOther(ChunkingExecutor):
        name = "every_other"

        def __init__(self, policy, **kwargs):
            super().__init__(policy, horizon=2, **kwargs)

    EXECUTORS.register(EveryOther.name, EveryOther)
    assert "every_other" in EXECUTORS and EXECUTORS.names()[-1] == "every_other"
    ex = make_executor("every_other", _policy(), seed=0)
    ex.reset(0)
    assert isinstance(ex, EveryOther) and ex.act(_obs(0)).shape == (7,)
    assert EXECUTORS.get("every_other").options == ("horizon", "temperature")  # inherited
    with pytest.raises(MinervaError) as info:
        make_executor("every_others", _policy())
    assert str(info.value).startswith("unknown executor 'every_others' (valid: temporal_ensembling, ")


def test_executor_errors():
    with pytest.raises(MinervaError, match="unknown executor"):
        make_executor("dagger", _policy())
    for name in ("bid", "rtc"):
        with pytest.raises(MinervaError, match="flow head"):
            make_executor(name, _policy("l1"))
    with pytest.raises(MinervaError, match="horizon=0"):
        make_executor("chunking", _policy(), horizon=0)
    with pytest.raises(MinervaError, match="bogus"):
        make_executor("chunking", _policy(), bogus=1)
    ex = make_executor("temporal_ensembling", _policy())
    with pytest.raises(MinervaError, match="before reset"):
        ex.act(_obs(0))
    with pytest.raises(MinervaError, match="task index"):
        ex.reset(5)
    ex.reset(0)
    with pytest.raises(MinervaError, match="observation.images.wrist_image"):
        ex.act({k: v for k, v in _obs(0).items() if "wrist" not in k})


@pytest.mark.parametrize("coeff", [0.01, -0.01, 0.5])
def test_ensemble_decay_sign_chooses_which_chunk_weighs_most(coeff):
    """w_i = exp(-coeff * i), i = 0 the oldest: coeff > 0 weighs the oldest most (ACT), < 0 the newest."""
    ens = TemporalEnsembler(chunk_size=4, coeff=coeff)
    w = ens.weights(4).tolist()
    assert w == pytest.approx([math.exp(-coeff * i) for i in range(4)])
    assert (w[0] > w[-1]) == (coeff > 0)
    preds = [5.0, 1.0, -2.0, 7.0]  # what the chunks made 3, 2, 1 and 0 steps ago predict for step 3
    for age, value in enumerate(preds):
        chunk = torch.zeros(1, 4, 1)
        chunk[0, 3 - age] = value  # index = steps since that chunk was made, at step 3
        out = ens.update(chunk)
    assert out.item() == pytest.approx(sum(p * wi for p, wi in zip(preds, w, strict=True)) / sum(w))
    with pytest.raises(MinervaError, match="coeff"):
        TemporalEnsembler(4, coeff=float("nan"))


def test_temperature_knob_is_checked_and_applies_to_flow_only():
    with pytest.raises(MinervaError, match="temperature scales the flow head") as err:
        make_executor("chunking", _policy("l1"), temperature=0.5)
    assert "\n" not in str(err.value)
    with pytest.raises(MinervaError, match="temperature=-1"):
        make_executor("chunking", _policy("flow"), temperature=-1.0)
    cold = make_executor("chunking", _policy("flow"), seed=3, temperature=0.0)
    warm = make_executor("chunking", _policy("flow"), seed=3, temperature=1.0)
    for ex in (cold, warm):
        ex.reset(0)
    assert not np.allclose(cold.act(_obs(0)), warm.act(_obs(0)))
