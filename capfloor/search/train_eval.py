"""The real backend: ``capfloor.train.train`` then ``capfloor.evaluate.Evaluator`` rollouts."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from capfloor.common.errors import CapfloorError
from capfloor.configs.study import StudyConfig
from capfloor.search.backend import Candidate, register_backend
from capfloor.search.statistics import Counts

__all__ = ["TrainEvalBackend", "train_threads"]


class TrainEvalBackend:
    """The real pipeline: ``capfloor.train.train`` then ``capfloor.evaluate.Evaluator`` rollouts.

    Knobs map onto ``minerva_models.scale_config``: ``width`` scales the CNN, keypoints and head;
    ``head_width`` multiplies the head's scale on top (the vision/head split); ``keypoints``
    multiplies the keypoint count.
    """

    def __init__(self, cfg: StudyConfig):
        from capfloor.tasksets.registry import get_taskset

        self.cfg = cfg
        self.taskset = get_taskset(cfg.tasks)
        self.n_init_states = min(cfg.eval.max_inits, self.taskset.n_init_states)
        # the demos' camera pixels, once known (None inside: not recorded yet, so the task set's own,
        # which is also what a recording without demos.resolution uses)
        self._pixels: list[int | None] | None = None

    def _model_config(self, knobs: dict[str, float]) -> Any:
        from capfloor.configs.train import build_model_config, camera_pixels
        from minerva_models import scale_config

        space = self.cfg.space
        overrides = dict(space.overrides)
        if self._pixels is None:  # read once: every describe() of the planner builds a config
            self._pixels = [camera_pixels(self.cfg.train.get("dataset"), self.cfg.demos)]  # 64 px LIBERO
        base = build_model_config(
            space.base, self.taskset, head=overrides.pop("head", None), resolution=self._pixels[0]
        )
        if overrides:
            base = base.replace(**overrides)
        width = float(knobs["width"])
        cfg = scale_config(
            base,
            width=width,
            head=width * float(knobs.get("head_width", 1.0)),
            channel_multiple=space.channel_multiple,
        )
        if "keypoints" in knobs:
            cfg = cfg.replace(n_keypoints=max(4, int(round(cfg.n_keypoints * knobs["keypoints"]))))
        return cfg

    @property
    def base_steps(self) -> int:
        """Training steps at budget 1: the study's ``train.steps``, else TrainConfig's default."""
        return self.cfg.train_config(model=None).steps

    def describe(self, knobs: dict[str, float], budget: float = 1.0) -> Candidate:
        from minerva_models import count_parameters

        mcfg = self._model_config(knobs)
        counted = count_parameters(mcfg)
        steps = max(1, int(round(self.base_steps * budget)))
        return Candidate(
            dict(knobs),
            int(counted["total"]),
            counted.get("vision"),
            counted.get("head"),
            mcfg.to_dict(),
            steps,
        )

    def train(self, candidate: Candidate, seed: int, trial_dir: Path) -> Path:
        from capfloor.train.loop import train

        changes: dict[str, Any] = {}
        if candidate.steps is not None:
            changes["steps"] = candidate.steps
        if self.cfg.teacher not in (None, "auto"):
            changes["teacher"] = self.cfg.teacher
        try:
            tcfg = self.cfg.train_config(self._model_config(candidate.knobs), seed, **changes)
        except ValueError as exc:
            raise CapfloorError(f"study {exc}") from exc
        import torch

        threads = torch.get_num_threads()
        if not torch.cuda.is_available():
            torch.set_num_threads(train_threads())
        try:
            return Path(train(tcfg, trial_dir / "train", progress=False))
        finally:
            torch.set_num_threads(threads)

    @contextlib.contextmanager
    def evaluator(self, model: Path) -> Iterator[Callable[..., Counts]]:
        from capfloor.evaluate.evaluator import Evaluator

        budget = self.cfg.eval
        with Evaluator(
            model, self.cfg.tasks, workers=budget.workers, progress=False, runtime=budget.runtime
        ) as ev:

            def run(inits: range, on_rollout: Callable[[int, int, int], None] | None = None) -> Counts:
                res = ev.run(init_indices=list(inits), on_rollout=on_rollout)
                return Counts(
                    {s: [int(v["successes"]), int(v["n"])] for s, v in res.per_suite().items()},
                    {v["name"]: [int(v["successes"]), int(v["n"])] for v in res.per_task().values()},
                )

            yield run


def train_threads() -> int:
    """Torch threads for one CPU training: ``CAPFLOOR_TORCH_THREADS``, else the cores this process may
    use divided among the local search workers (``CAPFLOOR_LOCAL_WORKERS``, set by ``--workers``).

    Oversubscribing is what hurts: with other processes busy on the same two cores, a step took 3.2 s
    at two threads against 166 ms at one (measured here); one worker alone on an idle 2-core machine
    trains the 0.54M preset 1.7x faster with both cores (139 vs 81 samples/s at batch 32,
    ``benchmarks/train_throughput.py --threads 1,2 --batch-size 32``)."""
    if "CAPFLOOR_TORCH_THREADS" in os.environ:
        return max(1, int(os.environ["CAPFLOOR_TORCH_THREADS"]))
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, cores // max(1, int(os.environ.get("CAPFLOOR_LOCAL_WORKERS", "1"))))


register_backend("train_eval", lambda cfg, spec: TrainEvalBackend(cfg))
