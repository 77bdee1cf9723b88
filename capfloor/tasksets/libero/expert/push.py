"""The scripted LIBERO expert's push: a dish too wide for the open fingers and too flat to hold by its
rim (LIBERO-Goal's plate: 13.7 cm across, 1.9 cm tall, 12 g) slid along the table into its goal region.

The closed fingers, pointing down and side by side across the push, come down on the dish's floor at
its centre and press on it, then move towards the aimed point with the dish: the press drags it by
friction, and the fingers' lower edge pushes on the foot of its far wall. Both matter. Fingers held just
over the floor ride up a plate's 25-degree rim and tip the plate over its edge. From behind, the
plate's far side is out of the arm's reach at table height, and the cabinet stands in the way.

The aimed point is the one of a grid inside the goal region whose straight push sweeps the dish past the
fewest other objects, then the nearest. The push is closed-loop: every step the fingers aim ahead of
the dish's current centre on the line to that point, so a dish that turns or drifts is pushed back onto
the line. A push that has drifted off the line, or stalls, lifts and comes down on the floor again.
Once LIBERO's predicate holds with the centre near the aimed point, the hand backs away and rises.

Like :class:`capfloor.tasksets.libero.expert.articulated.ArticulatedSkill`, a plan step returns the grip-site
target, the approach axis, the closing axis and the gripper command.
"""

from __future__ import annotations

import numpy as np

from capfloor.tasksets.libero.expert.phases import PhaseMachine, SkillCommand
from capfloor.tasksets.libero.expert.scene import FINGER_BELOW, MAX_OPENING, Goal, Scene, yaw_error

__all__ = ["PushSkill", "needs_push"]

DOWN = np.array([0.0, 0.0, -1.0])
UP = np.array([0.0, 0.0, 1.0])
PUSH_MAX_HEIGHT = 0.04  # only objects this flat are pushed (a taller one tips over)
CAVITY = 0.008  # a dish: the surface under its centre lies at least this far under its top
SAME_SURFACE = 0.03  # the region's floor within this of the dish's underside: on the same table
# The grip-site target lies this far under FINGER_BELOW over the floor: the closed fingers' tips meet
# the floor about 7 mm under the grip site and press on it.
PRESS_DEPTH = 0.02
DESCEND_STALL = 4  # descending: the hand came no lower in this many steps (it stands on the floor)
PUSH_LEAD = 0.01  # the target runs at least this far ahead of the hand
OFF_LINE = 0.03  # the hand this far off the line through the dish's centre: come down again
CENTRED = 0.02  # done: the predicate holds and the centre is this close to the aimed point
DEST_MARGIN = 0.02  # the aimed point lies at least this far inside the region's edges
DEST_GRID = 5  # candidates per side of the region
SWEEP_MARGIN = 0.01  # another object this close to the dish's swept disc is in the way
STALL_STEPS = 30  # the dish moved less than STALL_MOVE in this many steps: come down again
STALL_MOVE = 0.004
CLEARANCE = 0.03  # travel height over the dish and anything between the hand and it
CORRIDOR = 0.06
POS_TOL = 0.008
DESCEND_XY_TOL = 0.006
RETREAT = 0.05
MAX_PHASE_STEPS = 80
MAX_PUSH_STEPS = 200


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-9)


def _ray(scene: Scene, name: str, start: np.ndarray, direction: np.ndarray) -> float:
    """Distance from ``start`` along ``direction`` to the object's own geoms (inf: none hit)."""
    import mujoco

    hit = np.array([-1], dtype=np.int32)
    dist = mujoco.mj_ray(scene.m, scene.d, start, direction, None, 1, -1, hit)
    mine = hit[0] >= 0 and scene.m.geom_bodyid[hit[0]] == scene.bodies[name]
    return float(dist) if mine else np.inf


def dish_floor(scene: Scene, name: str) -> float | None:
    """Height of the object's surface under its centre if it lies at least CAVITY under the object's
    top (a dish), else None."""
    _, hi = scene.box(name)
    start = scene.pos(name)
    start[2] = hi[2] + 0.01
    floor = start[2] - _ray(scene, name, start, DOWN)
    return floor if np.isfinite(floor) and hi[2] - floor > CAVITY else None


def needs_push(scene: Scene, goal: Goal) -> bool:
    """Whether ``goal`` is an ``On`` of a flat dish wider than the open fingers every way round onto a
    region of the surface it stands on: pushed there, not picked."""
    if goal.relation != "on" or goal.target not in scene.problem.object_sites_dict:
        return False
    _, extent, _ = scene.footprint(goal.obj)
    lo, hi = scene.box(goal.obj)
    region_lo, _ = scene.site_region(goal.target)
    flat = hi[2] - lo[2] < PUSH_MAX_HEIGHT and min(extent) > MAX_OPENING
    same_surface = abs(region_lo[2] - lo[2]) < SAME_SURFACE
    return bool(flat and same_surface and dish_floor(scene, goal.obj) is not None)


def sweep_hits(
    scene: Scene,
    name: str,
    start: np.ndarray,
    end: np.ndarray,
    floor: float | None = None,
    closer_only: bool = False,
) -> int:
    """How many other objects standing on the table (tops over ``floor`` + 1 cm; default the object's
    underside) come within SWEEP_MARGIN of the object's footprint disc pushed from ``start`` to ``end``
    (xy). ``closer_only``: a neighbour already that close at ``start`` counts only if the push brings
    the disc closer to it."""
    if floor is None:
        floor = float(scene.box(name)[0][2])
    _, extent, _ = scene.footprint(name)
    reach = max(extent) / 2 + SWEEP_MARGIN
    path = np.linspace(start, end, 20)
    hits = 0
    for other, geoms in scene.geoms.items():
        corners = scene.corners(geoms).reshape(-1, 3)
        if other == name or corners[:, 2].max() <= floor + 0.01:
            continue
        b_lo, b_hi = corners.min(axis=0)[:2], corners.max(axis=0)[:2]
        gap = np.linalg.norm(np.maximum(b_lo - path, 0) + np.maximum(path - b_hi, 0), axis=1)
        near = gap < reach
        if closer_only:
            near &= gap < gap[0] - 1e-3
        hits += bool(near.any())
    return hits


class PushSkill(PhaseMachine):
    """Push one dish into its goal region (see the module docstring); :meth:`plan` once per step."""

    def __init__(self, scene: Scene, goal: Goal, dest: np.ndarray | None = None, press: float = PRESS_DEPTH):
        """``dest``: push the dish to this point ``(2,)`` (done within CENTRED of it, the goal's predicate
        unread), not into the goal's region (:mod:`capfloor.tasksets.libero.expert.clear`). ``press``: how far
        under the floor the fingers aim (negative: they push its wall from over the floor)."""
        self.scene = scene
        self.goal = goal
        self.fixed_dest = None if dest is None else np.asarray(dest, dtype=float)
        self.press = press
        self.wall = press < 0  # the fingers push the dish's wall, not its floor
        self.done = False
        self.attempt = 0
        self.history: list[str] = []
        self.hands_on = False  # finished with its goal unmet: the expert does it again
        # the floor over the body origin, read now (later the fingers may be over it and meet the ray)
        self.floor_over_origin = dish_floor(scene, goal.obj) - scene.pos(goal.obj)[2]
        _, extent, _ = scene.footprint(goal.obj)
        self.reach = max(extent) / 2 + PUSH_LEAD
        self._start()

    # --- geometry ---

    def _choose_dest(self) -> np.ndarray:
        """The aimed point ``(2,)`` (see the module docstring)."""
        if self.fixed_dest is not None:
            return self.fixed_dest
        s = self.scene
        lo, hi = s.site_region(self.goal.target)
        pos = s.pos(self.goal.obj)[:2]
        margin = np.minimum(DEST_MARGIN, (hi - lo)[:2] / 2)
        best, best_cost = pos, np.inf
        for x in np.linspace(lo[0] + margin[0], hi[0] - margin[0], DEST_GRID):
            for y in np.linspace(lo[1] + margin[1], hi[1] - margin[1], DEST_GRID):
                end = np.array([x, y])
                cost = sweep_hits(s, self.goal.obj, pos, end, floor=lo[2]) + float(np.linalg.norm(end - pos))
                if cost < best_cost:
                    best, best_cost = end, cost
        return best

    def _direction(self) -> np.ndarray:
        """Unit horizontal direction from the dish's centre to the aimed point."""
        d = np.zeros(3)
        d[:2] = self.dest - self.scene.pos(self.goal.obj)[:2]
        return _unit(d)

    # --- phases ---

    def _start(self) -> None:
        s = self.scene
        _, hi = s.box(self.goal.obj)
        self.dest = self._choose_dest()
        self.push_z = s.pos(self.goal.obj)[2] + self.floor_over_origin + FINGER_BELOW - self.press
        self.u0 = self._direction()
        across = _unit(np.cross(UP, self.u0))
        self.along = self.wall and abs(yaw_error(s.closing_axis(), self.u0)) < abs(
            yaw_error(s.closing_axis(), across)
        )
        self.start_point = s.pos(self.goal.obj)
        self.start_point[2] = self.push_z
        top = max(s.top_along(s.eef(), self.start_point, exclude=(), half_width=CORRIDOR), hi[2])
        self.travel_z = top + FINGER_BELOW + CLEARANCE
        self._enter("rise")

    def plan(self) -> SkillCommand:
        """Advance the phases; return (grip-site target, approach axis, closing axis or None, gripper)."""
        eef = self.scene.eef()
        return self._advance(6, (eef, DOWN, None, 1.0), eef)

    def _aim(self) -> tuple[np.ndarray, np.ndarray]:
        """The push's direction now and the closing axis: the closed fingers side by side across the
        push (a wall push: whichever way round the hand turns least)."""
        u = self._direction() if self.phase == "push" else self.u0
        return u, u if self.along else _unit(np.cross(UP, u))

    def _rise(self, eef: np.ndarray) -> SkillCommand | None:
        _, closing = self._aim()
        if eef[2] >= self.travel_z - 0.02 or self.count > MAX_PHASE_STEPS:
            self._enter("over")
            return None
        return np.array([eef[0], eef[1], self.travel_z]), DOWN, closing, 1.0

    def _over(self, eef: np.ndarray) -> SkillCommand | None:
        _, closing = self._aim()
        start = self.start_point
        if np.linalg.norm(eef[:2] - start[:2]) < POS_TOL or self.count > MAX_PHASE_STEPS:
            self._enter("descend")
            return None
        return np.array([start[0], start[1], self.travel_z]), DOWN, closing, 1.0

    def _descend(self, eef: np.ndarray) -> SkillCommand | None:
        """Onto the floor (the target lies under it: stop when standing)."""
        _, closing = self._aim()
        c = self.count
        start = self.start_point
        aligned = np.linalg.norm(eef[:2] - start[:2]) <= DESCEND_XY_TOL
        if c == 1 or eef[2] < self.lowest - 0.001 or not aligned:
            self.lowest, self.low_count = eef[2], 0  # a pause over the point is no stand
        self.low_count += 1
        standing = self.low_count > DESCEND_STALL and eef[2] < self.travel_z - 0.03
        if standing or c > MAX_PHASE_STEPS:
            self.mark, self.mark_count = self.scene.pos(self.goal.obj), 0
            self._enter("push")
            return None
        target = start.copy()
        if not aligned:
            target[2] = max(eef[2], start[2])  # the arm drifts when it drops: wait over the point
        return target, DOWN, closing, 1.0

    def _push(self, eef: np.ndarray) -> SkillCommand | None:
        s = self.scene
        u, closing = self._aim()
        pos = s.pos(self.goal.obj)
        arrived = self.fixed_dest is not None or s.holds(self.goal)
        if arrived and np.linalg.norm(pos[:2] - self.dest) < CENTRED:
            self.done = True
            self.back_to = eef - u * RETREAT
            self.back_to[2] = eef[2] + RETREAT
            if self.wall:  # straight up out of the dish (backing off drags it back by its wall)
                self.back_to = eef.copy()
                self.back_to[2] = s.box(self.goal.obj)[1][2] + FINGER_BELOW + CLEARANCE
            self._enter("back")
            return None
        self.mark_count += 1
        if np.linalg.norm(pos[:2] - self.mark[:2]) > STALL_MOVE:
            self.mark, self.mark_count = pos, 0
        rel = eef[:2] - pos[:2]
        off_line = abs(rel[0] * u[1] - rel[1] * u[0])
        if off_line > OFF_LINE or self.mark_count > STALL_STEPS or self.count > MAX_PUSH_STEPS:
            self.attempt += 1
            self._start()
            return None
        # on the line through the centre, at the dish's far edge: the pull of a target that
        # far ahead of the hand beats the friction of the press (one a centimetre ahead does not)
        target = pos + u * max(self.reach, float(rel @ u[:2]) + PUSH_LEAD)
        target[2] = self.push_z
        return target, DOWN, closing, 1.0

    def _back(self, eef: np.ndarray) -> SkillCommand | None:
        """Up and away from the dish."""
        return self.back_to, DOWN, None, 1.0

    PHASES = {"rise": _rise, "over": _over, "descend": _descend, "push": _push, "back": _back}

    @property
    def finished(self) -> bool:
        """Done and backed away (a wall push: once up out of the dish): the expert may take the next
        subgoal."""
        if not (self.done and self.phase == "back"):
            return False
        out = self.wall and self.scene.eef()[2] > self.back_to[2] - 0.01
        return out or self.count > 15
