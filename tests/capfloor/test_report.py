"""The floor report: table rows, floor.json/floor.md, the scaling PNG and the logistic fit, in seed terms."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from capfloor.common.errors import CapfloorError
from capfloor.configs.study import DecisionConfig, EvalBudget, SpaceConfig, StudyConfig
from capfloor.search import PAPER_CURVE, OracleBackend, TrialRecord, run_search
from capfloor.search.report import build_report, fit_curve, load_run, report_run, to_markdown
from capfloor.search.statistics import SeedRate, SeedTest


def test_fit_recovers_a_known_logistic_crossing():
    rng = np.random.default_rng(0)
    top, slope, mid = 0.97, 6.0, 5.0
    points = []
    for x in np.linspace(4.5, 6.5, 9):
        p = top / (1 + math.exp(-slope * (x - mid)))
        points.append((10**x, rng.binomial(2000, p) / 2000, 2))  # (params, seed mean, seeds)
    fit = fit_curve(points, 0.9)
    true_x = mid + math.log(0.9 / (top - 0.9)) / slope
    assert fit.top == pytest.approx(top, abs=0.01)
    assert math.log10(fit.crossing_params) == pytest.approx(true_x, abs=0.03)
    assert fit_curve(points[:1], 0.9) is None


def test_fit_to_seed_means_reaches_the_largest_size():
    # The quick demo's seed means (AVX2, issue 29): 0.54M scored 60% on its one seed. Fitted to pooled
    # rollouts, the logistic levelled off near 40%, under the two-seed sizes evaluated in full.
    points = [
        (0.034e6, 0.0, 1),
        (0.122e6, 0.23, 2),
        (0.236e6, 0.248, 2),
        (0.357e6, 0.43, 2),
        (0.54e6, 0.60, 1),
    ]
    fit = fit_curve(points, 0.3)
    assert float(fit(0.54e6)) == pytest.approx(0.60, abs=0.05)
    assert 0.122e6 < fit.crossing_params < 0.357e6
    # each size weighs by its seeds: a third seed at 0.357M pulls the curve towards it
    heavier = fit_curve([*points[:3], (0.357e6, 0.43, 6), points[4]], 0.3)
    assert abs(float(heavier(0.357e6)) - 0.43) < abs(float(fit(0.357e6)) - 0.43)


def _seed_record(number, seed, k, n, rule, key=None, role="search"):
    return TrialRecord(
        number=number,
        state="complete",
        key=key or f"{number:04d}",
        knobs={"width": 0.5},
        seed=seed,
        role=role,
        params=122_000,
        vision_params=73_000,
        head_params=49_000,
        successes=k,
        rollouts=n,
        success=k / n,
        per_suite={"tabletop_pick": [k, n]},
        verdict="pass" if k / n >= 0.3 else "fail",
        rule=rule,
        steps=1500,
    )


def _quick_study(**decision) -> StudyConfig:
    """The quick study's decision protocol (target 30%, indifference 0.1, 2 to 4 seeds) at SD 0.12."""
    return StudyConfig(
        name="seeds",
        tasks="oracle",
        target=0.3,
        space=SpaceConfig(base="oracle", width=(0.1, 1.0)),
        train={"steps": 1500},
        decision=DecisionConfig(
            indifference=0.1, seeds=2, max_seeds=4, seed_sd=0.12, budget_check=0, **decision
        ),
    )


def test_report_shows_each_seed_the_seed_mean_its_interval_and_sd():
    """Issue 29's 0.122M: seed 0 at 2/20 (stopped early), seed 1 at 36/100. Pooled that is 31.7%; the
    seed mean is 23%, and the size is no floor on those counts."""
    cfg = _quick_study()
    records = [_seed_record(0, 0, 2, 20, "sprt"), _seed_record(1, 1, 36, 100, "budget", role="confirm")]
    rep = build_report(cfg, records)
    (row,) = rep.candidates
    assert [(s["seed"], s["successes"], s["rollouts"], s["full"]) for s in row["seed_rates"]] == [
        (0, 2, 20, False),
        (1, 36, 100, True),
    ]
    assert row["seed_mean"] == pytest.approx((0.1 + 0.36) / 2)
    rates = [SeedRate(0, 0.1, 2, 20, False), SeedRate(1, 0.36, 36, 100)]
    _, low, high = SeedTest(0.3, 0.1, 0.12).interval(rates)
    assert row["seed_interval"] == pytest.approx([low, high]) and low < 0.2 and high > 0.3
    assert row["seed_sd_assumed"] == 0.12 and row["seed_sd_measured"] is None  # one seed evaluated in full
    assert row["pass_fraction"] == 0.5 and not row["decided"]
    assert row["pooled_success"] == pytest.approx(38 / 120)
    assert rep.floor is None and row["status"] == "largest fail below"  # leaning below, undecided
    assert row["success"] == row["seed_mean"] and row["success_low"] == row["seed_interval"][0]
    # The old rule decided on the pooled rate: its report says so, the seed terms beside it.
    pooled = build_report(_quick_study(rule="pooled"), records).candidates[0]
    assert pooled["success"] == pytest.approx(38 / 120) and pooled["seed_mean"] == row["seed_mean"]
    md = to_markdown(rep)
    assert "seed 0: 10.0% (20, stopped early); seed 1: 36.0% (100)" in md
    assert "| 23.0 [" in md and "| - (12.0) | 1/2 |" in md and "not measured yet" in md

    # The seed stopped early is evaluated on the rest of the init states (the same training, an
    # ``extend`` trial): one seed in the table, its first stop shown, and the SD measured on both seeds.
    records.append(_seed_record(2, 0, 12, 100, "budget", key="0000", role="extend"))
    rep = build_report(cfg, records)
    (row,) = rep.candidates
    assert [s["rollouts"] for s in row["seed_rates"]] == [100, 100] and row["seeds"] == 2
    assert row["seed_rates"][0]["stopped_early_at"] == 20 and row["trials"] == [0, 1, 2]
    rollout_var = np.mean([(k + 0.5) / 101 * (1 - (k + 0.5) / 101) / 100 for k in (12, 36)])
    sd = math.sqrt(np.var([0.12, 0.36], ddof=1) - rollout_var)
    assert row["seed_sd_measured"] == pytest.approx(sd) and sd > 0.12
    assert rep.trainings == 2 and rep.rollouts == 200  # the extend's rollouts include the first 20
    assert rep.seed_sd["measured"] == pytest.approx(sd) and rep.seed_sd["assumed"] == 0.12
    assert rep.seed_sd["measured_above_assumed"] and rep.seed_sd["sizes"] == 1
    md = to_markdown(rep)
    assert "seed 0: 12.0% (20, stopped early -> 100); seed 1: 36.0% (100)" in md
    assert f"| {100 * sd:.1f} (12.0) |" in md and "MEASURED ABOVE ASSUMED" in md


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
    floor = data["floor"]
    assert floor["seeds"] == 3 and floor["decided"] and floor["success"] == floor["seed_mean"]
    assert floor["seed_interval"][0] <= floor["seed_mean"] <= floor["seed_interval"][1]
    assert len(floor["seed_rates"]) == 3 and floor["pass_fraction"] * 3 == round(floor["pass_fraction"] * 3)
    assert data["seed_sd"]["assumed"] == floor["seed_sd_assumed"] and data["rule"] == "seeds"
    assert "averaged over training seeds" in text and "seed mean" in text
    assert data["bracket"]["ratio"] <= 1.25 and data["bracket"]["fail_params"] == state.lo.params
    assert set(data["floor"]["per_suite"]) == {"spatial", "object", "goal", "long"}
    assert data["fit"]["crossing_params"] and 0.3e6 < data["fit"]["crossing_params"] < 0.9e6
    assert len(data["candidates"]) == len(state.all_groups)  # the budget check's row too
    assert [c["params"] for c in data["candidates"]] == sorted(c["params"] for c in data["candidates"])
    md = (run_dir / "report" / "floor.md").read_text()
    assert md.count("\n| ") == len(state.all_groups) + 1 and "scaling.png" in md
    png = (run_dir / "report" / "scaling.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000


def test_report_says_when_the_floor_and_the_failure_below_it_are_both_inside_the_zone(oracle_run, tmp_path):
    from rich.console import Console

    # The paper curve is flat above 0.54M (0.6 points a 1.25x step, seeds 1 point apart): here the
    # 95% +- 1 zone holds both ends of the closed bracket (0.696M passes at 95.8%, 0.601M fails at
    # 94.3%, though its true mean is 95.4%), and which of the two passes is noise.
    cfg = _oracle_study("zone", budget_check=0.0)
    state = run_search(
        cfg, run_dir=tmp_path, backend_spec={"kind": "oracle", "oracle_seed": 17}, progress=False
    )
    console = Console(record=True, width=250)
    report_run(tmp_path, console=console)
    spread = json.loads((tmp_path / "report" / "floor.json").read_text())["seed_spread"]
    means = (spread["floor"]["seed_mean"], spread["largest_fail"]["seed_mean"])
    assert means == pytest.approx((state.floor.mean, state.lo.mean))
    assert spread["bracket_in_zone"] and all(0.94 < m < 0.96 for m in means)
    assert "both lie INSIDE the indifference zone (94.0-96.0%)" in console.export_text()
    assert "INSIDE the indifference zone" in (tmp_path / "report" / "floor.md").read_text()
    # The fixture's failure scored 92.1%, below the zone: nothing to say.
    run_dir, state = oracle_run
    assert state.lo.mean < 0.94
    assert not report_run(run_dir, console=Console(record=True, width=250)).seed_spread["bracket_in_zone"]
    assert "INSIDE the indifference zone" not in (run_dir / "report" / "floor.md").read_text()


def test_report_of_a_non_run_dir_is_a_one_line_error(tmp_path):
    with pytest.raises(CapfloorError, match="not a search run directory"):
        report_run(tmp_path)


def _budget_run(run_dir, steps: int, target: float, seed_sd: float, assumed_sd: float | None = None):
    """The paper curve's oracle at ``steps``, its seeds ``seed_sd`` apart; ``assumed_sd`` the SD the
    seed test assumes (default: the one measured at ``steps``)."""
    base = OracleBackend().base_params
    width = (math.sqrt(PAPER_CURVE[0][0] / base), math.sqrt(PAPER_CURVE[-1][0] / base))
    cfg = StudyConfig(
        name="kind",
        tasks="oracle",
        target=target,
        space=SpaceConfig(base="oracle", width=width),
        eval=EvalBudget(batch_inits=5, max_inits=50),
        decision=DecisionConfig(seeds=2, seed_sd=assumed_sd),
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
    assert check["fail"]["seed_mean"] < 0.5 <= check["check"]["seed_mean"]
    assert check["fail"]["decided"] and check["check"]["decided"]
    assert "floor kind: budget-bound" in text and "at 3,000 steps" in text
    md = (tmp_path / "report" / "floor.md").read_text()
    assert "floor kind: budget-bound" in md and "| 3000 |" in md
    # Each seed's success at the floor and the largest failure; a spread over the 2-point zone is flagged.
    # Seeds 10 points apart cannot tell 49% from 51% (indifference 0.01): the seed test adds seeds up to
    # max_seeds (3) and the leaning decides there.
    spread = data["seed_spread"]
    floor_seeds = spread["floor"]["seed_success"]
    assert floor_seeds == data["floor"]["seed_success"] == [r.success for r in state.floor.records]
    assert 2 <= len(floor_seeds) <= 3 and len(data["floor"]["seed_rates"]) == len(floor_seeds)
    assert spread["floor"]["wider_than_zone"] == (max(floor_seeds) - min(floor_seeds) > 0.02)
    flagged = spread["floor"]["wider_than_zone"] or spread["largest_fail"]["wider_than_zone"]
    assert flagged and ("WIDER than the indifference zone" in text) and "WIDER" in md


def test_report_says_a_trained_out_floor_is_capacity_bound(tmp_path):
    from rich.console import Console

    # Seeds 0.2 points apart, and the seed test told so: at the 1-point SD measured at 12,000 steps,
    # sizes at 95% +- 1 need every seed and the trial budget runs out before the check.
    _budget_run(tmp_path, 12000, 0.95, seed_sd=0.002, assumed_sd=0.002)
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


def test_report_of_the_quick_study_on_the_oracle_draws_seeds_and_a_curve_through_the_seed_means(tmp_path):
    """The quick study's protocol (studies/tabletop.yaml, the budget check on) on the oracle at 1,500
    steps, 100 rollouts a seed."""
    from rich.console import Console

    cfg = StudyConfig(
        name="quick",
        tasks="oracle",
        target=0.3,
        space=SpaceConfig(base="oracle", width=(0.1, 1.0), anchors=(0.1, 1.0)),
        eval=EvalBudget(batch_inits=1, max_inits=5),
        decision=DecisionConfig(indifference=0.1, seeds=2, max_seeds=4, resolution=2.0, max_trainings=12),
        train={"steps": 1500},
    )
    spec = {"kind": "oracle", "steps": 1500, "n_init_states": 5, "tasks_per_suite": 5}
    state = run_search(cfg, run_dir=tmp_path, backend_spec=spec, progress=False)
    console = Console(record=True, width=200)
    report_run(tmp_path, console=console)
    text = console.export_text()
    data = json.loads((tmp_path / "report" / "floor.json").read_text())
    assert data["floor"]["params"] == state.floor.params and data["floor"]["seeds"] >= 2
    for c in data["candidates"]:
        assert len(c["seed_rates"]) == c["seeds"] and c["rollouts"] == sum(
            s["rollouts"] for s in c["seed_rates"]
        )
        assert c["seed_mean"] == pytest.approx(np.mean([s["success"] for s in c["seed_rates"]]))
    extended = [s for c in data["candidates"] for s in c["seed_rates"] if s["stopped_early_at"] is not None]
    assert extended and all(s["full"] and s["stopped_early_at"] < s["rollouts"] for s in extended)
    assert "->" in text and "stopped early ->" in (tmp_path / "report" / "floor.md").read_text()
    # A training counts once: an extend trial evaluates a training again.
    assert data["trainings"] == len({r.key for g in state.all_groups for r in g.records})
    assert data["trainings"] < len([r for r in load_run(tmp_path)[1] if r.state == "complete"])
    # The curve is fitted to the seed means at the floor's budget (not the budget check's 3,000 steps)
    # and reaches the largest size's.
    main = [c for c in data["candidates"] if c["budget"] == 1.0]
    assert len(main) < len(data["candidates"])
    largest = max(main, key=lambda c: c["params"])
    fit = fit_curve([(c["params"], c["seed_mean"], c["seeds"]) for c in main], 0.3)
    assert data["fit"]["top"] == pytest.approx(fit.top)
    assert float(fit(largest["params"])) == pytest.approx(largest["seed_mean"], abs=0.05)
    png = (tmp_path / "report" / "scaling.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000


def test_a_moved_run_finds_its_floor_export_again(tmp_path, monkeypatch):
    # latency.json records the export as the search saw it, "runs/libero_cpu/floor/onnx"; a run folder
    # copied elsewhere lost the export's size and named a path that was not there.
    import json

    from capfloor.search.entry import floor_latency_of

    run = tmp_path / "copied" / "libero_cpu"
    (run / "floor" / "onnx").mkdir(parents=True)
    recorded = {
        "checkpoint": "runs/libero_cpu/trials/0002/train/checkpoint",
        "onnx_export": "runs/libero_cpu/floor/onnx",
        "onnx_int8_export": "runs/libero_cpu/floor/onnx_int8",  # not in the copy: left as recorded
    }
    (run / "floor" / "latency.json").write_text(json.dumps(recorded))
    monkeypatch.chdir(tmp_path)
    ckpt = run / "trials" / "0002" / "train" / "checkpoint"
    latency = floor_latency_of(run, ckpt)
    assert latency["onnx_export"] == str(run / "floor" / "onnx")
    assert latency["onnx_int8_export"] == "runs/libero_cpu/floor/onnx_int8"
    assert floor_latency_of(run, run / "trials" / "0003" / "train" / "checkpoint") is None
    (tmp_path / "runs" / "libero_cpu" / "floor" / "onnx").mkdir(parents=True)  # where the search ran
    assert floor_latency_of(run, ckpt)["onnx_export"] == "runs/libero_cpu/floor/onnx"
