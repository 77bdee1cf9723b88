"""capfloor sweep: the plan (shared trainings, teachers first), the report's statistics, and a real
end-to-end sweep on tabletop that resumes without retraining."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from capfloor.common.errors import CapfloorError
from capfloor.common.stats import paired_comparison, wilson_interval
from capfloor.sweep.config import (
    apply_sweep_overrides,
    build_plan,
    format_plan,
    load_sweep,
    select_variants,
    sweep_from_dict,
)
from capfloor.sweep.report import build_sweep_report

TWO = "_shared_ids:tabletop_goal_two"


def _sweep(**changes) -> dict:
    data = {
        "name": "t",
        "tasks": TWO,
        "figure": "Table II",
        "seeds": [0, 1],
        "baseline": "base",
        "model": "minerva-0.09m",
        "head": "l1",
        "train": {"dataset": "nowhere", "steps": 10, "batch_size": 4},
        "eval": {"episodes": 3},
        "variants": [
            {"name": "base", "paper": 95.6},
            {"name": "chunking", "eval": {"strategy": "chunking", "horizon": 2}},
            {"name": "probe", "eval": {"permute_tasks": "rotate"}},
            {"name": "chunk_8", "model_overrides": {"chunk_size": 8}},
            {"name": "teacher", "model": "minerva-0.24m", "seeds": [0], "compare": False},
            {"name": "student", "teacher": "variant:teacher", "seeds": [1]},
        ],
    }
    data.update(changes)
    return data


def test_variants_that_differ_only_in_evaluation_share_one_training_per_seed():
    plan = build_plan(sweep_from_dict(_sweep()))
    by_variants = {t.variants: t for t in plan.trainings}
    assert sorted(len(t.variants) for t in plan.trainings) == [1, 1, 1, 1, 3, 3]
    assert {t.seed for t in plan.trainings if t.variants == ("base", "chunking", "probe")} == {0, 1}
    teacher, student = by_variants[("teacher",)], by_variants[("student",)]
    assert student.teacher_key == teacher.key and student.train["teacher"] == f"training:{teacher.key}"
    order = [t.key for t in plan.trainings]
    assert order.index(teacher.key) < order.index(student.key)  # teachers train first
    assert by_variants[("chunk_8",)].train["model"]["chunk_size"] == 8
    # 6 variants' evaluations: 2 seeds each but teacher and student (1): 10 evals of 2 tasks x 3 inits
    assert len(plan.evals) == 10 and plan.rollouts == 60
    assert len({e.key for e in plan.evals}) == 10
    text = format_plan(plan)
    assert "6 training(s)" in text and "60 rollouts" in text and "estimate:" in text


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"baseline": "nope"}, "baseline 'nope' is not a variant"),
        ({"typo": 1}, r"unknown field\(s\) \['typo'\]"),
        ({"variants": [{"name": "base", "eval": {"strategy": "chunking", "candidates": 3}}]}, "candidates"),
        ({"variants": [{"name": "base", "teacher": "variant:ghost"}]}, "names no variant"),
        ({"variants": [{"name": "base", "scale": {"depth": 2}}]}, "scale keys"),
        ({"variants": [{"name": "base"}, {"name": "base"}]}, "appear twice"),
        ({"seeds": []}, "seeds"),
        # a typo in a training field is refused when the file is read, not when its training starts
        ({"train": {"dataset": "data/tabletop", "stepz": 6000}}, r"train: unknown field\(s\) \['stepz'\]"),
        ({"variants": [{"name": "base", "train": {"bach_size": 8}}]}, r"variant base: train: .*'bach_size'"),
    ],
)
def test_bad_sweep_files_are_one_line_errors(changes, match):
    with pytest.raises(CapfloorError, match=match) as err:
        sweep_from_dict(_sweep(**changes))
    assert "\n" not in str(err.value)


def test_a_teacher_of_another_chunk_length_is_refused_before_training():
    rows = [{"name": "t"}, {"name": "base", "teacher": "variant:t", "model_overrides": {"chunk_size": 8}}]
    with pytest.raises(CapfloorError, match="teacher t differs in chunk_size"):
        build_plan(sweep_from_dict(_sweep(variants=rows)))


def _compact(outcomes, suites=("s",)):
    """A compact result: task i of suite suites[i % len], init j, success outcomes[i][j]."""
    rollouts = [[t, i, int(ok)] for t, row in enumerate(outcomes) for i, ok in enumerate(row)]
    return {
        "taskset": "x",
        "names": {str(t): f"task{t}" for t in range(len(outcomes))},
        "suites": {str(t): suites[t % len(suites)] for t in range(len(outcomes))},
        "rollouts": rollouts,
        "left_out": {},
    }


def test_report_gives_wilson_intervals_the_seed_band_and_a_paired_mcnemar_test():
    worse = {"name": "worse", "eval": {"strategy": "chunking", "horizon": 4}}
    cfg = sweep_from_dict(_sweep(variants=[{"name": "base"}, worse]))
    plan = build_plan(cfg)
    key = {(e.variant, e.seed): e.key for e in plan.evals}
    base0 = [[True] * 10, [True] * 8 + [False] * 2]  # 18/20
    base1 = [[True] * 9 + [False], [True] * 7 + [False] * 3]  # 16/20
    worse0 = [[False] * 5 + [True] * 5, [True] * 8 + [False] * 2]  # 13/20, loses 5 of base0's wins
    worse1 = [[False] * 4 + [True] * 5 + [False], [True] * 7 + [False] * 3]  # 12/20
    results = {
        key[("base", 0)]: _compact(base0),
        key[("base", 1)]: _compact(base1),
        key[("worse", 0)]: _compact(worse0),
        key[("worse", 1)]: _compact(worse1),
    }
    results[key[("base", 0)]]["left_out"] = {"task9": "no demos in the training dataset"}
    report = build_sweep_report(cfg, plan, results)
    base, worse = report.rows
    assert base.left_out == {"task9": "no demos in the training dataset"} and not worse.left_out
    assert base.per_seed == {0: 0.9, 1: 0.8} and base.success == pytest.approx(0.85)
    assert base.ci95 == wilson_interval(34, 40) and base.n == 40
    assert report.band == (0.8, 0.9) and report.band_half == pytest.approx(0.05)
    flat = lambda rows: [x for r in rows for x in r]  # noqa: E731
    expected = paired_comparison(flat(worse0) + flat(worse1), flat(base0) + flat(base1))
    assert worse.diff["only_a"] == expected.only_a == 0 and worse.diff["only_b"] == expected.only_b == 9
    assert worse.diff["p_value"] == pytest.approx(2 * 0.5**9)  # exact McNemar: all 9 discordant one way
    assert worse.diff["mean_diff"] == pytest.approx(0.625 - 0.85)
    assert worse.beyond_band is True
    lo, hi = worse.diff["ci95"]
    assert lo < -9 / 40 < hi < 0


def test_paired_comparison_interval_and_test_by_hand():
    a = [True] * 6 + [False] * 4
    b = [True] * 3 + [False] * 3 + [True] * 1 + [False] * 3  # a-only 3, b-only 1
    cmp = paired_comparison(a, b)
    assert (cmp.only_a, cmp.only_b, cmp.diff) == (3, 1, pytest.approx(0.2))
    assert cmp.p_value == pytest.approx(0.625)  # 2 * P(X >= 3), X ~ Bin(4, 1/2)
    half = 1.96 * math.sqrt(4 - 4 / 10) / 10
    assert cmp.ci95 == pytest.approx((0.2 - half, 0.2 + half))


def test_a_part_of_a_sweep_keeps_its_baseline_and_teacher_and_set_rescales_it():
    cfg = sweep_from_dict(_sweep())
    part = select_variants(cfg, ["student", "chunk_8"])
    assert [v.name for v in part.variants] == ["base", "chunk_8", "teacher", "student"]
    whole = {t.key for t in build_plan(cfg).trainings}
    assert {t.key for t in build_plan(select_variants(cfg, ["student"])).trainings} < whole  # same keys
    with pytest.raises(CapfloorError, match="no such variant .*one of: base, chunking"):
        select_variants(cfg, ["chunk_9"])
    small = apply_sweep_overrides(cfg, ["seeds=[0]", "train.steps=20", "eval.episodes=1"])
    plan = build_plan(small)
    assert {t.seed for t in plan.trainings} == {0, 1}  # the student names its own seed
    assert all(t.train["steps"] == 20 for t in plan.trainings) and plan.rollouts == 2 * 6
    assert not {t.key for t in plan.trainings} & whole  # another budget is another training
    for bad, match in (("trian.steps=3", "not a section"), ("seeds=[-1]", "seeds"), ("x", "KEY=VALUE")):
        with pytest.raises(CapfloorError, match=match):
            apply_sweep_overrides(cfg, [bad])


def test_dry_run_marks_what_is_finished_here_or_in_another_sweep_and_estimates_the_rest(tmp_path):
    from capfloor.sweep.runner import finished_jobs, trained_steps

    plan = build_plan(sweep_from_dict(_sweep()))
    run, other = tmp_path / "t", tmp_path / "other"
    first = plan.trainings[0]
    (run / "trainings" / first.key).mkdir(parents=True)
    (run / "trainings" / first.key / "done.json").write_text("{}")
    (other / "trainings" / plan.trainings[1].key).mkdir(parents=True)  # no done.json: not finished
    ev = plan.evals[0]
    (other / "evals").mkdir()
    (other / "evals" / f"{ev.key}.json").write_text("{}")
    done = finished_jobs(plan, run)
    assert done == {first.key: str(run), ev.key: str(other)}
    train_h, eval_h = plan.hours()
    left_train, left_eval = plan.hours(frozenset(done))
    steps = int(first.train["steps"]) / plan.config.throughput.train_steps_per_s / 3600
    assert math.isclose(train_h - left_train, steps) and 0 < left_eval < eval_h
    text = format_plan(plan, done)
    assert f"{first.key}" in text and f"[done: {run}]" in text and f"[{ev.rollouts} done]" in text
    assert "estimate of what is left:" in text
    # a cut-off training resumes from its checkpoint: only its remaining steps are estimated
    second = plan.trainings[1]
    (run / "trainings" / second.key / "state").mkdir(parents=True)
    (run / "trainings" / second.key / "state" / "state.json").write_text(json.dumps({"step": 4}))
    (run / "trainings" / "unplanned" / "state").mkdir(parents=True)  # not in the plan: ignored
    (run / "trainings" / "unplanned" / "state" / "state.json").write_text(json.dumps({"step": 4}))
    trained = trained_steps(plan, run)
    assert trained == {second.key: 4}
    resumed_train, _ = plan.hours(frozenset(done), trained)
    assert math.isclose(left_train - resumed_train, 4 / plan.config.throughput.train_steps_per_s / 3600)
    assert "[resumes at step 4]" in format_plan(plan, done, trained)


def test_every_shipped_sweep_file_loads():
    files = sorted(Path("studies/paper").glob("*.yaml"))
    names = {f.stem for f in files}
    paper = {"seed_band", "ablations", "inference", "probe", "libero_90", "robustness"}
    assert paper | {f"tabletop_{n}" for n in paper} <= names
    for f in files:
        cfg = load_sweep(f)
        assert cfg.figure and cfg.throughput.source
        if cfg.tasks == "tabletop":
            build_plan(cfg)  # resolves every model and evaluation option


@pytest.mark.slow
def test_a_sweep_runs_end_to_end_resumes_and_reports(tmp_path, monkeypatch):
    """Real demos, trainings and rollouts on two tabletop tasks (about two minutes on two cores)."""
    from capfloor.sweep import load_sweep_results, run_sweep
    from capfloor.sweep.report import report_sweep
    from capfloor.sweep.runner import finished_jobs

    monkeypatch.setenv("CAPFLOOR_CACHE", str(tmp_path / "cache"))
    data = _sweep(
        train={"dataset": str(tmp_path / "demos"), "steps": 4, "batch_size": 4, "checkpoint_every": 4},
        demos={"episodes_per_task": 2},
        eval={"episodes": 2},
        variants=[{"name": "base"}, {"name": "probe", "eval": {"permute_tasks": "rotate"}}],
        seeds=[0],
    )
    cfg = sweep_from_dict(data)
    run = tmp_path / "run"
    run_sweep(cfg, run, progress=False)
    assert len(list((run / "trainings").iterdir())) == 1 and len(list((run / "evals").iterdir())) == 2
    stamp = {p: p.stat().st_mtime_ns for p in (run / "evals").iterdir()}
    assert "0.0 h training + 0.0 h evaluation" in format_plan(
        build_plan(cfg), finished_jobs(build_plan(cfg), run)
    )
    run_sweep(cfg, run, progress=False)  # resume: nothing to do
    assert {p: p.stat().st_mtime_ns for p in (run / "evals").iterdir()} == stamp
    _, plan, results = load_sweep_results(run)
    assert set(results) == {e.key for e in plan.evals}
    report = report_sweep(run)
    assert [r.n for r in report.rows] == [4, 4]
    written = json.loads((run / "report" / "sweep.json").read_text())
    assert written["variants"][1]["diff_vs_baseline"]["n"] == 4
    assert (run / "report" / "sweep.png").is_file() and "McNemar" in (run / "report" / "sweep.md").read_text()
    # another sweep beside it evaluates the same training without training it again, and its parts
    # (--variants) run one after the other end in one report
    chunking = {"strategy": "chunking", "horizon": 2, "runtime": "onnx"}
    rows = [*data["variants"], {"name": "chunking", "eval": chunking}]
    twin = sweep_from_dict({**data, "name": "t2", "variants": rows})
    other = tmp_path / "t2"
    run_sweep(select_variants(twin, ["probe"]), other, progress=False)
    (key,) = [p.name for p in (run / "trainings").iterdir()]
    assert (other / "trainings" / key).is_symlink()
    assert (other / "trainings" / key).resolve() == (run / "trainings" / key).resolve()
    for ev in build_plan(twin).evals:  # base and probe: the first sweep's rollouts, copied
        if ev.variant != "chunking":
            mine, theirs = (d / "evals" / f"{ev.key}.json" for d in (other, run))
            assert mine.read_text() == theirs.read_text()
    run_sweep(select_variants(twin, ["chunking"]), other, progress=False)
    assert [v.name for v in load_sweep_results(other)[0].variants] == ["base", "probe", "chunking"]
    (onnx,) = [e for e in build_plan(twin).evals if e.variant == "chunking"]
    assert json.loads((other / "evals" / f"{onnx.key}.json").read_text())["options"]["runtime"] == "onnx"
    assert [r.n for r in report_sweep(other).rows] == [4, 4, 4]


def test_capfloor_worker_recognises_a_sweep_study(tmp_path):
    import optuna

    from capfloor.search import open_storage
    from capfloor.sweep import is_sweep_study, run_sweep_worker
    from capfloor.sweep.runner import ATTR_SWEEP

    journal = str(tmp_path / "study.journal")
    sweep = optuna.create_study(study_name="s", storage=open_storage(journal, tmp_path))
    sweep.set_user_attr(ATTR_SWEEP, sweep_from_dict(_sweep()).to_dict())
    optuna.create_study(study_name="search", storage=open_storage(journal, tmp_path))
    assert is_sweep_study(journal, "s") and not is_sweep_study(journal, "search")
    assert not is_sweep_study(journal, "missing")
    assert run_sweep_worker(journal, "s", tmp_path) == 0  # nothing enqueued: returns at once
    with pytest.raises(CapfloorError, match="is not a sweep"):
        run_sweep_worker(journal, "search", tmp_path)
