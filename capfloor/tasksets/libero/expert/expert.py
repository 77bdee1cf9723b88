"""A scripted LIBERO expert on privileged simulator state, and the demo source built on it.

The expert works through the subgoals :func:`~capfloor.tasksets.libero.expert.planner.plan_goals` reads
from the task's parsed bddl goal, each time on the first that does not hold:

- ``In`` (an object into a region: LIBERO-Object's ``(In obj basket_1_contain_region)``, a drawer) and
  ``On`` (onto an object: LIBERO-Spatial's ``(On bowl plate)``; or onto a region: a stove's cook
  plate, a spot on the table): pick and place, below;
- ``Open`` / ``Close`` / ``Turnon`` / ``Turnoff`` (drawers, the microwave door, the stove knob):
  :class:`capfloor.tasksets.libero.expert.articulated.ArticulatedSkill`;
- ``On`` of a flat dish wider than the open fingers onto a region of its own table (LIBERO-Goal's
  "push the plate to the front of the stove"): :class:`capfloor.tasksets.libero.expert.push.PushSkill`.

A predicate it cannot do raises a one-line error naming it. It sees what the simulator knows
(:class:`capfloor.tasksets.libero.expert.scene.Scene`): body poses, contact pairs, every object's collision
geoms, joints. Per pick-and-place attempt it runs

    rise -> over -> descend -> close -> lift -> carry -> lower -> open -> retreat

(``over -> lower_in -> slide -> descend`` for a rim grasp reached in under an overhang: an open drawer
over part of a bowl).

with proportional OSC_POSE delta actions (a full +1 asks for 5 cm, of which the arm covers about
1.2 cm in one 20 Hz step, so the commanded offset is a multiple of the remaining error). An empty or
slipping grasp opens, rises and retries with the next grasp candidate; a failed placement picks again.
Travel heights clear every geom under the corridor of the coming move (the open fingers on the way to
a grasp, the held object's underside on the way to the goal).

With ``noise > 0`` the executed actions are perturbed and the grasp point and heights jittered per
attempt (diverse demos with recoveries), while :attr:`LiberoExpert.label` keeps the clean action for the
same state, the label a dataset records.

Its demo source (the fast demo path of ``capfloor demos libero*``) is
:class:`capfloor.tasksets.libero.demo_source.LiberoDemoSource`.
"""

from __future__ import annotations

import numpy as np

from capfloor.tasksets.libero.expert.articulated import ArticulatedSkill
from capfloor.tasksets.libero.expert.clear import CLEAR_PRESS, clearing_destination, escape_point
from capfloor.tasksets.libero.expert.insert import InsertSkill, needs_insert
from capfloor.tasksets.libero.expert.phases import PhaseMachine
from capfloor.tasksets.libero.expert.placement import fit_axis, slot_offset
from capfloor.tasksets.libero.expert.planner import ARTICULATED_GOALS, SUPPORTED_GOALS, plan_goals
from capfloor.tasksets.libero.expert.push import PushSkill, needs_push
from capfloor.tasksets.libero.expert.scene import (
    FINGER_BELOW,
    MAX_OPENING,
    Goal,
    Scene,
    problem_of,
    yaw_error,
)

__all__ = ["LiberoExpert", "SUPPORTED_GOALS"]

# OSC_POSE scales a [-1, 1] delta to 5 cm and 0.5 rad (robosuite controllers/config/osc_pose.json).
POS_SCALE, ROT_SCALE = 0.05, 0.5
# Proportional gains: the commanded offset is this multiple of the remaining error (then saturated).
KP_POS = 2.0
KP_ROT = 1.5
POS_TOL = 0.007
YAW_TOL = 0.08
CLOSE_STEPS = 12  # the Panda fingers take about 10 control steps to close
OPEN_STEPS = 8
SETTLE_STEPS = 12  # after a release: wait this long for the goal check before picking again
# Fingers closer than this hold nothing (a bowl's rim wall alone leaves about 4-8 mm between them).
CLOSED_OPENING = 0.002
# A bowl held by its rim swings if jerked: lift and carry it at this fraction of full speed.
RIM_SPEED = 0.8
CLEARANCE = 0.035  # vertical margin over obstacles when travelling
CORRIDOR = 0.06  # half width of the swept corridor
TRAVEL_CAP = 0.35  # travel at most this far above the starting grip height
DESCEND_SPEED = 0.7
DESCEND_XY_TOL = 0.006
MIN_DESCEND_XY_TOL = 0.002  # ...for a top grasp whose open fingers barely clear the object (a moka pot)
ROOM_MARGIN = 0.002  # ...which waits within its room either side less this
FIT_TOL = 0.06  # rad: a held object turned to fit its region (placement.fit_axis) is lowered once this close
RECOVER_TOL = 0.3  # rad: a hand pointing further than this from down turns back at the start pose first
# ...and turns about the vertical to the grasp's closing axis only once it points this close to down:
# both turns at once from a drawer's front grasp folded the elbow onto its joint limit (the arm then
# could not reach the start pose, LIBERO-Goal "open the top drawer...", eval init 36)
YAW_AFTER = np.pi / 4
# Less noise where the fingers work close to things (into a drawer, onto a rim, on a handle or knob).
NOISE_SCALE = {
    "descend": 0.3,
    "close": 0.3,
    "lower": 0.5,
    "open": 0.3,
    "articulated": 0.3,
    "push": 0.5,
    "insert": 0.3,
}
_DOWN = np.array([0.0, 0.0, -1.0])

# A step of pick and place: the grip-site target, the wanted closing axis (None: keep) and the gripper
# command (-1 open, +1 close).
Command = tuple[np.ndarray, np.ndarray | None, float]


def _clip_norm(v: np.ndarray, limit: float = 1.0) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v * (limit / n) if n > limit else v


def _rotate_onto(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation ``(3, 3)`` taking unit vector ``a`` onto unit vector ``b`` (Rodrigues)."""
    v, c = np.cross(a, b), float(a @ b)
    if c < -1.0 + 1e-9:  # opposite: half a turn about any axis normal to a
        n = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        n /= np.linalg.norm(n)
        return 2.0 * np.outer(n, n) - np.eye(3)
    k = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + k + k @ k / (1.0 + c)


class LiberoExpert(PhaseMachine):
    """Scripted pick-and-place policy for a LIBERO env (see the module docstring).

    Args:
        env: a :class:`capfloor.tasksets.libero.LiberoEnv` (with or without cameras); read for
            privileged state after each reset, so call :meth:`reset` after ``env.reset``.
        noise: std of Gaussian noise on the executed position and yaw actions (action units); above 0
            the grasp point and travel heights are also jittered per attempt.
        seed: seed of that noise.
    """

    def __init__(self, env, noise: float = 0.0, seed: int = 0):
        self.env = env
        self.noise = float(noise)
        self.rng = np.random.default_rng(seed)
        self.label = np.zeros(7, dtype=np.float32)
        self.scene: Scene | None = None
        self.phase = "rise"
        self.attempt = 0
        self.count = 0
        self.steps = 0
        self.history: list[str] = []
        self.skill: ArticulatedSkill | PushSkill | InsertSkill | None = None
        self.approach = _DOWN

    def reset(self) -> None:
        """Read the new episode's scene and goal; start the first attempt."""
        self.scene = Scene(problem_of(self.env))
        self.goals = plan_goals(self.scene)
        self.home = self.scene.eef()  # the arm's start pose: reachable, elbow bent, hand pointing down
        self.steps = 0
        self.history = []
        self.skill = None
        self.cleared: list[Goal] = []
        self._take(self._next_goal() or self.goals[0])
        self.hold_axis = self.scene.closing_axis() if self.skill is not None else self._grasp_axis()

    def _take(self, goal: Goal) -> None:
        """Start working on ``goal``: an articulated skill, a push, or the first pick-and-place attempt."""
        self.goal, self.attempt = goal, 0
        clearing = self._clearing(goal)
        if clearing is not None:
            obj, dest = clearing
            self.skill = PushSkill(self.scene, Goal("on", obj), dest=dest, press=CLEAR_PRESS)
            self.phase = "push"
            self.history.append(f"clear {obj}")
        elif goal.relation in ARTICULATED_GOALS:
            self.skill = ArticulatedSkill(self.scene, goal)
            self.phase = "articulated"
            self.history.append(f"{goal.relation} {goal.obj}")
        elif needs_insert(self.scene, goal):
            self.skill = InsertSkill(self.scene, goal)
            self.phase = "insert"
            self.history.append(f"insert {goal.obj}")
        elif needs_push(self.scene, goal):
            self.skill = PushSkill(self.scene, goal)
            self.phase = "push"
            self.history.append(f"push {goal.obj}")
        else:
            self.skill = None
            self._start_attempt()

    def _clearing(self, goal: Goal) -> tuple[str, np.ndarray] | None:
        """Before an ``Open``: an object to push out from under the opened drawer first, and where to
        (:mod:`capfloor.tasksets.libero.expert.clear`); tried once per subgoal."""
        if goal.relation != "open" or goal in self.cleared:
            return None
        self.cleared.append(goal)
        art = self.scene.articulation(goal)
        later = self.goals[self.goals.index(goal) + 1 :] if goal in self.goals else []
        return clearing_destination(self.scene, art, later) if art is not None else None

    def _next_goal(self) -> Goal | None:
        """The first predicate of the goal that does not hold (None: all hold)."""
        return next((g for g in self.goals if not self.scene.holds(g)), None)

    # --- attempts ---

    def _start_attempt(self) -> None:
        s = self.scene
        candidates = s.grasps(self.goal.obj, prefer_from=s.eef())
        self.grasp = candidates[self.attempt % len(candidates)]
        self.jitter = np.zeros(3)
        # How far the open fingers clear a top grasp's object either side; the descent waits over the
        # grasp within DESCEND_XY_TOL, less where they clear it by less than that and a margin.
        self.room, self.descend_tol = np.inf, DESCEND_XY_TOL
        if self.grasp.kind == "top":
            width = s.width_at(self.goal.obj, self._grasp_point(), self._grasp_axis())
            self.room = max((self.grasp.width - width) / 2, 0.0)
            self.descend_tol = float(np.clip(self.room - ROOM_MARGIN, MIN_DESCEND_XY_TOL, DESCEND_XY_TOL))
        self.slot = np.zeros(3)
        self.fit: np.ndarray | None = None
        self.escape: np.ndarray | None = None
        self.travel_extra = 0.0
        if self.noise > 0:
            self.jitter = np.array([*self.rng.normal(0.0, 0.003, size=2), 0.0])
            self.travel_extra = float(self.rng.uniform(0.0, 0.03))
            if self.grasp.kind == "top":
                # along the closing axis no further than half the open fingers' room either side of the
                # object (a moka pot is nearly as wide as they open: a finger jittered onto it pushes it)
                axis, half = self._grasp_axis(), self.room / 2
                along = float(self.jitter @ axis)
                self.jitter += (np.clip(along, -half, half) - along) * axis
        self._set_pick_z()
        self.lost = 0
        # After a drawer's front grasp the hand points sideways: turning it down in place can swing the
        # arm out to its stretched elbow limit (a singularity it does not come back from), so it first
        # turns down on the way back to the start pose.
        down = float(s.eef_mat()[:, 2] @ _DOWN) > np.cos(RECOVER_TOL)
        self._enter("rise" if down else "recover")

    def _set_pick_z(self) -> None:
        """The travel height to the grasp: over the corridor from the hand to it, within TRAVEL_CAP."""
        s = self.scene
        grasp = self._reach_point()
        top = s.top_along(s.eef(), grasp, exclude=(), half_width=CORRIDOR)
        self.pick_z = min(
            max(top + FINGER_BELOW + CLEARANCE, grasp[2] + 0.06) + self.travel_extra, grasp[2] + TRAVEL_CAP
        )

    def _fail(self) -> None:
        """Give up this attempt: open, back off upwards, then pick again with the next grasp."""
        self.attempt += 1
        self._enter("back_off")

    def _grasp_point(self) -> np.ndarray:
        s = self.scene
        return s.pos(self.goal.obj) + s.mat(self.goal.obj) @ self.grasp.point + self.jitter

    def _entry_point(self) -> np.ndarray:
        s = self.scene
        return s.pos(self.goal.obj) + s.mat(self.goal.obj) @ self.grasp.entry + self.jitter

    def _reach_point(self) -> np.ndarray:
        """Where the hand first goes down to: the grasp, or for one under an overhang its entry."""
        return self._grasp_point() if self.grasp.entry is None else self._entry_point()

    def _grasp_axis(self) -> np.ndarray:
        a = self.scene.mat(self.goal.obj) @ self.grasp.axis
        a[2] = 0.0
        return a / max(np.linalg.norm(a), 1e-9)

    def _held(self) -> bool:
        left, right = self.scene.touching(self.goal.obj)
        return left and right and self.scene.opening() > CLOSED_OPENING

    def _shape(self) -> float:
        """Gripper command that brings the open fingers to the grasp's width (and holds them there)."""
        if self.grasp.width >= MAX_OPENING:
            return -1.0
        # The gripper's commanded closure in [-1 open, 1 closed] (robosuite's PandaGripper.current_action
        # integrates the command's sign by 0.01 a substep, 0.25 a control step).
        closure = float(np.atleast_1d(self.scene.gripper.current_action)[-1])
        wanted = 1.0 - 2.0 * self.grasp.width / MAX_OPENING
        error = wanted - closure
        return 1.0 if error > 0.13 else -1.0 if error < -0.13 else 0.0

    def _lost(self) -> bool:
        """Whether the held object has left the hand: neither finger touches it, or it has moved away
        from where it sat at the grasp, for a few steps in a row (contacts flicker; a bowl held by its
        rim tilts and may lose one finger's contact)."""
        s = self.scene
        left, right = s.touching(self.goal.obj)
        drift = np.linalg.norm(s.pos(self.goal.obj) - s.eef() - self.offset)
        in_hand = (left or right) and s.opening() > CLOSED_OPENING and drift < 0.04
        self.lost = 0 if in_hand else self.lost + 1
        return self.lost >= 3

    # --- the phase machine ---

    def _plan(self) -> Command:
        """Advance the phases; return the grip-site target, the wanted closing axis (None: keep) and the
        gripper command (-1 open, +1 close)."""
        if self.skill is not None:
            return self._plan_skill()
        eef = self.scene.eef()
        # phase changes within one step (bounded: each phase either returns or moves on)
        return self._advance(12, (eef, None, -1.0), eef)

    def _pointing_down(self, tol: float) -> bool:
        return float(self.scene.eef_mat()[:, 2] @ _DOWN) > np.cos(tol)

    def _turned_to_grasp(self) -> bool:
        """The hand points down, its closing axis along the grasp's."""
        yaw = yaw_error(self.scene.closing_axis(), self._grasp_axis())
        return self._pointing_down(YAW_TOL) and abs(yaw) < 2 * YAW_TOL

    def _recover(self, eef: np.ndarray) -> Command | None:
        """Towards the start pose, turning the hand down on the way."""
        if self._turned_to_grasp():
            self._set_pick_z()
            self._enter("rise")
            return None
        if np.linalg.norm(eef - self.home) < 0.04 or self.count > 50:
            self._enter("turn")
            return None
        pitched = self._pointing_down(YAW_AFTER)
        return self.home, self._grasp_axis() if pitched else self.scene.closing_axis(), self._shape()

    def _turn(self, eef: np.ndarray) -> Command | None:
        """...and turns it down there."""
        if self._turned_to_grasp() or self.count > 40:
            self._set_pick_z()
            self._enter("rise")
            return None
        return self.home, self._grasp_axis(), self._shape()

    def _rise(self, eef: np.ndarray) -> Command | None:
        if eef[2] >= self.pick_z - 0.02 or self.count > 40:
            self._enter("over")
            return None
        return np.array([eef[0], eef[1], self.pick_z]), self._grasp_axis(), self._shape()

    def _over(self, eef: np.ndarray) -> Command | None:
        grasp = self._reach_point()
        yaw = abs(yaw_error(self.scene.closing_axis(), self._grasp_axis()))
        # after a drawer's front grasp the hand turns back to pointing down before it descends
        down = self._pointing_down(YAW_TOL)
        if (np.linalg.norm(eef[:2] - grasp[:2]) < 0.01 and yaw < YAW_TOL and down) or self.count > 80:
            self._enter("descend" if self.grasp.entry is None else "lower_in")
            return None
        return np.array([grasp[0], grasp[1], self.pick_z]), self._grasp_axis(), self._shape()

    def _lower_in(self, eef: np.ndarray) -> Command | None:
        """A grasp under an overhang: down beside it, out of the rim."""
        entry = self._entry_point()
        if np.linalg.norm(eef - entry) < POS_TOL or self.count > 50:
            self._enter("slide")
            return None
        target = entry.copy()
        if np.linalg.norm(eef[:2] - entry[:2]) > DESCEND_XY_TOL:
            target[2] = max(eef[2], entry[2])
        return target, self._grasp_axis(), self._shape()

    def _slide(self, eef: np.ndarray) -> Command | None:
        """...in over the rim, fingertips just above it."""
        over = self._grasp_point()
        over[2] = self._entry_point()[2]
        if np.linalg.norm(eef - over) < POS_TOL or self.count > 40:
            self._enter("descend")
            return None
        return over, self._grasp_axis(), self._shape()

    def _descend(self, eef: np.ndarray) -> Command | None:
        c = self.count
        grasp = self._grasp_point()
        if np.linalg.norm(eef[:2] - grasp[:2]) > 0.03:
            self._enter("over")
            return None
        over = np.linalg.norm(eef[:2] - grasp[:2]) <= self.descend_tol
        if c == 1 or not over:
            self.descend_from, self.descend_count = eef[2], 0  # window restarts while paused
        self.descend_count += 1
        stalled = False
        if self.descend_count > 5:  # blocked on the way down
            stalled = self.descend_from - eef[2] < 0.002
            self.descend_from, self.descend_count = eef[2], 0
        if stalled and eef[2] - grasp[2] > 0.015:
            self._fail()
            return None
        if np.linalg.norm(eef - grasp) < POS_TOL or stalled or c > 50:
            self.close_at = eef.copy()
            self._enter("close")
            return None
        # The arm drifts sideways when it drops fast: pause the descent until it is back over
        # the grasp point (close to a rim or a drawer wall a centimetre matters).
        target = grasp.copy()
        if not over:
            target[2] = max(eef[2], grasp[2])
        return target, self._grasp_axis(), self._shape()

    def _close(self, eef: np.ndarray) -> Command | None:
        if self.count <= CLOSE_STEPS:
            return self.close_at, None, 1.0
        if not self._held():
            self._fail()
            return None
        self._grasped(eef)
        self._enter("lift")
        return None

    def _grasped(self, eef: np.ndarray) -> None:
        """Note where the held object sits in the hand, and plan its carry: the slot and the turn it
        goes to the goal with, the travel height over the corridor there, and a slide out from under
        anything hanging over it."""
        s, obj = self.scene, self.goal.obj
        self.grasp_eef = eef.copy()
        self.offset = s.pos(obj) - eef  # held object's centre relative to the grip site
        lo, _ = s.box(obj)
        self.below = eef[2] - lo[2]  # grip site over the held object's underside
        self.obj_z0 = s.pos(obj)[2]
        self.lost = 0
        self.slot = slot_offset(s, self.goal, self.goals)
        self.fit = fit_axis(s, self.goal)
        dest, _ = s.goal_point(self.goal)
        dest = dest + self.slot
        top = s.top_along(s.pos(obj), dest, exclude=(obj,), half_width=CORRIDOR)
        carry = max(top + CLEARANCE + self.below, eef[2] + 0.08) + self.travel_extra
        self.carry_z = min(carry, eef[2] + TRAVEL_CAP)
        # something hanging over it (an opened drawer): slide it out from under first
        escape = escape_point(s, obj, self.carry_z - eef[2])
        self.escape, self.escape_rise = escape if escape is not None else (None, 0.0)

    def _lift(self, eef: np.ndarray) -> Command | None:
        if self.escape is not None:
            return self._slide_out(eef)
        s = self.scene
        rose = eef[2] - self.grasp_eef[2]
        slipping = rose > 0.03 and (s.pos(self.goal.obj)[2] - self.obj_z0) < 0.5 * rose
        if slipping or self._lost():
            self._fail()
            return None
        if eef[2] >= self.carry_z - 0.015 or self.count > 60:
            self._enter("carry")
            return None
        return np.array([self.grasp_eef[0], self.grasp_eef[1], self.carry_z]), None, 1.0

    def _slide_out(self, eef: np.ndarray) -> Command | None:
        """The lift's start under an overhang: out from under it, just off the table; then the lift
        starts over."""
        pos = self.scene.pos(self.goal.obj)
        target = np.array([*(eef[:2] + self.escape - pos[:2]), 0.0])
        target[2] = self.grasp_eef[2] + self.escape_rise
        if np.linalg.norm(pos[:2] - self.escape) < POS_TOL or self.count > 40:
            self.escape = None
            self.grasp_eef = eef.copy()
            self.obj_z0 = pos[2]
            self.count = 0
            return None
        if self._lost():
            self._fail()
            return None
        return target, None, 1.0

    def _goal_xy(self, eef: np.ndarray) -> tuple[np.ndarray, float]:
        """Where the grip site goes over the goal ``(2,)`` (the held object's centre over its slot),
        and the height the object's underside is released at."""
        s, obj = self.scene, self.goal.obj
        dest, release = s.goal_point(self.goal)
        if self.fit is not None:  # the footprint's centre (it turns with the hand) on the region's
            self.slot[:2] = s.pos(obj)[:2] - s.footprint(obj)[2]
        dest = dest + self.slot
        offset = s.pos(obj) - eef
        return dest[:2] - offset[:2], release

    def _carry(self, eef: np.ndarray) -> Command | None:
        if self._lost():
            self._fail()
            return None
        target_xy, _ = self._goal_xy(eef)
        turned = self.fit is None or abs(yaw_error(self.scene.closing_axis(), self.fit)) < FIT_TOL
        if (np.linalg.norm(eef[:2] - target_xy) < 0.008 and turned) or self.count > 90:
            self._enter("lower")
            return None
        return np.array([target_xy[0], target_xy[1], self.carry_z]), self.fit, 1.0

    def _lower(self, eef: np.ndarray) -> Command | None:
        if self._lost():
            self._fail()
            return None
        c = self.count
        target_xy, release = self._goal_xy(eef)
        lo, _ = self.scene.box(self.goal.obj)
        target = np.array([target_xy[0], target_xy[1], eef[2] + release - lo[2]])
        if c % 5 == 1:
            stalled = c > 1 and self.lower_from - eef[2] < 0.002  # set down on something
            self.lower_from = eef[2]
        else:
            stalled = False
        if abs(lo[2] - release) < POS_TOL or stalled or c > 50:
            self.release_eef = eef.copy()
            self._enter("open")
            return None
        return target, self.fit, 1.0

    def _open(self, eef: np.ndarray) -> Command | None:
        if self.count > OPEN_STEPS:
            self._enter("retreat")
            return None
        return self.release_eef, None, -1.0

    def _retreat(self, eef: np.ndarray) -> Command | None:
        up = self.release_eef[2] + 0.08
        if (eef[2] >= up - 0.015 and self.count > SETTLE_STEPS) or self.count > 50:
            # Still here: either this predicate holds and another does not (a two-object goal:
            # go on to the first that does not), or it did not hold (the object bounced off):
            # pick the same object up again.
            following = self._next_goal() if self.scene.holds(self.goal) else None
            if following is not None:
                self._take(following)
                if self.skill is not None:
                    return self._plan()
            else:
                self.attempt += 1
                self._start_attempt()
            return None
        return np.array([self.release_eef[0], self.release_eef[1], up]), None, -1.0

    def _back_off(self, eef: np.ndarray) -> Command | None:
        """After a failed attempt: open, rise, and pick again."""
        c = self.count
        if c > OPEN_STEPS + 12:
            self._start_attempt()
            return None
        target = eef.copy() if c <= OPEN_STEPS else np.array([eef[0], eef[1], eef[2] + 0.05])
        return target, None, -1.0

    PHASES = {
        "recover": _recover,
        "turn": _turn,
        "rise": _rise,
        "over": _over,
        "lower_in": _lower_in,
        "slide": _slide,
        "descend": _descend,
        "close": _close,
        "lift": _lift,
        "carry": _carry,
        "lower": _lower,
        "open": _open,
        "retreat": _retreat,
        "back_off": _back_off,
    }

    def _plan_skill(self) -> Command:
        """The skill's step; once it has backed away, the next subgoal's."""
        if self.skill.finished:
            following = self._next_goal()
            if self.skill.hands_on and following == self.goal:
                # its goal is left to the next subgoal (a mug a few mm short of the microwave's region
                # is swept in by the door's close)
                later = self.goals[self.goals.index(self.goal) + 1 :]
                following = next((g for g in later if not self.scene.holds(g)), following)
            self._take(following or self.goal)  # the next subgoal, or this one again if undone
            if self.skill is None:
                return self._plan()
        target, approach, closing, grip = self.skill.plan()
        self.approach = approach
        return target, closing, grip

    def act(self, obs=None) -> np.ndarray:
        """The executed action ``(7,)`` in [-1, 1]; :attr:`label` holds its noise-free version."""
        if self.scene is None:
            raise RuntimeError("call reset() after the env's reset, before act()")
        self.approach = _DOWN
        target, axis, grip = self._plan()
        s = self.scene
        self.steps += 1
        held = self.phase in ("lift", "carry", "lower")
        speed = RIM_SPEED if held and self.grasp.kind == "rim" else 1.0
        if self.phase == "descend":
            speed = DESCEND_SPEED
        label = np.zeros(7)
        label[:3] = _clip_norm((target - s.eef()) * KP_POS / POS_SCALE, speed)
        rot = s.eef_mat()
        # Point the fingers along the approach axis (grip-site z; down but for a drawer's front grasp)
        # and turn them to the wanted closing axis.
        rot_err = np.cross(rot[:, 2], self.approach)
        if axis is None:
            axis = self.hold_axis
        self.hold_axis = axis
        if self.approach @ _DOWN > 0.99:
            rot_err[2] += yaw_error(s.closing_axis(), axis)
        else:
            # The fingers are symmetric, so the closing axis has two signs: take the one nearer to where
            # the closing axis lands once the approach is turned to. Judged by the closing axis now, a
            # quarter turn from pointing down to a drawer's front grasp is a tie whose two terms cancel.
            current = s.closing_axis()
            landing = _rotate_onto(rot[:, 2], self.approach) @ current
            rot_err += np.cross(current, axis if landing @ axis >= 0 else -axis)
        label[3:6] = _clip_norm(rot_err * KP_ROT / ROT_SCALE)
        label[6] = grip
        self.label = np.clip(label, -1.0, 1.0).astype(np.float32)
        action = label.copy()
        if self.noise > 0:
            noise = self.noise * NOISE_SCALE.get(self.phase, 1.0)
            action[:3] += self.rng.normal(0.0, noise, size=3)
            action[5] += self.rng.normal(0.0, noise)
        return np.clip(action, -1.0, 1.0).astype(np.float32)
