"""How a training dataset maps onto a task set.

Where the dataset is comes from :func:`capfloor.common.dataset_root.resolve_dataset_root`. Its camera
keys are matched to the task set's views (:func:`resolve_views`, through :data:`VIEW_ALIASES` or an
explicit view map) and its task strings to the task set's task ids (:func:`match_tasks`, case- and
whitespace-insensitively).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from capfloor.common.errors import CapfloorError
from capfloor.tasksets.base import OBS_IMAGES, TaskSet, normalize_instruction

__all__ = ["VIEW_ALIASES", "resolve_views", "match_tasks"]

# Names other LeRobot datasets use for our two views. lerobot/libero (and our task sets) use
# image / wrist_image; the HuggingFaceVLA conversions use image / image2; raw LIBERO HDF5 names are
# agentview_image / robot0_eye_in_hand_image.
VIEW_ALIASES: dict[str, tuple[str, ...]] = {
    "image": ("image", "agentview_image", "agentview", "agentview_rgb", "front", "main", "top"),
    "wrist_image": (
        "wrist_image",
        "image2",
        "wrist",
        "eye_in_hand",
        "eye_in_hand_image",
        "eye_in_hand_rgb",
        "robot0_eye_in_hand_image",
        "hand",
    ),
}


def resolve_views(
    dataset_keys: Sequence[str], views: Sequence[str], view_map: Mapping[str, str] | None = None
) -> dict[str, str]:
    """Map each of our ``views`` to one of the dataset's image keys.

    Args:
        dataset_keys: the dataset's camera keys (``observation.images.<name>``).
        views: the task set's (and the model's) views, in order.
        view_map: explicit ``{dataset key or name: our view}``; otherwise names are matched through
            :data:`VIEW_ALIASES`.

    Returns:
        ``{our view: dataset key}``.
    """
    short = {key.removeprefix(f"{OBS_IMAGES}."): key for key in dataset_keys}
    resolved: dict[str, str] = {}
    if view_map:
        for source, view in view_map.items():
            key = source if source in dataset_keys else short.get(source)
            if key is None:
                raise CapfloorError(
                    f"view_map names dataset view {source!r}, which the dataset lacks "
                    f"(its views: {', '.join(short)})"
                )
            if view not in views:
                raise CapfloorError(
                    f"view_map maps to {view!r}, not one of the task set's views {list(views)}"
                )
            resolved[view] = key
    for view in views:
        if view in resolved:
            continue
        for alias in VIEW_ALIASES.get(view, (view,)):
            if alias in short and short[alias] not in resolved.values():
                resolved[view] = short[alias]
                break
    missing = [view for view in views if view not in resolved]
    if missing:
        raise CapfloorError(
            f"dataset views {list(short)} do not provide {missing} "
            "(pass a view map, e.g. --view-map 'agentview_image=image,wrist=wrist_image')"
        )
    return resolved


def match_tasks(dataset_tasks: Sequence[str], taskset: TaskSet) -> dict[int, int]:
    """``{dataset task_index: task-set task_id}`` by instruction (case/whitespace-insensitive).

    Raises:
        CapfloorError: naming every dataset task string the task set does not know.
    """
    by_text: dict[str, int] = {}
    for task in taskset.tasks:
        by_text.setdefault(normalize_instruction(task.instruction), task.task_id)
    mapping: dict[int, int] = {}
    unmatched: list[str] = []
    for index, text in enumerate(dataset_tasks):
        task_id = by_text.get(normalize_instruction(text))
        if task_id is None:
            unmatched.append(text)
        else:
            mapping[index] = task_id
    if unmatched:
        shown = "; ".join(repr(t) for t in unmatched[:5]) + (
            f" and {len(unmatched) - 5} more" if len(unmatched) > 5 else ""
        )
        raise CapfloorError(
            f"dataset tasks not in task set {taskset.name!r}: {shown} "
            "(train on demos of this task set, or pass the matching --tasks)"
        )
    return mapping
