"""The capacity-floor search: the smallest candidate of the MINERVA family that still meets a target.

One Optuna study per search, one objective: minimise ``log10(params)``; success enters as the
constraint ``target - success`` (feasible when <= 0, ``trial.set_constraint``). A trial is
``resolve config -> train -> evaluate (sequential test) -> record``, run by a :class:`Backend`
(:class:`TrainEvalBackend` trains and rolls out for real, :class:`OracleBackend` simulates the paper's
scaling curve for tests and the efficiency benchmark).

Which candidate runs next is decided here, not by the sampler (:func:`plan`): anchors along the width
axis first, then bisection of the bracket between the largest failing and the smallest passing size,
and, once the bracket is within ``resolution``, the finalist is re-trained with extra seeds. Each
proposal is an ``enqueue_trial`` with the width fixed; the study's seeded ``GPSampler`` fills any
other knob of the space (keypoints, head width). Hyperband-style pruning is deliberately absent: it
ranks by the objective, which here would prune the smallest (best) learners first.

Each candidate's evaluation is a sequential probability ratio test (SPRT) over batches of rollouts
with an indifference zone around the target (:class:`SequentialTest`): clear passes and clear failures
stop after a few batches, and a hopeless candidate (Wilson upper bound under the zone) stops at once,
its constraint recorded before the trial ends.

Storage (:func:`open_storage`): an Optuna journal file in ``runs/<study>/`` by default (several local
processes can share it); ``postgresql+psycopg2://...`` for several machines, with a heartbeat and
``RetryHeartbeatStaleTrialCallback``. Trials keep their own ``resume_key`` in ``user_attrs`` and
their files in ``runs/<study>/trials/<resume_key>/``, so a retried trial (after SIGKILL, Ctrl-C or a
crash) resumes training from its last checkpoint and replays finished evaluation batches.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import json
import math
import multiprocessing
import os
import socket
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from capfloor.errors import CapfloorError
from capfloor.study import StudyConfig, study_from_dict

__all__ = [
    "Counts",
    "SequentialTest",
    "Candidate",
    "Backend",
    "OracleBackend",
    "TrainEvalBackend",
    "TrialRecord",
    "FloorState",
    "Proposal",
    "plan",
    "decide_floor",
    "records_from_study",
    "open_storage",
    "Search",
    "run_search",
    "run_worker",
    "wilson_interval",
    "PAPER_CURVE",
]

_MAX_RETRY = 3
_ATTR_CONFIG = "capfloor_study"
_ATTR_BACKEND = "capfloor_backend"
_ATTR_TASKS = "capfloor_tasks"
_ATTR_TASKSET_VERSION = "capfloor_taskset_version"


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial rate; ``(0, 1)`` when ``n == 0``."""
    if n <= 0:
        return 0.0, 1.0
    from statistics import NormalDist

    z = NormalDist().inv_cdf(0.5 + confidence / 2)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass
class Counts:
    """Rollout successes per suite: ``{suite: [successes, rollouts]}``."""

    per_suite: dict[str, list[int]] = field(default_factory=dict)

    def merge(self, other: Counts) -> Counts:
        out = {s: list(v) for s, v in self.per_suite.items()}
        for suite, (k, n) in other.per_suite.items():
            prev = out.setdefault(suite, [0, 0])
            prev[0] += int(k)
            prev[1] += int(n)
        return Counts(out)

    @property
    def successes(self) -> int:
        return sum(k for k, _ in self.per_suite.values())

    @property
    def rollouts(self) -> int:
        return sum(n for _, n in self.per_suite.values())

    @property
    def overall(self) -> float:
        """Mean of the suite means (the paper's "average"); 0 without rollouts."""
        rates = [k / n for k, n in self.per_suite.values() if n]
        return float(np.mean(rates)) if rates else 0.0

    def suite_rates(self) -> dict[str, float]:
        return {s: k / n for s, (k, n) in self.per_suite.items() if n}


@dataclass(frozen=True)
class SequentialTest:
    """SPRT of ``H0: p = target - d`` against ``H1: p = target + d`` over pooled rollouts.

    ``check`` after each batch returns ``"pass"``, ``"fail"`` or None (keep sampling); ``final`` decides
    when the rollout budget is spent (pass when the likelihood ratio favours H1).
    """

    target: float
    indifference: float = 0.01
    alpha: float = 0.05
    beta: float = 0.05
    ucb_confidence: float = 0.99

    @property
    def p0(self) -> float:
        return min(max(self.target - self.indifference, 1e-4), 1 - 1e-4)

    @property
    def p1(self) -> float:
        return min(self.target + self.indifference, 1.0)

    def llr(self, k: int, n: int) -> float:
        """Log-likelihood ratio of H1 over H0 after ``k`` successes in ``n`` rollouts."""
        p0, p1 = self.p0, self.p1
        out = k * math.log(p1 / p0)
        if n > k:
            out += -math.inf if p1 >= 1 else (n - k) * math.log((1 - p1) / (1 - p0))
        return out

    def hopeless(self, k: int, n: int) -> bool:
        """The Wilson upper bound is below the indifference zone: no more rollouts can save it."""
        return n > 0 and wilson_interval(k, n, 2 * self.ucb_confidence - 1)[1] < self.p0

    def check(self, k: int, n: int) -> tuple[str, str] | None:
        """``(verdict, rule)`` once the evidence is conclusive, else None."""
        if self.hopeless(k, n):
            return "fail", "ucb"
        llr = self.llr(k, n)
        if llr >= math.log((1 - self.beta) / self.alpha):
            return "pass", "sprt"
        if llr <= math.log(self.beta / (1 - self.alpha)):
            return "fail", "sprt"
        return None

    def final(self, k: int, n: int) -> tuple[str, str]:
        return ("pass" if self.llr(k, n) >= 0 else "fail"), "budget"

    @classmethod
    def from_study(cls, cfg: StudyConfig) -> SequentialTest:
        d = cfg.decision
        return cls(cfg.target, d.indifference, d.alpha, d.beta, d.ucb_confidence)


@dataclass
class Candidate:
    """One resolved point of the search space."""

    knobs: dict[str, float]
    params: int
    vision_params: int | None = None
    head_params: int | None = None
    config: dict[str, Any] = field(default_factory=dict)


class Backend(Protocol):
    """What a trial needs: resolve knobs, train one seed, evaluate batches of init states.

    ``train`` must resume from whatever it left in ``trial_dir`` (a retried trial calls it again with
    the same directory); ``evaluator`` yields a callable mapping a range of init indices to the
    per-suite counts over all tasks on those init states.
    """

    n_init_states: int

    def describe(self, knobs: dict[str, float]) -> Candidate: ...

    def train(self, candidate: Candidate, seed: int, trial_dir: Path) -> Any: ...

    def evaluator(self, model: Any) -> contextlib.AbstractContextManager[Callable[[range], Counts]]: ...


# The paper's scaling figure: (total parameters, average success over 2,000 rollouts).
PAPER_CURVE: tuple[tuple[float, float], ...] = (
    (0.09e6, 0.683),
    (0.24e6, 0.886),
    (0.54e6, 0.9505),
    (0.99e6, 0.9675),
    (4.89e6, 0.9715),
    (9.66e6, 0.9745),
)


def _stable_seed(*parts: Any) -> int:
    import hashlib

    digest = hashlib.sha256(repr(parts).encode()).digest()
    return int.from_bytes(digest[:8], "little")


@dataclass
class OracleBackend:
    """A simulated family: params from the width, success from a scaling curve, binomial rollouts.

    ``params = base_params * width**2``; a trained seed's true success is the curve (piecewise linear
    in log10 params) plus a training-seed offset ``N(0, seed_sd)``; each rollout succeeds with that
    probability. Everything is a deterministic function of ``(oracle_seed, width, seed, init range)``,
    so a retried trial sees the same model. ``train_seconds`` makes training take wall time, in
    resumable one-second steps recorded in ``trial_dir/oracle_train.json`` (for kill/resume tests).
    """

    curve: tuple[tuple[float, float], ...] = PAPER_CURVE
    base_params: float = 0.54e6
    seed_sd: float = 0.005
    oracle_seed: int = 0
    suites: tuple[str, ...] = ("spatial", "object", "goal", "long")
    tasks_per_suite: int = 10
    n_init_states: int = 50
    train_seconds: float = 0.0

    def true_success(self, params: float) -> float:
        """The curve at ``params`` (mean over training seeds)."""
        xs = np.log10([p for p, _ in self.curve])
        ys = np.array([s for _, s in self.curve])
        return float(np.clip(np.interp(math.log10(params), xs, ys), 0.0, 1.0))

    def crossing(self, target: float) -> float:
        """Smallest params where the curve reaches ``target`` (the true floor)."""
        xs = np.log10([p for p, _ in self.curve])
        ys = np.array([s for _, s in self.curve])
        if ys[0] >= target:
            return float(10 ** xs[0])
        for i in range(1, len(xs)):
            if ys[i] >= target:
                t = (target - ys[i - 1]) / (ys[i] - ys[i - 1])
                return float(10 ** (xs[i - 1] + t * (xs[i] - xs[i - 1])))
        return math.inf

    def describe(self, knobs: dict[str, float]) -> Candidate:
        width = float(knobs["width"])
        params = int(round(self.base_params * width**2))
        return Candidate(dict(knobs), params, int(params * 0.6), params - int(params * 0.6), {"width": width})

    def train(self, candidate: Candidate, seed: int, trial_dir: Path) -> dict[str, Any]:
        trial_dir.mkdir(parents=True, exist_ok=True)
        state_path = trial_dir / "oracle_train.json"
        state = json.loads(state_path.read_text()) if state_path.exists() else {"seconds": 0, "starts": []}
        state["starts"].append(state["seconds"])  # > 0: this run resumed a checkpoint
        while state["seconds"] < self.train_seconds:
            time.sleep(min(1.0, self.train_seconds - state["seconds"]))
            state["seconds"] += 1
            state_path.write_text(json.dumps(state))
        rng = np.random.default_rng(_stable_seed(self.oracle_seed, round(candidate.knobs["width"], 9), seed))
        success = self.true_success(candidate.params) + rng.normal(0.0, self.seed_sd)
        return {"success": float(np.clip(success, 0.0, 1.0)), "key": (candidate.knobs["width"], seed)}

    @contextlib.contextmanager
    def evaluator(self, model: dict[str, Any]) -> Iterator[Callable[[range], Counts]]:
        def run(inits: range) -> Counts:
            rng = np.random.default_rng(_stable_seed(self.oracle_seed, model["key"], inits.start, inits.stop))
            n = self.tasks_per_suite * len(inits)
            return Counts({s: [int(rng.binomial(n, model["success"])), n] for s in self.suites})

        yield run


class TrainEvalBackend:
    """The real pipeline: ``capfloor.train.train`` then ``capfloor.evaluate.Evaluator`` rollouts.

    Knobs map onto ``minerva_models.scale_config``: ``width`` scales the CNN, keypoints and head;
    ``head_width`` multiplies the head's scale on top (the vision/head split); ``keypoints``
    multiplies the keypoint count.
    """

    def __init__(self, cfg: StudyConfig):
        from capfloor.tasksets import get_taskset

        self.cfg = cfg
        self.taskset = get_taskset(cfg.tasks)
        self.n_init_states = min(cfg.eval.max_inits, self.taskset.n_init_states)

    def _model_config(self, knobs: dict[str, float]) -> Any:
        from capfloor.train import build_model_config
        from minerva_models import scale_config

        space = self.cfg.space
        overrides = dict(space.overrides)
        base = build_model_config(space.base, self.taskset, head=overrides.pop("head", None))
        if overrides:
            base = base.replace(**overrides)
        width = float(knobs["width"])
        cfg = scale_config(
            base,
            width=width,
            head=width * float(knobs.get("head_width", 1.0)),
            channel_multiple=space.channel_multiple,
        )
        if "keypoints" in knobs:
            cfg = cfg.replace(n_keypoints=max(4, int(round(cfg.n_keypoints * knobs["keypoints"]))))
        return cfg

    def describe(self, knobs: dict[str, float]) -> Candidate:
        from minerva_models import count_parameters

        mcfg = self._model_config(knobs)
        counted = count_parameters(mcfg)
        return Candidate(
            dict(knobs), int(counted["total"]), counted.get("vision"), counted.get("head"), mcfg.to_dict()
        )

    def train(self, candidate: Candidate, seed: int, trial_dir: Path) -> Path:
        from capfloor.train import TrainConfig, train

        kwargs = {"tasks": self.cfg.tasks, "dataset": None, **self.cfg.train}
        kwargs.update(model=self._model_config(candidate.knobs), seed=seed)
        if self.cfg.teacher not in (None, "auto"):
            kwargs["teacher"] = self.cfg.teacher
        try:
            tcfg = TrainConfig(**kwargs)
        except TypeError as exc:
            raise CapfloorError(f"study train section: {exc} (use TrainConfig fields)") from exc
        import torch

        threads = torch.get_num_threads()
        if not torch.cuda.is_available():
            torch.set_num_threads(_train_threads())
        try:
            return Path(train(tcfg, trial_dir / "train", progress=False))
        finally:
            torch.set_num_threads(threads)

    @contextlib.contextmanager
    def evaluator(self, model: Path) -> Iterator[Callable[[range], Counts]]:
        from capfloor.evaluate import Evaluator

        with Evaluator(model, self.cfg.tasks, workers=self.cfg.eval.workers, progress=False) as ev:

            def run(inits: range) -> Counts:
                res = ev.run(init_indices=list(inits))
                return Counts({s: [int(v["successes"]), int(v["n"])] for s, v in res.per_suite().items()})

            yield run


@dataclass
class TrialRecord:
    """What the planner and the report need from one Optuna trial."""

    number: int
    state: str
    key: str | None
    knobs: dict[str, float]
    seed: int
    role: str
    params: int | None = None
    vision_params: int | None = None
    head_params: int | None = None
    successes: int = 0
    rollouts: int = 0
    success: float | None = None
    low: float | None = None
    high: float | None = None
    per_suite: dict[str, list[int]] = field(default_factory=dict)
    verdict: str | None = None
    rule: str | None = None
    worker: str | None = None


def records_from_study(study: Any) -> list[TrialRecord]:
    """One :class:`TrialRecord` per trial, in trial-number order."""
    out = []
    for t in study.get_trials(deepcopy=False):
        fixed = t.system_attrs.get("fixed_params", {}) if hasattr(t, "system_attrs") else {}
        knobs = {k: float(v) for k, v in {**fixed, **t.params}.items()}
        a = t.user_attrs
        out.append(
            TrialRecord(
                number=t.number,
                state=t.state.name.lower(),
                key=a.get("resume_key"),
                knobs=knobs,
                seed=int(a.get("seed", 0)),
                role=a.get("role", "search"),
                params=a.get("params"),
                vision_params=a.get("vision_params"),
                head_params=a.get("head_params"),
                successes=int(a.get("successes", 0)),
                rollouts=int(a.get("rollouts", 0)),
                success=a.get("success"),
                low=a.get("success_low"),
                high=a.get("success_high"),
                per_suite=a.get("per_suite", {}),
                verdict=a.get("verdict"),
                rule=a.get("rule"),
                worker=a.get("worker"),
            )
        )
    return out


def _knob_key(knobs: dict[str, float]) -> tuple[tuple[str, float], ...]:
    return tuple(sorted((k, round(float(v), 6)) for k, v in knobs.items()))


@dataclass
class Group:
    """All finished trainings of one candidate (same knobs, different seeds)."""

    knobs: dict[str, float]
    params: int
    records: list[TrialRecord]
    status: str
    confirmed: bool

    @property
    def width(self) -> float:
        return self.knobs["width"]

    @property
    def seeds(self) -> list[int]:
        return sorted({r.seed for r in self.records})

    @property
    def mean_success(self) -> float:
        """Success over all seeds' rollouts pooled (an early-stopped evaluation weighs less)."""
        n = sum(r.rollouts for r in self.records)
        return sum(r.successes for r in self.records) / n if n else 0.0


@dataclass
class FloorState:
    """The decision so far: the bracket ``(lo, hi)`` and whether ``hi`` is the confirmed floor."""

    groups: list[Group]
    lo: Group | None
    hi: Group | None
    closed: bool
    done: bool
    reason: str

    @property
    def floor(self) -> Group | None:
        """The floor; when the search stopped early, the best candidate so far (a confirmed pass if any)."""
        if self.hi is None or self.hi.confirmed:
            return self.hi
        lo_params = self.lo.params if self.lo is not None else 0
        confirmed = [g for g in self.groups if g.confirmed and g.status == "pass" and g.params > lo_params]
        return min(confirmed, key=lambda g: g.params) if confirmed else self.hi

    def ratio(self) -> float | None:
        if self.lo is None or self.hi is None:
            return None
        return self.hi.params / self.lo.params


@dataclass(frozen=True)
class Proposal:
    """The next trial to run: fixed knobs, training seed index, and why."""

    knobs: dict[str, float]
    seed: int
    role: str


def _group(records: Sequence[TrialRecord], cfg: StudyConfig) -> list[Group]:
    by: dict[tuple, list[TrialRecord]] = {}
    for r in records:
        if r.state == "complete" and r.success is not None and r.params is not None:
            by.setdefault(_knob_key(r.knobs), []).append(r)
    groups = []
    d = cfg.decision
    for recs in by.values():
        seen: dict[int, TrialRecord] = {}
        for r in sorted(recs, key=lambda r: r.number):
            seen.setdefault(r.seed, r)
        recs = sorted(seen.values(), key=lambda r: r.seed)
        confirmed = len(recs) >= d.seeds and d.seeds > 1
        if confirmed:
            pooled = sum(r.successes for r in recs) / max(1, sum(r.rollouts for r in recs))
            status = "pass" if pooled >= cfg.target - d.confirm_margin else "fail"
        else:
            status = recs[0].verdict or "fail"
        groups.append(Group(dict(recs[0].knobs), int(recs[0].params), recs, status, confirmed))
    return sorted(groups, key=lambda g: g.params)


def decide_floor(
    records: Sequence[TrialRecord], cfg: StudyConfig, params_of: Callable[[float], int]
) -> FloorState:
    """The bracket from finished trials: ``lo`` the largest failing size, ``hi`` the smallest pass above it.

    A pass below a larger failing size is treated as a lucky evaluation and ignored. ``closed`` when
    ``hi / lo <= resolution`` (or ``hi`` is the smallest width of the space); ``done`` when ``hi`` is
    also confirmed by all its seeds, or when nothing in the space passes.
    """
    groups = _group(records, cfg)
    d = cfg.decision
    low_w, high_w = cfg.space.width
    fails = [g for g in groups if g.status == "fail"]
    lo = max(fails, key=lambda g: g.params) if fails else None
    above = [g for g in groups if g.status == "pass" and (lo is None or g.params > lo.params)]
    hi = min(above, key=lambda g: g.params) if above else None
    closed = False
    if hi is not None:
        at_bottom = hi.width <= low_w * (1 + 1e-9)
        closed = at_bottom or (lo is not None and hi.params / lo.params <= d.resolution)
    full = hi is not None and (hi.confirmed or d.seeds <= 1)
    if closed and full and not _needs_confirmation(lo, cfg):
        return FloorState(
            groups, lo, hi, True, True, "floor" if lo is not None else "floor at the smallest width"
        )
    if hi is None and lo is not None and lo.width >= high_w * (1 - 1e-9):
        return FloorState(groups, lo, hi, False, True, "no candidate in the space meets the target")
    return FloorState(groups, lo, hi, closed, False, "searching")


def _needs_confirmation(group: Group | None, cfg: StudyConfig) -> bool:
    """A single-seed failure inside the indifference zone: one training seed can move it across the target."""
    if group is None or group.confirmed or cfg.decision.seeds <= 1:
        return False
    k = sum(r.successes for r in group.records)
    n = sum(r.rollouts for r in group.records)
    return group.status == "fail" and wilson_interval(k, n, 0.95)[1] >= cfg.target - cfg.decision.indifference


def _trainings_used(records: Sequence[TrialRecord]) -> int:
    keys = set()
    for r in records:
        if r.state in ("complete", "running", "waiting", "fail", "pruned"):
            keys.add(r.key if r.key is not None else f"#{r.number}")
    return len(keys)


def plan(
    records: Sequence[TrialRecord], cfg: StudyConfig, params_of: Callable[[float], int]
) -> tuple[str, Proposal | None, FloorState]:
    """Next step: ``("run", proposal)``, ``("wait", None)`` (running trials decide) or ``("done", None)``."""
    state = decide_floor(records, cfg, params_of)
    active = [r for r in records if r.state in ("running", "waiting")]
    if state.done:
        return "done", None, state
    if _trainings_used(records) >= cfg.decision.max_trainings:
        state.reason = "trial budget spent"
        return ("wait" if active else "done"), None, state
    low_w, high_w = cfg.space.width
    tried = {(_knob_key({"width": r.knobs["width"]}), r.seed) for r in records if "width" in r.knobs}
    busy_widths = sorted(r.knobs["width"] for r in active if "width" in r.knobs)

    def fresh(width: float, seed: int = 0) -> bool:
        return (_knob_key({"width": width}), seed) not in tried

    for a in cfg.space.first_anchors():
        if fresh(a):
            return "run", Proposal({"width": a}, 0, "anchor"), state
    lo, hi = state.lo, state.hi
    if state.closed:
        # Confirm a borderline failure below the floor first: if it passes, it is the new floor.
        for group in ([lo] if _needs_confirmation(lo, cfg) else []) + [hi]:
            done_or_busy = {r.seed for r in records if _knob_key(r.knobs) == _knob_key(group.knobs)}
            missing = [s for s in range(cfg.decision.seeds) if s not in done_or_busy]
            if missing:
                return "run", Proposal(dict(group.knobs), missing[0], "confirm"), state
            if len(done_or_busy) < cfg.decision.seeds or not group.confirmed:
                return ("wait" if active else "done"), None, state
        return ("wait" if active else "done"), None, state
    left = lo.width if lo is not None else low_w
    right = hi.width if hi is not None else high_w
    left_p = lo.params if lo is not None else params_of(low_w)
    right_p = hi.params if hi is not None else params_of(high_w)
    # An untested end of the space is probed once the bracket to it is narrow.
    if lo is None and right_p / left_p <= cfg.decision.resolution and fresh(low_w):
        if not any(abs(w - low_w) < 1e-9 for w in busy_widths):
            return "run", Proposal({"width": low_w}, 0, "search"), state
    if hi is None and right_p / left_p <= cfg.decision.resolution and fresh(high_w):
        if not any(abs(w - high_w) < 1e-9 for w in busy_widths):
            return "run", Proposal({"width": high_w}, 0, "search"), state
    # Split the widest gap left by the running trials inside the bracket (plain bisection with one worker).
    cuts = [left] + [w for w in busy_widths if left < w < right] + [right]
    best = None
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        ratio = params_of(b) / max(params_of(a), 1)
        if ratio > cfg.decision.resolution and (best is None or ratio > best[0]):
            best = (ratio, a, b)
    if best is not None:
        mid = math.sqrt(best[1] * best[2])
        if fresh(mid):
            return "run", Proposal({"width": mid}, 0, "search"), state
    return ("wait" if active else "done"), None, state


def open_storage(spec: str | None, run_dir: Path, heartbeat_s: int | None = None) -> Any:
    """An Optuna storage: ``None`` -> a journal in ``run_dir``; an RDB URL; ``:memory:``; a .journal path."""
    import optuna
    from optuna.storages import JournalStorage, RDBStorage, RetryHeartbeatStaleTrialCallback
    from optuna.storages.journal import JournalFileBackend

    _quiet_optuna()
    if spec == ":memory:":
        return optuna.storages.InMemoryStorage()
    if spec is None or spec.endswith(".journal") or spec.startswith("journal:"):
        path = Path(spec.removeprefix("journal:")) if spec else run_dir / "study.journal"
        path.parent.mkdir(parents=True, exist_ok=True)
        return JournalStorage(JournalFileBackend(str(path)))
    if "://" in spec:
        # A worker that stops beating for 3 intervals is dead; its trial is retried (Optuna's callback).
        heartbeat_s = heartbeat_s or int(os.environ.get("CAPFLOOR_HEARTBEAT_S", "10"))
        try:
            return RDBStorage(
                spec,
                heartbeat_interval=heartbeat_s,
                grace_period=3 * heartbeat_s,
                heartbeat_stale_trial_callback=RetryHeartbeatStaleTrialCallback(max_retry=_MAX_RETRY),
            )
        except ModuleNotFoundError as exc:
            raise CapfloorError(
                f"storage {spec.split('://')[0]} needs {exc.name} (pip install 'capfloor[distributed]')"
            ) from exc
        except Exception as exc:  # noqa: BLE001 - SQLAlchemy raises many connection error types
            raise CapfloorError(
                f"cannot open storage {_redact(spec)}: {type(exc).__name__} (check the URL and server)"
            ) from exc
    raise CapfloorError(
        f"unknown storage {spec!r} (use postgresql+psycopg2://..., sqlite:///..., or a .journal path)"
    )


def _redact(url: str) -> str:
    if "@" in url and "://" in url:
        scheme, rest = url.split("://", 1)
        return f"{scheme}://***@{rest.split('@', 1)[1]}"
    return url


class _PlanLock:
    """Serialises planning across workers: an advisory lock on PostgreSQL, else a file lock in the run dir."""

    def __init__(self, storage: Any, run_dir: Path, study_name: str):
        self._engine = None
        self._conn = None
        self._fh = None
        self._thread_lock = threading.Lock()
        url = getattr(storage, "url", None)
        self._key = _stable_seed("capfloor-plan", study_name) % (2**62)
        if isinstance(url, str) and url.startswith("postgresql"):
            import sqlalchemy

            self._engine = sqlalchemy.create_engine(url, poolclass=sqlalchemy.pool.NullPool)
        elif url is not None or not _is_memory(storage):
            run_dir.mkdir(parents=True, exist_ok=True)
            self._path = run_dir / ".plan.lock"
        else:
            self._path = None
        self.held = False

    def acquire(self) -> None:
        self._thread_lock.acquire()
        if self._engine is not None:
            import sqlalchemy

            self._conn = self._engine.connect()
            self._conn.execute(sqlalchemy.text("SELECT pg_advisory_lock(:k)"), {"k": self._key})
        elif self._path is not None:
            self._fh = open(self._path, "a")  # noqa: SIM115 - held across calls
            fcntl.flock(self._fh, fcntl.LOCK_EX)
        self.held = True

    def release(self) -> None:
        if not self.held:
            return
        self.held = False
        if self._conn is not None:
            import sqlalchemy

            self._conn.execute(sqlalchemy.text("SELECT pg_advisory_unlock(:k)"), {"k": self._key})
            self._conn.close()
            self._conn = None
        if self._fh is not None:
            fcntl.flock(self._fh, fcntl.LOCK_UN)
            self._fh.close()
            self._fh = None
        self._thread_lock.release()


def _is_memory(storage: Any) -> bool:
    import optuna

    return isinstance(storage, optuna.storages.InMemoryStorage)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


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

        _quiet_optuna()
        self.cfg = cfg
        self.backend = backend
        self.run_dir = Path(run_dir)
        self.storage = storage
        self.test = SequentialTest.from_study(cfg)
        self.on_event = on_event or (lambda kind, rec: None)
        self._params_cache: dict[float, int] = {}
        sampler = optuna.samplers.GPSampler(seed=cfg.seed, warn_independent_sampling=False)
        self.study = optuna.create_study(
            study_name=cfg.name, storage=storage, sampler=sampler, direction="minimize", load_if_exists=True
        )
        self._lock = _PlanLock(storage, self.run_dir, cfg.name)
        self.worker_id = f"{socket.gethostname()}:{os.getpid()}"

    def params_of(self, width: float) -> int:
        key = round(width, 9)
        if key not in self._params_cache:
            self._params_cache[key] = self.backend.describe({"width": width, **self._default_knobs()}).params
        return self._params_cache[key]

    def _default_knobs(self) -> dict[str, float]:
        space = self.cfg.space
        out = {}
        for name in ("keypoints", "head_width"):
            rng = getattr(space, name)
            if rng is not None:
                out[name] = math.sqrt(rng[0] * rng[1])
        return out

    def records(self) -> list[TrialRecord]:
        return records_from_study(self.study)

    def recover(self) -> int:
        """Fail trials whose worker died and re-queue every failed trial not yet retried; returns how many."""
        import optuna
        from optuna.storages._heartbeat import is_heartbeat_enabled
        from optuna.trial import TrialState

        optuna.storages.fail_stale_trials(self.study)
        host = socket.gethostname()
        # Without a heartbeat (journal file), a RUNNING trial of a dead local process is failed here.
        running = (
            []
            if is_heartbeat_enabled(self.study._storage)
            else self.study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
        )
        for t in running:
            worker = t.user_attrs.get("worker", "")
            w_host, _, w_pid = worker.rpartition(":")
            if (
                w_host == host
                and w_pid.isdigit()
                and int(w_pid) != os.getpid()
                and not _pid_alive(int(w_pid))
            ):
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
            if len(crashes) > _MAX_RETRY:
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
        self.study.enqueue_trial(
            proposal.knobs, user_attrs={"seed": proposal.seed, "role": proposal.role}, skip_if_exists=False
        )

    def step(self) -> str:
        """Plan and (maybe) run one trial. Returns ``"ran"``, ``"wait"`` or ``"done"``."""
        from optuna.trial import TrialState

        self._lock.acquire()
        try:
            self.recover()
            records = self.records()
            waiting = [r for r in records if r.state == "waiting"]
            if not waiting:
                action, proposal, _ = plan(records, self.cfg, self.params_of)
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
        records = self.records()
        state = decide_floor(records, self.cfg, self.params_of)
        if not state.done and _trainings_used(records) >= self.cfg.decision.max_trainings:
            state.reason = "trial budget spent"
        return state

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
        knobs = {"width": trial.suggest_float("width", space.width[0], space.width[1], log=True)}
        for name in ("keypoints", "head_width"):
            rng = getattr(space, name)
            if rng is not None:
                knobs[name] = trial.suggest_float(name, rng[0], rng[1], log=True)
        attrs = trial.user_attrs
        key = attrs.get("resume_key") or f"{trial.number:04d}"
        seed = int(attrs.get("seed", 0))
        trial.set_user_attr("resume_key", key)
        trial.set_user_attr("seed", seed)
        trial.set_user_attr("role", attrs.get("role", "search"))
        trial.set_user_attr("worker", self.worker_id)
        cand = self.backend.describe(knobs)
        trial.set_user_attr("params", cand.params)
        trial.set_user_attr("vision_params", cand.vision_params)
        trial.set_user_attr("head_params", cand.head_params)
        trial_dir = self.run_dir / "trials" / key
        trial_dir.mkdir(parents=True, exist_ok=True)
        (trial_dir / "candidate.json").write_text(json.dumps(dataclasses.asdict(cand), indent=1, default=str))
        self.on_event(
            f"train {key} width={knobs['width']:.3g} params={cand.params / 1e6:.3g}M seed={seed}", None
        )
        model = self.backend.train(cand, self.cfg.seed + seed, trial_dir)
        self.on_event(f"evaluate {key}", None)
        # Confirmation seeds feed a pooled estimate: stopping them early would bias it, so they run
        # the whole evaluation budget (only a hopeless candidate stops).
        counts, verdict, rule = self._evaluate(model, trial_dir, sequential=attrs.get("role") != "confirm")
        low, high = wilson_interval(counts.successes, counts.rollouts)
        success = counts.overall
        trial.set_user_attr("success", success)
        trial.set_user_attr("success_low", low)
        trial.set_user_attr("success_high", high)
        trial.set_user_attr("successes", counts.successes)
        trial.set_user_attr("rollouts", counts.rollouts)
        trial.set_user_attr("per_suite", counts.per_suite)
        trial.set_user_attr("verdict", verdict)
        trial.set_user_attr("rule", rule)
        trial.set_constraint("success", self.cfg.target - success)
        return math.log10(cand.params)

    def _evaluate(self, model: Any, trial_dir: Path, sequential: bool = True) -> tuple[Counts, str, str]:
        """Sequential test over batches of init states; finished batches replay from ``eval.jsonl``."""
        log_path = trial_dir / "eval.jsonl"
        done: dict[tuple[int, int], Counts] = {}
        if log_path.exists():
            for line in log_path.read_text().splitlines():
                if line.strip():
                    row = json.loads(line)
                    done[tuple(row["inits"])] = Counts(row["per_suite"])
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
                    counts = run(inits)
                    with open(log_path, "a") as fh:
                        fh.write(
                            json.dumps({"inits": [inits.start, inits.stop], "per_suite": counts.per_suite})
                            + "\n"
                        )
                total = total.merge(counts)
                if sequential:
                    verdict = self.test.check(total.successes, total.rollouts)
                elif self.test.hopeless(total.successes, total.rollouts):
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
        stored = self.study.user_attrs.get(_ATTR_CONFIG)
        if stored is not None and stored.get("target") != self.cfg.target:
            raise CapfloorError(
                f"study {self.cfg.name!r} already runs with target {stored['target']} "
                f"(use another --study name, or the same --target)"
            )
        if stored is None:
            self.study.set_user_attr(_ATTR_CONFIG, self.cfg.to_dict())
            self.study.set_user_attr(_ATTR_BACKEND, backend_spec)
        if task_names is not None and _ATTR_TASKS not in self.study.user_attrs:
            self.study.set_user_attr(_ATTR_TASKS, task_names)
            self.study.set_user_attr(_ATTR_TASKSET_VERSION, version)


def _task_list_change(old: list[str], new: list[str], old_version: int = 1, new_version: int = 1) -> str:
    """How task list ``old`` (of task-set version ``old_version``) differs from ``new``, for a one-line
    message; empty when they are the same."""
    gone = [n for n in old if n not in new]
    if gone:
        return f"{', '.join(gone[:3])} no longer in it"
    if old != new:
        return "its tasks or their order differ"
    if old_version != new_version:
        return f"version {old_version} of its scenes, now {new_version}"
    return ""


def check_task_list(
    storage: Any, cfg: StudyConfig, task_names: list[str], run_dir: Path, version: int = 1
) -> None:
    """Refuse to resume a study that was run on another task list or version of its task set (a task
    set that changed between releases): its trials' successes would not mean the same. Studies from
    before the task names were stored are not checked; those that stored names but no version ran on
    version 1."""
    import optuna

    try:
        attrs = optuna.load_study(study_name=cfg.name, storage=storage).user_attrs
    except KeyError:
        return
    known = attrs.get(_ATTR_TASKS)
    if known is None:
        return
    change = _task_list_change(known, task_names, attrs.get(_ATTR_TASKSET_VERSION, 1), version)
    if change:
        raise CapfloorError(
            f"study {cfg.name!r} was run on another {cfg.tasks} task list ({change}), "
            f"so its floor does not carry over "
            f"(use another --study name, or delete {run_dir} to start it again)"
        )


def make_backend(cfg: StudyConfig, spec: dict[str, Any]) -> Backend:
    """``{"kind": "train_eval"}`` or ``{"kind": "oracle", ...OracleBackend fields}``."""
    kind = spec.get("kind", "train_eval")
    if kind == "oracle":
        kwargs = {k: v for k, v in spec.items() if k != "kind"}
        if "curve" in kwargs:
            kwargs["curve"] = tuple(tuple(p) for p in kwargs["curve"])
        if "suites" in kwargs:
            kwargs["suites"] = tuple(kwargs["suites"])
        return OracleBackend(**kwargs)
    if kind == "train_eval":
        return TrainEvalBackend(cfg)
    raise CapfloorError(f"unknown backend {kind!r} (use train_eval or oracle)")


def ensure_demos(cfg: StudyConfig, taskset=None) -> None:
    """Record the study's demos (``cfg.demos``) when its ``train.dataset`` path does not hold a finished
    recording of the task set's current tasks yet.

    A recording cut off by Ctrl-C or a crash (``record_demos`` leaves its ``meta/capfloor_demos.partial``
    marker there) is recorded again from the start; so is one that ``record_demos`` made for another
    task list (its ``meta/capfloor_demos.json`` names the tasks), as after an upgrade that changed the
    task set. A dataset capfloor did not record is left alone. ``taskset``: ``cfg.tasks`` already
    built, if the caller has it."""
    dataset = cfg.train.get("dataset")
    if cfg.demos is None or dataset is None:
        return
    from capfloor.demos import record_demos
    from capfloor.tasksets import get_taskset
    from capfloor.tasksets.base import taskset_version

    path = Path(dataset)
    taskset = taskset if taskset is not None else get_taskset(cfg.tasks)
    if path.exists() and not (path / "meta" / "capfloor_demos.partial").exists():
        summary = path / "meta" / "capfloor_demos.json"
        if not summary.exists():
            return
        saved = json.loads(summary.read_text())
        recorded = list(saved.get("per_task", {}))
        names = [t.name for t in taskset.tasks]
        why = _task_list_change(recorded, names, saved.get("taskset_version", 1), taskset_version(taskset))
        if not why:
            return
        print(f"{dataset} holds demos of an older {taskset.name} task list ({why}): recording them again")
    try:
        record_demos(taskset, dataset, overwrite=path.exists(), **cfg.demos)
    except TypeError as exc:
        raise CapfloorError(f"study demos section: {exc} (use record_demos arguments)") from exc


def _train_threads() -> int:
    """Torch threads for one CPU training: ``CAPFLOOR_TORCH_THREADS``, else the cores this process may
    use divided among the local search workers (``CAPFLOOR_LOCAL_WORKERS``, set by ``--workers``).

    Oversubscribing is what hurts: with other processes busy on the same two cores, a step took 3.2 s
    at two threads against 166 ms at one (measured here); one worker alone on an idle 2-core machine
    trains the 0.54M preset 1.7x faster with both cores (139 vs 81 samples/s at batch 32,
    ``benchmarks/train_throughput.py --threads 1,2 --batch-size 32``)."""
    if "CAPFLOOR_TORCH_THREADS" in os.environ:
        return max(1, int(os.environ["CAPFLOOR_TORCH_THREADS"]))
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, cores // max(1, int(os.environ.get("CAPFLOOR_LOCAL_WORKERS", "1"))))


def _worker_entry(
    storage_spec: str | None, study_name: str, run_dir: str, gpu: int | None = None, local_workers: int = 1
) -> None:
    os.environ["CAPFLOOR_LOCAL_WORKERS"] = str(local_workers)
    if gpu is not None:  # one worker per GPU: pin before torch initialises CUDA
        os.environ["CUDA_VISIBLE_DEVICES"] = str(gpu)
    run_worker(storage_spec, study_name, Path(run_dir), progress=False)


def _cuda_count() -> int:
    try:
        import torch

        return torch.cuda.device_count()
    except ImportError:
        return 0


def _train_teacher(cfg: StudyConfig, run_dir: Path) -> StudyConfig:
    """``teacher: auto``: train the widest candidate of the space once and distil every trial from it."""
    backend = TrainEvalBackend(cfg)
    cand = backend.describe({"width": cfg.space.width[1]})
    ckpt = backend.train(cand, cfg.seed, run_dir / "teacher")
    return cfg.with_overrides(teacher=str(ckpt))


def run_worker(
    storage_spec: str | None, study_name: str, run_dir: Path | None = None, progress: bool = True
) -> FloorState:
    """Join an existing study (``capfloor worker``): its config and backend come from the storage."""
    import optuna

    _quiet_optuna()
    run_dir = Path(run_dir) if run_dir is not None else Path("runs") / study_name
    storage = open_storage(storage_spec, run_dir)
    try:
        stored = optuna.load_study(study_name=study_name, storage=storage)
    except KeyError as exc:
        raise CapfloorError(
            f"no study {study_name!r} there (start it: capfloor search --storage URL --study {study_name})"
        ) from exc
    data = stored.user_attrs.get(_ATTR_CONFIG)
    if data is None:
        raise CapfloorError(
            f"study {study_name!r} was not created by capfloor search (start it with capfloor search)"
        )
    cfg = study_from_dict(data, source=f"study {study_name}")
    backend = make_backend(cfg, stored.user_attrs.get(_ATTR_BACKEND, {"kind": "train_eval"}))
    search = Search(cfg, backend, run_dir, storage)
    return search.work()


def run_search(
    cfg: StudyConfig,
    run_dir: Path | None = None,
    storage: str | None = None,
    workers: int = 1,
    backend_spec: dict[str, Any] | None = None,
    progress: bool = True,
) -> FloorState:
    """``capfloor search``: create or resume the study, run ``workers`` local workers, return the floor."""
    _quiet_optuna()
    run_dir = Path(run_dir) if run_dir is not None else Path("runs") / cfg.name
    backend_spec = backend_spec or {"kind": "train_eval"}
    taskset = task_names = None
    version = 1
    if backend_spec.get("kind") == "train_eval":
        from capfloor.tasksets import get_taskset
        from capfloor.tasksets.base import taskset_version

        taskset = get_taskset(cfg.tasks)  # an unknown task set fails before anything is written
        task_names = [t.name for t in taskset.tasks]
        version = taskset_version(taskset)
    run_dir.mkdir(parents=True, exist_ok=True)
    if workers > 1 and storage == ":memory:":
        raise CapfloorError(
            "--workers > 1 needs a shared storage (leave --storage out for the run-dir journal)"
        )
    store = open_storage(storage, run_dir)
    if backend_spec.get("kind") == "train_eval":
        check_task_list(store, cfg, task_names, run_dir, version)
        ensure_demos(cfg, taskset)
        if cfg.teacher == "auto":
            cfg = _train_teacher(cfg, run_dir)
    backend = make_backend(cfg, backend_spec)
    (run_dir / "study.json").write_text(json.dumps(cfg.to_dict(), indent=1))
    with _progress(cfg, progress) as bar:
        search = Search(cfg, backend, run_dir, store, on_event=bar.event)
        search.save_config(backend_spec, task_names, version)
        bar.attach(search)
        if workers <= 1:
            state = search.work()
        else:
            ctx = multiprocessing.get_context("spawn")
            gpus = _cuda_count() if backend_spec.get("kind") == "train_eval" else 0
            procs = [
                ctx.Process(
                    target=_worker_entry,
                    args=(storage, cfg.name, str(run_dir), i % gpus if gpus else None, workers),
                )
                for i in range(workers)
            ]
            for p in procs:
                p.start()
            try:
                while any(p.is_alive() for p in procs):
                    bar.refresh()
                    time.sleep(1.0)
            finally:
                for p in procs:
                    p.join(timeout=5)
            bad = [p.exitcode for p in procs if p.exitcode not in (0, None)]
            if bad:
                raise CapfloorError(
                    f"{len(bad)} worker process(es) exited with {bad} (rerun to resume the study)"
                )
            state = search.state()
        bar.refresh()
    return state


class _Bar:
    """Search progress: trainings used of the budget, plus what the current trial is doing."""

    def __init__(self, cfg: StudyConfig, progress: Any | None):
        self.cfg = cfg
        self.progress = progress
        self.task = progress.add_task("search", total=cfg.decision.max_trainings) if progress else None
        self.search: Search | None = None

    def attach(self, search: Search) -> None:
        self.search = search
        self.refresh()

    def refresh(self, doing: str | None = None) -> None:
        if self.progress is None or self.search is None:
            return
        recs = self.search.records()
        done = sum(1 for r in recs if r.state == "complete")
        state = decide_floor(recs, self.cfg, self.search.params_of)
        bracket = ""
        if state.hi is not None:
            bracket = f" floor<={state.hi.params / 1e6:.3g}M"
        if state.lo is not None:
            bracket += f" fail>={state.lo.params / 1e6:.3g}M"
        desc = f"search {self.cfg.name}{bracket}" + (f" | {doing}" if doing else "")
        self.progress.update(self.task, completed=done, description=desc)

    def event(self, kind: str, rec: TrialRecord | None) -> None:
        if self.progress is None:
            return
        if rec is not None:
            self.progress.console.print(
                f"trial {rec.number:>3} {rec.role:<7} params={rec.params / 1e6:7.3f}M seed={rec.seed} "
                f"success={rec.success:.3f} [{rec.low:.3f}, {rec.high:.3f}] n={rec.rollouts} "
                f"{rec.verdict} ({rec.rule})"
            )
            self.refresh()
        else:
            self.refresh(kind)


@contextlib.contextmanager
def _progress(cfg: StudyConfig, enabled: bool) -> Iterator[_Bar]:
    if not enabled:
        yield _Bar(cfg, None)
        return
    from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn

    from capfloor.progress import Progress

    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        transient=False,
    ) as progress:
        yield _Bar(cfg, progress)


def _quiet_optuna() -> None:
    """Optuna logs every trial (and, at WARNING, a traceback for a trial stopped by Ctrl-C) and warns
    that fail_stale_trials is experimental; our bar and the CLI's one-line errors say it all."""
    import warnings

    import optuna

    optuna.logging.set_verbosity(optuna.logging.ERROR)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    warnings.filterwarnings("ignore", message=".*heartbeat_interval.*")
