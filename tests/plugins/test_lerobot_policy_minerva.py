"""lerobot_policy_minerva: the config, the policy's batch translation and lerobot's save/load, on CPU.

The end-to-end run (``lerobot-train --policy.type=minerva`` on capfloor demos, then ``make_policy``)
is in ``tests/capfloor/test_export_lerobot.py``.
"""

from __future__ import annotations

import dataclasses

import pytest
import torch
from _minerva_tiny import TINY as TINY_MODEL

lerobot_policy_minerva = pytest.importorskip(
    "lerobot_policy_minerva", reason="install the plugin: pip install -e plugins/lerobot_policy_minerva"
)

from lerobot.configs.types import FeatureType, PolicyFeature  # noqa: E402
from lerobot_policy_minerva import MinervaConfig, MinervaPolicy  # noqa: E402
from lerobot_policy_minerva.configuration_minerva import DATA_FIELDS, PRESET_FIELDS  # noqa: E402

import minerva_models as mm  # noqa: E402

VIEWS = ("image", "wrist_image")
TASKS = ["pick up the red block", "open the drawer", "close the drawer"]
# the plugin's config takes the model's sizes; the tasks come from task_instructions
TINY = {k: v for k, v in TINY_MODEL.items() if k not in DATA_FIELDS}


def _config(**overrides) -> MinervaConfig:
    inputs = {f"observation.images.{v}": PolicyFeature(FeatureType.VISUAL, (3, 36, 36)) for v in VIEWS}
    inputs["observation.state"] = PolicyFeature(FeatureType.STATE, (8,))
    base = dict(
        TINY,
        device="cpu",
        head="l1",
        input_features=inputs,
        output_features={"action": PolicyFeature(FeatureType.ACTION, (7,))},
        task_instructions=list(TASKS),
    )
    return MinervaConfig(**{**base, **overrides})


def _policy(**overrides) -> MinervaPolicy:
    """A policy with random weights everywhere (AdaLN-Zero starts with a head that outputs zeros)."""
    policy = MinervaPolicy(_config(**overrides))
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for p in policy.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.3)
    return policy


def _lerobot_batch(b: int = 4, t: int = 2, seed: int = 0) -> dict:
    """A batch as lerobot's preprocessor hands it to the policy: [0, 1] frames, normalised numbers."""
    g = torch.Generator().manual_seed(seed)
    batch = {
        f"observation.images.{v}": torch.randint(0, 256, (b, t, 3, 36, 36), generator=g).float() / 255.0
        for v in VIEWS
    }
    batch["observation.state"] = torch.randn(b, t, 8, generator=g)
    batch["action"] = torch.rand(b, 8, 7, generator=g) * 2 - 1
    batch["action_is_pad"] = torch.zeros(b, 8, dtype=torch.bool)
    batch["action_is_pad"][0, -3:] = True
    batch["task_index"] = torch.tensor([0, 1, 2, 1][:b])
    batch["task"] = [TASKS[i] for i in batch["task_index"].tolist()]
    return batch


def test_config_mirrors_the_minerva_models_config_with_the_papers_defaults():
    model_fields = {f.name for f in dataclasses.fields(mm.MinervaConfig)} - set(DATA_FIELDS)
    plugin_fields = {f.name: f for f in dataclasses.fields(MinervaConfig)}
    assert model_fields <= set(plugin_fields), model_fields - set(plugin_fields)
    paper = mm.PRESETS["minerva-0.5m"]
    differs = {n for n in model_fields if plugin_fields[n].default != getattr(paper, n)}
    assert differs == {"progress_head"}  # lerobot's batches carry no progress target
    assert set(PRESET_FIELDS) <= model_fields


def test_preset_sets_the_network_shape_and_a_given_field_wins():
    small = mm.PRESETS["minerva-0.09m"]
    cfg = MinervaConfig(device="cpu", preset="minerva-0.09m", head_width=40, head="l1")
    assert cfg.cnn_widths == small.cnn_widths and cfg.n_keypoints == small.n_keypoints
    assert cfg.noise_temperature == small.noise_temperature
    assert cfg.head_width == 40 and cfg.head == "l1"
    assert MinervaConfig(device="cpu").cnn_widths == mm.PRESETS["minerva-0.5m"].cnn_widths


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [
        ({"head": "mlp"}, "head"),
        ({"preset": "minerva-7b"}, "preset"),
        ({"execution": "replay"}, "execution"),
        ({"n_action_steps": 99}, "n_action_steps"),
        ({"crop_size": 200}, "crop_size"),
    ],
)
def test_bad_values_fail_naming_the_field(overrides, needle):
    with pytest.raises(ValueError, match=needle) as err:
        _config(**overrides)
    assert "\n" not in str(err.value)


def test_policy_needs_cameras_and_tasks():
    with pytest.raises(ValueError, match="camera"):
        MinervaPolicy(_config(input_features={"observation.state": PolicyFeature(FeatureType.STATE, (8,))}))
    with pytest.raises(ValueError, match="task_instructions"):
        MinervaPolicy(_config(task_instructions=[]))


def test_forward_is_the_minerva_loss_of_the_same_batch_and_leaves_the_batch_alone():
    policy = _policy()
    policy.eval()  # centre crop: the loss is deterministic for the L1 head
    batch = _lerobot_batch()
    before = {k: v.clone() for k, v in batch.items() if torch.is_tensor(v)}
    loss, info = policy(batch)
    for key, value in before.items():
        assert torch.equal(batch[key], value), key
    frames = torch.stack([batch[f"observation.images.{v}"] for v in VIEWS], dim=2)  # (B, T, V, 3, H, W)
    reference = policy.model.compute_loss(
        {
            "observation.images": torch.round(frames * 255).to(torch.uint8),
            "observation.state": batch["observation.state"],
            "action": batch["action"],
            "action_is_pad": batch["action_is_pad"],
            "task_index": batch["task_index"],
        }
    )
    torch.testing.assert_close(loss, reference["loss"], rtol=1e-5, atol=1e-6)
    assert info["action_loss"] == pytest.approx(float(loss.detach()), rel=1e-5)
    loss.backward()
    grads = [p.grad for p in policy.get_optim_params()]
    assert all(g is not None for g in grads) and any(float(g.abs().sum()) > 0 for g in grads)


def test_history_grad_reaches_the_model():
    assert _policy().model.history_grad is True
    assert _policy(history_grad=False).model.history_grad is False


def test_select_action_looks_tasks_up_by_name_and_starts_from_the_first_chunk():
    policy = _policy()
    policy.eval()
    step = {k: (v[:, -1] if torch.is_tensor(v) and v.ndim >= 3 else v) for k, v in _lerobot_batch().items()}
    del step["action"], step["action_is_pad"]
    by_name = {k: v for k, v in step.items() if k != "task_index"}
    by_name["task"] = ["  PICK up the red block", *step["task"][1:]]  # case and spaces do not matter
    policy.reset()
    first = policy.select_action(step)
    chunk = policy.predict_action_chunk(step)  # a one-step batch stands for a repeated history
    torch.testing.assert_close(first, chunk[:, 0])
    policy.reset()
    torch.testing.assert_close(policy.select_action(by_name), first)
    # the next step ensembles with the first chunk: no longer the fresh chunk's first action
    second = policy.select_action(by_name)
    assert second.shape == (4, 7) and not torch.allclose(second, policy.predict_action_chunk(by_name)[:, 0])
    policy.reset()
    with pytest.raises(ValueError, match="not one this policy was trained on"):
        policy.select_action({**by_name, "task": ["fly to the moon"] * 4})


def test_save_pretrained_round_trip(tmp_path):
    policy = _policy(head="flow", execution="chunking", n_action_steps=4, preset="minerva-0.09m")
    policy.save_pretrained(tmp_path)
    loaded = MinervaPolicy.from_pretrained(tmp_path, strict=True)
    assert loaded.config == policy.config  # the preset, applied again on load, changes nothing
    assert loaded.config.noise_temperature == mm.PRESETS["minerva-0.09m"].noise_temperature
    assert loaded.config.task_instructions == TASKS and loaded.config.execution == "chunking"
    assert loaded.config.cnn_widths == TINY["cnn_widths"] and loaded.config.n_action_steps == 4
    ours, theirs = policy.state_dict(), loaded.state_dict()
    assert ours.keys() == theirs.keys() and all(torch.equal(ours[k], theirs[k]) for k in ours)
