"""The floor report: table rows, floor.json/floor.md, the scaling PNG and the logistic fit."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from capfloor.common.errors import CapfloorError
from capfloor.configs.study import DecisionConfig, EvalBudget, SpaceConfig, StudyConfig
from capfloor.search import PAPER_CURVE, OracleBackend, run_search
from capfloor.search.report import fit_curve, report_run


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


def _oracle_study(name: str, **decision) -> StudyConfig:
    """The paper curve's oracle at 95%, searched over the curve's span of sizes."""
    base = OracleBackend().base_params
    width = (math.sqrt(PAPER_CURVE[0][0] / base), math.sqrt(PAPER_CURVE[-1][0] / base))
    return StudyConfig(
        name=name,
        tasks="oracle",
        target=0.95,
        space=SpaceConfig(base="oracle", width=width),
        eval=EvalBudget(batch_inits=5, max_inits=50),
        decision=DecisionConfig(**decision),
        seed=5,
    )


@pytest.fixture(scope="module")
def oracle_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("run")
    cfg = _oracle_study("report")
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
    assert len(data["candidates"]) == len(state.all_groups)  # the budget check's row too
    assert [c["params"] for c in data["candidates"]] == sorted(c["params"] for c in data["candidates"])
    md = (run_dir / "report" / "floor.md").read_text()
    assert md.count("\n| ") == len(state.all_groups) + 1 and "scaling.png" in md
    png = (run_dir / "report" / "scaling.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000


def test_report_of_a_non_run_dir_is_a_one_line_error(tmp_path):
    with pytest.raises(CapfloorError, match="not a search run directory"):
        report_run(tmp_path)


def _budget_run(run_dir, steps: int, target: float, seed_sd: float):
    base = OracleBackend().base_params
    width = (math.sqrt(PAPER_CURVE[0][0] / base), math.sqrt(PAPER_CURVE[-1][0] / base))
    cfg = StudyConfig(
        name="kind",
        tasks="oracle",
        target=target,
        space=SpaceConfig(base="oracle", width=width),
        eval=EvalBudget(batch_inits=5, max_inits=50),
        decision=DecisionConfig(seeds=2),
        seed=7,
    )
    spec = {"kind": "oracle", "oracle_seed": 7, "steps": steps, "seed_sd": seed_sd}
    return run_search(cfg, run_dir=run_dir, backend_spec=spec, progress=False)


def test_report_says_a_budget_bound_floor_with_both_results_and_flags_the_seed_spread(tmp_path):
    from rich.console import Console

    # 1,500 steps: doubling them lifts the largest failure far past 50%. Seeds 10 points apart.
    state = _budget_run(tmp_path, 1500, 0.5, seed_sd=0.1)
    assert state.kind == "budget_bound"
    console = Console(record=True, width=250)
    report_run(tmp_path, console=console)
    text = console.export_text()
    data = json.loads((tmp_path / "report" / "floor.json").read_text())
    assert data["floor_kind"] == "budget_bound"
    check = data["budget_check"]
    assert check["fail"]["params"] == check["check"]["params"] == state.lo.params
    assert (check["fail"]["steps"], check["check"]["steps"]) == (1500, 3000)
    assert check["fail"]["success"] < 0.5 - 0.005 <= check["check"]["success"]
    assert "floor kind: budget-bound" in text and "at 3,000 steps" in text
    md = (tmp_path / "report" / "floor.md").read_text()
    assert "floor kind: budget-bound" in md and "| 3000 |" in md
    # Each seed's success at the floor and the largest failure; a spread over the 2-point zone is flagged.
    spread = data["seed_spread"]
    floor_seeds = spread["floor"]["seed_success"]
    assert floor_seeds == data["floor"]["seed_success"] and len(floor_seeds) == 2
    assert spread["floor"]["wider_than_zone"] == (max(floor_seeds) - min(floor_seeds) > 0.02)
    flagged = spread["floor"]["wider_than_zone"] or spread["largest_fail"]["wider_than_zone"]
    assert flagged and ("WIDER than the indifference zone" in text) and "WIDER" in md


def test_report_says_a_trained_out_floor_is_capacity_bound(tmp_path):
    from rich.console import Console

    _budget_run(tmp_path, 12000, 0.95, seed_sd=0.002)
    console = Console(record=True, width=250)
    rep = report_run(tmp_path, console=console)
    assert rep.floor_kind == "capacity_bound" and rep.budget_check["check"]["steps"] == 24000
    assert "floor kind: capacity-bound up to 2x the steps" in console.export_text()
    assert not rep.seed_spread["floor"]["wider_than_zone"]


def test_report_says_the_trial_budget_stopped_the_search(tmp_path):
    """Without the planner the report would call this run 'unfinished (searching)'."""
    cfg = _oracle_study("spent", max_trainings=8)  # the bracket gets 3 (5 kept for the budget check)
    state = run_search(
        cfg, run_dir=tmp_path, backend_spec={"kind": "oracle", "oracle_seed": 5}, progress=False
    )
    assert not state.done and state.reason == "trial budget spent"
    rep = report_run(tmp_path)
    assert rep.status.startswith("stopped: trial budget spent") and "max_trainings" in rep.status
    data = json.loads((tmp_path / "report" / "floor.json").read_text())
    assert data["status"] == rep.status
