"""Scripted-expert demonstrations written as LeRobot v3 datasets, in one process or in parts."""

from capfloor.demos.ensure import ensure_demos
from capfloor.demos.parts import parts_dir, record_demos_in_parts
from capfloor.demos.record import (
    DEFAULT_EPISODES_PER_TASK,
    DEFAULT_NOISE,
    DemoSummary,
    LeRobotWriter,
    check_video_frames,
    default_demos_study,
    demo_features,
    record_demos,
)

__all__ = [
    "DEFAULT_EPISODES_PER_TASK",
    "DEFAULT_NOISE",
    "DemoSummary",
    "LeRobotWriter",
    "check_video_frames",
    "default_demos_study",
    "demo_features",
    "ensure_demos",
    "parts_dir",
    "record_demos",
    "record_demos_in_parts",
]
