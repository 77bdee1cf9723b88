"""The multi-knob phase: after the uniform-scaling floor, a smaller config with another split.

Phase 1 (:mod:`~capfloor.search.decision`) scales the whole model with one width and brackets the
uniform-scaling floor. Where the space has decoupled knobs (``head_width``, the head's width on top of
the width; ``keypoints``, the keypoint count), a config with fewer parameters but another split (a
lighter head, fewer keypoints) may pass where the uniform one at that size fails. Phase 2 looks for one:

1. one probe per decoupled knob, in the order of :data:`DECOUPLED`: that knob at the low end of its
   range, the others uniform (1.0), the width cut so that the probe is one ``multiknob_step`` (by
   default the ``resolution``) below the current floor;
2. then Optuna's ``GPSampler`` proposes (constrained expected improvement over every finished trial of
   both phases, refit on an in-memory copy so that a proposal is a deterministic function of the trials:
   a resumed search or a second worker proposes the same config), its width cut in the same way.

"Smaller" is one ``multiknob_step``, by default the ``resolution``: the uniform floor is only known to
within the bracket's ratio, so a config less than one step below it is not a finding. A study on a
curve that is flat at its target (the paper's protocol, studies/libero.yaml) brackets coarsely
(resolution 2) and probes finer (step 1.25): a candidate there is decided on its own seeds, and a
confirmed pass is a smaller floor, though it does not tell the split's gain from the bracket's
coarseness. A proposal that passes its sequential test is confirmed with the study's training seeds
like the uniform floor; a confirmed pass is the new floor. The phase stops
after ``decision.multiknob_patience`` proposals in a row without one, or when what is left of
``decision.max_trainings`` (the whole study's trainings; the bracket and the budget check drew theirs
first, see :mod:`~capfloor.search.decision`) could not confirm another pass; a candidate still being
confirmed gets no seed beyond that budget (it then stays unconfirmed: "trial budget spent").

Everything here is a pure function of the trial records except :func:`gp_suggest` (Optuna, in memory).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from capfloor.configs.study import SpaceConfig, StudyConfig
from capfloor.search.decision import decide_floor
from capfloor.search.records import (
    EXTEND_ROLES,
    PHASE2_ROLES,
    Proposal,
    TrialRecord,
    knob_key,
    trainings_used,
)
from capfloor.search.seeds import Group, next_evidence, phase2_groups
from capfloor.search.statistics import stable_seed

__all__ = [
    "DECOUPLED",
    "MultiKnobState",
    "decoupled_knobs",
    "gp_suggest",
    "multiknob_state",
    "next_multiknob",
    "verdict_constraint",
]

# The knobs that move the vision/head/keypoint split away from uniform scaling, in probe order: the
# head first (the paper finds starved vision costs success at equal total, so a light head is the
# likelier saving), then the keypoints.
DECOUPLED = ("head_width", "keypoints")

# A failing trial's constraint is at least this (infeasible), even where its point estimate reached
# the target: the verdict, not the point estimate, decides feasibility.
_FAIL_EPS = 1e-6

# Roles of the uniform-scaling phase whose trials feed the sampler (other roles may train at another
# budget, so their success is not comparable).
_PHASE1_ROLES = ("anchor", "search", "confirm")

Suggest = Callable[[Sequence[TrialRecord], StudyConfig], dict[str, float]]


def verdict_constraint(success: float, verdict: str | None, target: float) -> float:
    """The constraint a trial records: ``target - success``, with the sign of the sequential test's verdict.

    A pass inside the indifference zone below the target is feasible (0.0); a fail is infeasible even
    when its point estimate reached the target. Feasible when <= 0, as Optuna reads constraints.
    """
    gap = target - success
    return min(gap, 0.0) if verdict == "pass" else max(gap, _FAIL_EPS)


def decoupled_knobs(space: SpaceConfig) -> tuple[str, ...]:
    """The decoupled knobs this space searches (an empty tuple: no multi-knob phase)."""
    return tuple(name for name in DECOUPLED if getattr(space, name) is not None)


def _uniform(space: SpaceConfig) -> dict[str, float]:
    """The decoupled knobs at uniform scaling (1.0), clipped into their ranges."""
    out = {}
    for name in decoupled_knobs(space):
        low, high = getattr(space, name)
        out[name] = min(max(1.0, low), high)
    return out


def _accepted(group: Group, cfg: StudyConfig) -> bool:
    return group.status == "pass" and group.confirmed


def _open(group: Group, cfg: StudyConfig) -> bool:
    """A leaning pass its seeds can still decide (fewer than ``max_seeds``, or a seed to extend)."""
    return len(group.records) < group.max_seeds or bool(group.partial) or not group.decided


@dataclass
class MultiKnobState:
    """Phase 2 so far, beside the uniform-scaling floor of phase 1.

    Attributes:
        uniform: the uniform-scaling floor (phase 1), None until phase 1 found one.
        groups: phase-2 candidates in the order they were proposed.
        best: the smallest confirmed phase-2 pass below the uniform floor, if any.
        pending: a phase-2 candidate that passed on its first seed and awaits its confirmation seeds.
        since_improvement: proposals since the last new floor (pending ones not counted).
        done: the phase has stopped (or never runs: no decoupled knobs, no uniform floor).
        reason: why it stopped, or ``searching``.
    """

    uniform: Group | None
    groups: list[Group]
    best: Group | None
    pending: Group | None
    since_improvement: int
    done: bool
    reason: str

    @property
    def floor(self) -> Group | None:
        """The floor the search reports: the smallest confirmed pass of either phase."""
        return self.best if self.best is not None else self.uniform

    def summary(self) -> dict[str, Any]:
        """JSON-able for the report (``floor.json``): the floor with its split (vision / head /
        keypoints), the uniform-scaling floor beside it, each phase-2 candidate, and ``lines``, the
        same as text for the terminal and ``floor.md``."""
        ratio = (
            self.floor.params / self.uniform.params
            if self.floor is not None and self.uniform is not None
            else None
        )
        return {
            "floor": _split(self.floor),
            "uniform_floor": _split(self.uniform),
            "floor_vs_uniform": ratio,
            "candidates": [{**_split(g), "status": g.status, "confirmed": g.confirmed} for g in self.groups],
            "reason": self.reason,
            "lines": self.lines(),
        }

    def lines(self) -> list[str]:
        """The floor of either phase with its split, and the uniform-scaling floor, as text."""
        if self.uniform is None:
            return []

        def say(g: Group) -> str:
            sp = _split(g)
            vision = f"{sp['vision_params'] / 1e6:.3g}M" if sp["vision_params"] is not None else "?"
            head = f"{sp['head_params'] / 1e6:.3g}M" if sp["head_params"] is not None else "?"
            knobs = ", ".join(f"{k} {v:.3g}" for k, v in sorted(g.knobs.items()))
            return (
                f"{g.params / 1e6:.3g}M (vision {vision} / head {head} / keypoints x{sp['keypoints']:.3g}; "
                f"{knobs}) at {sp['success']:.1%} over seeds {sp['seeds']}"
            )

        out = [f"uniform-scaling floor: {say(self.uniform)}"]
        if self.groups or self.reason != "no decoupled knobs":
            if self.best is not None:
                out.insert(
                    0, f"multi-knob floor: {say(self.best)}, x{self.best.params / self.uniform.params:.2f}"
                )
            tried = ", ".join(f"{g.params / 1e6:.3g}M {g.status}" for g in self.groups) or "none"
            out.append(f"multi-knob phase: {len(self.groups)} candidates ({tried}); {self.reason}")
        return out


def _split(group: Group | None) -> dict[str, Any] | None:
    if group is None:
        return None
    first = group.records[0]
    rollouts = sum(r.rollouts for r in group.records)
    return {
        "knobs": dict(group.knobs),
        "params": group.params,
        "vision_params": first.vision_params,
        "head_params": first.head_params,
        "keypoints": group.knobs.get("keypoints", 1.0),
        "success": sum(r.successes for r in group.records) / max(1, rollouts),
        "seeds": group.seeds,
    }


def _phase2(records: Sequence[TrialRecord]) -> list[TrialRecord]:
    return [r for r in records if r.role in PHASE2_ROLES]


def multiknob_state(records: Sequence[TrialRecord], cfg: StudyConfig) -> MultiKnobState:
    """Phase 2's candidates, its floor and whether it has stopped, from the trial records."""
    uniform_state = decide_floor(records, cfg)
    uniform = uniform_state.floor if uniform_state.done else None
    phase2 = _phase2(records)
    first_number: dict[tuple, int] = {}
    for r in phase2:
        first_number.setdefault(knob_key(r.knobs), r.number)
    groups = sorted(phase2_groups(records, cfg), key=lambda g: first_number[knob_key(g.knobs)])
    off = not decoupled_knobs(cfg.space) or cfg.decision.multiknob_patience == 0
    if off or uniform is None:
        reason = "no decoupled knobs" if off else "no uniform floor"
        return MultiKnobState(uniform, groups, None, None, 0, True, reason)
    best, pending, since = None, None, 0
    current = uniform.params
    for g in groups:
        if g.status == "pass" and not _accepted(g, cfg) and g.params < current and _open(g, cfg):
            pending = g
            continue
        if _accepted(g, cfg) and g.params < current:
            best, current, since = g, g.params, 0
        else:
            since += 1
    d = cfg.decision
    if pending is not None and d.max_trainings - trainings_used(records) < 1:
        # A leaning pass that needs another seed the budget cannot train stays unconfirmed (an
        # evaluation of a seed stopped early is no training and still runs).
        action, proposal = next_evidence(pending, records, cfg, floor=True)
        if action == "run" and proposal is not None and proposal.role not in EXTEND_ROLES:
            return MultiKnobState(uniform, groups, best, None, since, True, "trial budget spent")
    if pending is None and since >= d.multiknob_patience:
        return MultiKnobState(
            uniform, groups, best, None, since, True, f"{since} proposals without a smaller floor"
        )
    if pending is None and d.max_trainings - trainings_used(records) < max(1, d.seeds):
        # Another proposal could not be confirmed within the budget (every training so far counts:
        # both phases, the budget check, every budget).
        return MultiKnobState(uniform, groups, best, None, since, True, "trial budget spent")
    return MultiKnobState(uniform, groups, best, pending, since, False, "searching")


def _fit_width(
    knobs: dict[str, float],
    cap: float,
    space: SpaceConfig,
    params_of: Callable[[dict[str, float]], int],
    low: float | None = None,
) -> dict[str, float] | None:
    """``knobs`` with the width cut (if needed) so that the candidate has at most ``cap`` parameters;
    None when even the lowest width (``low``, default the space's) is above it."""
    low, high = low if low is not None else space.width[0], space.width[1]
    width = min(max(knobs.get("width", high), low), high)
    if params_of({**knobs, "width": width}) <= cap:
        return {**knobs, "width": width}
    if params_of({**knobs, "width": low}) > cap:
        return None
    # Parameters grow with the width (in steps: CNN widths round to channel_multiple); bisect in log width.
    a, b = math.log(low), math.log(width)
    for _ in range(30):
        mid = 0.5 * (a + b)
        if params_of({**knobs, "width": math.exp(mid)}) <= cap:
            a = mid
        else:
            b = mid
    return {**knobs, "width": math.exp(a)}


def next_multiknob(
    records: Sequence[TrialRecord],
    cfg: StudyConfig,
    params_of: Callable[[dict[str, float]], int],
    suggest: Suggest | None = None,
) -> tuple[str, Proposal | None, MultiKnobState]:
    """Phase 2's next step once phase 1 is done: ``("run", proposal)``, ``("wait", None)`` or ``"done"``.

    ``params_of`` maps knobs to total parameters (the backend's ``describe``); ``suggest`` proposes knobs
    from the records (default :func:`gp_suggest`).
    """
    state = multiknob_state(records, cfg)
    if state.done:
        return "done", None, state
    d = cfg.decision
    # Phase 2 trains at the uniform floor's budget (the study's steps, or a larger one after a
    # budget-bound check with budget_doublings), so that its candidates compare with that floor.
    budget = state.uniform.budget
    phase2 = _phase2(records)
    active = [r for r in phase2 if r.state in ("running", "waiting")]
    if state.pending is not None:
        # Decided on its seeds as the uniform floor is: extend a seed stopped early, add seeds.
        action, proposal = next_evidence(state.pending, records, cfg, floor=True)
        if action == "run":
            return "run", proposal, state
        return ("wait" if active else "done"), None, state
    if active:
        # One phase-2 candidate at a time: the next proposal depends on this one's verdict.
        return "wait", None, state
    space = cfg.space
    cap = state.floor.params / d.probe_step
    tried = {knob_key(r.knobs) for r in phase2}
    for name in decoupled_knobs(space):
        low = getattr(space, name)[0]
        probed = any(
            r.role == "multiknob-probe" and abs(math.log(r.knobs.get(name, 1.0) / low)) < 1e-9 for r in phase2
        )
        if probed:
            continue
        knobs = _fit_width({**_uniform(space), name: low}, cap, space, params_of)
        if knobs is not None and knob_key(knobs) not in tried:
            return "run", Proposal(knobs, 0, "multiknob-probe", budget), state
    knobs = (suggest or gp_suggest)(records, cfg)
    knobs = _fit_width(knobs, cap, space, params_of, _width_floor(records, cfg))
    if knobs is None:
        state.done, state.reason = True, "no smaller config in the space"
        return "done", None, state
    if knob_key(knobs) in tried:
        state.done, state.reason = True, "the sampler proposed a config already tried"
        return "done", None, state
    return "run", Proposal(knobs, 0, "multiknob", budget), state


def _points(records: Sequence[TrialRecord], cfg: StudyConfig) -> list[tuple[dict[str, float], int, float]]:
    """(knobs, params, constraint) of every finished trial of both phases; a group's trials share the
    constraint of its (pooled) status."""
    uniform = [
        g for g in decide_floor(records, cfg).groups if all(r.role in _PHASE1_ROLES for r in g.records)
    ]
    out = []
    for g in uniform + phase2_groups(records, cfg):
        rollouts = sum(r.rollouts for r in g.records)
        success = sum(r.successes for r in g.records) / max(1, rollouts)
        constraint = verdict_constraint(success, g.status, cfg.target)
        for r in g.records:
            out.append((dict(r.knobs), g.params, constraint))
    return out


def _width_floor(records: Sequence[TrialRecord], cfg: StudyConfig) -> float:
    """The sampler's lowest width: the largest failing uniform width (the space's lowest if none).

    Phase 2 re-splits the model; it does not shrink the CNN below a uniform candidate that failed
    (with the head and keypoints cut as well, such a config has less of everything than that failure).
    """
    lo = decide_floor(records, cfg).lo
    return lo.width if lo is not None else cfg.space.width[0]


def gp_suggest(records: Sequence[TrialRecord], cfg: StudyConfig) -> dict[str, float]:
    """Knobs proposed by Optuna's ``GPSampler`` (constrained log expected improvement) from the records.

    The sampler runs on an in-memory study that holds every finished trial (objective ``log10(params)``,
    constraint :func:`verdict_constraint`), seeded by the study seed and the number of trials, so the
    same records give the same proposal."""
    import optuna
    from optuna.distributions import FloatDistribution

    from capfloor.common.storage import quiet_optuna

    quiet_optuna()
    space = cfg.space
    low = _width_floor(records, cfg)
    dists = {"width": FloatDistribution(low, space.width[1], log=True)}
    for name in decoupled_knobs(space):
        dists[name] = FloatDistribution(*getattr(space, name), log=True)
    points = [p for p in _points(records, cfg) if p[0]["width"] >= low * (1 - 1e-9)]
    sampler = optuna.samplers.GPSampler(
        seed=stable_seed(cfg.seed, "multiknob", len(points)) % 2**32,
        n_startup_trials=1,
        warn_independent_sampling=False,
    )
    study = optuna.create_study(direction="minimize", sampler=sampler)
    uniform = _uniform(space)
    for knobs, params, constraint in points:
        values = {**uniform, **knobs}
        clipped = {n: min(max(values[n], d.low), d.high) for n, d in dists.items()}
        study.add_trial(
            optuna.trial.create_trial(
                params=clipped,
                distributions=dists,
                value=math.log10(params),
                constraints={"success": constraint},
            )
        )
    trial = study.ask(dists)
    return {n: float(v) for n, v in trial.params.items()}
