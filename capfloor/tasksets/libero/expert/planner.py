"""From a LIBERO task's bddl goal to the ordered subgoals the scripted expert works through.

A goal is a conjunction of predicates. The expert handles

- ``(In obj region)`` and ``(On obj other)``: pick and place (:mod:`capfloor.tasksets.libero.expert.expert`);
- ``(Open x)``, ``(Close x)``, ``(Turnon x)``, ``(Turnoff x)`` on a drawer region, a door or a knob:
  move the joint the predicate reads (:mod:`capfloor.tasksets.libero.expert.articulated`).

The order is the bddl order, except where the scene needs another: an object going into a closed
drawer needs ``Open`` of that drawer first (LIBERO-Goal's "open the top drawer and put the bowl inside"
states only the ``In``), and a ``Close`` of a container comes after everything placed in it (LIBERO-10's
"put the black bowl in the bottom drawer and close it" lists the ``Close`` first). The expert then
always works on the first subgoal that does not hold, so a predicate undone by a later move is redone.
"""

from __future__ import annotations

from capfloor.common.errors import CapfloorError
from capfloor.tasksets.libero.expert.scene import Goal, Scene

__all__ = ["PLACE_GOALS", "ARTICULATED_GOALS", "SUPPORTED_GOALS", "plan_goals"]

PLACE_GOALS = ("in", "on")
ARTICULATED_GOALS = ("open", "close", "turnon", "turnoff")
SUPPORTED_GOALS = PLACE_GOALS + ARTICULATED_GOALS


def _check(scene: Scene, goal: Goal) -> None:
    """Raise the one-line error of a predicate the expert cannot work on."""
    shown = "(" + " ".join(goal.predicate()) + ")"
    if goal.relation in PLACE_GOALS:
        if goal.target is None:
            raise CapfloorError(f"goal predicate {shown} names no target (the LIBERO expert needs one)")
        if goal.obj not in scene.geoms:
            raise CapfloorError(f"goal predicate {shown}: {goal.obj!r} has no collision geoms in the scene")
        return
    if goal.relation in ARTICULATED_GOALS and scene.articulation(goal) is not None:
        return
    raise CapfloorError(
        f"the LIBERO expert cannot do the goal predicate {shown} (it handles {', '.join(SUPPORTED_GOALS)} "
        "on objects, drawers, doors and knobs; record demos for this task another way)"
    )


def plan_goals(scene: Scene) -> list[Goal]:
    """The task's subgoals in working order (see the module docstring); raises :class:`CapfloorError`
    naming the first predicate the expert cannot do."""
    goals = scene.goals()
    if not goals:
        raise CapfloorError("the task's bddl goal has no predicates (nothing for the expert to do)")
    for goal in goals:
        _check(scene, goal)
    ordered: list[Goal] = []
    closing = [g for g in goals if g.relation == "close"]
    for goal in goals:
        if goal.relation == "close":
            continue
        if goal.relation in PLACE_GOALS and scene.joint_names(goal.target):
            opening = Goal("open", goal.target)
            if opening not in goals and opening not in ordered and scene.articulation(opening) is not None:
                ordered.append(opening)  # a drawer the object goes into: open it first
        ordered.append(goal)
    # a Close after every placement into that container (region or entity), else in its bddl place
    for goal in closing:
        entity = scene.entity_of(goal.obj)
        after = [
            i
            for i, g in enumerate(ordered)
            if g.relation in PLACE_GOALS and scene.entity_of(g.target) in (goal.obj, entity)
        ]
        position = max(after) + 1 if after else min(goals.index(goal), len(ordered))
        ordered.insert(position, goal)
    return ordered
