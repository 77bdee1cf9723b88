"""The study file of ``capfloor sweep``: a grid of variants x training seeds, and its expanded plan.

A sweep file (``studies/paper/*.yaml``) names a task set, the training seeds, the defaults every
variant starts from (model, head, training fields, evaluation), and the variants, each changing some of
them. :func:`build_plan` expands it into trainings and evaluations: variants whose training
configuration is equal (they differ only in evaluation) share one training per seed, and every
evaluation of one seed runs the same init states, so variants can be compared rollout by rollout.

Example (one variant per line)::

    name: tabletop-inference
    tasks: tabletop
    figure: "Sec. V-E, inference-time strategy (25 episodes/task screens)"
    seeds: [0]
    baseline: temporal_ensembling
    model: minerva-0.5m
    train: {dataset: data/tabletop, steps: 12000, batch_size: 32, lr: 1.0e-3}
    eval: {episodes: 50, workers: 2}
    variants:
      - {name: temporal_ensembling, paper: 96.3}
      - {name: chunking_h1, eval: {strategy: chunking, horizon: 1}, paper: 94.1}
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from capfloor.common.errors import CapfloorError
from capfloor.configs.eval import RUNTIMES, EvalOptions
from capfloor.configs.study import STUDIES_DIR

__all__ = [
    "apply_sweep_overrides",
    "select_variants",
    "EvalSpec",
    "VariantConfig",
    "Throughput",
    "SweepConfig",
    "TrainingJob",
    "EvalJob",
    "SweepPlan",
    "load_sweep",
    "sweep_from_dict",
    "build_plan",
    "format_plan",
]

_TEACHER_FIELDS = ("n_obs_steps", "chunk_size", "state_dim", "action_dim", "n_tasks", "views")
_INHERIT = "inherit"  # a variant's teacher when the file does not name one
_NO_TEACHER = "none"


@dataclass(frozen=True)
class EvalSpec(EvalOptions):
    """How one variant is evaluated: :class:`capfloor.evaluate.EvalOptions` fields plus the budget.

    The strategy fields are inherited from :class:`EvalOptions`, documented and validated there.

    Attributes:
        tasks: task sets to evaluate on (default: the sweep's training task set).
        episodes: init states per task (``0..episodes-1``, the same for every variant).
        workers: simulator processes.
        runtime: ``torch``, or ``onnx`` (the checkpoint exported and run with ONNX Runtime, as
            ``capfloor eval --runtime onnx``: the same strategies, several times faster rollouts).
    """

    tasks: tuple[str, ...] | None = None
    episodes: int = 50
    workers: int = 1
    runtime: str = "torch"

    def __post_init__(self) -> None:
        if self.runtime not in RUNTIMES:
            raise CapfloorError(f"eval runtime={self.runtime!r} (choose one of: {', '.join(RUNTIMES)})")
        if isinstance(self.episodes, bool) or not isinstance(self.episodes, int) or self.episodes < 1:
            raise CapfloorError(f"eval episodes={self.episodes!r} must be an integer >= 1")
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 1:
            raise CapfloorError(f"eval workers={self.workers!r} must be an integer >= 1")
        if self.tasks is not None:
            tasks = (self.tasks,) if isinstance(self.tasks, str) else tuple(self.tasks)
            object.__setattr__(self, "tasks", tasks)
        super().__post_init__()  # the strategy and its knobs

    def options(self) -> EvalOptions:
        """The strategy fields alone, as every ``eval.json`` records them."""
        return EvalOptions(**{f.name: getattr(self, f.name) for f in dataclasses.fields(EvalOptions)})


@dataclass(frozen=True)
class VariantConfig:
    """One row of the sweep's table.

    Attributes:
        name: short unique name.
        paper: the paper's number for this row (percent success, or the delta the paper reports; see
            ``paper_note``), printed beside ours; None where the paper has none.
        paper_note: what ``paper`` is (e.g. "avg of 3 seeds", "delta, n=1").
        model: preset name or model YAML file (``base:`` + fields); default: the sweep's.
        head: ``flow`` or ``l1``; default: the sweep's (or the model's).
        model_overrides: MinervaConfig fields changed on top of the model.
        scale: ``minerva_models.scale_config`` arguments (``width``, ``vision``, ``head``) applied last.
        train: TrainConfig fields changed (steps, batch_size, ...).
        teacher: a checkpoint dir, ``variant:<name>`` (that variant's checkpoint of the same seed, or
            of its only seed), or ``none``; default: the sweep's.
        seeds: training seeds; default: the sweep's.
        eval: EvalSpec fields changed.
        compare: False for a helper row (a teacher) that the report lists but does not compare.
    """

    name: str
    paper: float | None = None
    paper_note: str = ""
    model: str | None = None
    head: str | None = None
    model_overrides: dict[str, Any] = field(default_factory=dict)
    scale: dict[str, float] = field(default_factory=dict)
    train: dict[str, Any] = field(default_factory=dict)
    teacher: str = _INHERIT
    seeds: tuple[int, ...] | None = None
    eval: dict[str, Any] = field(default_factory=dict)
    compare: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name or any(c in self.name for c in "/\\ "):
            raise CapfloorError(f"variant name={self.name!r} must be a non-empty name without spaces")
        for name in ("model_overrides", "scale", "train", "eval"):
            if not isinstance(getattr(self, name), dict):
                raise CapfloorError(f"variant {self.name}: {name} must be a mapping")
        bad = sorted(set(self.scale) - {"width", "vision", "head"})
        if bad:
            raise CapfloorError(f"variant {self.name}: scale keys {bad} (use width, vision, head)")
        if self.seeds is not None:
            object.__setattr__(self, "seeds", _seeds(self.seeds, f"variant {self.name}"))
        if self.teacher is None:
            object.__setattr__(self, "teacher", _NO_TEACHER)


@dataclass(frozen=True)
class Throughput:
    """Measured rates the ``--dry-run`` estimate uses (say where each was measured in ``source``).

    Attributes:
        train_steps_per_s: optimiser steps per second of one training.
        rollout_steps_per_s: env steps per second of one eval worker (policy + simulator).
        mean_length: mean episode length as a fraction of the task's ``max_steps`` (failures run to
            the limit, successes stop early).
        source: where and how these were measured.
    """

    train_steps_per_s: float = 10.0
    rollout_steps_per_s: float = 10.0
    mean_length: float = 0.6
    source: str = ""

    def __post_init__(self) -> None:
        for name in ("train_steps_per_s", "rollout_steps_per_s", "mean_length"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
                raise CapfloorError(f"throughput {name}={value!r} must be a number > 0")


@dataclass(frozen=True)
class SweepConfig:
    """A sweep file: a grid of variants x training seeds on one task set (see the module docstring).

    Attributes:
        name: the Optuna study's name and ``runs/<name>/``.
        tasks: the training task set.
        figure: the paper's figure or table this sweep reproduces.
        baseline: the variant every other is compared with (and whose seeds make the seed band).
        seeds: training seeds of every variant (unless it names its own).
        model / head / teacher: defaults of every variant.
        train: TrainConfig fields of every training (``dataset``, ``steps``, ...).
        eval: EvalSpec fields of every evaluation.
        demos: ``record_demos`` arguments: record the scripted demos at ``train.dataset`` first when
            it holds none (as ``capfloor search`` does).
        throughput: rates for the ``--dry-run`` estimate.
        note: free text printed with the plan (what the file does not reproduce, and why).
        variants: the rows.
    """

    name: str
    tasks: str
    figure: str
    baseline: str
    variants: tuple[VariantConfig, ...]
    seeds: tuple[int, ...] = (0,)
    model: str = "minerva-0.5m"
    head: str | None = None
    teacher: str = _NO_TEACHER
    train: dict[str, Any] = field(default_factory=dict)
    eval: dict[str, Any] = field(default_factory=dict)
    demos: dict[str, Any] | None = None
    throughput: Throughput = field(default_factory=Throughput)
    note: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name or any(c in self.name for c in "/\\ "):
            raise CapfloorError(f"sweep name={self.name!r} must be a non-empty name without spaces")
        object.__setattr__(self, "seeds", _seeds(self.seeds, "sweep"))
        names = [v.name for v in self.variants]
        if not names:
            raise CapfloorError("a sweep needs at least one variant (add a variants: list)")
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise CapfloorError(f"variant names {dup} appear twice (give each row its own name)")
        if self.baseline not in names:
            raise CapfloorError(f"baseline {self.baseline!r} is not a variant (one of: {', '.join(names)})")
        for v in self.variants:
            if v.teacher.startswith("variant:") and v.teacher.removeprefix("variant:") not in names:
                raise CapfloorError(f"variant {v.name}: teacher {v.teacher!r} names no variant")
        for v in self.variants:
            self.eval_spec(v)
        self._check_train_fields()

    def _check_train_fields(self) -> None:
        """Unknown training fields are refused here, when the file is read (and by ``--dry-run``), not
        when its first training starts, possibly hours into the sweep."""
        from capfloor.configs.train import TrainConfig

        known = {f.name for f in dataclasses.fields(TrainConfig)}
        sections = [("train", self.train)] + [(f"variant {v.name}: train", v.train) for v in self.variants]
        for where, section in sections:
            bad = sorted(set(section) - known)
            if bad:
                raise CapfloorError(f"{where}: unknown field(s) {bad} (TrainConfig fields: {sorted(known)})")

    def variant(self, name: str) -> VariantConfig:
        return next(v for v in self.variants if v.name == name)

    def eval_spec(self, variant: VariantConfig) -> EvalSpec:
        data = {**self.eval, **variant.eval}
        known = {f.name for f in dataclasses.fields(EvalSpec)}
        bad = sorted(set(data) - known)
        if bad:
            raise CapfloorError(
                f"variant {variant.name}: unknown eval field(s) {bad} (known: {sorted(known)})"
            )
        return EvalSpec(**data)

    def to_dict(self) -> dict[str, Any]:
        return json.loads(json.dumps(dataclasses.asdict(self)))


def _seeds(value: Any, where: str) -> tuple[int, ...]:
    seeds = (value,) if isinstance(value, int) else tuple(value)
    if not seeds or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in seeds):
        raise CapfloorError(f"{where} seeds={value!r} must be a non-empty list of integers >= 0")
    return seeds


def sweep_from_dict(data: Any, source: str = "sweep") -> SweepConfig:
    """Build a :class:`SweepConfig` from parsed YAML; unknown keys are one-line errors."""
    if not isinstance(data, dict):
        raise CapfloorError(f"{source} must be a mapping (see studies/paper/)")
    data = dict(data)
    known = {f.name for f in dataclasses.fields(SweepConfig)}
    bad = sorted(set(data) - known)
    if bad:
        raise CapfloorError(f"{source}: unknown field(s) {bad} (known: {', '.join(sorted(known))})")
    rows = data.pop("variants", None)
    if not isinstance(rows, list):
        raise CapfloorError(f"{source}: variants must be a list of mappings")
    vknown = {f.name for f in dataclasses.fields(VariantConfig)}
    variants = []
    for row in rows:
        if not isinstance(row, dict) or sorted(set(row) - vknown):
            extra = sorted(set(row) - vknown) if isinstance(row, dict) else row
            raise CapfloorError(f"{source}: variant {row!r:.60} has unknown field(s) {extra}")
        variants.append(VariantConfig(**row))
    throughput = data.pop("throughput", None) or {}
    try:
        throughput = Throughput(**throughput)
        return SweepConfig(variants=tuple(variants), throughput=throughput, **data)
    except TypeError as exc:
        raise CapfloorError(f"{source}: {exc}") from None


def load_sweep(path: str | Path) -> SweepConfig:
    import yaml

    path = Path(path)
    if not path.is_file() and (STUDIES_DIR.parent / path).is_file():
        path = STUDIES_DIR.parent / path  # studies/paper/... as the README writes it, from any directory
    if not path.is_file():
        raise CapfloorError(f"sweep file {str(path)!r} not found (pass a YAML file, e.g. studies/paper/...)")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise CapfloorError(f"sweep file {path} does not parse: {str(exc).splitlines()[0]}") from None
    return sweep_from_dict(data, source=str(path))


def apply_sweep_overrides(cfg: SweepConfig, assignments: Sequence[str]) -> SweepConfig:
    """A copy of ``cfg`` with ``KEY=VALUE`` assignments (``capfloor sweep --set``): ``train.steps=6000``,
    ``seeds=[0]``, ``eval.episodes=10``, ``demos.episodes_per_task=20``. Checked as a sweep file is.

    A rescaled training gets another key, so it never resumes or reuses a training of the file's budget.
    """
    from capfloor.configs.study import assign_fields

    data = cfg.to_dict()
    assign_fields(data, assignments)
    return sweep_from_dict(data, source="--set")


def select_variants(cfg: SweepConfig, names: Sequence[str]) -> SweepConfig:
    """``cfg`` cut to the variants ``names`` (``capfloor sweep --variants``), plus the baseline they are
    compared with and any variant a kept one distils from."""
    known = [v.name for v in cfg.variants]
    bad = [n for n in names if n not in known]
    if bad:
        raise CapfloorError(f"--variants {', '.join(bad)}: no such variant (one of: {', '.join(known)})")
    keep = {cfg.baseline, *names}
    while True:
        refs = {
            v.teacher.removeprefix("variant:")
            for v in cfg.variants
            if v.name in keep and v.teacher.startswith("variant:")
        }
        if refs <= keep:
            break
        keep |= refs
    return dataclasses.replace(cfg, variants=tuple(v for v in cfg.variants if v.name in keep))


# --- the plan ------------------------------------------------------------------------------------


def _key(data: Any) -> str:
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:12]


@dataclass(frozen=True)
class TrainingJob:
    """One training: ``train`` are TrainConfig fields (``model`` as a dict, ``teacher`` unresolved:
    a path, or ``training:<key>``); ``variants`` the rows that use it."""

    key: str
    seed: int
    variants: tuple[str, ...]
    train: dict[str, Any]
    params: int
    teacher_key: str | None


@dataclass(frozen=True)
class EvalJob:
    """One evaluation of one training on one task set."""

    key: str
    variant: str
    seed: int
    training: str
    taskset: str
    options: dict[str, Any]
    episodes: int
    workers: int
    rollouts: int
    max_steps: int  # summed over the task set's tasks (for the time estimate)
    runtime: str = "torch"


@dataclass
class SweepPlan:
    config: SweepConfig
    trainings: list[TrainingJob]
    evals: list[EvalJob]

    @property
    def rollouts(self) -> int:
        return sum(e.rollouts for e in self.evals)

    def evals_of(self, training_key: str) -> list[EvalJob]:
        return [e for e in self.evals if e.training == training_key]

    def hours(
        self, finished: frozenset[str] = frozenset(), trained: dict[str, int] | None = None
    ) -> tuple[float, float]:
        """(training hours, evaluation hours) at the file's measured throughput, one machine, for the
        trainings and evaluations whose keys are not in ``finished``, less the steps ``trained`` holds
        for a training that resumes from its checkpoint."""
        tp = self.config.throughput
        trained = trained or {}
        steps = [
            max(int(t.train.get("steps", 2000)) - trained.get(t.key, 0), 0)
            for t in self.trainings
            if t.key not in finished
        ]
        train_s = sum(steps) / tp.train_steps_per_s
        eval_s = sum(
            e.episodes * e.max_steps * tp.mean_length / (tp.rollout_steps_per_s * e.workers)
            for e in self.evals
            if e.key not in finished
        )
        return train_s / 3600, eval_s / 3600


def _model_config(cfg: SweepConfig, variant: VariantConfig, taskset):
    from capfloor.configs.train import build_model_config, model_config_for
    from minerva_models import scale_config

    head = variant.head or cfg.head
    model = build_model_config(variant.model or cfg.model, taskset, head=head)
    if variant.model_overrides:
        model = model.replace(**variant.model_overrides)
    if variant.scale:
        model = scale_config(model, **variant.scale)
    return model_config_for(taskset, model)


def build_plan(cfg: SweepConfig) -> SweepPlan:
    """Expand the grid: one training per distinct (training config, seed), teachers first."""
    from capfloor.tasksets.registry import get_taskset
    from minerva_models import count_parameters

    taskset = get_taskset(cfg.tasks)
    jobs: dict[str, TrainingJob] = {}
    key_of: dict[tuple[str, int], str] = {}
    pending = list(cfg.variants)
    # teachers before their students: resolve variants whose teacher is already keyed, repeatedly
    while pending:
        progressed = False
        for variant in list(pending):
            teacher = variant.teacher if variant.teacher != _INHERIT else cfg.teacher
            ref = teacher.removeprefix("variant:") if teacher.startswith("variant:") else None
            if ref is not None and not all((ref, s) in key_of for s in _teacher_seeds(cfg, ref)):
                continue
            model = _model_config(cfg, variant, taskset)
            params = int(count_parameters(model)["total"])
            for seed in variant.seeds or cfg.seeds:
                train = {"tasks": cfg.tasks, **cfg.train, **variant.train, "seed": seed}
                train["model"] = model.to_dict()
                teacher_key = None
                if ref is not None:
                    seeds = _teacher_seeds(cfg, ref)
                    teacher_key = key_of[(ref, seed if seed in seeds else seeds[0])]
                    train["teacher"] = f"training:{teacher_key}"
                    theirs = jobs[teacher_key].train["model"]
                    # what capfloor.train requires of a teacher, checked before anything trains
                    bad = [k for k in _TEACHER_FIELDS if theirs[k] != train["model"][k]]
                    if bad:
                        raise CapfloorError(
                            f"variant {variant.name}: teacher {ref} differs in {', '.join(bad)} "
                            "(distil from a teacher with the same chunk, observation and task sizes)"
                        )
                elif teacher != _NO_TEACHER:
                    train["teacher"] = teacher
                key = _key(train)
                old = jobs.get(key)
                names = (*old.variants, variant.name) if old else (variant.name,)
                jobs[key] = TrainingJob(key, seed, names, train, params, teacher_key)
                key_of[(variant.name, seed)] = key
            pending.remove(variant)
            progressed = True
        if not progressed:
            raise CapfloorError(f"teacher references form a cycle among {[v.name for v in pending]}")
    evals = []
    for variant in cfg.variants:
        spec = cfg.eval_spec(variant)
        options = spec.options().to_dict()
        for seed in variant.seeds or cfg.seeds:
            training = key_of[(variant.name, seed)]
            for name in spec.tasks or (cfg.tasks,):
                ts = taskset if name == cfg.tasks else get_taskset(name)
                # the runtime joins the key only when it is not torch: older sweeps keep their keys
                ident = [training, name, options, spec.episodes]
                key = _key(ident if spec.runtime == "torch" else [*ident, spec.runtime])
                n_tasks = len(ts.tasks)
                evals.append(
                    EvalJob(
                        key,
                        variant.name,
                        seed,
                        training,
                        name,
                        options,
                        spec.episodes,
                        spec.workers,
                        n_tasks * spec.episodes,
                        sum(t.max_steps for t in ts.tasks),
                        spec.runtime,
                    )
                )
    return SweepPlan(cfg, list(jobs.values()), evals)


def _teacher_seeds(cfg: SweepConfig, name: str) -> tuple[int, ...]:
    return cfg.variant(name).seeds or cfg.seeds


def format_plan(
    plan: SweepPlan, finished: dict[str, str] | None = None, trained: dict[str, int] | None = None
) -> str:
    """The ``--dry-run`` text: trainings, evaluations, rollouts and the time estimate.

    ``finished`` maps the keys of trainings and evaluations already done (in this run directory or
    another sweep's) to where, and ``trained`` the keys of cut-off trainings to the step their
    checkpoint holds; both are marked, and the estimate covers only what is left."""
    cfg = plan.config
    finished = finished or {}
    trained = trained or {}

    def mark(key: str) -> str:
        if key in finished:
            return f"  [done: {finished[key]}]"
        return f"  [resumes at step {trained[key]}]" if key in trained else ""

    lines = [f"sweep {cfg.name} on {cfg.tasks}: {cfg.figure}"]
    lines.append(f"baseline {cfg.baseline}; seeds {list(cfg.seeds)}")
    lines.append(f"{len(plan.trainings)} training(s):")
    for t in plan.trainings:
        teacher = f", teacher {t.teacher_key}" if t.teacher_key else ""
        lines.append(
            f"  {t.key}  seed {t.seed:<5} {t.params / 1e6:.3f}M  {t.train.get('steps', 2000)} steps"
            f"{teacher}  <- {', '.join(t.variants)}{mark(t.key)}"
        )
    by_variant: dict[str, list[EvalJob]] = {}
    for e in plan.evals:
        by_variant.setdefault(e.variant, []).append(e)
    lines.append(f"{len(plan.evals)} evaluation(s), {plan.rollouts} rollouts:")
    for variant in cfg.variants:
        jobs = by_variant[variant.name]
        opts = {k: v for k, v in jobs[0].options.items() if v is not None}
        if jobs[0].runtime != "torch":
            opts["runtime"] = jobs[0].runtime
        sets = sorted({e.taskset for e in jobs})
        paper = "-" if variant.paper is None else f"{variant.paper:g}"
        note = f" ({variant.paper_note})" if variant.paper_note else ""
        done = sum(e.rollouts for e in jobs if e.key in finished)
        done_text = f"  [{done} done]" if done else ""
        lines.append(
            f"  {variant.name:<24} {sum(e.rollouts for e in jobs):>6} rollouts on {', '.join(sets)}; "
            f"{opts}; paper {paper}{note}{done_text}"
        )
    train_h, eval_h = plan.hours(frozenset(finished), trained)
    tp = cfg.throughput
    head = "estimate of what is left" if finished or trained else "estimate"
    lines.append(
        f"{head}: {train_h:.1f} h training + {eval_h:.1f} h evaluation = {train_h + eval_h:.1f} h on one "
        f"machine at {tp.train_steps_per_s:g} train steps/s, {tp.rollout_steps_per_s:g} env steps/s per "
        f"eval worker, episodes {tp.mean_length:.0%} of max_steps on average"
    )
    if tp.source:
        lines.append(f"throughput: {tp.source}")
    if cfg.note:
        lines.append(f"note: {cfg.note}")
    return "\n".join(lines)
