"""The scripted LIBERO expert's insertion: a mug into a roofed region (LIBERO-10's "put the yellow and
white mug in the microwave and close it"), held by its handle and slid in from the open side.

A microwave's heating region has a ceiling 14 cm over its floor and a 10 cm tall mug: a top-down rim
grasp puts the hand's bar inside the cavity, through the ceiling. Held by its handle instead (the
handle's geoms are the mug's collision geoms outside its rim circle, :meth:`Scene.ring`), the
fingers straddle the handle across its loop, so the hand's bar runs along the opening, outside it. The
skill:

- grasps the handle top-down, the fingers closing across the loop;
- lifts, and carries the mug to a point in front of the opening at the insertion height (its
  underside just over the cavity's floor), turning it on the way so the handle faces out of the
  opening;
- slides it in along the opening's inward axis as deep as the hand goes without meeting the
  container's front (a microwave's: its body origin, what LIBERO's ``In`` reads, 2-10 mm inside the
  region or a few millimetres short of it; the door's close, which the expert takes next, sweeps a mug
  left at the edge in);
- sets it down on the cavity's floor, releases it, and backs out.

The opening is the region's side that the container's door closes: the door's geoms, posed at their
closed joint value (kinematics only, the state put back), lie along it. Like the other skills, a plan
step returns the grip-site target, the approach axis, the closing axis and the gripper command.
"""

from __future__ import annotations

import numpy as np

from capfloor.tasksets.libero.expert.clear import posed
from capfloor.tasksets.libero.expert.phases import PhaseMachine, SkillCommand
from capfloor.tasksets.libero.expert.scene import FINGER_BELOW, HAND_ABOVE, Goal, Scene, yaw_error

__all__ = ["InsertSkill", "needs_insert"]

DOWN = np.array([0.0, 0.0, -1.0])
UP = np.array([0.0, 0.0, 1.0])
ROOF_REACH = 0.2  # a roof: the container's own geom this far over the region's floor, or less
HANDLE_DEPTH = 0.012  # pad centre this far under the handle's top
CLOSE_STEPS = 12
OPEN_STEPS = 8
CLEARANCE = 0.035
CORRIDOR = 0.06
FLOOR_GAP = 0.012  # the mug's underside this far over the cavity's floor while sliding in
SET_GAP, SET_STEPS = 0.003, 12  # set down: its underside this close to the floor, or after these steps
STANDOFF = 0.06  # the pre-insertion point: the mug's near edge this far out of the opening
HAND_HALF = 0.03  # the hand's half thickness across its bar
HAND_GAP = 0.01  # ...kept this far out of the opening's plane
DEPTH_CAP = 0.04  # the body origin at most this far inside the region's near face
LATERAL_MARGIN = 0.03  # places along the opening: the body origin this far inside the region's sides
HAND_BAR = 0.1  # the hand's half length along its closing axis (as Scene.grasps models it)
POS_TOL = 0.007
IN_TOL = 0.003  # slid in: the body origin this close to its depth
STALL_STEPS, STALL_MOVE = 5, 0.002  # ...or inside the region and no deeper by this in these steps
YAW_TOL = 0.1
TURN_STEP = 0.6  # rad: the wanted closing axis leads the current one by at most this
DESCEND_XY_TOL = 0.006
RETREAT = 0.08
MAX_PHASE_STEPS = 90


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-9)


def _roof(scene: Scene, target: str) -> float | None:
    """Height of the container's geom over the region's centre (None: open above)."""
    import mujoco

    lo, hi = scene.site_region(target)
    start = (lo + hi) / 2
    start[2] = lo[2] + 0.02
    hit = np.array([-1], dtype=np.int32)
    collision = np.array([1, 0, 0, 0, 0, 0], dtype=np.uint8)
    dist = mujoco.mj_ray(scene.m, scene.d, start, UP, collision, 1, -1, hit)
    if hit[0] < 0 or dist > ROOF_REACH:
        return None
    entity = scene.entity_of(target)
    root = scene.m.body_rootid[scene.m.geom_bodyid[hit[0]]]
    return float(start[2] + dist) if scene.bodies.get(entity) == root else None


def _door(scene: Scene, target: str):
    """The articulation of the container's door (its ``Close``), or None."""
    return scene.articulation(Goal("close", scene.entity_of(target)))


def needs_insert(scene: Scene, goal: Goal) -> bool:
    """Whether ``goal`` puts a mug (an object with a handle) into a region with a roof and a door."""
    if goal.relation != "in" or goal.target not in scene.problem.object_sites_dict:
        return False
    if "mug" not in scene.category(goal.obj):
        return False
    return _roof(scene, goal.target) is not None and _door(scene, goal.target) is not None


class InsertSkill(PhaseMachine):
    """Grasp a mug by its handle and slide it into a roofed region (see the module docstring)."""

    def __init__(self, scene: Scene, goal: Goal):
        self.scene = scene
        self.goal = goal
        self.done = False
        self.history: list[str] = []
        # finished with the mug short of the region: the expert goes on to the next subgoal (the door's
        # close, which sweeps it in) instead of inserting again
        self.hands_on = True
        s = scene
        lo, hi = s.site_region(goal.target)
        self.region = (lo, hi)
        door = _door(s, goal.target)
        closed = door.goal_qpos
        with posed(s, door.joint, closed):
            corners = s.corners(door.geoms).reshape(-1, 3)
        door_centre = corners.mean(axis=0)
        centre = (lo + hi) / 2
        rot = s.d.site_xmat[s.sim.model.site_name2id(goal.target)].reshape(3, 3)
        out = door_centre - centre
        out[2] = 0.0
        axes = [rot[:, k] * np.array([1.0, 1.0, 0.0]) for k in range(3)]
        axes = [_unit(a) for a in axes if np.linalg.norm(a) > 0.5]
        best = max(axes, key=lambda a: abs(float(a @ out)))
        self.inward = -best * np.sign(float(best @ out))  # from the opening into the cavity
        self.plane = float(door_centre @ self.inward)  # the opening's plane along it
        self.floor = self._floor(centre)
        self.lateral: float | None = None
        self._start()

    # --- geometry ---

    def _floor(self, centre: np.ndarray) -> float:
        import mujoco

        start = centre.copy()
        start[2] = self.region[0][2] + 0.05
        hit = np.array([-1], dtype=np.int32)
        collision = np.array([1, 0, 0, 0, 0, 0], dtype=np.uint8)
        dist = mujoco.mj_ray(self.scene.m, self.scene.d, start, DOWN, collision, 1, -1, hit)
        return float(start[2] - dist) if hit[0] >= 0 else float(self.region[0][2])

    def _handle(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The handle grasp now: grip point, closing axis (across the loop), and the handle's outward
        direction from the mug's centre (horizontal, unit). The fingers take the handle's outermost
        geom (its far bar): the further out the hand holds it, the deeper the mug goes in."""
        s = self.scene
        centre_xy, _, handle = s.ring(self.goal.obj)
        corners = s.corners(handle)  # (H, 8, 3)
        top = float(corners[:, :, 2].max())
        mids = corners.mean(axis=1)
        outer = mids[int(np.argmax(np.linalg.norm(mids[:, :2] - centre_xy, axis=1)))]
        point = np.array([outer[0], outer[1], top - HANDLE_DEPTH])
        radial = np.zeros(3)
        radial[:2] = point[:2] - centre_xy
        radial = _unit(radial)
        return point, _unit(np.cross(UP, radial)), radial

    def _hand_front(self, lateral: float, corners: np.ndarray) -> float:
        """The inward coordinate of the nearest face of the obstacle geoms (``corners``, ``(G, 8, 3)``)
        ahead of the hand's bar with its grip site at ``lateral`` (the bar HAND_BAR either side along
        the opening, at the hand's heights over the insertion height): how far in the grip site may go
        is this less HAND_HALF and HAND_GAP."""
        side = _unit(np.cross(UP, self.inward))
        inward = corners @ self.inward
        along = corners @ side
        z_lo, z_hi = corners[:, :, 2].min(axis=1), corners[:, :, 2].max(axis=1)
        hand_lo, hand_hi = self.insert_z + HAND_ABOVE, self.insert_z + 0.16
        ahead = inward.max(axis=1) > float(self.grip_at @ self.inward) + HAND_HALF  # beyond the hand now
        level = (z_hi > hand_lo) & (z_lo < hand_hi)
        beside = (along.max(axis=1) > lateral - HAND_BAR - HAND_GAP) & (
            along.min(axis=1) < lateral + HAND_BAR + HAND_GAP
        )
        near = ahead & level & beside
        return float(inward.min(axis=1)[near].min()) if near.any() else np.inf

    def _choose_lateral(self) -> None:
        """Where along the opening the mug goes in, and how deep (set once it is lowered in front of
        the opening): the place inside the region whose insertion the hand allows deepest, capped at
        DEPTH_CAP past the region's near face, then the one nearest the region's centre."""
        s = self.scene
        lo, hi = self.region
        side = _unit(np.cross(UP, self.inward))
        near = min(float(lo @ self.inward), float(hi @ self.inward))
        a, b = sorted((float(lo @ side), float(hi @ side)))
        centre = (a + b) / 2
        offset = s.pos(self.goal.obj) - s.eef()
        reach = float(offset @ self.inward)  # the body origin this far ahead of the grip site
        corners = s.corners(s.obstacle_geoms(exclude=(self.goal.obj,)))  # (G, 8, 3)
        best = None
        for mug_lateral in np.linspace(a + LATERAL_MARGIN, b - LATERAL_MARGIN, 9):
            hand = mug_lateral - float(offset @ side)
            depth = min(self._hand_front(hand, corners) - HAND_GAP - HAND_HALF + reach, near + DEPTH_CAP)
            key = (round(depth, 3), -abs(mug_lateral - centre))
            if best is None or key > best[0]:
                best = (key, mug_lateral, depth)
        _, mug_lateral, depth = best
        self.lateral = mug_lateral
        # where the hand stops short of the region, the mug is left at its edge: the door's close, which
        # the expert takes next, pushes it in (pressed into the container's front, the hand bucks)
        self.depth = depth

    # --- phases ---

    def _start(self) -> None:
        s = self.scene
        point, _, _ = self._handle()
        top = s.top_along(s.eef(), point, exclude=(), half_width=CORRIDOR)
        self.travel_z = max(top + FINGER_BELOW + CLEARANCE, point[2] + 0.06)
        self._enter("rise")

    def plan(self) -> SkillCommand:
        """Advance the phases; return (grip-site target, approach axis, closing axis or None, gripper)."""
        eef = self.scene.eef()
        return self._advance(8, (eef, DOWN, None, -1.0), eef)

    def _rise(self, eef: np.ndarray) -> SkillCommand | None:
        _, closing, _ = self._handle()
        if eef[2] >= self.travel_z - 0.02 or self.count > MAX_PHASE_STEPS:
            self._enter("over")
            return None
        return np.array([eef[0], eef[1], self.travel_z]), DOWN, closing, -1.0

    def _over(self, eef: np.ndarray) -> SkillCommand | None:
        point, closing, _ = self._handle()
        yaw = abs(yaw_error(self.scene.closing_axis(), closing))
        if (np.linalg.norm(eef[:2] - point[:2]) < POS_TOL and yaw < YAW_TOL) or self.count > MAX_PHASE_STEPS:
            self._enter("descend")
            return None
        return np.array([point[0], point[1], self.travel_z]), DOWN, closing, -1.0

    def _descend(self, eef: np.ndarray) -> SkillCommand | None:
        point, closing, _ = self._handle()
        if np.linalg.norm(eef - point) < POS_TOL or self.count > MAX_PHASE_STEPS:
            self.close_at = eef.copy()
            self._enter("close")
            return None
        target = point.copy()
        if np.linalg.norm(eef[:2] - point[:2]) > DESCEND_XY_TOL:
            target[2] = max(eef[2], point[2])
        return target, DOWN, closing, -1.0

    def _close(self, eef: np.ndarray) -> SkillCommand | None:
        if self.count <= CLOSE_STEPS:
            return self.close_at, DOWN, None, 1.0
        s, obj = self.scene, self.goal.obj
        left, right = s.touching(obj)
        if not (left and right):
            self._start()  # missed the handle: again
            return None
        self.grip_at = eef.copy()
        lo, _ = s.box(obj)
        self.below = eef[2] - lo[2]  # grip site over the mug's underside
        self.insert_z = self.floor + FLOOR_GAP + self.below
        dest = self._pre_insert()
        top = s.top_along(s.pos(obj), dest, exclude=(obj,), half_width=CORRIDOR)
        self.carry_z = max(top + CLEARANCE + self.below, self.insert_z, eef[2] + 0.05)
        self._enter("lift")
        return None

    def _lift(self, eef: np.ndarray) -> SkillCommand | None:
        if eef[2] >= self.carry_z - 0.015 or self.count > MAX_PHASE_STEPS:
            self._enter("carry")
            return None
        return np.array([self.grip_at[0], self.grip_at[1], self.carry_z]), DOWN, None, 1.0

    def _carry(self, eef: np.ndarray) -> SkillCommand | None:
        """To the point in front of the opening, turning the handle out on the way."""
        wanted, turn = self._closing_for_out()
        offset = self.scene.pos(self.goal.obj) - eef
        dest = self._pre_insert()
        target = np.array([*(dest[:2] - offset[:2]), self.carry_z])
        turned = abs(turn) < YAW_TOL
        if (np.linalg.norm(eef[:2] - target[:2]) < POS_TOL and turned) or self.count > MAX_PHASE_STEPS:
            self._enter("lower")
            return None
        return target, DOWN, wanted, 1.0

    def _lower(self, eef: np.ndarray) -> SkillCommand | None:
        """Down to the insertion height in front of the opening."""
        wanted, _ = self._closing_for_out()
        offset = self.scene.pos(self.goal.obj) - eef
        dest = self._pre_insert()
        target = np.array([*(dest[:2] - offset[:2]), self.insert_z])
        if abs(eef[2] - self.insert_z) < POS_TOL or self.count > MAX_PHASE_STEPS:
            self.grip_at = eef.copy()
            self._choose_lateral()
            self._enter("slide")
            return None
        return target, DOWN, wanted, 1.0

    def _slide(self, eef: np.ndarray) -> SkillCommand | None:
        """In along the opening's inward axis, as deep as the hand goes."""
        s, c = self.scene, self.count
        wanted, _ = self._closing_for_out()
        offset = s.pos(self.goal.obj) - eef
        dest = self._inserted()
        target = np.array([*(dest[:2] - offset[:2]), self.insert_z])
        depth = float(s.pos(self.goal.obj) @ self.inward)
        if c == 1 or depth > self.slid + STALL_MOVE:
            self.slid, self.slid_at = depth, c
        short = float(dest @ self.inward) - depth
        # in as far as it goes: the hand meets the container's front (a shallower placement)
        stalled = c - self.slid_at > STALL_STEPS and s.holds(self.goal)
        if short < IN_TOL or stalled or c > MAX_PHASE_STEPS:
            self.release_at = eef.copy()
            self._enter("set")
            return None
        return target, DOWN, wanted, 1.0

    def _set(self, eef: np.ndarray) -> SkillCommand | None:
        """Down onto the floor, still held (dropped, it slides back out)."""
        lo, _ = self.scene.box(self.goal.obj)
        if lo[2] - self.floor < SET_GAP or self.count > SET_STEPS:
            self.release_at = eef.copy()
            self._enter("release")
            return None
        target = self.release_at.copy()
        target[2] -= FLOOR_GAP
        return target, DOWN, None, 1.0

    def _release(self, eef: np.ndarray) -> SkillCommand | None:
        if self.count > OPEN_STEPS:
            self.done = True
            self.back_to = self.release_at - self.inward * RETREAT
            self._enter("back")
            return None
        return self.release_at, DOWN, None, -1.0

    def _back(self, eef: np.ndarray) -> SkillCommand | None:
        """Out of the opening, then up."""
        if self.count > 12:
            return self.back_to + UP * RETREAT, DOWN, None, -1.0
        return self.back_to, DOWN, None, -1.0

    PHASES = {
        "rise": _rise,
        "over": _over,
        "descend": _descend,
        "close": _close,
        "lift": _lift,
        "carry": _carry,
        "lower": _lower,
        "slide": _slide,
        "set": _set,
        "release": _release,
        "back": _back,
    }

    def _closing_for_out(self) -> tuple[np.ndarray, float]:
        """The closing axis to turn to now, so that the held handle comes to face out of the opening,
        and the turn left (rad). The fingers are symmetric, so a wanted closing axis says nothing of
        which way the handle points: the wanted axis leads the current one by at most TURN_STEP, in
        the direction that turns the handle out (never the half turn that would face it in)."""
        _, _, radial = self._handle()
        out = -self.inward
        turn = float(np.arctan2(radial[0] * out[1] - radial[1] * out[0], radial @ out))
        step = float(np.clip(turn, -TURN_STEP, TURN_STEP))
        current = self.scene.closing_axis()
        c, si = np.cos(step), np.sin(step)
        wanted = np.array([c * current[0] - si * current[1], si * current[0] + c * current[1], 0.0])
        return _unit(wanted), turn

    def _lateral(self) -> np.ndarray:
        """The point (xy, z 0) on the opening's inward axis through the chosen place along it (the
        region's centre until one is chosen)."""
        lo, hi = self.region
        side = _unit(np.cross(UP, self.inward))
        if self.lateral is None:
            centre = (lo + hi) / 2
            return side * float(centre @ side)
        return side * self.lateral

    def _pre_insert(self) -> np.ndarray:
        """The body origin's point in front of the opening (xy; z 0)."""
        s = self.scene
        _, extent, _ = s.footprint(self.goal.obj)
        depth = self.plane - STANDOFF - max(extent) / 2
        return self._lateral() + self.inward * depth

    def _inserted(self) -> np.ndarray:
        return self._lateral() + self.inward * self.depth

    @property
    def finished(self) -> bool:
        """Released and backed out: the expert may take the next subgoal."""
        return self.done and self.phase == "back" and self.count > 20
