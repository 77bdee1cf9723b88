"""Study files load into typed dataclasses; bad fields and targets give one-line errors."""

from __future__ import annotations

import subprocess
import sys

import pytest

from capfloor.common.errors import CapfloorError
from capfloor.configs.study import STUDIES_DIR, apply_overrides, load_study, resolve_study, study_from_dict


def _one_line_error(tmp_path, text: str) -> str:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(CapfloorError) as err:
        load_study(path)
    message = str(err.value)
    assert "\n" not in message
    assert message.startswith("bad.yaml: ")
    return message


@pytest.mark.parametrize("name", sorted(p.stem for p in STUDIES_DIR.glob("*.yaml")))
def test_shipped_studies_load(name):
    cfg = load_study(name)
    assert cfg.name == name
    assert 0 < cfg.target < 1
    low, high = cfg.space.width
    assert all(low <= a <= high for a in cfg.space.first_anchors())


def test_libero_study_is_the_papers_protocol():
    cfg = load_study("libero")
    assert cfg.target == 0.95 and cfg.eval.max_inits == 50 and cfg.train["batch_size"] == 128
    assert 90_000 <= cfg.train["steps"] <= 120_000
    assert cfg.decision.seeds == 3 and cfg.decision.indifference == 0.01
    # A 2x bracket (the curve is flat at 95%: 1.25x steps are decided on noise), a 1.25x head_width probe.
    assert cfg.decision.resolution == 2.0 and cfg.decision.probe_step == 1.25


@pytest.mark.libero
def test_the_libero_cpu_study_renders_at_64_px_without_msaa_and_trains_with_its_budget_check_on():
    from capfloor.search.train_eval import TrainEvalBackend

    cfg = load_study("libero_cpu")
    assert cfg.tasks == "libero_object_noaa" and cfg.demos["resolution"] == 64 and cfg.demos["workers"] == 2
    assert cfg.decision.budget_check == 2.0 and cfg.decision.rule == "seeds"
    backend = TrainEvalBackend(cfg)
    ends = [backend.describe({"width": w}) for w in cfg.space.first_anchors()]
    assert [round(c.params / 1e6, 3) for c in ends] == [0.033, 0.538]
    model = backend._model_config({"width": 1.0})
    assert (model.image_size, model.crop_size) == (72, 64)  # from the demos' 64 px, not LIBERO's 128


@pytest.mark.parametrize(
    "text, expected",
    [
        ("name: x\ntasks: tabletop\ntarget: 0\n", "target=0 "),
        ("name: x\ntasks: tabletop\ntarget: 1.5\n", "target=1.5 "),
        ("name: x\ntasks: tabletop\ntarget: -0.2\n", "target=-0.2 "),
        ("name: x\ntasks: tabletop\ntarget: high\n", "target='high' "),
        ("name: x\ntasks: tabletop\ntarget: 0.9\ncolour: red\n", "unknown field 'colour'"),
        ("name: x\ntasks: tabletop\ntarget: 0.9\nspace: {widht: [0.1, 1]}\n", "unknown field space.widht"),
        ("name: x\ntasks: tabletop\ntarget: 0.9\nspace: {width: [1.0, 0.1]}\n", "space.width=[1.0, 0.1]"),
        ("name: x\ntasks: tabletop\ntarget: 0.9\nspace: {width: [0.1, 1], anchors: [2]}\n", "space.anchors"),
        ("name: x\ntasks: tabletop\ntarget: 0.9\nspace: {channel_multiple: 0}\n", "space.channel_multiple=0"),
        ("name: x\ntasks: tabletop\ntarget: 0.9\ndecision: {resolution: 1.0}\n", "decision.resolution=1.0"),
        ("name: x\ntasks: tabletop\ntarget: 0.9\ndecision: {seeds: 0}\n", "decision.seeds=0"),
        (
            "name: x\ntasks: tabletop\ntarget: 0.9\neval: {batch_inits: 9, max_inits: 3}\n",
            "eval.batch_inits=9",
        ),
        ("name: x\ntasks: tabletop\n", "missing field 'target'"),
        ("name: x\ntasks: [tabletop\n", "not valid YAML at line"),
        ("- just a list\n", "must hold a mapping"),
    ],
)
def test_bad_study_files_give_one_line_errors(tmp_path, text, expected):
    assert expected in _one_line_error(tmp_path, text)


def test_target_one_is_refused_with_a_one_line_error():
    # No finite number of rollouts shows p = 1, and the sequential test needs room above the target.
    with pytest.raises(CapfloorError, match="target=1.0 cannot be shown by any finite number") as err:
        study_from_dict({"name": "x", "tasks": "tabletop", "target": 1})
    assert "\n" not in str(err.value)
    with pytest.raises(CapfloorError, match="target=1.0 cannot be shown"):
        resolve_study(None, "tabletop").with_overrides(target=1.0)


def test_a_new_target_carries_the_studys_zone_over_in_standard_deviations():
    cfg = resolve_study(None, "tabletop")  # indifference 0.1 at target 0.3
    assert cfg.target == 0.3 and cfg.decision.indifference == 0.1
    high = cfg.with_overrides(target=0.95)
    assert high.decision.indifference == pytest.approx(0.1 * (0.95 * 0.05 / (0.3 * 0.7)) ** 0.5)
    assert cfg.with_overrides(target=0.95, indifference=0.02).decision.indifference == 0.02
    assert cfg.with_overrides(target=0.3).decision.indifference == 0.1
    # Capped where the sequential test could not use it: 0.3 * sqrt(0.25 / 0.09) = 0.5 > 0.25.
    wide = study_from_dict(
        {"name": "x", "tasks": "tabletop", "target": 0.1, "decision": {"indifference": 0.3}}
    )
    assert wide.with_overrides(target=0.5).decision.indifference == 0.25


def test_unknown_study_names_the_shipped_ones():
    with pytest.raises(CapfloorError, match="use one of: .*tabletop"):
        load_study("no-such-study")


def test_task_sets_without_a_file_borrow_their_family_protocol():
    cfg = resolve_study(None, "libero_spatial")
    assert cfg.name == "libero_spatial" and cfg.tasks == "libero_spatial" and cfg.eval.max_inits == 50
    assert resolve_study(None, None).name == "tabletop"


@pytest.mark.parametrize("target", ["1.01", "1.0"])
def test_cli_rejects_targets_outside_0_1(target):
    proc = subprocess.run(
        [sys.executable, "-c", "from capfloor.cli import main; main()", "search", "--target", target],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: target=") and "(0, 1)" in lines[0]


@pytest.mark.parametrize(
    ("train", "expected"),
    [
        ("{stpes: 1500}", "unknown field train.stpes (valid: dataset, steps,"),
        ("{steps: 0}", "train.steps=0 must be an integer >= 1"),
        ("{lr: fast}", "train.lr='fast' must be a finite number"),
        ("{seed: 3}", "train.seed is set by the study"),
    ],
)
def test_a_bad_train_field_fails_when_the_study_loads(tmp_path, train, expected):
    # Parsed into capfloor.train.TrainConfig at load: before any demo is recorded or teacher trained.
    message = _one_line_error(tmp_path, f"name: x\ntasks: tabletop\ntarget: 0.9\ntrain: {train}\n")
    assert expected in message


def test_the_typed_train_config_of_a_trial_takes_the_candidate_and_the_budget():
    cfg = load_study("tabletop")
    tcfg = cfg.train_config(model=None, seed=2, steps=3000)
    assert (tcfg.tasks, tcfg.seed, tcfg.steps, tcfg.batch_size) == ("tabletop", 2, 3000, 32)
    assert cfg.train_config(model=None).steps == 1500


def test_a_suite_borrowing_the_tabletop_study_records_its_own_demos_where_train_and_tasks_look():
    # The template's data/tabletop holds the 20-task set; a suite's search must not record over it.
    from capfloor.tasksets import get_taskset

    assert resolve_study(None, "tabletop").train["dataset"] == "data/tabletop"
    suite = resolve_study(None, "tabletop_spatial")
    assert suite.train["dataset"] == get_taskset("tabletop_spatial").dataset == "data/tabletop_spatial"
    assert resolve_study(None, "libero_spatial").train.get("dataset") is None  # the task set's own default


def test_set_overrides_study_fields_through_the_dataclasses():
    base = load_study("libero")
    cfg = apply_overrides(
        base,
        ["train.steps=300", "eval.max_inits=1", "space.width=[0.2, 1.0]", "space.overrides.head=flow"],
    )
    assert cfg.train["steps"] == 300 and cfg.train["batch_size"] == base.train["batch_size"]
    # one init per task: the batch follows the lowered cap unless it is set too
    assert cfg.eval.max_inits == 1 and cfg.eval.batch_inits == 1
    assert cfg.space.width == (0.2, 1.0) and cfg.space.overrides == {"head": "flow"}
    assert base.train["steps"] == 100_000 and base.eval.max_inits == 50  # the loaded study is unchanged
    moved = apply_overrides(base, ["target=0.5", "seed=3"])
    assert moved.target == 0.5 and moved.decision.indifference > base.decision.indifference  # as --target


@pytest.mark.parametrize(
    "assignment, expected",
    [
        ("train.stpes=300", "unknown field train.stpes"),
        ("train.steps=0", "train.steps=0"),
        ("train.lr=fast", "train.lr='fast'"),
        ("eval.max_inits=0", "eval.max_inits=0"),
        ("eval.widht=3", "unknown field eval.widht"),
        ("space.width=[1.0, 0.1]", "space.width=[1.0, 0.1]"),
        ("colour=red", "unknown field 'colour'"),
        ("target=2", "target=2"),
        ("train.steps", "write KEY=VALUE"),
        ("target.x=1", "target is not a section"),
        ("train.steps=[1", "not valid YAML"),
    ],
)
def test_bad_set_overrides_give_one_line_errors(assignment, expected):
    with pytest.raises(CapfloorError) as err:
        apply_overrides(load_study("libero"), [assignment])
    message = str(err.value)
    assert "\n" not in message and expected in message, message


def test_cli_search_rejects_a_bad_set_in_one_line():
    proc = subprocess.run(
        [sys.executable, "-c", "from capfloor.cli import main; main()", "search", "--tasks", "libero"]
        + ["--set", "train.steps=300", "--set", "eval.max_inits=none_of_these"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --set: eval.max_inits='none_of_these'"), lines
