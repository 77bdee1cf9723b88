"""capfloor.train: a real MINERVA policy trained on a real (tiny) LeRobot dataset, on CPU."""

from __future__ import annotations

import dataclasses
import json
import math
import sys

import pytest
from _tiny import TinyTaskSet, write_tiny_dataset

from capfloor.common.errors import CapfloorError
from capfloor.train import TrainConfig, build_model_config, default_suite_weights, lr_at, train
from capfloor.train.ema import EMA_MAX_DECAY, WeightAverage, ema_decay

TASKS = "_tiny:TinyTaskSet"


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory):
    return write_tiny_dataset(tmp_path_factory.mktemp("ds") / "tiny", lengths=(30, 24, 36))


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("CAPFLOOR_CACHE", str(tmp_path_factory.getbasetemp() / "frame-cache"))


def _config(root, head="l1", **overrides) -> TrainConfig:
    model = build_model_config("minerva-0.09m", TinyTaskSet(), head=head).replace(image_size=36, crop_size=32)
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


def _losses(out_dir) -> list[float]:
    records = [json.loads(line) for line in (out_dir / "log.jsonl").read_text().splitlines()]
    return [r["loss"] for r in records if "event" not in r]


def test_short_training_lowers_the_loss(tiny_root, tmp_path):
    import torch

    from capfloor.data import WindowSampler, load_demos
    from minerva_models import MinervaPolicy, load_checkpoint

    cfg = _config(tiny_root, steps=30, batch_size=16, lr=3e-3, log_every=10, checkpoint_every=30)
    checkpoint = train(cfg, tmp_path / "run", progress=False)
    assert len(_losses(tmp_path / "run")) == 3

    trained, info = load_checkpoint(checkpoint)
    torch.manual_seed(cfg.seed)  # train() initialises the same way
    initial = MinervaPolicy(cfg.model.replace(progress_weight=cfg.progress_weight)).eval()
    initial.set_normalization(trained.get_normalization())
    demos = load_demos(tiny_root, TinyTaskSet(), image_size=36, progress=False)
    held_out = WindowSampler(demos, 2, cfg.model.chunk_size, 64, seed=99).batch(0)
    batch = {k: torch.from_numpy(v) for k, v in held_out.items()}
    with torch.no_grad():
        before = float(initial.compute_loss(batch)["action_loss"])
        after = float(trained.compute_loss(batch)["action_loss"])
    assert after < 0.8 * before

    assert info.task_map == {0: "pick up the red block", 1: "open the drawer"}
    assert info.extra["data_resolution"] == 32 and info.extra["step"] == 30
    summary = json.loads((tmp_path / "run" / "done.json").read_text())
    assert summary["samples_per_s"] > 0 and 0 <= summary["data_wait_share"] < 1
    assert train(cfg, tmp_path / "run", progress=False) == checkpoint  # a finished run returns at once


def _nan_loss_at_call(monkeypatch, call: int):
    """Make ``MinervaPolicy.compute_loss`` return a NaN loss at its ``call``-th call; returns the undo."""
    from minerva_models import MinervaPolicy

    real = MinervaPolicy.compute_loss
    calls = {"n": 0}

    def nan_at(self, batch, **kwargs):
        out = real(self, batch, **kwargs)
        calls["n"] += 1
        if calls["n"] == call:
            out["loss"] = out["loss"] * math.nan
        return out

    monkeypatch.setattr(MinervaPolicy, "compute_loss", nan_at)
    return lambda: monkeypatch.setattr(MinervaPolicy, "compute_loss", real)


def test_resume_after_a_failure_continues_bit_identically(tiny_root, tmp_path, monkeypatch):
    """An uninterrupted run and one stopped by a NaN at step 7 then resumed log the same losses."""

    cfg = _config(tiny_root, head="flow")  # flow: the resume must restore the noise RNG too
    train(cfg, tmp_path / "straight", progress=False)

    restore = _nan_loss_at_call(monkeypatch, 7)
    with pytest.raises(
        CapfloorError, match=r"loss became nan at step 7 \(the last good checkpoint \(step 4\)"
    ):
        train(cfg, tmp_path / "resumed", progress=False)
    assert json.loads((tmp_path / "resumed" / "state" / "state.json").read_text())["step"] == 4
    restore()
    train(cfg, tmp_path / "resumed", progress=False)
    straight, resumed = _losses(tmp_path / "straight"), _losses(tmp_path / "resumed")
    assert len(straight) == 8 and resumed == straight


def test_history_grad_reaches_the_policy_and_older_runs_resume_with_it(tiny_root, tmp_path):
    from capfloor.train.checkpoint import check_resume_config

    train(_config(tiny_root, steps=3, history_grad=False), tmp_path / "newest", progress=False)
    train(_config(tiny_root, steps=3), tmp_path / "every", progress=False)
    newest, every = _losses(tmp_path / "newest"), _losses(tmp_path / "every")
    assert newest[0] != every[0]  # the same seed and batches; BatchNorm sees the frames apart or together
    with pytest.raises(CapfloorError, match="history_grad differ"):
        check_resume_config(tmp_path / "every", _config(tiny_root, steps=3, history_grad=False))

    # a run directory written before the option existed trained with gradients through every frame
    legacy = tmp_path / "legacy"
    legacy.mkdir()
    saved = _config(tiny_root).to_dict()
    del saved["history_grad"]
    (legacy / "train_config.json").write_text(json.dumps(saved))
    check_resume_config(legacy, _config(tiny_root))
    with pytest.raises(CapfloorError, match="history_grad differ"):
        check_resume_config(legacy, _config(tiny_root, history_grad=False))


def test_distillation_adds_the_teacher_term(tiny_root, tmp_path):
    teacher = train(_config(tiny_root, head="flow", steps=4), tmp_path / "teacher", progress=False)
    student = build_model_config("0.5", TinyTaskSet(), base=_config(tiny_root, head="flow").model)
    train(
        _config(tiny_root, model=student, teacher=str(teacher), steps=4), tmp_path / "student", progress=False
    )
    records = [json.loads(x) for x in (tmp_path / "student" / "log.jsonl").read_text().splitlines()]
    assert all(r["distill_loss"] > 0 for r in records if "event" not in r)
    assert records[0]["params"] < json.loads((tmp_path / "teacher" / "done.json").read_text())["params"]


def test_lr_schedule_warms_up_then_decays_to_zero():
    assert lr_at(0, 1e-3, 100, 10) == pytest.approx(1e-4)
    assert lr_at(9, 1e-3, 100, 10) == pytest.approx(1e-3)
    assert lr_at(55, 1e-3, 100, 10) == pytest.approx(5e-4)
    assert lr_at(100, 1e-3, 100, 10) == pytest.approx(0.0, abs=1e-12)


def test_long_horizon_suites_weigh_3x_below_1m_parameters():
    suites = ["tabletop_spatial", "tabletop_long", "libero_10"]
    assert default_suite_weights(suites, 540_000) == {"tabletop_long": 3.0, "libero_10": 3.0}
    assert default_suite_weights(suites, 4_890_000) == {}


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"steps": 0}, "steps=0"),
        ({"lr": -1.0}, "lr=-1.0"),
        ({"suite_weights": {"long": 0}}, "suite_weights"),
        ({"device": "tpu"}, "device='tpu'"),
        ({"compile": "yes"}, "compile='yes'"),
        ({"history_grad": 0}, "history_grad=0"),
        ({"teacher": "no/such/ckpt"}, "teacher checkpoint 'no/such/ckpt' not found"),
    ],
)
def test_bad_config_values_are_one_line_errors(tiny_root, overrides, match):
    with pytest.raises(CapfloorError, match=match) as err:
        _config(tiny_root, **overrides)
    assert "\n" not in str(err.value)


def test_bad_inputs_are_one_line_errors(tiny_root, tmp_path):
    with pytest.raises(CapfloorError, match="not found"):
        train(_config(tmp_path / "missing"), tmp_path / "a", progress=False)
    assert not (tmp_path / "a").exists()  # a refused run leaves no empty run directory behind
    wrong = _config(tiny_root).model.replace(n_tasks=5)
    with pytest.raises(CapfloorError, match="n_tasks=5 vs 2 task ids"):
        train(_config(tiny_root, model=wrong), tmp_path / "b", progress=False)
    too_big = _config(tiny_root).model.replace(image_size=72, crop_size=64)
    with pytest.raises(CapfloorError, match="model crops 64 px but dataset images are 32 px"):
        train(_config(tiny_root, model=too_big), tmp_path / "r", progress=False)
    train(_config(tiny_root, steps=2), tmp_path / "c", progress=False)
    with pytest.raises(CapfloorError, match="different config"):
        train(_config(tiny_root, steps=2, seed=1), tmp_path / "c", progress=False)


def _cli(monkeypatch, capsys, *args) -> tuple[int, str]:
    from capfloor import cli

    monkeypatch.setattr(sys, "argv", ["capfloor", *args])
    with pytest.raises(SystemExit) as exit_info:
        cli.main()
    return exit_info.value.code, capsys.readouterr().err


def test_cli_errors_are_one_line(tiny_root, tmp_path, monkeypatch, capsys):
    code, err = _cli(
        monkeypatch, capsys, "train", "--tasks", TASKS, "--model", "minerva-7b", "--out", str(tmp_path)
    )
    assert code == 2 and err.startswith("error: ") and err.count("\n") == 1 and "minerva-7b" in err
    code, err = _cli(
        monkeypatch,
        capsys,
        "train",
        "--tasks",
        TASKS,
        "--dataset",
        str(tmp_path / "nope"),
        "--out",
        str(tmp_path),
    )
    assert code == 2 and "not found" in err and err.count("\n") == 1
    code, err = _cli(
        monkeypatch, capsys, "distill", str(tmp_path / "nope"), "0.5", "--tasks", TASKS, "--out", "x"
    )
    assert code == 2 and "teacher checkpoint" in err and err.count("\n") == 1


@pytest.mark.slow
def test_tabletop_demos_are_recorded_on_first_use_where_the_search_records_them(tmp_path, monkeypatch):
    # `capfloor train --tasks tabletop` without --dataset: data/tabletop, with the quick study's demos
    # section (as `capfloor search` records it), then reused.
    from capfloor.configs.study import resolve_study
    from capfloor.tasksets import get_taskset

    monkeypatch.chdir(tmp_path)
    tasks = "_tasksets:tiny_tabletop"

    model = build_model_config("minerva-0.09m", get_taskset(tasks), head="l1")
    cfg = TrainConfig(tasks=tasks, dataset=None, model=model, steps=1, batch_size=2, device="cpu")
    train(cfg, tmp_path / "run", progress=False)
    summary = json.loads((tmp_path / "data" / "tabletop" / "meta" / "capfloor_demos.json").read_text())
    per_task = resolve_study(None, tasks).demos["episodes_per_task"]
    assert summary["per_task"] == {"left_cube_to_plate": per_task} and summary["taskset_version"] == 2
    stamp = (tmp_path / "data" / "tabletop" / "meta" / "capfloor_demos.json").stat().st_mtime_ns
    train(dataclasses.replace(cfg, steps=2), tmp_path / "run2", progress=False)
    assert (tmp_path / "data" / "tabletop" / "meta" / "capfloor_demos.json").stat().st_mtime_ns == stamp


def test_a_model_file_overrides_its_base_preset_and_one_without_base_is_refused(tmp_path):
    from minerva_models import MinervaError, count_parameters, get_preset

    path = tmp_path / "chunk8.yaml"
    path.write_text("base: minerva-0.5m\nchunk_size: 8\n")
    got = build_model_config(str(path), TinyTaskSet())
    preset = build_model_config("minerva-0.5m", TinyTaskSet())
    assert got == preset.replace(chunk_size=8)  # blocks, feature and embedding sizes stay the preset's
    assert got.cnn_blocks == get_preset("minerva-0.5m").cnn_blocks
    assert count_parameters(got)["total"] < count_parameters(preset)["total"]  # a shorter token mixer
    path.write_text("chunk_size: 8\n")
    with pytest.raises(MinervaError, match="names no base: preset") as err:
        build_model_config(str(path), TinyTaskSet())
    assert "\n" not in str(err.value) and "chunk8.yaml" in str(err.value)


def test_a_preset_takes_its_image_sizes_from_the_demos_it_trains_on(tmp_path):
    """Demos recorded at other camera pixels than the task set's (64 px LIBERO demos, where LIBERO
    renders 128): the preset resizes and crops for the demos, and trains on them."""
    from capfloor.configs.train import camera_pixels, default_image_sizes

    root = write_tiny_dataset(tmp_path / "tiny48", lengths=(12, 12, 12), resolution=48)
    assert TinyTaskSet().resolution == 32 and camera_pixels(str(root)) == 48
    assert camera_pixels(str(root), {"resolution": 64, "episodes_per_task": 2}) == 64  # a study's recording
    assert camera_pixels(str(tmp_path / "not-recorded-yet")) is None and camera_pixels(None) is None
    model = build_model_config("minerva-0.09m", TinyTaskSet(), head="l1", resolution=camera_pixels(str(root)))
    assert (model.image_size, model.crop_size) == default_image_sizes(48) == (54, 48)
    plain = build_model_config("minerva-0.09m", TinyTaskSet(), head="l1")
    assert (plain.image_size, plain.crop_size) == default_image_sizes(32)
    cfg = TrainConfig(tasks=TASKS, dataset=str(root), model=model, steps=2, batch_size=4, log_every=1)
    checkpoint = train(cfg, tmp_path / "run", progress=False)
    assert (checkpoint / "config.json").is_file()


# TrainConfig.ema: the weight average that checkpoints hold, its decay and its exact resume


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
    plain = train(_config(tiny_root, head="flow"), tmp_path / "plain", progress=False)
    ema = train(_config(tiny_root, head="flow", ema=True), tmp_path / "ema", progress=False)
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

    cfg = _config(tiny_root, head="flow", ema=True)
    straight = train(cfg, tmp_path / "straight", progress=False)
    restore = _nan_loss_at_call(monkeypatch, 7)
    with pytest.raises(CapfloorError, match="loss became nan at step 7"):
        train(cfg, tmp_path / "resumed", progress=False)
    restore()
    resumed = train(cfg, tmp_path / "resumed", progress=False)
    a, b = _tensors(straight / "model.safetensors"), _tensors(resumed / "model.safetensors")
    assert a.keys() == b.keys() and all(a[k].equal(b[k]) for k in a)


def test_a_run_without_the_average_does_not_resume_with_it(tiny_root, tmp_path):
    from capfloor.train.checkpoint import check_resume_config

    train(_config(tiny_root, head="flow", steps=4), tmp_path / "run", progress=False)
    with pytest.raises(CapfloorError, match="ema differ"):
        check_resume_config(tmp_path / "run", _config(tiny_root, head="flow", steps=4, ema=True))
    saved = json.loads((tmp_path / "run" / "train_config.json").read_text())
    del saved["ema"]  # a run from before the option
    (tmp_path / "run" / "train_config.json").write_text(json.dumps(saved))
    check_resume_config(tmp_path / "run", _config(tiny_root, head="flow", steps=4))
