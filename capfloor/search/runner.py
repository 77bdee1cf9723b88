"""The study runner: one Optuna study on one storage, trial by trial.

A :class:`Search` creates or loads the study, fails and re-queues the trials of dead workers
(:meth:`Search.recover`), asks the planner (:func:`~capfloor.search.decision.plan`) what to run next
and enqueues it, then runs the trial: resolve the candidate, train one seed through the backend,
evaluate it with the sequential test in batches of init states, and record the verdict. Trials keep
their own ``resume_key`` in ``user_attrs`` and their files in ``runs/<study>/trials/<resume_key>/``,
so a retried trial (after SIGKILL, Ctrl-C or a crash) resumes training from its last checkpoint and
replays finished evaluation batches.

Success enters the study as the constraint ``target - success`` (feasible when <= 0, with the sign
of the sequential test's verdict) on the single objective ``log10(params)``. The constraint is written
by the study sampler's ``constraints_func`` into the trial's ``constraints`` system attribute, the one
place optuna-dashboard 0.21 reads feasibility from (``trial.set_constraint`` writes keys it ignores).
The dashboard's best trial is the lowest value among complete trials, feasible or not, so an
infeasible trial is told ``log10(params) + INFEASIBLE_PENALTY``: the smallest feasible trial is then
the dashboard's best, the floor (its parameters stay in the trial's ``params`` user attribute, and the
phase-2 sampler models the plain ``log10(params)``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import socket
import threading
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

from capfloor.common.errors import CapfloorError
from capfloor.common.stats import wilson_interval
from capfloor.common.storage import MAX_RETRY, pid_alive, quiet_optuna
from capfloor.configs.study import StudyConfig
from capfloor.search.backend import Backend
from capfloor.search.decision import FloorState, plan
from capfloor.search.multiknob import (
    MultiKnobState,
    decoupled_knobs,
    multiknob_state,
    next_multiknob,
    verdict_constraint,
)
from capfloor.search.records import EXTEND_ROLES, PHASE2_ROLES, Proposal, TrialRecord
from capfloor.search.statistics import Counts, SequentialTest
from capfloor.search.storage import (
    ATTR_BACKEND,
    ATTR_CONFIG,
    ATTR_TASKS,
    ATTR_TASKSET_VERSION,
    PlanLock,
    has_heartbeat,
    records_from_study,
)

__all__ = ["INFEASIBLE_PENALTY", "Search"]

# Added to an infeasible trial's told value (decades of parameters): larger than any space's span, so
# every feasible trial ranks above every infeasible one in optuna-dashboard's best trial.
INFEASIBLE_PENALTY = 10.0


def _recorded_constraint(trial: Any) -> tuple[float]:
    """The sampler's ``constraints_func``: the constraint the trial computed (see ``_run_trial``)."""
    return (float(trial.user_attrs["constraint"]),)


class Search:
    """One study on one storage: create/load it, recover dead trials, plan, and run trials."""

    def __init__(
        self,
        cfg: StudyConfig,
        backend: Backend,
        run_dir: Path,
        storage: Any,
        on_event: Callable[[str, TrialRecord | None], None] | None = None,
    ):
        import optuna

        quiet_optuna()
        self.cfg = cfg
        self.backend = backend
        self.run_dir = Path(run_dir)
        self.storage = storage
        self.test = SequentialTest.from_study(cfg)
        self.on_event = on_event or (lambda kind, rec: None)
        self._params_cache: dict[tuple, int] = {}
        self._multiknob_reason: str | None = None
        # The study's sampler samples nothing: every trial is enqueued with fixed knobs (by the planner,
        # or by phase 2, whose GPSampler runs on an in-memory copy; see ``multiknob.gp_suggest``). It is
        # here for its ``constraints_func``, which writes the ``constraints`` list the dashboard reads.
        with warnings.catch_warnings():
            # Optuna 5 deprecates constraints_func for trial.set_constraint, whose keys the dashboard
            # (0.21) does not read; until it does, the sampler's list is what shows feasibility.
            warnings.simplefilter("ignore", FutureWarning)
            sampler = optuna.samplers.TPESampler(seed=cfg.seed, constraints_func=_recorded_constraint)
        self.study = optuna.create_study(
            study_name=cfg.name, storage=storage, sampler=sampler, direction="minimize", load_if_exists=True
        )
        self._lock = PlanLock(storage, self.run_dir, cfg.name)
        self.worker_id = f"{socket.gethostname()}:{os.getpid()}"

    def params_of(self, width: float) -> int:
        """Parameters of the uniform-scaling candidate at ``width`` (phase 1's axis)."""
        return self.knob_params({"width": width})

    def knob_params(self, knobs: dict[str, float]) -> int:
        # Exact knobs, not knob_key's rounding: phase 2 bisects the width against a parameter cap.
        key = tuple(sorted((k, float(v)) for k, v in knobs.items()))
        if key not in self._params_cache:
            self._params_cache[key] = self.backend.describe(dict(knobs)).params
        return self._params_cache[key]

    def multiknob(self) -> MultiKnobState:
        """The multi-knob phase so far: its floor (the search's), with the uniform-scaling floor beside it."""
        state = multiknob_state(self.records(), self.cfg)
        if not state.done and self._multiknob_reason is not None:
            # Stopped on the sampler's proposal (nothing smaller left, or a repeat): not in the records.
            state.done, state.reason = True, self._multiknob_reason
        return state

    def records(self) -> list[TrialRecord]:
        return records_from_study(self.study)

    def recover(self) -> int:
        """Fail trials whose worker died and re-queue every failed trial not yet retried; returns how many."""
        import optuna
        from optuna.trial import TrialState

        optuna.storages.fail_stale_trials(self.study)
        host = socket.gethostname()
        # Without a heartbeat (journal file), a RUNNING trial of a dead local process is failed here.
        running = (
            []
            if has_heartbeat(self.storage)
            else self.study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
        )
        for t in running:
            worker = t.user_attrs.get("worker", "")
            w_host, _, w_pid = worker.rpartition(":")
            if w_host == host and w_pid.isdigit() and int(w_pid) != os.getpid() and not pid_alive(int(w_pid)):
                with contextlib.suppress(Exception):
                    self.study.tell(t.number, state=TrialState.FAIL)
        trials = self.study.get_trials(deepcopy=False)
        live = {t.user_attrs.get("resume_key") for t in trials if t.state != TrialState.FAIL}
        fails: dict[str, list[Any]] = {}
        for t in trials:
            key = t.user_attrs.get("resume_key")
            if t.state == TrialState.FAIL and key is not None:
                fails.setdefault(key, []).append(t)
        requeued = 0
        for key, ts in fails.items():
            if key in live:
                continue
            crashes = [t for t in ts if not t.user_attrs.get("interrupted")]
            if len(crashes) > MAX_RETRY:
                raise CapfloorError(
                    f"trial {key} failed {len(crashes)} times "
                    f"(see {self.run_dir / 'trials' / key}; fix, rerun)"
                )
            last = ts[-1]
            fixed = dict(last.system_attrs.get("fixed_params", {}))
            fixed.update(last.params)
            attrs = {k: v for k, v in last.user_attrs.items() if k != "interrupted"}
            self.study.enqueue_trial(fixed, user_attrs=attrs, skip_if_exists=False)
            requeued += 1
        return requeued

    def _enqueue(self, proposal: Proposal) -> None:
        attrs = {"seed": proposal.seed, "role": proposal.role, "budget": proposal.budget}
        if proposal.key is not None:
            attrs["resume_key"] = proposal.key  # ``extend``: the same training, its trial directory
        self.study.enqueue_trial(proposal.knobs, user_attrs=attrs, skip_if_exists=False)

    def step(self) -> str:
        """Plan and (maybe) run one trial. Returns ``"ran"``, ``"wait"`` or ``"done"``."""
        from optuna.trial import TrialState

        self._lock.acquire()
        try:
            self.recover()
            records = self.records()
            waiting = [r for r in records if r.state == "waiting"]
            if not waiting:
                action, proposal, state = plan(records, self.cfg, self.params_of)
                if action == "done" and state.done:
                    # The uniform floor is decided: the multi-knob phase (if the space has one) goes on.
                    action, proposal, mk = next_multiknob(records, self.cfg, self.knob_params)
                    self._multiknob_reason = mk.reason if action == "done" else None
                if action != "run":
                    return action
                self._enqueue(proposal)
            self.study.optimize(self._objective, n_trials=1, catch=())
        finally:
            self._lock.release()
        last = [
            t for t in self.study.get_trials(deepcopy=False) if t.user_attrs.get("worker") == self.worker_id
        ]
        if last and last[-1].state == TrialState.COMPLETE:
            self.on_event("trial", records_from_study(self.study)[last[-1].number])
        return "ran"

    def work(self, poll_s: float = 2.0, stop: threading.Event | None = None) -> FloorState:
        """Run trials until the plan says done; returns the final floor state."""
        while stop is None or not stop.is_set():
            action = self.step()
            if action == "done":
                break
            if action == "wait":
                time.sleep(poll_s)
        return self.state()

    def state(self) -> FloorState:
        """The floor so far; its reason is ``trial budget spent`` when the budget stopped the bracket."""
        return plan(self.records(), self.cfg, self.params_of)[2]

    def _objective(self, trial: Any) -> float:
        try:
            return self._run_trial(trial)
        except KeyboardInterrupt:
            # Optuna records the trial as failed; a Ctrl-C is not the trial's fault, so it does not
            # count against the retry limit when the search is resumed (see ``recover``).
            trial.set_user_attr("interrupted", True)
            raise

    def _run_trial(self, trial: Any) -> float:
        self._lock.release()
        space = self.cfg.space
        attrs = trial.user_attrs
        # Every knob is fixed by the enqueued proposal: a phase-1 trial scales uniformly (width alone),
        # a phase-2 trial also sets the decoupled knobs.
        knobs = {"width": trial.suggest_float("width", space.width[0], space.width[1], log=True)}
        if attrs.get("role") in PHASE2_ROLES:
            for name in decoupled_knobs(space):
                knobs[name] = trial.suggest_float(name, *getattr(space, name), log=True)
        key = attrs.get("resume_key") or f"{trial.number:04d}"
        seed = int(attrs.get("seed", 0))
        trial.set_user_attr("resume_key", key)
        trial.set_user_attr("seed", seed)
        trial.set_user_attr("role", attrs.get("role", "search"))
        trial.set_user_attr("worker", self.worker_id)
        budget = float(attrs.get("budget", 1.0))  # a multiple of the study's training steps
        cand = self.backend.describe(knobs, budget)
        trial.set_user_attr("budget", budget)
        trial.set_user_attr("steps", cand.steps)
        trial.set_user_attr("params", cand.params)
        trial.set_user_attr("vision_params", cand.vision_params)
        trial.set_user_attr("head_params", cand.head_params)
        trial_dir = self.run_dir / "trials" / key
        trial_dir.mkdir(parents=True, exist_ok=True)
        (trial_dir / "candidate.json").write_text(json.dumps(dataclasses.asdict(cand), indent=1, default=str))
        self.on_event(
            f"train {key} {' '.join(f'{k}={v:.3g}' for k, v in knobs.items())} "
            f"params={cand.params / 1e6:.3g}M seed={seed}"
            + (f" steps={cand.steps}" if cand.steps is not None else ""),
            None,
        )
        model = self.backend.train(cand, self.cfg.seed + seed, trial_dir)
        self.on_event(f"evaluate {key}", None)
        # A size is decided on its seeds, each evaluated on the same init states: only a size's first
        # seed may stop early (the rollout test), and an ``extend`` trial evaluates such a seed on the
        # rest of the init states (the batches it ran replay from eval.jsonl) before seeds combine.
        role = attrs.get("role", "search")
        first = seed == 0 and role not in EXTEND_ROLES and not role.endswith("confirm")
        counts, verdict, rule = self._evaluate(
            model,
            trial_dir,
            sequential=first,
            label=f"evaluate {key}",
            full=not first and self.cfg.decision.rule == "seeds",
        )
        low, high = wilson_interval(counts.successes, counts.rollouts)
        success = counts.overall
        trial.set_user_attr("success", success)
        trial.set_user_attr("success_low", low)
        trial.set_user_attr("success_high", high)
        trial.set_user_attr("successes", counts.successes)
        trial.set_user_attr("rollouts", counts.rollouts)
        trial.set_user_attr("per_suite", counts.per_suite)
        trial.set_user_attr("per_task", counts.per_task)
        trial.set_user_attr("verdict", verdict)
        trial.set_user_attr("rule", rule)
        constraint = verdict_constraint(success, verdict, self.cfg.target)
        trial.set_user_attr("constraint", constraint)  # written to ``constraints`` by the sampler
        return math.log10(cand.params) + (INFEASIBLE_PENALTY if constraint > 0 else 0.0)

    def _evaluate(
        self,
        model: Any,
        trial_dir: Path,
        sequential: bool = True,
        label: str = "evaluate",
        full: bool = False,
    ) -> tuple[Counts, str, str]:
        """Sequential test over batches of init states; finished batches replay from ``eval.jsonl``.
        Each finished rollout updates the progress line: ``label: 17/40 rollouts of inits 0-1, ...``."""
        log_path = trial_dir / "eval.jsonl"
        done: dict[tuple[int, int], Counts] = {}
        if log_path.exists():
            for line in log_path.read_text().splitlines():
                if line.strip():
                    row = json.loads(line)
                    done[tuple(row["inits"])] = Counts(row["per_suite"], row.get("per_task", {}))
        total = Counts()
        b = self.cfg.eval.batch_inits
        n_init = self.backend.n_init_states
        verdict = None
        with contextlib.ExitStack() as stack:
            run = None
            for start in range(0, n_init, b):
                inits = range(start, min(start + b, n_init))
                counts = done.get((inits.start, inits.stop))
                if counts is None:
                    if run is None:
                        run = stack.enter_context(self.backend.evaluator(model))

                    def counted(
                        k: int, n: int, won: int, before: Counts = total, batch: range = inits
                    ) -> None:
                        self.on_event(
                            f"{label}: {k}/{n} rollouts of inits {batch.start}-{batch.stop - 1}, "
                            f"{before.successes + won}/{before.rollouts + k} successes so far",
                            None,
                        )

                    counts = run(inits, on_rollout=counted)
                    with open(log_path, "a") as fh:
                        batch = {"inits": [inits.start, inits.stop], "per_suite": counts.per_suite}
                        fh.write(json.dumps({**batch, "per_task": counts.per_task}) + "\n")
                total = total.merge(counts)
                if sequential:
                    verdict = self.test.check(total.successes, total.rollouts)
                elif not full and self.test.hopeless(total.successes, total.rollouts):
                    verdict = ("fail", "ucb")
                if verdict is not None:
                    break
        if verdict is None:
            verdict = self.test.final(total.successes, total.rollouts)
        return total, verdict[0], verdict[1]

    def save_config(
        self, backend_spec: dict[str, Any], task_names: list[str] | None = None, version: int = 1
    ) -> None:
        """Store the study config and backend in the study so ``capfloor worker`` needs only the URL,
        and the task set's task names and version, so that a study is not resumed on a task set that
        changed."""
        stored = self.study.user_attrs.get(ATTR_CONFIG)
        if stored is not None and stored.get("target") != self.cfg.target:
            raise CapfloorError(
                f"study {self.cfg.name!r} already runs with target {stored['target']} "
                f"(use another --study name, or the same --target)"
            )
        if stored is None:
            self.study.set_user_attr(ATTR_CONFIG, self.cfg.to_dict())
            self.study.set_user_attr(ATTR_BACKEND, backend_spec)
        if task_names is not None and ATTR_TASKS not in self.study.user_attrs:
            self.study.set_user_attr(ATTR_TASKS, task_names)
            self.study.set_user_attr(ATTR_TASKSET_VERSION, version)
