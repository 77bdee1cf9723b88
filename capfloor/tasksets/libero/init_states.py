"""Where a LIBERO reset starts: the seeds of evaluation and demo init states, and fixtures' poses.

An evaluation reset loads one of the task's 50 fixed init states (:data:`N_INIT_STATES`) with numpy's
global generator seeded by :func:`eval_seed`; a demo reset draws objects afresh in their bddl regions,
seeded by :func:`demo_seed`. Fixtures (cabinets, stoves) are placed by editing the model's body poses,
so they are read and restored beside the sim state (:func:`fixture_body_ids`, :func:`fixture_file_poses`).
"""

from __future__ import annotations

import zlib
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from capfloor.tasksets.libero.suites import LiberoTask

__all__ = [
    "DEMO_DRAWS",
    "DEMO_SEED",
    "DEMO_SETTLE_TOL",
    "EVAL_SEED",
    "N_INIT_STATES",
    "demo_seed",
    "eval_seed",
    "fixture_body_ids",
    "fixture_file_poses",
]

N_INIT_STATES = 50  # each task ships 50 fixed evaluation init states (.pruned_init)
# Demo init states (``reset_demo(i)``) are fresh draws from the bddl placement regions, seeded by
# (DEMO_SEED, suite, task, i); the 50 evaluation init states are fixed files, so the two do not overlap.
DEMO_SEED = 20_240_601
# An evaluation reset rebuilds the scene and LIBERO draws the fixtures' poses (cabinets, stoves: not
# part of the 50 init states, which hold only joint positions) from numpy's global generator. Seeding
# it per rollout from (EVAL_SEED, suite, task, init) makes two evaluations of one checkpoint identical,
# as lerobot-eval seeds each env's reset (its default seed, 1000).
EVAL_SEED = 1000
DEMO_DRAWS = 8
DEMO_SETTLE_TOL = 0.02  # m an object may slide while settling before its draw is replaced


def eval_seed(task: LiberoTask, init_index: int) -> int:
    """The seed of numpy's global generator at the reset to evaluation init state ``init_index``."""
    suite = zlib.crc32(task.suite.encode())
    return int(np.random.SeedSequence([EVAL_SEED, suite, task.index, init_index]).generate_state(1)[0])


def demo_seed(task: LiberoTask, index: int, attempt: int = 0) -> int:
    """The placement seed of demo init state ``index`` of ``task`` (``attempt``: its replacement draws)."""
    suite = zlib.crc32(task.suite.encode())
    return int(np.random.SeedSequence([DEMO_SEED, suite, task.index, index, attempt]).generate_state(1)[0])


def fixture_body_ids(problem) -> list[int]:
    model = problem.sim.model
    return [
        model.body_name2id(problem.fixtures_dict[name].root_body) for name in sorted(problem.fixtures_dict)
    ]


def fixture_file_poses(problem) -> np.ndarray:
    """``(F, 7)`` the fixtures' poses in the scene's MJCF (before any reset moved them), in name order."""
    poses = []
    for name in sorted(problem.fixtures_dict):
        body = problem.model.worldbody.find(f".//body[@name='{problem.fixtures_dict[name].root_body}']")
        pos = np.array(body.get("pos", "0 0 0").split(), dtype=np.float64)
        quat = np.array(body.get("quat", "1 0 0 0").split(), dtype=np.float64)
        poses.append(np.concatenate([pos, quat]))
    return np.array(poses).reshape(-1, 7)
