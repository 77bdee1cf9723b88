"""How a training process's OpenMP threads wait: asleep, so that another process on the cores costs
capfloor only its share of them.

PyTorch's CPU kernels run on an OpenMP pool whose idle threads, by libgomp's default, spin for a
while before they sleep. Training a MINERVA policy is a few hundred small parallel regions per step,
so the threads spin between almost all of them. With another busy process on one of two cores, the
spinning thread and the competitor share a core, every region waits at its barrier for the thread the
OS has descheduled, and the step collapses: measured on a 2-core AMD EPYC (AVX2), 0.54M preset, batch
32 at 64 px, ``benchmarks/train_throughput.py --resolutions tabletop --threads 2``, one busy Python
loop beside it, 42 samples/s with the default policy against 81 with ``OMP_WAIT_POLICY=PASSIVE``
(idle: 105-139 default, 118-120 passive, the same run). Sleeping threads change no arithmetic: the
work split and the reductions are the same, so the losses and weights are bit-identical (checked in
``tests/capfloor/test_threads.py``).

libgomp reads the policy once, when torch loads it, so :func:`sleep_waiting_threads` must run before
the first ``import torch``; the CLI calls it for the commands that train (``train``, ``distill``,
``search``, ``sweep``, ``worker``). A latency measurement wants the opposite (a control step of ~100
tiny ops pays a futex wake-up per op when threads sleep): :func:`user_wait_policy` hands a child
process the user's own setting back, and :mod:`capfloor.deploy.bench` picks spinning there when the
machine is idle.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import sys
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from typing import Any, TypeVar

__all__ = ["TRAINING_COMMANDS", "call_with_user_wait_policy", "sleep_waiting_threads", "user_wait_policy"]

TRAINING_COMMANDS = ("train", "distill", "search", "sweep", "worker")
_POLICY = "OMP_WAIT_POLICY"
_SET_HERE = "CAPFLOOR_SET_OMP_WAIT_POLICY"  # marks a policy this module chose, not the user
T = TypeVar("T")


def sleep_waiting_threads() -> bool:
    """Set ``OMP_WAIT_POLICY=PASSIVE`` for this process and its children unless the user set a policy
    or torch is already imported (then it would not take effect); returns whether it was set."""
    if _POLICY in os.environ or "torch" in sys.modules:
        return False
    os.environ[_POLICY] = "PASSIVE"
    os.environ[_SET_HERE] = "1"
    return True


@contextlib.contextmanager
def user_wait_policy() -> Iterator[None]:
    """Within the block, child processes see the user's own ``OMP_WAIT_POLICY`` (none, if they set
    none), not the one :func:`sleep_waiting_threads` chose for training."""
    if os.environ.get(_SET_HERE) != "1":
        yield
        return
    chosen = os.environ.pop(_POLICY, None)
    os.environ.pop(_SET_HERE)
    try:
        yield
    finally:
        if chosen is not None:
            os.environ[_POLICY] = chosen
        os.environ[_SET_HERE] = "1"


def call_with_user_wait_policy(fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
    """``fn(*args, **kwargs)`` under the user's OpenMP wait policy: in a fresh (spawned) process when
    this one runs with the policy :func:`sleep_waiting_threads` chose, else here. ``fn`` and its
    arguments must pickle; its exceptions come back as raised."""
    if os.environ.get(_SET_HERE) != "1":
        return fn(*args, **kwargs)
    with user_wait_policy(), ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(fn, *args, **kwargs).result()
