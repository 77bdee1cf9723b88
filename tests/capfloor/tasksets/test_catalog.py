"""What `capfloor tasks` says about a task set's default demos."""

from __future__ import annotations

import json

from capfloor.demos import record_demos
from capfloor.tasksets import get_taskset
from capfloor.tasksets.catalog import describe

TINY = "_tasksets:tiny_tabletop"


def test_tabletop_demos_show_where_the_default_study_records_them(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    info = describe(TINY)
    assert info.error is None
    assert (info.data, info.data_present, info.data_note) == (
        "data/tabletop",
        False,
        "absent: recorded on first use",
    )
    record_demos(get_taskset(TINY), "data/tabletop", episodes_per_task=1)
    info = describe(TINY)
    assert info.data_present and info.data_note == "present: 1 episodes, task-set version 2"
    # Demos of an older version of the scenes are recorded again by the next search or training.
    summary = tmp_path / "data" / "tabletop" / "meta" / "capfloor_demos.json"
    summary.write_text(json.dumps({**json.loads(summary.read_text()), "taskset_version": 1}))
    assert describe(TINY).data_note == (
        "present: 1 episodes, task-set version 1, of an older task list (version 1 of its scenes, "
        "now 2), recorded again on first use"
    )
