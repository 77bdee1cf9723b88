"""The floor report: table rows, floor.json/floor.md, the scaling PNG and the logistic fit."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from capfloor.errors import CapfloorError
from capfloor.report import fit_curve, report_run
from capfloor.search import PAPER_CURVE, OracleBackend, run_search
from capfloor.study import EvalBudget, SpaceConfig, StudyConfig


def test_fit_recovers_a_known_logistic_crossing():
    rng = np.random.default_rng(0)
    top, slope, mid = 0.97, 6.0, 5.0
    points = []
    for x in np.linspace(4.5, 6.5, 9):
        p = top / (1 + math.exp(-slope * (x - mid)))
        points.append((10**x, int(rng.binomial(2000, p)), 2000))
    fit = fit_curve(points, 0.9)
    true_x = mid + math.log(0.9 / (top - 0.9)) / slope
    assert fit.top == pytest.approx(top, abs=0.01)
    assert math.log10(fit.crossing_params) == pytest.approx(true_x, abs=0.03)
    assert fit_curve(points[:1], 0.9) is None


@pytest.fixture(scope="module")
def oracle_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("run")
    base = OracleBackend().base_params
    width = (math.sqrt(PAPER_CURVE[0][0] / base), math.sqrt(PAPER_CURVE[-1][0] / base))
    cfg = StudyConfig(
        name="report",
        tasks="oracle",
        target=0.95,
        space=SpaceConfig(base="oracle", width=width),
        eval=EvalBudget(batch_inits=5, max_inits=50),
        seed=5,
    )
    state = run_search(
        cfg, run_dir=run_dir, backend_spec={"kind": "oracle", "oracle_seed": 5}, progress=False
    )
    return run_dir, state


def test_report_files_describe_the_floor(oracle_run):
    from rich.console import Console

    run_dir, state = oracle_run
    console = Console(record=True, width=200)
    rep = report_run(run_dir, console=console)
    text = console.export_text()
    assert "FLOOR" in text and "largest fail below" in text and "floor " in text
    data = json.loads((run_dir / "report" / "floor.json").read_text())
    assert data["floor"]["params"] == state.floor.params == rep.floor["params"]
    assert data["floor"]["seeds"] == 3 and data["floor"]["success"] >= 0.95 - 0.005
    assert data["bracket"]["ratio"] <= 1.25 and data["bracket"]["fail_params"] == state.lo.params
    assert set(data["floor"]["per_suite"]) == {"spatial", "object", "goal", "long"}
    assert data["fit"]["crossing_params"] and 0.3e6 < data["fit"]["crossing_params"] < 0.9e6
    assert len(data["candidates"]) == len(state.groups)
    assert [c["params"] for c in data["candidates"]] == sorted(c["params"] for c in data["candidates"])
    md = (run_dir / "report" / "floor.md").read_text()
    assert md.count("\n| ") == len(state.groups) + 1 and "scaling.png" in md
    png = (run_dir / "report" / "scaling.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000


def test_report_of_a_non_run_dir_is_a_one_line_error(tmp_path):
    with pytest.raises(CapfloorError, match="not a search run directory"):
        report_run(tmp_path)
