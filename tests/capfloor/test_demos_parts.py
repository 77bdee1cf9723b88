"""Resumable per-task demo recording (``capfloor demos libero``) in the real LIBERO simulator."""

from __future__ import annotations

import json

import numpy as np
import pytest

from capfloor.demos import parts as demos_parts
from capfloor.tasksets import get_taskset, taskset_names

taskset_names()  # register the built-in task sets before importing libero directly


class _Interrupt(KeyboardInterrupt):
    pass


# slow: 95 s, and it renders LIBERO in the pytest process, whose EGL teardown leaves that process unable
# to make another MuJoCo EGL context (every later in-process tabletop render of the default suite failed
# with "Default framebuffer is not complete"). Run it: `pytest -m slow tests/capfloor/test_demos_parts.py`.
@pytest.mark.slow
@pytest.mark.libero
def test_a_cut_off_recording_resumes_without_recording_kept_tasks_again(tmp_path, monkeypatch):
    from capfloor.data import load_demos
    from capfloor.tasksets.libero import make_libero

    names = [t.name for t in make_libero("libero_object").tasks][:2]
    ts = make_libero("libero_object", tasks=names)
    recorded: list[str] = []
    real = demos_parts.record_demos

    def record(taskset, out, **kwargs):
        (task,) = taskset.tasks
        recorded.append(task.name)
        if cut_at is not None and task.name == cut_at:
            raise _Interrupt  # Ctrl-C while the second task records
        return real(taskset, out, **kwargs)

    monkeypatch.setattr(demos_parts, "record_demos", record)
    out = tmp_path / "demos"
    options = {"episodes_per_task": 1, "resolution": 32, "noise": 0.0, "progress": False}
    cut_at = names[1]
    with pytest.raises(_Interrupt):
        demos_parts.record_demos_in_parts(ts, out, **options)
    assert recorded == names and not out.exists()
    assert (
        demos_parts.parts_dir(out) / f"{ts.tasks[0].task_id:04d}" / "meta" / "capfloor_demos.json"
    ).is_file()

    recorded.clear()
    cut_at = None
    summary = demos_parts.record_demos_in_parts(ts, out, **options)
    assert recorded == names[1:]  # the finished first task was kept, not recorded again
    assert summary.episodes == 2 and not demos_parts.parts_dir(out).exists()
    saved = json.loads((out / "meta" / "capfloor_demos.json").read_text())
    assert saved["per_task"] == {names[0]: 1, names[1]: 1}
    data = load_demos(out, get_taskset("libero"), image_size=32, progress=False)
    assert data.tasks_present == [10, 11] and data.frames.std() > 0 and np.abs(data.action).max() <= 1.0

    with pytest.raises(Exception, match="already exists"):
        demos_parts.record_demos_in_parts(ts, out, **options)
