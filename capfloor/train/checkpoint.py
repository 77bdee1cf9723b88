"""A training run's files in its ``out_dir`` (layout in :mod:`capfloor.train`): the resumable training
state, the model checkpoint, the JSONL log and the check that a resume has the run's config.

State and checkpoint are safetensors + JSON (no pickle), each written to a temporary directory and
swapped in, so an interrupted save leaves the previous one in place.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any

from capfloor.common.errors import CapfloorError

if TYPE_CHECKING:
    from capfloor.configs.train import TrainConfig

__all__ = [
    "RESUME_FREE_FIELDS",
    "STATE_FORMAT",
    "JsonlLog",
    "check_resume_config",
    "load_state",
    "save_model",
    "save_state",
]

STATE_FORMAT = 1
# Fields that may change between a run and its resume without changing what is computed.
RESUME_FREE_FIELDS = ("checkpoint_every", "log_every", "device", "compile")


class JsonlLog:
    """Append-only JSONL training log that a resume truncates back to the resumed step."""

    def __init__(self, path: Path, resume_step: int):
        self.path = path
        lines = []
        if path.is_file() and resume_step > 0:
            for line in path.read_text().splitlines():
                record = json.loads(line)
                if record.get("event", "step") == "step" and record["step"] <= resume_step:
                    lines.append(line)
        path.write_text("".join(line + "\n" for line in lines))

    def write(self, record: dict[str, Any]) -> None:
        with self.path.open("a") as f:
            f.write(json.dumps(record) + "\n")


def save_state(
    out_dir: Path, policy, optimizer, step: int, elapsed: float, samples_done: int, average=None
) -> None:
    """Training state as safetensors + JSON (no pickle), swapped in atomically; ``average``: the
    :class:`capfloor.train.ema.WeightAverage` of a run with ``ema``, saved beside the live weights."""
    import torch
    from safetensors.torch import save_file

    tmp = out_dir / "state.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    tensors = {f"model.{k}": v.detach().cpu().contiguous() for k, v in policy.state_dict().items()}
    if average is not None:
        tensors.update({f"ema.{k}": v.detach().cpu().contiguous() for k, v in average.average.items()})
    optim = optimizer.state_dict()
    for index, slots in optim["state"].items():
        for name, value in slots.items():
            tensors[f"optim.{index}.{name}"] = torch.as_tensor(value).detach().cpu().contiguous()
    tensors["rng.torch"] = torch.get_rng_state()
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        tensors["rng.cuda"] = torch.cuda.get_rng_state()
    save_file(tensors, str(tmp / "state.safetensors"))
    meta = {
        "format": STATE_FORMAT,
        "step": step,
        "elapsed_s": elapsed,
        "samples": samples_done,
        "param_groups": optim["param_groups"],
    }
    (tmp / "state.json").write_text(json.dumps(meta, indent=1))
    old = out_dir / "state.old"
    shutil.rmtree(old, ignore_errors=True)
    if (out_dir / "state").exists():
        (out_dir / "state").rename(old)
    tmp.rename(out_dir / "state")
    shutil.rmtree(old, ignore_errors=True)


def saved_step(out_dir: Path) -> int | None:
    """The step of the training state in ``out_dir`` a resume would start from (None: no readable one)."""
    meta = out_dir / "state" / "state.json"
    if not meta.is_file():
        return None
    try:
        return int(json.loads(meta.read_text())["step"])
    except (ValueError, KeyError, TypeError):  # a state load_state refuses too
        return None


def load_state(out_dir: Path, policy, optimizer, device, average=None) -> dict[str, Any]:
    """Restore what :func:`save_state` saved into ``policy``, ``optimizer`` (and ``average``)."""
    import torch
    from safetensors.torch import load_file

    meta = json.loads((out_dir / "state" / "state.json").read_text())
    if meta.get("format") != STATE_FORMAT:
        raise CapfloorError(
            f"training state in {out_dir} has format {meta.get('format')}, capfloor writes {STATE_FORMAT} "
            "(start over with a new --out)"
        )
    tensors = load_file(str(out_dir / "state" / "state.safetensors"))
    policy.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
    if average is not None:
        saved = {k[4:]: v for k, v in tensors.items() if k.startswith("ema.")}
        if not saved:
            raise CapfloorError(
                f"training state in {out_dir} has no weight average (start over with a new --out)"
            )
        average.load(saved)
    state: dict[int, dict[str, Any]] = {}
    for key, value in tensors.items():
        if key.startswith("optim."):
            _, index, name = key.split(".", 2)
            state.setdefault(int(index), {})[name] = value.to(device) if value.dim() > 0 else value
    optimizer.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
    torch.set_rng_state(tensors["rng.torch"])
    if "rng.cuda" in tensors and device.type == "cuda":
        torch.cuda.set_rng_state(tensors["rng.cuda"])
    return meta


def save_model(out_dir: Path, policy, task_map: dict[int, str], extra: dict[str, Any]) -> Path:
    from minerva_models import save_checkpoint

    tmp = out_dir / "checkpoint.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    save_checkpoint(tmp, policy, task_map=task_map, extra=extra)
    final = out_dir / "checkpoint"
    old = out_dir / "checkpoint.old"
    shutil.rmtree(old, ignore_errors=True)
    if final.exists():
        final.rename(old)
    tmp.rename(final)
    shutil.rmtree(old, ignore_errors=True)
    return final


def check_resume_config(out_dir: Path, cfg: TrainConfig) -> None:
    saved = json.loads((out_dir / "train_config.json").read_text())
    now = json.loads(json.dumps(cfg.to_dict()))
    saved.setdefault("history_grad", True)  # runs from before the option trained with it
    saved.setdefault("ema", False)  # ... and without a weight average
    diff = sorted(
        k for k in set(saved) | set(now) if k not in RESUME_FREE_FIELDS and saved.get(k) != now.get(k)
    )
    if diff:
        raise CapfloorError(
            f"{out_dir} holds a run with a different config ({', '.join(diff)} differ; "
            "use a new --out to start another run, or the same settings to resume)"
        )
