"""Study definitions: the YAML files under ``studies/`` loaded into typed dataclasses.

A study fixes everything a capacity-floor search needs to be repeatable: the task set and target, the
search space (a few knobs over the MINERVA family), the training and evaluation budgets of one trial,
and the decision rule (sequential test, confirmation seeds, bracket resolution, trial budget).
Every bad field raises :class:`capfloor.common.errors.CapfloorError` with one line naming the file, the
field and the bad value.

Example (``studies/tabletop.yaml``)::

    name: tabletop
    tasks: tabletop
    target: 0.9
    space: {base: minerva-0.5m, width: [0.1, 1.0], anchors: [0.1, 1.0]}
    train: {steps: 1500, batch_size: 64}
    eval: {batch_inits: 2, max_inits: 10}
    decision: {seeds: 3, resolution: 1.5, max_trainings: 14}
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from capfloor.common.errors import CapfloorError

__all__ = [
    "SpaceConfig",
    "EvalBudget",
    "DecisionConfig",
    "StudyConfig",
    "load_study",
    "study_from_dict",
    "resolve_study",
    "check_target",
    "indifference_for_target",
    "apply_overrides",
    "assign_fields",
    "STUDIES_DIR",
]

STUDIES_DIR = Path(__file__).resolve().parents[2] / "studies"  # the repository's studies/


def _range(name: str, value: Any) -> tuple[float, float]:
    if not (isinstance(value, (list, tuple)) and len(value) == 2):
        raise ValueError(f"{name}={value!r} (give [low, high])")
    low, high = (float(v) for v in value)
    if not (0 < low <= high):
        raise ValueError(f"{name}={list(value)!r} (needs 0 < low <= high)")
    return low, high


@dataclass
class SpaceConfig:
    """The search space: knobs over one MINERVA preset.

    Attributes:
        base: the preset the knobs scale (``minerva_models.get_preset`` name).
        width: [low, high] multiplier on the CNN stage widths (``scale_config(width=...)``, which also
            scales keypoints and head width with it); searched on a log scale.
        keypoints: optional [low, high] extra multiplier on the keypoints, decoupled from the width;
            left out, keypoints follow the width.
        head_width: optional [low, high] extra multiplier on the head width (the vision/head split);
            left out, the head follows the width.
        anchors: widths evaluated first, in order, before bisection starts; empty means the geometric
            middle of the width range.
        overrides: preset fields set before scaling (``head``, ``image_size``, ``crop_size``, ...).
        channel_multiple: CNN stage widths are rounded to multiples of this (``scale_config``); 8
            because CPU convolution kernels train up to 1.6x slower on widths like 20 or 44.
    """

    base: str = "minerva-0.5m"
    width: tuple[float, float] = (0.25, 4.0)
    keypoints: tuple[float, float] | None = None
    head_width: tuple[float, float] | None = None
    anchors: tuple[float, ...] = ()
    overrides: dict[str, Any] = field(default_factory=dict)
    channel_multiple: int = 8

    def __post_init__(self) -> None:
        self.width = _range("space.width", self.width)
        cm = self.channel_multiple
        if isinstance(cm, bool) or not isinstance(cm, int) or cm < 1:
            raise ValueError(f"space.channel_multiple={cm!r} (give a positive int, e.g. 8)")
        if self.keypoints is not None:
            self.keypoints = _range("space.keypoints", self.keypoints)
        if self.head_width is not None:
            self.head_width = _range("space.head_width", self.head_width)
        if not isinstance(self.anchors, (list, tuple)):
            raise ValueError(f"space.anchors={self.anchors!r} (give a list of widths)")
        self.anchors = tuple(float(a) for a in self.anchors)
        low, high = self.width
        for a in self.anchors:
            if not (low <= a <= high):
                raise ValueError(f"space.anchors has {a} (anchors must lie in space.width [{low}, {high}])")
        if not isinstance(self.overrides, dict):
            raise ValueError(f"space.overrides={self.overrides!r} (give a mapping of preset fields)")

    def first_anchors(self) -> tuple[float, ...]:
        """Anchor widths in evaluation order (default: the geometric middle of the range)."""
        if self.anchors:
            return self.anchors
        low, high = self.width
        return (math.sqrt(low * high),)


@dataclass
class EvalBudget:
    """How one trained candidate is evaluated: all tasks x batches of init states, sequentially.

    Attributes:
        batch_inits: init states per batch (each batch runs every task on these init states); the
            sequential test looks at the counts after each batch.
        max_inits: init states at most (the paper: 50 per task); capped by the task set's count.
        workers: parallel rollout processes.
        runtime: what rolls each trial's checkpoint out (``capfloor.configs.eval.RUNTIMES``):
            ``torch`` (default), ``onnx`` (its fp32 ONNX export on ONNX Runtime) or ``onnx-int8``
            (that export quantized to int8, calibrated on the checkpoint's training demos): the floor
            is then decided on the policy as deployed. Each evaluation exports (and quantizes) once.
    """

    batch_inits: int = 5
    max_inits: int = 50
    workers: int = 1
    runtime: str = "torch"

    def __post_init__(self) -> None:
        from capfloor.configs.eval import RUNTIMES

        for name in ("batch_inits", "max_inits", "workers"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"eval.{name}={value!r} (must be an integer >= 1)")
        if self.runtime not in RUNTIMES:
            raise ValueError(f"eval.runtime={self.runtime!r} (choose one of {', '.join(RUNTIMES)})")
        if self.batch_inits > self.max_inits:
            raise ValueError(
                f"eval.batch_inits={self.batch_inits} (must be <= eval.max_inits={self.max_inits})"
            )


@dataclass
class DecisionConfig:
    """When a candidate passes, when it is the floor, and when the search stops.

    Attributes:
        indifference: half-width of the sequential test's indifference zone around the target: the
            SPRT tells ``success <= target - indifference`` from ``success >= target + indifference``
            (success rates inside the zone may go either way). The seed-level test uses the same zone
            for a size's mean over training seeds.
        alpha: SPRT error rate of passing a candidate at ``target - indifference``.
        beta: SPRT error rate of failing a candidate at ``target + indifference``.
        ucb_confidence: a candidate whose Wilson upper bound at this confidence is below
            ``target - indifference`` is hopeless and stops at once.
        seeds: the fewest training seeds the floor is decided on (including its first), ``--seeds``.
            Every other size is decided as soon as its seeds can (one seed, when it is clear).
        max_seeds: the most training seeds any size gets: while the seed-level test
            (``capfloor.search.statistics.SeedTest``) cannot decide a size of the bracket, another seed
            is trained, up to this many; then its likelihood ratio decides against the midpoint of
            its bounds. Default ``seeds + 1``.
        seed_sd: the between-seed SD of success the seed-level test assumes; its error rates
            (``alpha``, ``beta``) hold at this SD. Default: the SD measured at the trial's training
            steps with lr 1e-3, the noisiest recipe measured (``capfloor.search.statistics.seed_sd_at``:
            0.12 at 1,500 steps, 0.01 at 12,000; lr 2e-3 spread 0.06 at 1,500).
            The test updates it with the spread of the study's own seeds (4 seeds' worth of weight
            for the assumed value); the report shows both.
        rule: ``seeds`` (the default): sizes are decided by the seed-level test above. ``pooled``: the
            rule before it, kept to compare against (``benchmarks/search_efficiency.py``): a size's
            first seed decides by its rollout test, the finalist gets ``seeds`` seeds and passes when
            their pooled successes over pooled rollouts reach ``target - confirm_margin``.
        confirm_margin: the ``pooled`` rule's margin below the target.
        resolution: stop when the floor and the largest failing candidate below it differ by at most
            this parameter ratio, ``--resolution``. Where the curve is flat at the target, sizes a
            step apart can both lie inside the indifference zone and be decided on noise (the report
            says so); the floor is then known only to the sizes the zone spans (docs/statistics.md).
        max_trainings: the trial budget, ``--trials``: every training the study runs, confirmation
            seeds, the budget check and the multi-knob phase included (not a ``teacher: auto``
            teacher). The bracket leaves what its budget check may still need (at most
            ``check_reserve``), the check draws from that, and the multi-knob phase gets what is left.
        budget_check: once the bracket closes at the study's training budget ``B``, the largest
            failing candidate below the floor is retrained at ``budget_check x B`` steps (same seeds
            protocol): a pass there, more than ``2 x indifference`` above its result at ``B``, makes
            the floor budget-bound, anything else capacity-bound up to that budget. 0 turns the check
            off (the floor is then unchecked).
        budget_doublings: after a budget-bound check, search the bracket again at the larger budget
            (and check that floor) up to this many times; 0 only reports the kind.
        multiknob_patience: when the space has decoupled knobs (``keypoints``, ``head_width``), the
            multi-knob phase after the uniform floor stops after this many proposals in a row
            without a smaller passing config (``capfloor.search.multiknob``); 0 turns it off.
        multiknob_step: how much smaller (a parameter ratio) than the current floor a multi-knob
            candidate is cut; default ``resolution``. A finer step than the bracket's suits a curve
            that is flat at the target: the bracket can only resolve the uniform floor coarsely there,
            while a candidate one fine step below it is still decided on its own seeds (a confirmed
            pass is a smaller floor, whether its split or the coarse bracket made it pass).
    """

    indifference: float = 0.01
    alpha: float = 0.05
    beta: float = 0.05
    ucb_confidence: float = 0.99
    seeds: int = 3
    max_seeds: int | None = None
    seed_sd: float | None = None
    rule: str = "seeds"
    confirm_margin: float = 0.005
    resolution: float = 1.25
    max_trainings: int = 16
    budget_check: float = 2.0
    budget_doublings: int = 0
    multiknob_patience: int = 2
    multiknob_step: float | None = None

    def __post_init__(self) -> None:
        if not (0 < self.indifference < 0.5):
            raise ValueError(f"decision.indifference={self.indifference!r} (must be in (0, 0.5))")
        for name in ("alpha", "beta"):
            if not (0 < getattr(self, name) < 0.5):
                raise ValueError(f"decision.{name}={getattr(self, name)!r} (must be in (0, 0.5))")
        if not (0.5 < self.ucb_confidence < 1):
            raise ValueError(f"decision.ucb_confidence={self.ucb_confidence!r} (must be in (0.5, 1))")
        if not isinstance(self.seeds, int) or self.seeds < 1:
            raise ValueError(f"decision.seeds={self.seeds!r} (--seeds must be an integer >= 1)")
        if self.max_seeds is None:
            self.max_seeds = self.seeds + 1
        ms = self.max_seeds
        if isinstance(ms, bool) or not isinstance(ms, int) or ms < self.seeds:
            raise ValueError(f"decision.max_seeds={ms!r} (must be an integer >= decision.seeds={self.seeds})")
        sd = self.seed_sd
        if sd is not None and (isinstance(sd, bool) or not isinstance(sd, (int, float)) or not 0 <= sd < 0.5):
            raise ValueError(
                f"decision.seed_sd={sd!r} (must be in [0, 0.5), or null for the measured default)"
            )
        if self.rule not in ("seeds", "pooled"):
            raise ValueError(f"decision.rule={self.rule!r} (choose seeds or pooled)")
        if not (0 <= self.confirm_margin < 0.5):
            raise ValueError(f"decision.confirm_margin={self.confirm_margin!r} (must be in [0, 0.5))")
        if not (self.resolution > 1):
            raise ValueError(f"decision.resolution={self.resolution!r} (--resolution must be > 1, e.g. 1.25)")
        if not isinstance(self.max_trainings, int) or self.max_trainings < 1:
            raise ValueError(
                f"decision.max_trainings={self.max_trainings!r} (--trials must be an integer >= 1)"
            )
        bc = self.budget_check
        if isinstance(bc, bool) or not isinstance(bc, (int, float)) or not (bc == 0 or bc > 1):
            raise ValueError(
                f"decision.budget_check={bc!r} (give a budget multiple > 1, e.g. 2.0, or 0 for off)"
            )
        self.budget_check = float(bc)
        step = self.multiknob_step
        if step is not None:
            if isinstance(step, bool) or not isinstance(step, (int, float)) or not step > 1:
                raise ValueError(
                    f"decision.multiknob_step={step!r} (must be a parameter ratio > 1, e.g. 1.25, or null"
                    " for the resolution)"
                )
            self.multiknob_step = float(step)
        bd = self.budget_doublings
        if isinstance(bd, bool) or not isinstance(bd, int) or bd < 0:
            raise ValueError(f"decision.budget_doublings={bd!r} (must be an integer >= 0)")
        p = self.multiknob_patience
        if isinstance(p, bool) or not isinstance(p, int) or p < 0:
            raise ValueError(f"decision.multiknob_patience={p!r} (must be an integer >= 0; 0 turns it off)")
        if self.max_trainings <= self.check_reserve:
            raise ValueError(
                f"decision.max_trainings={self.max_trainings!r} leaves the bracket no training beside "
                f"the budget check's {self.check_reserve} (give more than {self.check_reserve}, "
                "or budget_check: 0)"
            )

    @property
    def check_reserve(self) -> int:
        """The most trainings the budget check takes: ``seeds`` of the failure at the larger budget,
        then up to ``seeds - 1`` more of it at the study's (``capfloor.search.decision.check_need``).
        0 with the check off."""
        return 0 if self.budget_check == 0 else 2 * self.seeds - 1

    @property
    def probe_step(self) -> float:
        """The multi-knob phase's cut below the floor: ``multiknob_step``, else the ``resolution``
        (resolved here, not in ``__post_init__``, so that a copy with another resolution follows it)."""
        return self.multiknob_step if self.multiknob_step is not None else self.resolution


@dataclass
class StudyConfig:
    """One capacity-floor study.

    Attributes:
        name: study name; the run directory is ``runs/<name>/`` and the Optuna study has this name.
        tasks: task set (``capfloor.tasksets.get_taskset`` name or ``module:factory``).
        target: success rate the floor must reach, in (0, 1) (:func:`check_target`).
        space: the search space.
        train: fields of ``capfloor.train.TrainConfig`` for one trial's training (steps, batch size, ...).
        eval: evaluation budget of one trial.
        decision: decision and stop rule.
        teacher: optional checkpoint dir every candidate is distilled from, or ``auto``: the study
            first trains the widest candidate of the space (not counted in ``max_trainings``) and
            distils every trial from it.
        demos: when ``train.dataset`` is a missing local path, record the task set's scripted-expert
            demos there first with these ``capfloor.demos.record_demos`` arguments
            (``episodes_per_task``, ``noise``, ``resolution``: the camera pixels, which the
            candidates' image sizes follow); a task set with its own demo source (LIBERO) records
            in resumable per-task parts, ``workers`` of them at once
            (``capfloor.demos.ensure``). None means the dataset must exist.
        seed: base seed (GP sampler, training seeds are ``seed + i``). Studies at two offsets less
            than ``decision.max_seeds`` apart share trainings (seed 1's seed 1 is seed 2's seed 0):
            for independent replicates, space the offsets ``max_seeds`` or more apart.
    """

    name: str
    tasks: str
    target: float
    space: SpaceConfig = field(default_factory=SpaceConfig)
    train: dict[str, Any] = field(default_factory=dict)
    eval: EvalBudget = field(default_factory=EvalBudget)
    decision: DecisionConfig = field(default_factory=DecisionConfig)
    teacher: str | None = None
    demos: dict[str, Any] | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name or any(c in self.name for c in "/\\ "):
            raise ValueError(f"name={self.name!r} (a non-empty name without slashes or spaces)")
        if not isinstance(self.tasks, str) or not self.tasks:
            raise ValueError(f"tasks={self.tasks!r} (a task-set name, e.g. tabletop or libero)")
        check_target(self.target)
        self.target = float(self.target)
        if not isinstance(self.train, dict):
            raise ValueError(f"train={self.train!r} (give a mapping of TrainConfig fields)")
        self.train_config(model=None)  # a misspelt or bad train field fails here, before any demo or training
        if self.demos is not None and not isinstance(self.demos, dict):
            raise ValueError(f"demos={self.demos!r} (give a mapping, e.g. {{episodes_per_task: 20}})")
        if not isinstance(self.seed, int):
            raise ValueError(f"seed={self.seed!r} (must be an integer)")

    def train_config(self, model: Any, seed: int = 0, **changes: Any) -> Any:
        """The typed ``capfloor.train.TrainConfig`` of one trial: ``train`` plus the task set, the
        candidate's model config and the training seed (``changes``: e.g. the budget check's steps).
        ``ValueError`` names the bad ``train.<field>``."""
        from capfloor.configs.train import TrainConfig

        valid = [f.name for f in dataclasses.fields(TrainConfig) if f.name not in _TRAIN_SET_BY_STUDY]
        set_by_study = sorted(set(self.train) & set(_TRAIN_SET_BY_STUDY))
        if set_by_study:
            key = set_by_study[0]
            raise ValueError(f"train.{key} is set by the study ({_TRAIN_SET_BY_STUDY[key]})")
        unknown = sorted(set(self.train) - set(valid))
        if unknown:
            raise ValueError(f"unknown field train.{unknown[0]} (valid: {', '.join(valid)})")
        kwargs = {"dataset": None, **self.train, **changes}
        try:
            return TrainConfig(tasks=self.tasks, model=model, seed=seed, **kwargs)
        except CapfloorError as exc:
            msg = str(exc)
            raise ValueError(
                f"train.{msg.removeprefix('TrainConfig.')}"
                if msg.startswith("TrainConfig.")
                else f"train: {msg}"
            ) from exc

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (stored in the Optuna study so remote workers need no YAML)."""
        return dataclasses.asdict(self)

    def with_overrides(self, **changes: Any) -> StudyConfig:
        """A copy with top-level fields or ``decision`` fields (``seeds``, ``resolution``, ...) replaced.

        A new ``target`` without a new ``indifference`` carries the study's zone over to it
        (:func:`indifference_for_target`): the file's zone was chosen for the file's target.
        """
        decision_fields = {f.name for f in dataclasses.fields(DecisionConfig)}
        top = {k: v for k, v in changes.items() if v is not None and k not in decision_fields}
        dec = {k: v for k, v in changes.items() if v is not None and k in decision_fields}
        if "target" in top and "indifference" not in dec:
            try:
                new_target = check_target(top["target"])
            except ValueError as exc:
                raise CapfloorError(str(exc)) from exc
            if new_target != self.target:
                dec["indifference"] = indifference_for_target(
                    self.decision.indifference, self.target, new_target
                )
        try:
            decision = dataclasses.replace(self.decision, **dec)
            return dataclasses.replace(self, decision=decision, **top)
        except ValueError as exc:
            raise CapfloorError(str(exc)) from exc


def check_target(target: Any) -> float:
    """``target`` as a float in (0, 1), or a ``ValueError`` saying why not.

    1 is refused: no finite number of rollouts shows a success rate of 1 (n successes in n rollouts
    show only ``p >= 1 - 3/n`` at 95% confidence), and the sequential test needs room above the target
    for its zone (:class:`capfloor.search.statistics.SequentialTest`).
    """
    if isinstance(target, bool) or not isinstance(target, (int, float)) or not (0 < target <= 1):
        raise ValueError(f"target={target!r} (--target is a success rate in (0, 1), e.g. 0.95)")
    if target == 1:
        raise ValueError(
            "target=1.0 cannot be shown by any finite number of rollouts (--target is a success rate "
            "in (0, 1): give e.g. 0.99)"
        )
    return float(target)


def indifference_for_target(indifference: float, target: float, new_target: float) -> float:
    """The zone half-width for ``new_target`` that a study chose as ``indifference`` at ``target``.

    The zone keeps its width in binomial standard deviations, ``sqrt(p (1 - p))`` at the target, so
    the study's rollout budget tells the zone's ends apart as well at the new target as at its own:
    the tabletop study's 0.1 at 0.3 becomes 0.048 at 0.95 (a zone of 0.1 there would put H1 at 1).
    Capped at ``max(t, 1 - t) / 2``, the most either side of the sequential test can use.
    """
    scale = math.sqrt(new_target * (1 - new_target) / (target * (1 - target)))
    return min(indifference * scale, max(new_target, 1 - new_target) / 2)


_SECTIONS = {"space": SpaceConfig, "eval": EvalBudget, "decision": DecisionConfig}
# TrainConfig fields a study's train section may not set: each trial sets them.
_TRAIN_SET_BY_STUDY = {
    "tasks": "use the top-level tasks",
    "model": "the search space sets each candidate's model",
    "seed": "training seeds are seed + i",
}


def _build(cls: type, data: Any, where: str) -> Any:
    if not isinstance(data, dict):
        raise ValueError(f"{where} must be a mapping, got {data!r}")
    valid = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(data) - set(valid))
    if unknown:
        raise ValueError(f"unknown field {where}.{unknown[0]} (valid: {', '.join(valid)})")
    try:
        return cls(**data)
    except TypeError as exc:
        raise ValueError(f"{where}: {exc}") from exc


def study_from_dict(data: Any, source: str = "study") -> StudyConfig:
    """Build a :class:`StudyConfig` from a parsed mapping; errors name ``source``."""
    try:
        if not isinstance(data, dict):
            raise ValueError(f"the file must hold a mapping, got {type(data).__name__}")
        valid = [f.name for f in dataclasses.fields(StudyConfig)]
        unknown = sorted(set(data) - set(valid))
        if unknown:
            raise ValueError(f"unknown field {unknown[0]!r} (valid: {', '.join(valid)})")
        missing = [k for k in ("name", "tasks", "target") if k not in data]
        if missing:
            raise ValueError(f"missing field {missing[0]!r}")
        kwargs = dict(data)
        for key, cls in _SECTIONS.items():
            if key in kwargs:
                kwargs[key] = _build(cls, kwargs[key] if kwargs[key] is not None else {}, key)
        return StudyConfig(**kwargs)
    except ValueError as exc:
        raise CapfloorError(f"{source}: {exc}") from exc


def load_study(name_or_path: str | Path) -> StudyConfig:
    """Load ``studies/<name>.yaml`` (or a path to a YAML file) into a :class:`StudyConfig`."""
    import yaml

    path = Path(name_or_path)
    if not path.suffix:
        path = STUDIES_DIR / f"{name_or_path}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in STUDIES_DIR.glob("*.yaml"))
        raise CapfloorError(
            f"no study file {path} (use one of: {', '.join(known)}, or a path to a YAML file)"
        )
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        line = getattr(getattr(exc, "problem_mark", None), "line", None)
        where = f" at line {line + 1}" if line is not None else ""
        raise CapfloorError(f"{path.name}: not valid YAML{where} (fix the syntax)") from exc
    return study_from_dict(data, source=path.name)


def resolve_study(study: str | None, tasks: str | None) -> StudyConfig:
    """The study ``capfloor search`` runs: ``--study``, else ``studies/<tasks>.yaml``, else a template.

    A task set without its own file borrows the protocol of its family (``libero_*`` -> libero.yaml,
    anything else -> tabletop.yaml) under its own name.
    """
    if study is not None:
        cfg = load_study(study)
        return cfg if tasks is None else cfg.with_overrides(tasks=tasks)
    tasks = tasks or "tabletop"
    safe = tasks.replace(":", "_").replace("/", "_").replace(".", "_")
    if (STUDIES_DIR / f"{tasks}.yaml").is_file():
        return load_study(tasks)
    template = load_study("libero" if tasks.startswith("libero") else "tabletop")
    train = dict(template.train)
    if train.get("dataset") is not None:
        # The template's demos are its own task set's: a suite or a user's task set records its own
        # (data/<name>, where `capfloor train` and `capfloor tasks` look too), never over the template's.
        train["dataset"] = f"data/{safe}"
    return template.with_overrides(tasks=tasks, name=safe, train=train)


def apply_overrides(cfg: StudyConfig, assignments: Sequence[str]) -> StudyConfig:
    """A copy of ``cfg`` with ``KEY=VALUE`` assignments applied (``capfloor search --set``).

    ``KEY`` is a dotted field path (``train.steps``, ``eval.max_inits``, ``space.width``,
    ``space.overrides.head``, ``target``); ``VALUE`` is read as YAML (``300``, ``[0.2, 1.0]``, ``l1``).
    The result is built through the study dataclasses, so a bad key or value raises the same one-line
    :class:`CapfloorError` as a bad study file; ``train.*`` keys must be ``TrainConfig`` fields. Lowering
    ``eval.max_inits`` below ``eval.batch_inits`` lowers ``batch_inits`` too unless it is also set, so
    ``--set eval.max_inits=1`` alone gives a one-init evaluation.
    """
    data = cfg.to_dict()
    keys = assign_fields(data, assignments)
    if "eval.max_inits" in keys and "eval.batch_inits" not in keys:
        budget = data["eval"]
        if isinstance(budget.get("max_inits"), int) and budget["max_inits"] >= 1:
            budget["batch_inits"] = min(budget["batch_inits"], budget["max_inits"])
    new = study_from_dict(data, source="--set")  # train.* is checked against TrainConfig there
    if "target" in keys and "decision.indifference" not in keys and new.target != cfg.target:
        # as for --target: the study's zone was chosen for the study's target
        zone = indifference_for_target(cfg.decision.indifference, cfg.target, new.target)
        new = dataclasses.replace(new, decision=dataclasses.replace(new.decision, indifference=zone))
    return new


def assign_fields(data: dict[str, Any], assignments: Sequence[str]) -> list[str]:
    """Apply ``KEY=VALUE`` assignments to the nested dict ``data`` in place; return the keys set.

    ``KEY`` is a dotted path whose parents are sections of ``data`` (a section left empty is created
    below the top level); ``VALUE`` is read as YAML. Malformed text raises a one-line
    :class:`CapfloorError`; whether the key is a field is for the caller's dataclasses to say.
    """
    import yaml

    keys = []
    for text in assignments:
        key, sep, raw = text.partition("=")
        key = key.strip()
        if not sep or not key or any(not part for part in key.split(".")):
            raise CapfloorError(f"--set {text!r} (write KEY=VALUE, e.g. --set train.steps=300)")
        try:
            value = yaml.safe_load(raw) if raw.strip() else None
        except yaml.YAMLError as exc:
            raise CapfloorError(f"--set {text!r}: the value is not valid YAML (quote or fix it)") from exc
        *parents, leaf = key.split(".")
        node = data
        for depth, part in enumerate(parents):
            child = node.get(part) if isinstance(node, dict) else None
            if child is None and isinstance(node, dict) and depth > 0:
                child = node[part] = {}  # a mapping field left empty (space.overrides, train.suite_weights)
            if not isinstance(child, dict):
                where = ".".join(parents[: depth + 1])
                raise CapfloorError(f"--set {text!r}: {where} is not a section (e.g. train.steps)")
            node = child
        node[leaf] = value
        keys.append(key)
    return keys
