"""``studies/libero_cpu.yaml`` end to end in the real LIBERO simulator, at a smoke budget.

The study file as shipped, with ``--set`` cutting it to two tasks of 30 control steps, one demo per
task, tens of training steps and one init per task: scripted demos in parts, trainings, closed-loop
rollouts, the budget check, the report, the floor's latency and its lerobot export. At that budget no
size succeeds, so the test checks that the report names a floor or says why there is none, not where
the floor is (the measured full run is in docs/results.md).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

SMOKE = [
    "tasks=_libero_smoke:libero_object_two_short",
    "demos.episodes_per_task=1",
    "train.steps=20",
    "train.batch_size=8",
    "train.checkpoint_every=10",
    "eval.max_inits=1",
    "decision.seeds=1",
    "decision.max_seeds=1",
    "decision.max_trainings=4",
]


@pytest.mark.slow
@pytest.mark.libero
def test_the_libero_cpu_study_runs_from_no_demos_to_a_report_at_a_smoke_budget(tmp_path):
    pytest.importorskip("robosuite")
    paths = [str(REPO), str(REPO / "tests" / "capfloor"), os.environ.get("PYTHONPATH", "")]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in paths if p), "CAPFLOOR_TORCH_THREADS": "1"}
    cmd = [sys.executable, "-c", "from capfloor.cli import main; main()", "search"]
    cmd += ["--study", str(REPO / "studies" / "libero_cpu.yaml"), "--run-dir", "runs/smoke"]
    cmd += [arg for a in SMOKE for arg in ("--set", a)]
    done = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=1500)
    assert done.returncode == 0, done.stderr[-3000:]

    # the demos were recorded where the study says, at its resolution, and pooled from their parts
    cfg = json.loads((tmp_path / "runs" / "smoke" / "study.json").read_text())
    demos = tmp_path / cfg["train"]["dataset"]
    saved = json.loads((demos / "meta" / "capfloor_demos.json").read_text())
    assert saved["episodes"] == 2 and not (demos.parent / f"{demos.name}.parts").exists()
    info = json.loads((demos / "meta" / "info.json").read_text())
    image = next(f for k, f in info["features"].items() if k.startswith("observation.images."))
    assert image["shape"][:2] == [cfg["demos"]["resolution"]] * 2

    rep = json.loads((tmp_path / "runs" / "smoke" / "report" / "floor.json").read_text())
    assert rep["tasks"] == "_libero_smoke:libero_object_two_short"
    assert rep["trainings"] >= 2 and rep["rollouts"] > 0  # both ends of the space, in the simulator
    if rep["floor"] is None:
        assert "no floor" in done.stdout or "trial budget spent" in done.stdout, done.stdout[-2000:]
    else:  # a floor: its per-task table, its latency at the study's resolution, its lerobot export
        assert {t["task"] for t in rep["per_task"]["tasks"]} and rep["latency"]["ms_per_control_step"]
        assert Path(rep["lerobot_export"], "config.json").is_file()
    md = (tmp_path / "runs" / "smoke" / "report" / "floor.md").read_text()
    assert "Per-task success (%)" in md
