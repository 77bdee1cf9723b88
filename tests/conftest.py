"""Test-wide settings.

With ``CAPFLOOR_NO_SKIP=1`` (set by ``make test`` and so by CI) a skipped test fails: a missing
simulator or PostgreSQL server on CI must show as red, not as a quiet skip.
"""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if os.environ.get("CAPFLOOR_NO_SKIP") == "1" and report.skipped and not hasattr(report, "wasxfail"):
        report.outcome = "failed"
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else report.longrepr
        report.longrepr = f"skipped under CAPFLOOR_NO_SKIP=1: {reason}"
