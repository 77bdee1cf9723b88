"""capfloor.common.threads: training processes let their OpenMP threads sleep, without changing a bit."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

from _tiny import write_tiny_dataset

from capfloor.cli._entry import _command
from capfloor.common.threads import TRAINING_COMMANDS, call_with_user_wait_policy

TESTS = Path(__file__).parent


def _python(code: str, env: dict[str, str]) -> str:
    run = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        env={**env, "PYTHONPATH": os.pathsep.join([str(TESTS), *sys.path])},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    return run.stdout.strip().splitlines()[-1]


def _env(**extra: str) -> dict[str, str]:
    env = {
        k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "CAPFLOOR_SET_OMP_WAIT_POLICY")
    }
    return {**env, **extra}


def test_the_training_commands_are_recognised_after_global_options():
    assert _command(["--debug", "search", "--target", "0.3"]) == "search"
    assert _command(["eval", "ckpt"]) == "eval"
    assert _command(["--help"]) is None
    assert {"train", "distill", "search", "sweep", "worker"} == set(TRAINING_COMMANDS)


def test_the_policy_is_set_only_before_torch_and_never_over_the_users():
    probe = """
        import os, sys
        {pre}
        from capfloor.common.threads import sleep_waiting_threads
        print(sleep_waiting_threads(), os.environ.get("OMP_WAIT_POLICY"))
    """
    assert _python(probe.format(pre=""), _env()) == "True PASSIVE"
    assert _python(probe.format(pre="import torch"), _env()) == "False None"
    assert _python(probe.format(pre=""), _env(OMP_WAIT_POLICY="ACTIVE")) == "False ACTIVE"


def test_a_child_gets_the_users_policy_back(monkeypatch):
    monkeypatch.setenv("OMP_WAIT_POLICY", "PASSIVE")
    monkeypatch.delenv("CAPFLOOR_SET_OMP_WAIT_POLICY", raising=False)
    assert call_with_user_wait_policy(os.getenv, "OMP_WAIT_POLICY") == "PASSIVE"  # the user's: in-process
    monkeypatch.setenv("CAPFLOOR_SET_OMP_WAIT_POLICY", "1")  # chosen by capfloor: a spawned child without it
    assert call_with_user_wait_policy(os.getenv, "OMP_WAIT_POLICY") is None
    assert os.environ["OMP_WAIT_POLICY"] == "PASSIVE" and os.environ["CAPFLOOR_SET_OMP_WAIT_POLICY"] == "1"


def test_sleeping_threads_train_bit_identically(tmp_path):
    root = write_tiny_dataset(tmp_path / "tiny", lengths=(30, 24, 36))
    train = f"""
        import json, torch
        from pathlib import Path
        from _tiny import TinyTaskSet
        from capfloor.train import TrainConfig, build_model_config, train
        torch.set_num_threads(2)
        model = build_model_config("minerva-0.09m", TinyTaskSet(), head="l1")
        model = model.replace(image_size=36, crop_size=32)
        cfg = TrainConfig(tasks="_tiny:TinyTaskSet", dataset={str(root)!r}, model=model, steps=6,
                          batch_size=8, lr=1e-3, log_every=1, checkpoint_every=6)
        out = Path({str(tmp_path)!r}) / __import__("os").environ.get("OMP_WAIT_POLICY", "default")
        train(cfg, out, progress=False)
        print(json.dumps([json.loads(x).get("loss") for x in (out / "log.jsonl").read_text().splitlines()]))
    """
    cache = str(tmp_path / "cache")
    default = _python(train, _env(CAPFLOOR_CACHE=cache))
    passive = _python(train, _env(CAPFLOOR_CACHE=cache, OMP_WAIT_POLICY="PASSIVE"))
    assert json.loads(default) == json.loads(passive) and len(json.loads(default)) >= 6
    from safetensors.torch import load_file

    a = load_file(str(tmp_path / "default" / "checkpoint" / "model.safetensors"))
    b = load_file(str(tmp_path / "PASSIVE" / "checkpoint" / "model.safetensors"))
    assert a.keys() == b.keys() and all(a[k].equal(b[k]) for k in a)
