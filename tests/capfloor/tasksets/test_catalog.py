"""What `capfloor tasks` says about a task set's default demos."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from capfloor.catalog import describe

TINY = "_tasksets:tiny_tabletop"


HERE = str(Path(__file__).resolve().parents[1])  # tests/capfloor holds the _tasksets module


def test_tabletop_demos_show_where_the_default_study_records_them(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(HERE)
    info = describe(TINY)
    assert info.error is None
    assert (info.data, info.data_present, info.data_note) == (
        "data/tabletop",
        False,
        "absent: recorded on first use",
    )
    # Recorded as a user records them, in a process of its own: rendering here would leave this test
    # process holding an EGL display, which a later test's forked renderer (test_libero) cannot share.
    cmd = [
        sys.executable,
        "-c",
        "from capfloor.cli import main; main()",
        "demos",
        TINY,
        "--out",
        "data/tabletop",
    ]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [HERE, os.environ.get("PYTHONPATH")]))}
    subprocess.run([*cmd, "--episodes-per-task", "1"], check=True, timeout=600, env=env, capture_output=True)
    info = describe(TINY)
    assert info.data_present and info.data_note == "present: 1 episodes, task-set version 2"
    # Demos of an older version of the scenes are recorded again by the next search or training.
    summary = tmp_path / "data" / "tabletop" / "meta" / "capfloor_demos.json"
    summary.write_text(json.dumps({**json.loads(summary.read_text()), "taskset_version": 1}))
    assert describe(TINY).data_note == (
        "present: 1 episodes, task-set version 1, of an older task list (version 1 of its scenes, "
        "now 2), recorded again on first use"
    )
