"""A tiny LeRobot v3 dataset (real lerobot writer, AV1 video) and a matching minimal task set."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from capfloor.tasksets.base import Task, TaskSetBase

INSTRUCTIONS = ("pick up the red block", "open the drawer")


@dataclass
class TinyTaskSet(TaskSetBase):
    """Just enough of the task-set protocol for reading data (no simulator)."""

    name: str = "tiny"
    tasks: list[Task] = field(
        default_factory=lambda: [
            Task(0, "short", "pick", INSTRUCTIONS[0], 20),
            Task(1, "long", "drawer", INSTRUCTIONS[1], 40),
        ]
    )
    views: tuple[str, ...] = ("image", "wrist_image")
    state_dim: int = 8
    action_dim: int = 7
    resolution: int = 32
    fps: int = 10
    n_init_states: int = 50
    dataset: str | None = None

    def make_env(self, task, resolution=None):
        raise NotImplementedError("TinyTaskSet has no simulator")

    def available(self):
        return False, "data-only test task set"


def frame_value(episode: int, frame: int) -> int:
    """The grey level every pixel of frame ``frame`` of episode ``episode`` has (view 0)."""
    return (episode * 50 + frame * 9) % 200 + 20


def write_tiny_dataset(
    root: Path,
    lengths=(12, 7, 15),
    views=("image", "wrist_image"),
    tasks=None,
    resolution: int = 32,
    state_dim: int = 8,
) -> Path:
    """Episodes of flat grey frames (view 0: :func:`frame_value`, view 1: its inverse), state[0] = row.

    Episode ``e`` has task ``e % 2``."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {
        f"observation.images.{v}": {
            "dtype": "video",
            "shape": (resolution, resolution, 3),
            "names": ["height", "width", "channels"],
        }
        for v in views
    }
    features["observation.state"] = {"dtype": "float32", "shape": (state_dim,), "names": None}
    features["action"] = {"dtype": "float32", "shape": (7,), "names": None}
    tasks = tasks or [INSTRUCTIONS[e % 2].upper() + "  " for e in range(len(lengths))]
    ds = LeRobotDataset.create(
        "local/tiny", fps=10, features=features, root=root, use_videos=True, video_backend="pyav"
    )
    row = 0
    for e, length in enumerate(lengths):
        for f in range(length):
            value = frame_value(e, f)
            frame = {}
            for i, v in enumerate(views):
                frame[f"observation.images.{v}"] = np.full(
                    (resolution, resolution, 3), value if i == 0 else 255 - value, np.uint8
                )
            state = np.zeros(state_dim, np.float32)
            state[0] = row
            # dims 1..6 follow the task (learnable from the task id), dim 0 is the row (for window tests)
            action = np.full(7, 0.5 if e % 2 == 0 else -0.5, np.float32)
            action[1] += f / 100
            action[0] = row
            frame["observation.state"] = state
            frame["action"] = action
            frame["task"] = tasks[e]
            ds.add_frame(frame)
            row += 1
        ds.save_episode()
    ds.finalize()
    return root
