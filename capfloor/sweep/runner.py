"""``capfloor sweep STUDY.yaml``: run a grid of variants x seeds on the search's Optuna storage.

Each training of the plan (:func:`capfloor.sweep.config.build_plan`) is one Optuna trial, enqueued with
its key as a user attribute; the trial trains (``capfloor.train.train``, which resumes from its last
checkpoint) and then runs every evaluation that uses that training, each saved as an ``EvalResult`` JSON
under ``runs/<name>/evals/`` and copied into the trial's user attributes (so the report also works from
the storage alone). Rerunning the command resumes: finished trainings and evaluations are skipped, a
trial whose process died is failed and enqueued again. ``capfloor worker --storage URL --study NAME``
on another machine joins a sweep kept in PostgreSQL (same code, data and ``runs/`` path), as it joins a
search.

Layout of ``runs/<name>/``: ``study.journal`` (default storage), ``sweep.yaml`` (the resolved file),
``trainings/<key>/`` (train run dirs), ``evals/<key>.json``, ``report/`` (``sweep.md``, ``sweep.json``,
``sweep.png``).
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import time
from pathlib import Path
from typing import Any

from capfloor.common.errors import CapfloorError
from capfloor.common.storage import pid_alive
from capfloor.sweep.config import SweepConfig, SweepPlan, TrainingJob, build_plan, sweep_from_dict

__all__ = ["ATTR_SWEEP", "run_sweep", "run_sweep_worker", "is_sweep_study", "load_sweep_results"]

ATTR_SWEEP = "capfloor_sweep"  # study user attribute: the sweep file as a dict
_ATTR_JOB = "sweep_job"
_ATTR_RESULTS = "sweep_results"
_POLL_S = 30.0


def _open_study(cfg_name: str, run_dir: Path, storage: str | None, create: bool):
    import optuna

    from capfloor.common.storage import open_storage

    store = open_storage(storage, run_dir, create=create)
    if create:
        return optuna.create_study(
            study_name=cfg_name, storage=store, direction="maximize", load_if_exists=True
        )
    try:
        return optuna.load_study(study_name=cfg_name, storage=store)
    except KeyError:
        raise CapfloorError(f"no study {cfg_name!r} in that storage (start it with capfloor sweep)") from None


def is_sweep_study(storage: str, study_name: str) -> bool:
    """Whether the study ``study_name`` in ``storage`` is a sweep (``capfloor worker`` dispatches on it)."""
    import optuna

    from capfloor.common.storage import open_storage

    try:
        study = optuna.load_study(
            study_name=study_name, storage=open_storage(storage, Path("."), create=False)
        )
    except KeyError:
        return False
    return ATTR_SWEEP in study.user_attrs


def _enqueue_missing(study, plan: SweepPlan) -> int:
    """Enqueue the trainings without a finished, waiting or live running trial; returns how many.

    A finished trial counts only if it holds every evaluation the plan now asks of its training: a
    variant added later (or run later with ``--variants``) enqueues the training again, which returns
    at once from its checkpoint and runs only the missing evaluations."""
    import optuna
    from optuna.trial import TrialState

    optuna.storages.fail_stale_trials(study)  # RDB with a heartbeat: dead workers' trials fail
    host = socket.gethostname()
    live: set[str] = set()
    for trial in study.get_trials(deepcopy=False):
        key = trial.user_attrs.get(_ATTR_JOB)
        if key is None:
            continue
        if trial.state == TrialState.RUNNING:
            pid = int(trial.user_attrs.get("pid", 0))
            if trial.user_attrs.get("host") == host and not pid_alive(pid):
                # A local process that died (Ctrl-C, SIGKILL) left it running; a journal has no
                # heartbeat to fail it, so it stays RUNNING and a fresh trial resumes its training.
                continue
        if trial.state == TrialState.COMPLETE:
            held = trial.user_attrs.get(_ATTR_RESULTS) or {}
            if any(e.key not in held for e in plan.evals_of(key)):
                continue
        if trial.state in (TrialState.COMPLETE, TrialState.WAITING, TrialState.RUNNING):
            live.add(key)
    n = 0
    for job in plan.trainings:
        if job.key not in live:
            study.enqueue_trial({}, user_attrs={_ATTR_JOB: job.key})
            n += 1
    return n


def finished_jobs(plan: SweepPlan, run_dir: Path) -> dict[str, str]:
    """``{key: run dir}`` of the plan's trainings and evaluations already finished, in ``run_dir`` or
    in another sweep beside it (which a run would reuse)."""
    found = {job.key: _finished(run_dir, "trainings", job.key) for job in plan.trainings}
    found.update({ev.key: _finished(run_dir, "evals", f"{ev.key}.json") for ev in plan.evals})
    return {key: str(path.parent.parent) for key, path in found.items() if path is not None}


def trained_steps(plan: SweepPlan, run_dir: Path) -> dict[str, int]:
    """``{key: step}`` of the plan's unfinished trainings in ``run_dir`` that a rerun resumes from a
    checkpoint (:func:`capfloor.train.checkpoint.saved_step`)."""
    from capfloor.train.checkpoint import saved_step

    steps: dict[str, int] = {}
    for job in plan.trainings:
        folder = run_dir / "trainings" / job.key
        step = saved_step(folder)
        if step is not None and not (folder / "done.json").is_file():
            steps[job.key] = step
    return steps


def _checkpoint(run_dir: Path, key: str) -> Path:
    return run_dir / "trainings" / key / "checkpoint"


def _finished_elsewhere(run_dir: Path, kind: str, name: str) -> Path | None:
    """A finished training (``kind`` trainings) or evaluation (``evals``) of another sweep beside
    ``run_dir``: ``runs/*/<kind>/<name>``.

    Keys hash everything that decides the outcome (a training's task set, data, model, head, steps,
    seed and teacher; an evaluation's training, task set, options, inits and runtime), so
    ``tabletop_probe`` evaluates the checkpoint ``tabletop_seed_band`` trained for its seed 0, and
    the seed band takes the probe's true-id rollouts of it."""
    for other in sorted(run_dir.parent.glob(f"*/{kind}/{name}")):
        if other.parent.parent.resolve() == run_dir.resolve():
            continue
        if other.is_file() or (other / "done.json").is_file():
            return other
    return None


def _finished(run_dir: Path, kind: str, name: str) -> Path | None:
    """A finished training or evaluation ``<kind>/<name>`` of this sweep, else of another beside it."""
    mine = run_dir / kind / name
    if mine.is_file() or (mine / "done.json").is_file():
        return mine
    return _finished_elsewhere(run_dir, kind, name)


def _train(job: TrainingJob, run_dir: Path, progress: bool) -> Path:
    from capfloor.configs.train import TrainConfig
    from capfloor.train.loop import train

    mine = run_dir / "trainings" / job.key
    if not mine.exists():
        other = _finished_elsewhere(run_dir, "trainings", job.key)
        if other is not None:
            mine.parent.mkdir(parents=True, exist_ok=True)
            mine.symlink_to(other.resolve(), target_is_directory=True)
            if progress:
                print(f"training {job.key}: reusing {other}", flush=True)
    data = {"dataset": None, **job.train}
    teacher = data.get("teacher")
    if isinstance(teacher, str) and teacher.startswith("training:"):
        path = _checkpoint(run_dir, teacher.removeprefix("training:"))
        while not (path / "config.json").is_file():  # another worker is training the teacher
            time.sleep(_POLL_S)
        data["teacher"] = str(path)
    try:
        cfg = TrainConfig.from_dict(data)
    except TypeError as exc:
        raise CapfloorError(f"sweep train section: {exc} (use TrainConfig fields)") from None
    return Path(train(cfg, run_dir / "trainings" / job.key, progress=progress))


def _evaluate(plan: SweepPlan, job: TrainingJob, checkpoint: Path, run_dir: Path, progress: bool) -> dict:
    from capfloor.configs.eval import EvalOptions
    from capfloor.evaluate.evaluator import Evaluator
    from capfloor.evaluate.result import EvalResult

    results = {}
    for ev in plan.evals_of(job.key):
        path = run_dir / "evals" / f"{ev.key}.json"
        other = None if path.is_file() else _finished_elsewhere(run_dir, "evals", f"{ev.key}.json")
        if other is not None:  # the key hashes training, task set, options, inits and runtime
            path.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(other, path)
            if progress:
                print(f"evaluation {ev.variant}: the same rollouts as {other}", flush=True)
        if path.is_file():
            result = EvalResult.from_json(path)
        else:
            options = EvalOptions(**ev.options)
            with Evaluator(
                checkpoint, ev.taskset, ev.workers, progress=progress, options=options, runtime=ev.runtime
            ) as evaluator:
                result = evaluator.run(range(ev.episodes))
            result.save(path)
        results[ev.key] = _compact(result)
    return results


def _compact(result) -> dict[str, Any]:
    """An EvalResult small enough for a trial attribute: per rollout (task index, init, success)."""
    return {
        "taskset": result.taskset,
        "names": {str(k): v for k, v in result.task_names.items()},
        "suites": {str(e.task_id): e.suite for e in result.episodes},
        "rollouts": [[e.task_id, e.init_index, int(e.success)] for e in result.episodes],
        "left_out": result.left_out,
    }


def _ensure_demos(cfg: SweepConfig) -> None:
    if cfg.demos is None or cfg.train.get("dataset") is None:
        return
    from capfloor.configs.study import StudyConfig
    from capfloor.demos.ensure import ensure_demos

    ensure_demos(
        StudyConfig(name=cfg.name, tasks=cfg.tasks, target=0.5, train=dict(cfg.train), demos=cfg.demos)
    )


def _work(study, plan: SweepPlan, run_dir: Path, progress: bool) -> int:
    """Take enqueued trainings until none is left; returns how many this process ran."""
    from optuna.trial import TrialState

    jobs = {j.key: j for j in plan.trainings}
    done = 0
    while study.get_trials(deepcopy=False, states=(TrialState.WAITING,)):
        trial = study.ask()
        key = trial.user_attrs.get(_ATTR_JOB)
        if key not in jobs:  # another worker took the last waiting trial first, or a stale plan
            study.tell(trial, state=TrialState.FAIL)
            continue
        trial.set_user_attr("host", socket.gethostname())
        trial.set_user_attr("pid", os.getpid())
        job = jobs[key]
        if progress:
            print(f"training {key} ({', '.join(job.variants)}, seed {job.seed})", flush=True)
        try:
            checkpoint = _train(job, run_dir, progress)
            results = _evaluate(plan, job, checkpoint, run_dir, progress)
        except Exception:
            study.tell(trial, state=TrialState.FAIL)
            raise
        trial.set_user_attr(_ATTR_RESULTS, results)
        rates = [sum(r[2] for r in v["rollouts"]) / max(len(v["rollouts"]), 1) for v in results.values()]
        study.tell(trial, sum(rates) / max(len(rates), 1))
        done += 1
    return done


def _with_earlier_variants(cfg: SweepConfig, path: Path) -> SweepConfig:
    """``cfg`` plus the variants an earlier ``--variants`` run of the same grid kept in ``path``, so the
    report covers every part run; a file of another grid (another budget, baseline or seeds) is
    replaced."""
    import dataclasses

    import yaml

    if not path.is_file():
        return cfg
    old = sweep_from_dict(yaml.safe_load(path.read_text()), source=str(path))
    same_grid = dict(variants=cfg.variants, throughput=cfg.throughput, figure=cfg.figure, note=cfg.note)
    if dataclasses.replace(old, **same_grid) != cfg:  # the estimate's rates and the prose may change
        return cfg
    ours = {v.name: v for v in cfg.variants}
    if any(v != ours[v.name] for v in old.variants if v.name in ours):
        return cfg  # a row was edited: the file's grid now
    earlier = {v.name for v in old.variants}
    merged = [*old.variants, *(v for v in cfg.variants if v.name not in earlier)]
    return dataclasses.replace(cfg, variants=tuple(merged))


def run_sweep(
    cfg: SweepConfig, run_dir: Path, storage: str | None = None, dry_run: bool = False, progress: bool = True
) -> SweepPlan:
    """Plan the sweep; unless ``dry_run``, record demos if needed, enqueue and run every missing job.

    ``runs/<name>/sweep.yaml`` keeps the variants of earlier runs of the same grid (``--variants``
    parts), so the report and joining workers see all of them; this run trains and evaluates ``cfg``'s.
    """
    plan = build_plan(cfg)
    if dry_run:
        return plan
    run_dir.mkdir(parents=True, exist_ok=True)
    import yaml

    recorded = _with_earlier_variants(cfg, run_dir / "sweep.yaml")  # what the report covers
    (run_dir / "sweep.yaml").write_text(yaml.safe_dump(recorded.to_dict(), sort_keys=False))
    _ensure_demos(cfg)
    study = _open_study(cfg.name, run_dir, storage, create=True)
    study.set_user_attr(ATTR_SWEEP, recorded.to_dict())
    _enqueue_missing(study, plan)
    _work(study, plan, run_dir, progress)
    return plan


def run_sweep_worker(
    storage: str, study_name: str, run_dir: Path | None = None, progress: bool = True
) -> int:
    """Join a sweep from another machine: run enqueued trainings until none is left."""
    run_dir = run_dir or Path("runs") / study_name
    study = _open_study(study_name, run_dir, storage, create=False)
    if ATTR_SWEEP not in study.user_attrs:
        raise CapfloorError(f"study {study_name!r} is not a sweep (join a search with capfloor worker)")
    cfg = sweep_from_dict(study.user_attrs[ATTR_SWEEP], source=f"study {study_name}")
    return _work(study, build_plan(cfg), run_dir, progress)


def load_sweep_results(run_dir: Path, storage: str | None = None) -> tuple[SweepConfig, SweepPlan, dict]:
    """The sweep's config, plan and ``{eval key: compact result}`` of every finished evaluation.

    Results come from ``runs/<name>/evals/`` where present, else from the trials' attributes.
    """
    from optuna.trial import TrialState

    path = run_dir / "sweep.yaml"
    if not path.is_file():
        raise CapfloorError(f"{run_dir} holds no sweep (run capfloor sweep STUDY.yaml first)")
    import yaml

    cfg = sweep_from_dict(yaml.safe_load(path.read_text()), source=str(path))
    plan = build_plan(cfg)
    results: dict[str, Any] = {}
    if storage is not None or (run_dir / "study.journal").is_file():
        study = _open_study(cfg.name, run_dir, storage, create=False)
        for trial in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
            results.update(trial.user_attrs.get(_ATTR_RESULTS) or {})
    from capfloor.evaluate.result import EvalResult

    for ev in plan.evals:
        file = run_dir / "evals" / f"{ev.key}.json"
        if file.is_file():
            results[ev.key] = _compact(EvalResult.from_json(json.loads(file.read_text())))
    return cfg, plan, results
