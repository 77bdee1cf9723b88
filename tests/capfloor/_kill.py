"""Two worker processes on one study; one is SIGKILLed mid-training; check the retry bookkeeping."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from capfloor.configs.study import DecisionConfig, EvalBudget, SpaceConfig, StudyConfig
from capfloor.search import PAPER_CURVE, OracleBackend, Search, open_storage, records_from_study

TRAIN_SECONDS = 3


def kill_scenario(
    storage: str, run_dir: Path, name: str, heartbeat: bool = False, timeout_s: float = 240
) -> None:
    base = OracleBackend().base_params
    width = (math.sqrt(PAPER_CURVE[0][0] / base), math.sqrt(PAPER_CURVE[-1][0] / base))
    cfg = StudyConfig(
        name=name,
        tasks="oracle",
        target=0.95,
        space=SpaceConfig(base="oracle", width=width),
        eval=EvalBudget(batch_inits=10, max_inits=50),
        decision=DecisionConfig(seeds=2, resolution=1.5, max_trainings=11),
        seed=4,
    )
    spec = {"kind": "oracle", "oracle_seed": 4, "train_seconds": TRAIN_SECONDS}
    search = Search(
        cfg,
        OracleBackend(**{k: v for k, v in spec.items() if k != "kind"}),
        run_dir,
        open_storage(storage, run_dir),
    )
    search.save_config(spec)
    env = {**os.environ, "CAPFLOOR_HEARTBEAT_S": "1"}
    code = "import sys; from capfloor.search import run_worker; run_worker(*sys.argv[1:4])"
    workers = [
        subprocess.Popen([sys.executable, "-c", code, storage, name, str(run_dir)], env=env) for _ in range(2)
    ]
    victim, survivor = workers
    killed_key = None
    deadline = time.time() + timeout_s
    try:
        # Wait until the victim is half-way through a training, then SIGKILL it.
        while killed_key is None and time.time() < deadline:
            for r in records_from_study(search.study):
                if r.state == "running" and r.worker and r.worker.endswith(f":{victim.pid}") and r.key:
                    progress = run_dir / "trials" / r.key / "oracle_train.json"
                    if progress.exists() and json.loads(progress.read_text())["seconds"] >= 1:
                        killed_key = r.key
            time.sleep(0.2)
        assert killed_key is not None, "the victim never started a training"
        victim.send_signal(signal.SIGKILL)
        victim.wait(timeout=30)
        assert survivor.wait(timeout=max(1.0, deadline - time.time())) == 0
    finally:
        for p in workers:
            if p.poll() is None:
                p.kill()
    records = records_from_study(search.study)
    by_key: dict[str, list] = {}
    for r in records:
        by_key.setdefault(r.key, []).append(r)
    # The killed trial was failed, retried under the same key, and finished.
    states = [r.state for r in by_key[killed_key]]
    assert states.count("fail") == 1 and states.count("complete") == 1, states
    if heartbeat:  # retried by Optuna's RetryHeartbeatStaleTrialCallback, not by a pid check
        retry = next(
            t
            for t in search.study.get_trials()
            if t.user_attrs.get("resume_key") == killed_key and t.state.name == "COMPLETE"
        )
        assert retry.system_attrs.get("failed_trial") is not None
    starts = json.loads((run_dir / "trials" / killed_key / "oracle_train.json").read_text())["starts"]
    assert starts[0] == 0 and starts[-1] >= 1, f"the retry did not resume its checkpoint: {starts}"
    # Nothing lost or duplicated: one finished training per key (an ``extend`` trial evaluates a
    # finished one further under its key), nothing left running or waiting.
    trained = {k: [r for r in rs if r.role != "extend"] for k, rs in by_key.items()}
    assert all([r.state for r in rs].count("complete") == 1 for rs in trained.values()), by_key
    assert not [r for r in records if r.state in ("running", "waiting")]
    assert search.state().done
