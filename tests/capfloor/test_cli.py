"""The command line's error contract for mistyped commands: click's usage message, no traceback."""

from __future__ import annotations

import sys

import pytest

from capfloor import cli


@pytest.mark.parametrize(
    "argv, message",
    [
        (["search", "--tasks", "tabletop", "--dry-run"], "No such option: --dry-run"),
        (["sweep"], "Missing argument 'study'"),
        (["bench", "minerva-0.5m", "--threads", "two"], "Invalid value for '--threads'"),
    ],
)
def test_a_usage_error_prints_clicks_message_and_exits_2_without_a_traceback(
    argv, message, monkeypatch, capsys
):
    """typer 0.2x raises usage errors from its own copy of click, whose classes are not click's: the
    CLI boundary took them for crashes and printed a 25-line traceback for a mistyped option."""
    monkeypatch.setattr(sys, "argv", ["capfloor", *argv])
    with pytest.raises(SystemExit) as exit_info:
        cli.main()
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert f"{argv[0]} --help' for help." in err


def test_a_worker_for_a_study_that_does_not_exist_writes_nothing(tmp_path, monkeypatch, capsys):
    # `capfloor worker` for a mistyped study name used to leave runs/<name>/study.journal behind, empty
    monkeypatch.chdir(tmp_path)
    journal = "runs/nosuch/study.journal"
    monkeypatch.setattr(sys, "argv", ["capfloor", "worker", "--storage", journal, "--study", "nosuch"])
    with pytest.raises(SystemExit) as exit_info:
        cli.main()
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: no study journal at {journal}") and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "runs").exists()
