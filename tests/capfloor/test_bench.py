from __future__ import annotations

import json
import subprocess
import sys

import pytest
from _minerva_tiny import tiny_config

from capfloor.common.errors import CapfloorError
from capfloor.deploy.bench import bench, resolve_policy
from minerva_models import MinervaPolicy, count_parameters, save_checkpoint

KEYS = (
    "params_total",
    "params_vision",
    "params_head",
    "ms_per_control_step",
    "ms_per_control_step_full",
    "ms_per_chunk",
    "peak_mem_mb",
)


def _tiny_checkpoint(tmp_path, head="flow"):
    cfg = tiny_config(n_tasks=2, head=head)
    policy = MinervaPolicy(cfg, seed=0)
    return save_checkpoint(tmp_path / "ck", policy), count_parameters(policy)


def test_bench_checkpoint_reports_counts_and_latencies(tmp_path):
    path, counts = _tiny_checkpoint(tmp_path)
    out = bench(str(path), threads=1, steps=3, warmup=1)
    for key in KEYS:
        assert key in out and out[key] >= 0, key
    assert (out["params_total"], out["params_vision"], out["params_head"]) == (
        counts["total"],
        counts["vision"],
        counts["head"],
    )
    assert out["ms_per_control_step"] > 0 and out["ms_per_chunk"] > 0
    assert out["ms_per_control_step_p10"] <= out["ms_per_control_step"] <= out["ms_per_control_step_p90"]
    assert out["head"] == "flow" and out["threads"] == 1 and out["crop_size"] == 32
    assert "load_avg_before" in out and json.loads(json.dumps(out)) == out


def test_resolve_policy_presets_and_errors(tmp_path):
    policy, source = resolve_policy("minerva-0.09m", head="l1", image_size=72, crop_size=64)
    assert policy.config.head == "l1" and policy.config.crop_size == 64 and source == "preset minerva-0.09m"
    path, _ = _tiny_checkpoint(tmp_path, head="l1")
    with pytest.raises(CapfloorError, match="has head='l1', not 'flow'"):
        resolve_policy(str(path), head="flow")
    with pytest.raises(CapfloorError, match="neither a preset nor a checkpoint"):
        resolve_policy("minerva-3m")


def test_cli_prints_one_json_object(tmp_path):
    path, counts = _tiny_checkpoint(tmp_path)
    cmd = [sys.executable, "-c", "from capfloor.cli import main; main()", "bench"]
    done = subprocess.run(
        [*cmd, str(path), "--threads", "1", "--steps", "2", "--json"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert all(k in out for k in KEYS) and out["params_total"] == counts["total"]


def test_cli_bad_policy_is_a_one_line_error(monkeypatch, capsys):
    from capfloor.cli import main

    monkeypatch.setattr(sys, "argv", ["capfloor", "bench", "nonsense-preset", "--no-tune"])
    with pytest.raises(SystemExit) as exit_info:
        main()
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: 'nonsense-preset' is neither a preset") and len(err.splitlines()) == 1
