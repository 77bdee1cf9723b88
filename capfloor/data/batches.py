"""Training batches: random windows of the demos, assembled ahead of the training step.

A training sample is a window around frame ``t`` of an episode (lerobot's ``delta_timestamps``
semantics, computed with numpy fancy indexing instead of per-item decoding):

- observations ``t - n_obs_steps + 1 .. t``, clamped to the episode's first frame;
- actions ``t .. t + chunk_size - 1``; steps past the episode's end repeat its last action and are
  marked in ``action_is_pad``;
- ``progress = frame_index / (episode_length - 1)`` for the auxiliary progress head.

:class:`WindowSampler` draws them (batch ``step`` a pure function of the seed and the step);
:class:`Prefetcher` assembles the next batches in a background thread.
"""

from __future__ import annotations

import contextlib
import queue
import threading
from collections.abc import Iterator
from typing import TYPE_CHECKING

import numpy as np

from capfloor.common.errors import CapfloorError
from capfloor.tasksets.base import ACTION, OBS_IMAGES, OBS_STATE

if TYPE_CHECKING:
    from capfloor.data.load import DemoData

__all__ = ["WindowSampler", "Prefetcher"]


class WindowSampler:
    """Random training windows as numpy batches; batch ``step`` is a pure function of ``(seed, step)``.

    Making each batch depend only on the step (not on a sampler's running state) is what lets a
    resumed run, or a prefetch thread running ahead, see exactly the batches an uninterrupted run sees.

    Args:
        data: the demos.
        n_obs_steps: observation history length T.
        chunk_size: action chunk length.
        batch_size: windows per batch B.
        seed: sampling seed.
        frame_weight: optional float ``(N,)`` per-frame loss weight, returned as ``loss_weight``.
    """

    def __init__(
        self,
        data: DemoData,
        n_obs_steps: int,
        chunk_size: int,
        batch_size: int,
        seed: int,
        frame_weight: np.ndarray | None = None,
    ):
        if len(data) == 0:
            raise CapfloorError(f"dataset {data.root} has no frames (write demos first)")
        self.data = data
        self.batch_size = batch_size
        self.seed = seed
        self._obs_offsets = np.arange(-n_obs_steps + 1, 1)  # (T,)
        self._act_offsets = np.arange(chunk_size)  # (H,)
        self._progress = data.progress
        self._weight = None if frame_weight is None else frame_weight.astype(np.float32)

    def indices(self, step: int) -> np.ndarray:
        """Frame rows of batch ``step``, int64 ``(B,)``."""
        rng = np.random.default_rng([self.seed, step])
        return rng.integers(0, len(self.data), size=self.batch_size)

    def batch(self, step: int) -> dict[str, np.ndarray]:
        """The batch for ``step``: keys and shapes as ``MinervaPolicy.compute_loss`` takes them."""
        d = self.data
        rows = self.indices(step)  # (B,)
        start = d.episode_start[rows][:, None]
        end = d.episode_end[rows][:, None]
        obs_rows = np.maximum(rows[:, None] + self._obs_offsets, start)  # (B, T)
        act_rows = rows[:, None] + self._act_offsets  # (B, H)
        is_pad = act_rows >= end
        act_rows = np.minimum(act_rows, end - 1)
        batch = {
            OBS_IMAGES: d.frames[obs_rows.reshape(-1)].reshape(
                *obs_rows.shape, *d.frames.shape[1:]
            ),  # (B,T,V,3,S,S)
            OBS_STATE: d.state[obs_rows],  # (B, T, state_dim)
            ACTION: d.action[act_rows],  # (B, H, action_dim)
            "action_is_pad": is_pad,
            "task_index": d.task_id[rows],
            "progress": self._progress[rows],
        }
        if self._weight is not None:
            batch["loss_weight"] = self._weight[rows]
        return batch


class Prefetcher:
    """Assemble batches ``first_step, first_step + 1, ...`` in a background thread, ``depth`` ahead.

    Batch assembly is numpy copying, which releases the GIL for the bulk memcpy, so it overlaps with
    the training step. Iterate to get ``(step, batch)``; call :meth:`close` (or use ``with``) to stop.
    """

    def __init__(
        self, sampler: WindowSampler, first_step: int, last_step: int, depth: int = 3, transform=None
    ):
        self._queue: queue.Queue = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._transform = transform
        self._thread = threading.Thread(
            target=self._run, args=(sampler, first_step, last_step), daemon=True, name="capfloor-prefetch"
        )
        self._thread.start()

    def _run(self, sampler: WindowSampler, first_step: int, last_step: int) -> None:
        try:
            for step in range(first_step, last_step):
                item = sampler.batch(step)
                if self._transform is not None:
                    item = self._transform(item)
                while not self._stop.is_set():
                    try:
                        self._queue.put((step, item), timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if self._stop.is_set():
                    return
            self._queue.put((None, None))
        except BaseException as exc:  # noqa: BLE001 - re-raised in the consumer
            self._queue.put((None, exc))

    def __iter__(self) -> Iterator[tuple[int, dict]]:
        while True:
            step, item = self._queue.get()
            if step is None:
                if item is not None:
                    raise item
                return
            yield step, item

    def close(self) -> None:
        self._stop.set()
        with contextlib.suppress(queue.Empty):
            while True:
                self._queue.get_nowait()
        self._thread.join(timeout=5)

    def __enter__(self) -> Prefetcher:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
