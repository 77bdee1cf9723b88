from __future__ import annotations

import json

import pytest
import torch
from _minerva_tiny import STATS, tiny_batch, tiny_config

from minerva_models import FORMAT_VERSION, MinervaError, MinervaPolicy, load_checkpoint, save_checkpoint


@pytest.mark.parametrize("head", ["flow", "l1"])
def test_exact_roundtrip(tmp_path, head):
    cfg = tiny_config(head=head, token_mixer="attention")
    policy = MinervaPolicy(cfg, seed=0)
    policy.set_normalization(STATS)
    policy.compute_loss(tiny_batch(cfg))  # moves BatchNorm running stats away from their init
    with torch.no_grad():
        for p in policy.parameters():
            p.add_(torch.randn_like(p) * 0.05)
    out = save_checkpoint(tmp_path / "ck", policy, task_map={0: "pick", 2: "open"}, extra={"step": 10})
    assert sorted(p.name for p in out.iterdir()) == [
        "config.json",
        "model.safetensors",
        "stats.json",
        "tasks.json",
    ]
    loaded, info = load_checkpoint(out)
    assert loaded.config == cfg and not loaded.training
    assert (info.format_version, info.task_map, info.extra) == (
        FORMAT_VERSION,
        {0: "pick", 2: "open"},
        {"step": 10},
    )
    a, b = policy.state_dict(), loaded.state_dict()
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], atol=0, rtol=0)
    batch = tiny_batch(cfg)
    args = (batch["observation.images"], batch["observation.state"], batch["task_index"])
    policy.eval()
    x = policy.predict_chunk(*args, generator=torch.Generator().manual_seed(1))
    y = loaded.predict_chunk(*args, generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(x, y, atol=0, rtol=0)
    assert json.loads((out / "stats.json").read_text()) == STATS


def test_missing_files_and_unknown_versions_fail_in_one_line(tmp_path):
    policy = MinervaPolicy(tiny_config(), seed=0)
    with pytest.raises(MinervaError, match="not a directory"):
        load_checkpoint(tmp_path / "nowhere")
    out = save_checkpoint(tmp_path / "ck", policy)
    meta = json.loads((out / "config.json").read_text())
    meta["format_version"] = 99
    (out / "config.json").write_text(json.dumps(meta))
    with pytest.raises(MinervaError, match="format_version=99") as err:
        load_checkpoint(out)
    assert "\n" not in str(err.value)
    out = save_checkpoint(tmp_path / "ck2", policy)
    (out / "tasks.json").unlink()
    with pytest.raises(MinervaError, match="has no tasks.json"):
        load_checkpoint(out)
    out = save_checkpoint(tmp_path / "ck3", policy)
    meta = json.loads((out / "config.json").read_text())
    meta["config"]["head_width"] = 24
    (out / "config.json").write_text(json.dumps(meta))
    with pytest.raises(MinervaError, match="do not match its config"):
        load_checkpoint(out)
    with pytest.raises(MinervaError, match="JSON-serialisable"):
        save_checkpoint(tmp_path / "ck4", policy, extra={"bad": object()})
