"""TrainConfig.ema: the weight average that checkpoints hold, its decay and its exact resume."""

from __future__ import annotations

import json
import math

import pytest
from _tiny import TinyTaskSet, write_tiny_dataset

from capfloor.common.errors import CapfloorError
from capfloor.train import TrainConfig, build_model_config, train
from capfloor.train.ema import EMA_MAX_DECAY, WeightAverage, ema_decay

TASKS = "_tiny:TinyTaskSet"


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory):
    return write_tiny_dataset(tmp_path_factory.mktemp("ds") / "tiny", lengths=(30, 24, 36))


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("CAPFLOOR_CACHE", str(tmp_path_factory.getbasetemp() / "frame-cache"))


def _config(root, **overrides) -> TrainConfig:
    model = build_model_config("minerva-0.09m", TinyTaskSet(), head="flow").replace(
        image_size=36, crop_size=32
    )
    base = dict(
        tasks=TASKS,
        dataset=str(root),
        model=model,
        steps=8,
        batch_size=8,
        lr=1e-3,
        log_every=1,
        checkpoint_every=4,
    )
    base.update(overrides)
    return TrainConfig(**base)


def _tensors(path):
    from safetensors.torch import load_file

    return load_file(str(path))


def test_the_decay_follows_the_diffusion_policy_schedule():
    assert ema_decay(0) == 0.0  # the average starts as the weights
    assert ema_decay(1499) == pytest.approx(1 - 1500**-0.75)
    assert 0.995 < ema_decay(1499) < 0.996
    assert ema_decay(10**9) == EMA_MAX_DECAY
    assert all(ema_decay(k) <= ema_decay(k + 1) for k in range(0, 5000, 7))


def test_the_average_is_the_weighted_sum_of_the_live_weights():
    import torch

    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Conv2d(2, 3, 1), torch.nn.BatchNorm2d(3))
    average = WeightAverage(net)
    history = []
    for step in range(5):
        with torch.no_grad():
            for p in net.parameters():
                p.add_(torch.randn_like(p))
        net.train()(torch.randn(4, 2, 3, 3))  # moves the BatchNorm statistics
        history.append({k: v.clone() for k, v in net.state_dict().items()})
        average.update(step)
    expected = history[0]["0.weight"]
    for step in range(1, 5):
        d = ema_decay(step)
        expected = d * expected + (1 - d) * history[step]["0.weight"]
    assert torch.allclose(average.average["0.weight"], expected, atol=1e-6)
    assert not torch.allclose(average.average["1.running_mean"], history[-1]["1.running_mean"])
    assert int(average.average["1.num_batches_tracked"]) == 5  # integer buffers are copied
    live = {k: v.clone() for k, v in net.state_dict().items()}
    with average.swapped_in(net):
        assert torch.equal(net[0].weight, average.average["0.weight"])
    assert all(torch.equal(v, net.state_dict()[k]) for k, v in live.items())


def test_an_ema_run_trains_the_same_weights_and_checkpoints_their_average(tiny_root, tmp_path):
    plain = train(_config(tiny_root), tmp_path / "plain", progress=False)
    ema = train(_config(tiny_root, ema=True), tmp_path / "ema", progress=False)
    losses = [
        [
            json.loads(x)["loss"]
            for x in (tmp_path / run / "log.jsonl").read_text().splitlines()
            if '"event"' not in x
        ]
        for run in ("plain", "ema")
    ]
    assert losses[0] == losses[1]  # the live weights step exactly as without the average
    live = _tensors(tmp_path / "ema" / "state" / "state.safetensors")
    plain_w, ema_w = _tensors(plain / "model.safetensors"), _tensors(ema / "model.safetensors")
    key = next(k for k in plain_w if k.endswith("weight") and plain_w[k].dim() == 4)
    assert live[f"model.{key}"].equal(plain_w[key])  # the state keeps the live weights
    assert not ema_w[key].equal(plain_w[key])  # the checkpoint holds their average
    assert ema_w[key].equal(live[f"ema.{key}"])
    from minerva_models import load_checkpoint

    assert load_checkpoint(ema)[1].extra["ema"] is True
    assert load_checkpoint(plain)[1].extra["ema"] is False


def test_an_interrupted_ema_run_resumes_to_the_same_average(tiny_root, tmp_path, monkeypatch):
    from minerva_models import MinervaPolicy

    cfg = _config(tiny_root, ema=True)
    straight = train(cfg, tmp_path / "straight", progress=False)
    real = MinervaPolicy.compute_loss
    calls = {"n": 0}

    def nan_at_step_7(self, batch, **kwargs):
        out = real(self, batch, **kwargs)
        calls["n"] += 1
        if calls["n"] == 7:
            out["loss"] = out["loss"] * math.nan
        return out

    monkeypatch.setattr(MinervaPolicy, "compute_loss", nan_at_step_7)
    with pytest.raises(CapfloorError, match="loss became nan at step 7"):
        train(cfg, tmp_path / "resumed", progress=False)
    monkeypatch.setattr(MinervaPolicy, "compute_loss", real)
    resumed = train(cfg, tmp_path / "resumed", progress=False)
    a, b = _tensors(straight / "model.safetensors"), _tensors(resumed / "model.safetensors")
    assert a.keys() == b.keys() and all(a[k].equal(b[k]) for k in a)


def test_a_run_without_the_average_does_not_resume_with_it(tiny_root, tmp_path):
    from capfloor.train.checkpoint import check_resume_config

    train(_config(tiny_root, steps=4), tmp_path / "run", progress=False)
    with pytest.raises(CapfloorError, match="ema differ"):
        check_resume_config(tmp_path / "run", _config(tiny_root, steps=4, ema=True))
    saved = json.loads((tmp_path / "run" / "train_config.json").read_text())
    del saved["ema"]  # a run from before the option
    (tmp_path / "run" / "train_config.json").write_text(json.dumps(saved))
    check_resume_config(tmp_path / "run", _config(tiny_root, steps=4))
