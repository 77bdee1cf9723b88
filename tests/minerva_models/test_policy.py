from __future__ import annotations

import math

import pytest
import torch
from _minerva_tiny import STATS, tiny_batch, tiny_config

from minerva_models import MinervaError, MinervaPolicy
from minerva_models.encoder import preprocess_images

VARIANTS = [
    dict(head="flow"),
    dict(head="l1"),
    dict(head="flow", token_mixer="attention"),
    dict(head="flow", adaln="per_block"),
    dict(head="flow", conditioning="film"),
    dict(head="l1", conditioning="concat"),
]


@pytest.mark.parametrize("variant", VARIANTS, ids=lambda v: "-".join(v.values()))
def test_forward_backward_shapes_and_finite_loss(variant):
    cfg = tiny_config(**variant)
    policy = MinervaPolicy(cfg, seed=0)
    policy.set_normalization(STATS)
    batch = tiny_batch(cfg)
    out = policy.compute_loss(batch)
    assert out["loss"].ndim == 0 and torch.isfinite(out["loss"])
    assert all(math.isfinite(out[k]) for k in ("action_loss", "distill_loss", "progress_loss"))
    assert out["progress_loss"] > 0
    out["loss"].backward()
    grads = [p.grad for p in policy.parameters() if p.requires_grad]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert sum(float(g.abs().sum()) for g in grads) > 0
    policy.eval()
    chunk = policy.predict_chunk(
        batch["observation.images"], batch["observation.state"], batch["task_index"], temperature=0.0
    )
    assert chunk.shape == (4, cfg.chunk_size, cfg.action_dim) and torch.isfinite(chunk).all()


@pytest.mark.parametrize("head", ["flow", "l1"])
def test_batch_is_not_mutated(head):
    cfg = tiny_config(head=head)
    policy = MinervaPolicy(cfg, seed=0)
    policy.set_normalization(STATS)
    batch = tiny_batch(cfg)
    before = {k: v.clone() for k, v in batch.items()}
    teacher = MinervaPolicy(cfg, seed=1).eval()
    teacher.set_normalization(STATS)
    policy.compute_loss(batch, teacher=teacher)
    policy.eval().predict_chunk(batch["observation.images"], batch["observation.state"], batch["task_index"])
    assert set(batch) == set(before)
    for k, v in before.items():
        assert torch.equal(batch[k], v) and batch[k].dtype == v.dtype, k


def test_same_seed_same_init_and_same_sample():
    cfg = tiny_config(head="flow")
    a, b, c = MinervaPolicy(cfg, seed=7), MinervaPolicy(cfg, seed=7), MinervaPolicy(cfg, seed=8)
    sa, sb = a.state_dict(), b.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert any(not torch.equal(sa[k], c.state_dict()[k]) for k in sa)
    torch.manual_seed(0)
    MinervaPolicy(cfg, seed=3)
    after_seeded = torch.rand(1)
    torch.manual_seed(0)
    assert torch.equal(torch.rand(1), after_seeded)  # a seeded build leaves the global RNG alone
    batch = tiny_batch(cfg)
    args = (batch["observation.images"], batch["observation.state"], batch["task_index"])
    a.eval(), b.eval()
    x = a.predict_chunk(*args, generator=torch.Generator().manual_seed(5))
    y = b.predict_chunk(*args, generator=torch.Generator().manual_seed(5))
    z = b.predict_chunk(*args, generator=torch.Generator().manual_seed(6))
    assert torch.equal(x, y) and not torch.equal(x, z)
    torch.manual_seed(1)
    la = a.train().compute_loss(batch)["loss"]
    torch.manual_seed(1)
    lb = b.train().compute_loss(batch)["loss"]
    assert torch.equal(la, lb)


def test_temperature_zero_is_deterministic():
    cfg = tiny_config(head="flow")
    policy = MinervaPolicy(cfg, seed=0).eval()
    batch = tiny_batch(cfg)
    args = (batch["observation.images"], batch["observation.state"], batch["task_index"])
    # make the head non-trivial (AdaLN-Zero starts as a constant map)
    with torch.no_grad():
        for p in policy.head.parameters():
            p.add_(torch.randn_like(p) * 0.1)
    x = policy.predict_chunk(*args, temperature=0.0)
    y = policy.predict_chunk(*args, temperature=0.0, generator=torch.Generator().manual_seed(123))
    assert torch.equal(x, y)
    hot = [policy.predict_chunk(*args, temperature=1.0) for _ in range(2)]
    assert not torch.equal(hot[0], hot[1])


@pytest.mark.parametrize("head", ["flow", "l1"])
def test_distillation_is_zero_when_teacher_is_student(head):
    cfg = tiny_config(head=head)
    policy = MinervaPolicy(cfg, seed=0)
    policy.set_normalization(STATS)
    with torch.no_grad():
        for p in policy.head.parameters():
            p.add_(torch.randn_like(p) * 0.1)
    batch = tiny_batch(cfg)
    for mode in (policy.train, policy.eval):
        mode()
        out = policy.compute_loss(batch, teacher=policy)
        assert out["distill_loss"] == 0.0
    other = MinervaPolicy(cfg, seed=1)
    other.set_normalization(STATS)
    with torch.no_grad():
        for p in other.head.parameters():
            p.add_(torch.randn_like(p) * 0.1)
    out = policy.compute_loss(batch, teacher=other.eval(), distill_weight=2.0)
    assert out["distill_loss"] > 0
    assert out["loss"].item() == pytest.approx(
        out["action_loss"] + 2.0 * out["distill_loss"] + cfg.progress_weight * out["progress_loss"], rel=1e-5
    )


def test_distillation_rejects_incompatible_teachers():
    student = MinervaPolicy(tiny_config(head="flow"), seed=0)
    batch = tiny_batch(student.config)
    with pytest.raises(MinervaError, match="flow teacher"):
        student.compute_loss(batch, teacher=MinervaPolicy(tiny_config(head="l1")))
    with pytest.raises(MinervaError, match="chunk_size"):
        student.compute_loss(batch, teacher=MinervaPolicy(tiny_config(chunk_size=4)))
    unnormalised = MinervaPolicy(tiny_config(head="flow"))
    student.set_normalization(STATS)
    with pytest.raises(MinervaError, match="normalisation differ"):
        student.compute_loss(batch, teacher=unnormalised)
    # a teacher at another resolution sees its own resize/centre crop of the same frames
    big = MinervaPolicy(tiny_config(head="flow", image_size=40, crop_size=36))
    big.set_normalization(STATS)
    assert math.isfinite(student.compute_loss(batch, teacher=big.eval())["distill_loss"])


@pytest.mark.parametrize("head", ["flow", "l1"])
def test_padded_steps_and_loss_weight(head):
    cfg = tiny_config(head=head, progress_head=False)
    policy = MinervaPolicy(cfg, seed=0).eval()
    batch = tiny_batch(cfg)
    changed = dict(batch)
    changed["action"] = batch["action"].clone()
    changed["action"][0, -3:] += 100.0  # only padded steps of sample 0
    torch.manual_seed(0)
    a = policy.compute_loss(batch)["loss"]
    torch.manual_seed(0)
    b = policy.compute_loss(changed)["loss"]
    assert torch.allclose(a, b, rtol=0, atol=1e-6)
    changed["action"][0, 0] += 100.0  # a real step: the loss moves
    torch.manual_seed(0)
    assert policy.compute_loss(changed)["loss"] > a + 1
    weighted = dict(batch, loss_weight=torch.tensor([3.0, 0.0, 0.0, 0.0]))
    only_first = {k: v[:1] for k, v in batch.items()}
    torch.manual_seed(0)
    w = policy.compute_loss(weighted)["loss"]
    if head == "l1":  # deterministic: weighting = 3/4 of sample 0's loss
        assert w.item() == pytest.approx(0.75 * policy.compute_loss(only_first)["loss"].item(), rel=1e-5)


def test_normalisation_and_raw_outputs():
    cfg = tiny_config(head="l1")
    policy = MinervaPolicy(cfg, seed=0).eval()
    stats = {
        "observation.state": {"mean": [1.0] * 8, "std": [2.0] * 8},
        "action": {"min": [0.0] * 7, "max": [4.0] * 7},
    }
    policy.set_normalization(stats)
    assert policy.get_normalization() == stats
    a = torch.tensor([[0.0, 1.0, 2.0, 3.0, 4.0, 0.5, 3.5]])
    assert torch.allclose(policy.unnormalize_action(policy.normalize_action(a)), a)
    assert torch.equal(policy.normalize_action(a)[0, [0, 2, 4]], torch.tensor([-1.0, 0.0, 1.0]))
    batch = tiny_batch(cfg)
    # zero-initialised output layer: normalised 0 -> the middle of the action range, in raw units
    chunk = policy.predict_chunk(batch["observation.images"], batch["observation.state"], batch["task_index"])
    assert torch.allclose(chunk, torch.full_like(chunk, 2.0))
    with pytest.raises(MinervaError, match="expected 7"):
        policy.set_normalization({"action": {"min": [0.0] * 6, "max": [1.0] * 6}})
    with pytest.raises(MinervaError, match="no 'std'"):
        policy.set_normalization({"observation.state": {"mean": [0.0] * 8}})


def test_predict_resizes_other_resolutions_and_crops_by_mode():
    cfg = tiny_config(head="l1")
    policy = MinervaPolicy(cfg, seed=0).eval()
    with torch.no_grad():
        for p in policy.head.parameters():
            p.add_(torch.randn_like(p) * 0.1)
    batch = tiny_batch(cfg, size=72)
    chunk = policy.predict_chunk(batch["observation.images"], batch["observation.state"], batch["task_index"])
    assert chunk.shape == (4, cfg.chunk_size, cfg.action_dim)
    small = torch.nn.functional.interpolate(
        batch["observation.images"].flatten(0, 2).float(), size=(36, 36), mode="bilinear", antialias=True
    )
    resized = small.clamp(0, 255).reshape(4, 2, 2, 3, 36, 36)
    same = policy.predict_chunk(resized, batch["observation.state"], batch["task_index"])
    assert torch.allclose(chunk, same, atol=1e-5)
    img = torch.arange(36 * 36, dtype=torch.float32).reshape(1, 1, 1, 1, 36, 36).expand(1, 1, 1, 3, 36, 36)
    centre = preprocess_images(img, 36, 32, random_crop=False, generator=None)
    assert torch.equal(centre, img[..., 2:34, 2:34] * (1.0 / 255.0))
    crops = preprocess_images(img.expand(64, 2, 1, 3, 36, 36), 36, 32, True, torch.Generator().manual_seed(0))
    tops = (crops[:, :, 0, 0, 0, 0] * 255).round().long()  # top-left pixel encodes the offset
    assert torch.equal(tops[:, 0], tops[:, 1])  # one offset per sample and view, shared across time
    assert len(set(tops[:, 0].tolist())) > 5


def test_bad_inputs_raise_one_line_errors():
    cfg = tiny_config()
    policy = MinervaPolicy(cfg, seed=0)
    batch = tiny_batch(cfg)
    with pytest.raises(MinervaError, match="no 'action'"):
        policy.compute_loss({k: v for k, v in batch.items() if k != "action"})
    with pytest.raises(MinervaError, match="images have shape"):
        policy.compute_loss(dict(batch, **{"observation.images": batch["observation.images"][:, :, :1]}))
    with pytest.raises(MinervaError, match="task index"):
        policy.compute_loss(dict(batch, task_index=torch.tensor([0, 1, 2, 3])))
    with pytest.raises(MinervaError, match="MinervaConfig"):
        MinervaPolicy({"head": "l1"})


@pytest.mark.parametrize("head", ["flow", "l1"])
def test_bf16_autocast_and_eval_mode_gradients(head):
    cfg = tiny_config(head=head)
    policy = MinervaPolicy(cfg, seed=0)
    policy.set_normalization(STATS)
    batch = tiny_batch(cfg)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = policy.compute_loss(batch, teacher=policy)
    assert out["loss"].dtype == torch.float32 and torch.isfinite(out["loss"])
    out["loss"].backward()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        chunk = policy.eval().predict_chunk(
            batch["observation.images"], batch["observation.state"], batch["task_index"]
        )
    assert chunk.dtype == torch.float32 and torch.isfinite(chunk).all()
    # eval mode with gradients on (frozen BatchNorm statistics) still trains the convs
    policy.zero_grad()
    policy.compute_loss(batch)["loss"].backward()
    assert policy.encoder.stages[0][0].dw.weight.grad is not None


def test_folded_inference_matches_unfolded_eval():
    cfg = tiny_config(head="l1")
    policy = MinervaPolicy(cfg, seed=0)
    policy.compute_loss(tiny_batch(cfg))  # non-trivial BatchNorm running statistics
    policy.eval()
    # Seeded: an unseeded draw made the weights, and the last check's margin, depend on the tests
    # run before (the doubled stem moved the output by as little as 1.1e-3 over 200 global seeds,
    # against the 1e-3 this test once demanded).
    gen = torch.Generator().manual_seed(7)
    with torch.no_grad():
        for p in policy.parameters():
            p.add_(torch.randn(p.shape, generator=gen) * 0.1)
    batch = tiny_batch(cfg, seed=1)
    images, task = batch["observation.images"], batch["task_index"]
    with torch.inference_mode():
        folded = policy.encode_frames(images, task)
    with torch.no_grad():
        unfolded = policy.encode_frames(images, task)  # the plain path
        assert torch.allclose(folded, unfolded, atol=1e-5)
        policy.encoder.stem[0].weight.mul_(2.0)
        doubled = policy.encode_frames(images, task)
    with torch.inference_mode():  # the fold is recomputed after the weights change: it follows the plain path
        refolded = policy.encode_frames(images, task)
    assert torch.allclose(refolded, doubled, atol=1e-5)
    assert (doubled - folded).abs().max() > 100 * 1e-5  # a stale fold would have failed the line above


def test_fold_batchnorm_false_runs_the_unfolded_ops_under_inference_mode():
    cfg = tiny_config(head="l1")
    policy = MinervaPolicy(cfg, seed=0)
    policy.compute_loss(tiny_batch(cfg))  # non-trivial BatchNorm running statistics
    policy.eval()
    batch = tiny_batch(cfg, seed=1)
    images, task = batch["observation.images"], batch["task_index"]
    with torch.no_grad():
        plain = policy.encode_frames(images, task)
    policy.fold_batchnorm = False
    with torch.inference_mode():
        unfolded = policy.encode_frames(images, task)
    assert policy.encoder.stem._folded._key is None  # nothing was folded
    assert torch.equal(unfolded, plain)  # the very ops of the plain eval path
    policy.fold_batchnorm = True
    with torch.inference_mode():
        folded = policy.encode_frames(images, task)
    assert policy.encoder.stem._folded._key is not None
    assert torch.allclose(folded, plain, atol=1e-5)


def _encoder_calls(policy: MinervaPolicy, batch: dict) -> tuple[list[tuple[int, bool]], dict, float]:
    """One training loss + backward: (images, output requires grad) per encoder pass, the BatchNorm
    running statistics after it, and the loss."""
    calls: list[tuple[int, bool]] = []
    hook = policy.encoder.register_forward_hook(
        lambda module, args, out: calls.append((args[0].shape[0], out.requires_grad))
    )
    try:
        loss = policy.compute_loss(batch)["loss"]
        loss.backward()
    finally:
        hook.remove()
    stats = {
        k: v.clone() for k, v in policy.state_dict().items() if k.endswith(("running_mean", "running_var"))
    }
    return calls, stats, float(loss)


@pytest.mark.parametrize("history_grad", [False, True])
def test_older_frames_get_no_gradient_or_statistics_unless_history_grad(history_grad):
    cfg = tiny_config(head="l1")
    batch = tiny_batch(cfg, b=4)
    older_changed = dict(batch)
    older_changed["observation.images"] = batch["observation.images"].clone()
    older_changed["observation.images"][:, :-1] = 255 - older_changed["observation.images"][:, :-1]

    runs = []
    for b in (batch, older_changed):
        policy = MinervaPolicy(cfg, seed=0)
        policy.set_normalization(STATS)
        policy.train().history_grad = history_grad
        torch.manual_seed(0)
        runs.append(_encoder_calls(policy, b))
    (calls, stats, loss), (_, stats_changed, loss_changed) = runs
    assert loss != loss_changed  # the older frames condition the head either way
    same_stats = all(torch.equal(stats[k], stats_changed[k]) for k in stats)
    if history_grad:
        assert calls == [(4 * cfg.n_obs_steps, True)]
        assert not same_stats  # the older frames entered the running statistics
    else:
        # the older frames in a pass of their own without autograd, then the newest with it; only the
        # newest frames move BatchNorm's running statistics
        assert calls == [(4 * (cfg.n_obs_steps - 1), False), (4, True)]
        assert same_stats
