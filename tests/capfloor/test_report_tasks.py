"""The per-task table of a floor report: each task at each size, in the order tasks fail as the size
shrinks."""

from __future__ import annotations

from test_report import _seed_record

from capfloor.search.report_tasks import seed_mean_per_task, task_table, task_table_markdown
from capfloor.search.statistics import Counts


def _row(params, per_task):
    return {"params": params, "per_task": per_task}


def test_tasks_are_ordered_by_the_largest_size_they_fail_from():
    rows = [
        _row(300_000, {"stack": 0.5, "push": 0.6, "pick": 0.9}),
        _row(100_000, {"stack": 0.0, "push": 0.2, "pick": 0.8}),
        _row(200_000, {"stack": 0.2, "push": 0.4, "pick": 0.9}),
        {"params": 50_000, "per_task": {}},  # an oracle row: no tasks, left out
    ]
    table = task_table(rows, target=0.3)
    assert table["sizes"] == [100_000, 200_000, 300_000]
    assert [t["task"] for t in table["tasks"]] == ["stack", "push", "pick"]
    assert [t["fails_from"] for t in table["tasks"]] == [200_000, 100_000, None]
    assert table["tasks"][0]["success"] == [0.0, 0.2, 0.5]
    lines = task_table_markdown(table, 0.3)
    assert "| task | 0.1M | 0.2M | 0.3M | fails from |" in lines
    assert "| stack | 0 | 20 | 50 | 0.2M |" in lines and "| pick | 80 | 90 | 90 | none |" in lines


def test_a_task_that_meets_the_target_below_a_failing_size_fails_from_none():
    # LIBERO: 0 of 2 at 0.54M (a seed stopped at 20 rollouts), 60-73% at every smaller size
    rates = {33_000: (0.6, 0.2), 63_000: (0.73, 0.4), 122_000: (0.7, 0.7), 538_000: (0.0, 1.0)}
    rows = [_row(p, {"juice": juice, "soup": soup}) for p, (juice, soup) in rates.items()]
    table = task_table(rows, target=0.6)
    assert {t["task"]: t["fails_from"] for t in table["tasks"]} == {"soup": 63_000, "juice": None}
    assert [t["task"] for t in table["tasks"]] == ["soup", "juice"]


def test_a_task_missing_at_a_size_is_a_dash_and_no_per_task_rates_give_no_table():
    table = task_table([_row(1, {"a": 0.5}), _row(2, {"a": 0.1, "b": 0.9})], target=0.3)
    assert [t["success"] for t in table["tasks"]] == [[0.5, 0.1], [None, 0.9]]
    assert "| b | - | 90 | none |" in task_table_markdown(table, 0.3)
    assert task_table([_row(1, {})], 0.3) is None and task_table_markdown(None, 0.3) == []


def test_a_size_s_task_rate_is_the_mean_over_its_seeds_and_counts_merge_per_task():
    a, b = _seed_record(0, 0, 3, 10, "seq"), _seed_record(1, 1, 5, 10, "seq")
    a.per_task, b.per_task = {"push": [1, 4], "pick": [2, 6]}, {"push": [3, 4], "pick": [0, 0]}
    assert seed_mean_per_task([a, b]) == {"push": 0.5, "pick": 2 / 6}  # a seed without rollouts skipped
    first = Counts({"s": [3, 10]}, {"push": [1, 4]})
    merged = first.merge(Counts({"s": [2, 5]}, {"push": [2, 2], "pick": [1, 3]}))
    assert merged.per_suite == {"s": [5, 15]} and merged.per_task == {"push": [3, 6], "pick": [1, 3]}
