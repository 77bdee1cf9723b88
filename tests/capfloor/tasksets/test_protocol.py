"""The task-set protocol: every member callers read is declared, the optional ones have their
defaults in ``TaskSetBase``, and a task set without them fails in one line where it is loaded."""

from __future__ import annotations

import sys

import pytest

from capfloor import cli
from capfloor.common.errors import CapfloorError
from capfloor.configs.train import task_id_count
from capfloor.demos.record import default_demos_study, record_demos
from capfloor.evaluate import Evaluator
from capfloor.evaluate.worker import max_live_envs
from capfloor.tasksets import TaskSet, TaskSetBase, get_taskset, taskset_names
from capfloor.tasksets.base import OPTIONAL_MEMBERS, REQUIRED_MEMBERS

MISSING_OPTIONAL = "version, n_task_ids, max_live_envs, feature_names, make_expert, make_demo_source"


def test_the_member_lists_are_the_protocols_and_the_base_defaults_exactly_the_optional_ones():
    declared = {*TaskSet.__annotations__, "make_env", "available"}
    assert declared == {*REQUIRED_MEMBERS, *OPTIONAL_MEMBERS}
    assert all(hasattr(TaskSetBase, m) for m in OPTIONAL_MEMBERS)
    assert not any(hasattr(TaskSetBase, m) for m in REQUIRED_MEMBERS)


def test_a_task_set_on_the_base_class_runs_through_the_defaults():
    ts = get_taskset("_user_tasksets:minimal")
    assert (ts.version, ts.max_live_envs, ts.feature_names) == (1, None, None)
    assert ts.make_expert is None and ts.make_demo_source is None
    # three tasks, two ids: the embedding needs two rows, whatever the task count
    assert ts.n_task_ids == 2 and task_id_count(ts) == 2
    assert max_live_envs(ts) is None


def test_a_task_set_without_an_expert_says_so_where_one_is_needed(tmp_path):
    ts = get_taskset("_user_tasksets:minimal_with_demos")
    with pytest.raises(CapfloorError, match="task set 'minimal' has no scripted expert") as info:
        record_demos(ts, tmp_path / "demos", progress=False)
    assert "\n" not in str(info.value) and not (tmp_path / "demos").exists()
    with pytest.raises(CapfloorError, match="has no scripted expert"):
        Evaluator("expert", "_user_tasksets:minimal", progress=False)
    # its default demos are not recorded on first use: nothing could record them
    assert default_demos_study("_user_tasksets:minimal_with_demos", ts) is None


@pytest.mark.parametrize(
    ("factory", "needle"),
    [
        ("duck", f"has no {MISSING_OPTIONAL} (subclass capfloor.tasksets.TaskSetBase"),
        ("no_env", "has no fps, make_env (define them; see capfloor.tasksets.TaskSet)"),
    ],
)
def test_a_task_set_lacking_members_fails_in_one_line_naming_them(factory, needle):
    with pytest.raises(CapfloorError) as info:
        get_taskset(f"_user_tasksets:{factory}")
    message = str(info.value)
    assert message.startswith(f"task set '_user_tasksets:{factory}' has no ") and needle in message
    assert "\n" not in message


def test_a_duck_typed_task_set_with_every_member_is_accepted():
    ts = get_taskset("_user_tasksets:complete_duck")
    assert not isinstance(ts, TaskSetBase) and ts.version == 3 and ts.n_task_ids == 2


def test_the_cli_reports_a_task_set_without_the_optional_members_as_a_one_line_error(
    tmp_path, monkeypatch, capsys
):
    out = tmp_path / "demos"
    monkeypatch.setattr(sys, "argv", ["capfloor", "demos", "_user_tasksets:duck", "--out", str(out)])
    with pytest.raises(SystemExit) as exit_info:
        cli.main()
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: task set '_user_tasksets:duck' has no version") and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and not out.exists()


def test_every_built_in_task_set_has_every_member():
    """Built without touching the simulator: LIBERO's ``tasks`` needs the package and is not called."""
    for name in taskset_names():
        ts = get_taskset(name)
        assert isinstance(ts, TaskSetBase), name


def test_built_in_capabilities_are_declared_where_they_exist():
    tabletop = get_taskset("tabletop_goal")
    assert tabletop.version == 2 and tabletop.make_expert is not None and tabletop.make_demo_source is None
    assert tabletop.n_task_ids == len(tabletop.tasks) and tabletop.max_live_envs is None
    libero = get_taskset("libero_object")
    assert libero.max_live_envs == 2 and libero.make_demo_source is not None and libero.feature_names
