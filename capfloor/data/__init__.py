"""Demonstrations for training: a LeRobot v3 dataset read into arrays, its frame cache and its
training windows."""

from capfloor.data.batches import Prefetcher, WindowSampler
from capfloor.data.frames import frame_cache_dir, open_frame_cache
from capfloor.data.load import DemoData, load_demos
from capfloor.data.source import VIEW_ALIASES, match_tasks, resolve_views

__all__ = [
    "VIEW_ALIASES",
    "DemoData",
    "Prefetcher",
    "WindowSampler",
    "frame_cache_dir",
    "load_demos",
    "match_tasks",
    "open_frame_cache",
    "resolve_views",
]
