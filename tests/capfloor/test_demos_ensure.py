"""capfloor.demos.ensure: a study's demos recorded in resumable per-task parts, on several workers.

The parts recorder serves task sets with a demo source of their own (LIBERO). Here a tabletop task set
is given one, the expert's own rollouts (what it records without one), so that the parts, their
workers and a cut-off pooling run in seconds on tabletop's renderer.
"""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest

from capfloor.common.errors import CapfloorError
from capfloor.configs.study import study_from_dict
from capfloor.demos import ensure as ensure_mod
from capfloor.demos import parts as demos_parts
from capfloor.demos.ensure import ensure_demos
from capfloor.demos.record import _ExpertRollouts
from capfloor.tasksets.tabletop import TabletopTaskSet

TASKS = ["red_to_blue", "red_to_yellow", "red_on_green"]


def _taskset() -> TabletopTaskSet:
    ts = TabletopTaskSet(suites=["tabletop_goal"], tasks=TASKS)
    ts.make_demo_source = functools.partial(_ExpertRollouts, ts)  # as LIBERO's own source is called
    return ts


def _study(root, **demos):
    return study_from_dict(
        {
            "name": "parts",
            "tasks": "tabletop",
            "target": 0.5,
            "train": {"dataset": str(root)},
            "demos": {"episodes_per_task": 1, "noise": 0.0, "progress": False, **demos},
        }
    )


def _episodes(root):
    from capfloor.data import load_demos

    data = load_demos(root, TabletopTaskSet(suites=["tabletop_goal"]), image_size=32, progress=False)
    return data.action, data.frames


def test_two_workers_record_the_same_episodes_as_one(tmp_path, capfd):
    one, two = tmp_path / "one", tmp_path / "two"
    ensure_demos(_study(one), _taskset())
    ensure_demos(_study(two, workers=2), _taskset())
    # the pooling's own tqdm bars (lerobot's aggregate_datasets) stay out of the user's log
    assert "Copy data and videos" not in capfd.readouterr().err
    for root in (one, two):
        saved = json.loads((root / "meta" / "capfloor_demos.json").read_text())
        assert saved["per_task"] == dict.fromkeys(TASKS, 1)
        assert not demos_parts.parts_dir(root).exists()
    (a1, f1), (a2, f2) = _episodes(one), _episodes(two)
    assert a1.shape == a2.shape and np.array_equal(a1, a2) and np.array_equal(f1, f2)


class _Cut(KeyboardInterrupt):
    pass


def test_a_study_cut_off_while_pooling_its_parts_resumes_without_recording_again(tmp_path, monkeypatch):
    root = tmp_path / "demos"
    real_pool = demos_parts._pool

    def pool_cut_off(taskset, parts, out, started):
        out.mkdir(parents=True)
        (out / "half-written").write_text("")  # what an aggregation leaves when it is cut off
        raise _Cut

    monkeypatch.setattr(demos_parts, "_pool", pool_cut_off)
    with pytest.raises(_Cut):
        ensure_demos(_study(root), _taskset())
    assert root.exists() and demos_parts.parts_dir(root).exists()

    recorded = []
    real_record = demos_parts.record_demos
    monkeypatch.setattr(demos_parts, "_pool", real_pool)
    monkeypatch.setattr(
        demos_parts, "record_demos", lambda *a, **k: recorded.append(a) or real_record(*a, **k)
    )
    ensure_demos(_study(root), _taskset())
    assert recorded == []  # every part was finished: only the pooling ran again
    assert not (root / "half-written").exists() and not demos_parts.parts_dir(root).exists()
    assert json.loads((root / "meta" / "capfloor_demos.json").read_text())["episodes"] == len(TASKS)
    ensure_demos(_study(root), _taskset())  # finished: left alone
    assert recorded == []


def test_a_bad_demos_key_is_one_line_naming_the_valid_ones(tmp_path):
    with pytest.raises(CapfloorError, match="unknown key 'episodes'.*episodes_per_task") as err:
        ensure_mod.ensure_demos(_study(tmp_path / "d", episodes=3), _taskset())
    assert "\n" not in str(err.value)
    plain = TabletopTaskSet(suites=["tabletop_goal"], tasks=TASKS)  # records in one process
    with pytest.raises(CapfloorError, match="workers applies to task sets that record in parts"):
        ensure_demos(_study(tmp_path / "e", workers=2), plain)
