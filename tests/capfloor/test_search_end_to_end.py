"""The whole search on the real pipeline: scripted demos, MINERVA trainings, MuJoCo rollouts.

Two tabletop tasks, tens of training steps per candidate: ``capfloor search`` runs in a subprocess,
is SIGTERMed in the middle of a training, and a second ``capfloor search`` resumes it to the end,
budget check and report included. The resume runs on "another machine": the study file, ``runs/`` and
``data/`` are copied to another directory and the original deleted, as the README says to move a study.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

STUDY = """\
name: e2e
tasks: _e2e:two_goal_tasks
target: 0.5
space: {{base: minerva-0.5m, width: [0.1, 0.4], anchors: [0.1, 0.4], overrides: {{head: l1}}}}
train: {{dataset: data/e2e, steps: 20, batch_size: 8, lr: 3.0e-3, checkpoint_every: 5, log_every: 5}}
demos: {{episodes_per_task: 1}}
eval: {{batch_inits: 1, max_inits: 2, workers: 1}}
decision: {{seeds: 1, indifference: 0.3, resolution: 2.0, max_trainings: 5}}
"""


# Relative paths, run from the machine's directory (the README's commands).
_CMD = [sys.executable, "-c", "from capfloor.cli import main; main()", "search", "--study", "e2e.yaml"]
_CMD += ["--run-dir", "runs/e2e"]


def _env() -> dict[str, str]:
    paths = [str(REPO), str(REPO / "tests" / "capfloor"), os.environ.get("PYTHONPATH", "")]
    return {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in paths if p), "CAPFLOOR_TORCH_THREADS": "1"}


def _training_midway(run_dir: Path, key: str) -> bool:
    """Past its first checkpoint (so a resume has one to start from) and not finished."""
    train = run_dir / "trials" / key / "train"
    return (train / "state" / "state.json").is_file() and not (train / "done.json").exists()


def test_end_to_end_search_is_killed_mid_training_and_resumes_on_another_machine_to_the_same_result(tmp_path):
    machine = tmp_path / "first"
    machine.mkdir()
    (machine / "e2e.yaml").write_text(STUDY.format())
    run_dir = machine / "runs" / "e2e"
    proc = subprocess.Popen(
        _CMD, cwd=machine, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    deadline = time.time() + 400
    # The second training (the first finished and evaluated) is half-way: kill the search there.
    while time.time() < deadline and proc.poll() is None and not _training_midway(run_dir, "0001"):
        time.sleep(0.2)
    assert proc.poll() is None, proc.communicate()[1][-2000:]
    assert _training_midway(run_dir, "0001"), "the second training never started"
    proc.send_signal(signal.SIGTERM)  # as a scheduler's preemption does: handled like Ctrl-C
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143 and "rerun the same command to resume" in err, err[-2000:]
    assert not (run_dir / "report").exists()
    first = json.loads((run_dir / "trials" / "0000" / "eval.jsonl").read_text().splitlines()[0])

    # Another machine: the study file, runs/ and data/ copied, nothing left where they were.
    machine = tmp_path / "second"
    shutil.copytree(tmp_path / "first", machine)
    shutil.rmtree(tmp_path / "first")
    run_dir = machine / "runs" / "e2e"
    done = subprocess.run(_CMD, cwd=machine, env=_env(), capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "no floor: capacity-bound" in done.stdout or "no floor: budget-bound" in done.stdout

    # Every training ran once; the killed one resumed from its checkpoint, nothing finished was redone.
    trials = sorted((run_dir / "trials").iterdir())
    summaries = {}
    for t in trials:
        lines = [json.loads(x) for x in (t / "train" / "log.jsonl").read_text().splitlines()]
        summaries[t.name] = [x for x in lines if x.get("event") == "summary"]
    assert len(trials) >= 3 and all(len(s) == 1 for s in summaries.values()), summaries
    assert summaries["0001"][0]["resumed_from"] > 0 and summaries["0000"][0]["resumed_from"] == 0
    assert json.loads((run_dir / "trials" / "0000" / "eval.jsonl").read_text().splitlines()[0]) == first

    # The report: files, kind, the budget check at twice the steps.
    rep = json.loads((run_dir / "report" / "floor.json").read_text())
    assert (run_dir / "report" / "floor.md").exists() and (run_dir / "report" / "scaling.png").exists()
    assert rep["floor"] is None and rep["floor_kind"] in ("capacity_bound", "budget_bound")
    check = rep["budget_check"]
    assert check["fail"]["steps"] == 20 and check["check"]["steps"] == 40
    assert check["fail"]["params"] == check["check"]["params"] == max(c["params"] for c in rep["candidates"])
    assert rep["trainings"] == len(trials)
    # Each batch records its tasks' counts, and the report tabulates each task at every size.
    per_task = first["per_task"]
    assert len(per_task) == 2 and sum(n for _, n in per_task.values()) == sum(
        n for _, n in first["per_suite"].values()
    )
    table = rep["per_task"]
    assert {t["task"] for t in table["tasks"]} == set(per_task)
    assert table["sizes"] == sorted({c["params"] for c in rep["candidates"] if c["budget"] == 1.0})
    assert "Per-task success (%)" in (run_dir / "report" / "floor.md").read_text()

    # A third run finds the study finished: the same result, no new training.
    again = subprocess.run(_CMD, cwd=machine, env=_env(), capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    assert sorted((run_dir / "trials").iterdir()) == trials
    assert json.loads((run_dir / "report" / "floor.json").read_text()) == rep


def test_teacher_auto_trains_the_widest_candidate_once_and_every_trial_distils_from_it(tmp_path, monkeypatch):
    from capfloor.configs.study import study_from_dict
    from capfloor.demos import ensure_demos
    from capfloor.search import TrainEvalBackend
    from capfloor.search.entry import _train_teacher

    monkeypatch.syspath_prepend(str(REPO / "tests" / "capfloor"))
    monkeypatch.setenv("CAPFLOOR_TORCH_THREADS", "1")
    cfg = study_from_dict(
        {
            "name": "teacher",
            "tasks": "_e2e:two_goal_tasks",
            "target": 0.5,
            "teacher": "auto",
            "space": {"base": "minerva-0.5m", "width": [0.1, 0.3], "overrides": {"head": "l1"}},
            "train": {"dataset": str(tmp_path / "data"), "steps": 6, "batch_size": 4, "log_every": 2},
            "demos": {"episodes_per_task": 1},
        }
    )
    ensure_demos(cfg)
    taught = _train_teacher(cfg, tmp_path / "run")
    teacher = Path(taught.teacher)
    assert (teacher / "config.json").is_file() and teacher.is_relative_to(tmp_path / "run" / "teacher")
    widest = TrainEvalBackend(cfg).describe({"width": 0.3}).config
    assert json.loads((teacher / "config.json").read_text())["config"]["cnn_widths"] == list(
        widest["cnn_widths"]
    )
    assert _train_teacher(cfg, tmp_path / "run").teacher == taught.teacher  # a resumed search reuses it
    backend = TrainEvalBackend(taught)
    ckpt = backend.train(backend.describe({"width": 0.1}, budget=2.0), 0, tmp_path / "trial")
    saved = json.loads((tmp_path / "trial" / "train" / "train_config.json").read_text())
    assert saved["teacher"] == taught.teacher and saved["steps"] == 12
    logged = [json.loads(x) for x in (tmp_path / "trial" / "train" / "log.jsonl").read_text().splitlines()]
    assert any(x.get("distill_loss", 0) > 0 for x in logged) and (ckpt / "config.json").is_file()
