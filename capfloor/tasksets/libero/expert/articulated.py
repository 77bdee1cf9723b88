"""The scripted LIBERO expert's articulated skills: open and close drawers and doors, turn knobs.

Each skill moves the joint that the goal's predicate reads (:meth:`Scene.articulation`: the joint, its
world axis and anchor, the value that satisfies the predicate) until LIBERO's own check holds. The
geometry comes from the model, never from per-task constants:

- **pull** (a drawer to open): the handle is the collision geom of the drawer's body that sits
  furthest along the opening direction. The hand turns its fingers horizontal, pointing into the
  cabinet with the closing axis vertical, closes on the handle from the front, and pulls along the
  joint axis; a handle that slips (the joint stops following) is grasped again.
- **push** (a drawer or door to close): the lever is the moving body's tall collision geom furthest
  from the axis (the door's free edge, a drawer's handle). The closed fingers, pointing down, come to
  the lever's side behind its motion (the tangent of a hinge, the axis of a slide) and push along the
  motion, following the lever point as it turns. A drawer's push tilts the fingers into the cabinet,
  side by side across the push, their tips on the handle's front face: pointing straight down, the
  forearm over the hand meets the cabinet's top edge, and the hand's long bar along the push its face,
  before the drawer is shut.

Both end by backing away from the part, after which the expert takes the next subgoal. A plan step
returns the grip-site target, the wanted approach axis (where the fingers point), the wanted closing
axis (None: keep) and the gripper command.
"""

from __future__ import annotations

import numpy as np

from capfloor.tasksets.libero.expert.phases import PhaseMachine, SkillCommand
from capfloor.tasksets.libero.expert.scene import (
    FINGER_BELOW,
    HAND_ABOVE,
    MAX_OPENING,
    Articulation,
    Goal,
    Scene,
    yaw_error,
)

__all__ = ["ArticulatedSkill"]

DOWN = np.array([0.0, 0.0, -1.0])
UP = np.array([0.0, 0.0, 1.0])
CLOSE_STEPS = 12
OPEN_STEPS = 8
STANDOFF = 0.10  # pull: the pre-grasp point this far out along the opening direction
# Push: the closed fingers close along the push, so across it they are one finger wide (22 mm,
# panda_gripper.xml's finger boxes) and clear a neighbouring part (a stove's burner beside its knob); along
# it they reach this far from the grip site, plus a margin, so they come down behind the lever, not on it.
FINGER_HALF = 0.026
FINGER_ACROSS = 0.011
PUSH_GAP = 0.012
PUSH_LEAD = 0.03  # push: the target runs this far ahead of the lever point
PULL_LEAD = 0.04
PULL_OPENING_MARGIN = 0.03  # finger opening over the handle's height on the way in
PUSH_TILT = 0.7  # rad from pointing down: a drawer's push (towards the cabinet)
TIP_OVER = 0.004  # push: fingertips this far under the lever's centre height
CLEARANCE = 0.04  # travel height over the obstacles of the corridor
CORRIDOR = 0.06
POS_TOL = 0.008
DESCEND_XY_TOL = 0.005
ALIGN_TOL = 0.12  # rad between the approach axis and the wanted one
STUCK_STEPS = 25  # the joint moved less than STUCK_MOVE in this many steps: grasp or push again
STUCK_MOVE = {"slide": 0.004, "hinge": 0.04}
RETREAT = 0.06
DOOR_LEAD = 0.03  # a door's push: the target runs this far ahead of the hand
DOOR_INSET = 0.04  # a door's push: the fingers this far in from its free edge
DOOR_HAND_GAP = 0.01  # a door's push: the hand's underside this far over the door's top
BACK_TOL = 0.015  # backed away: this close to the retreat point
REACHED_TOL = {"slide": 0.005, "hinge": 0.1}  # short of the aimed joint value by at most this
MAX_PHASE_STEPS = 80
KNOB_RADIUS = 0.07  # a hinged part whose geoms all lie this close to a vertical axis is a knob
TWIST_DEPTH = 0.012  # twist: pad centre this far under the grip's top
TWIST_STEP = 0.3  # twist: the wanted closing axis leads the knob by at most this (rad)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-9)


def _support(scene: Scene, geom: int, direction: np.ndarray) -> float:
    """Half extent of one geom's oriented box along a world direction."""
    rot = scene.d.geom_xmat[geom].reshape(3, 3)
    half = scene.m.geom_aabb[geom][3:]
    return float(np.abs(rot.T @ direction) @ half)


class ArticulatedSkill(PhaseMachine):
    """One articulated subgoal (see the module docstring); :meth:`plan` is called once per step."""

    def __init__(self, scene: Scene, goal: Goal):
        self.scene = scene
        self.goal = goal
        art = scene.articulation(goal)
        # An opening drawer moves out of its cabinet, away from any face a finger could push; a small
        # part turning about a vertical axis (a knob) is grasped and twisted.
        if art.kind == "slide":
            self.mode = "pull" if goal.relation == "open" else "push"
        else:
            rel = scene.d.geom_xpos[art.geoms] - art.anchor
            radius = np.linalg.norm(rel - np.outer(rel @ art.axis, art.axis), axis=1).max()
            knob = abs(art.axis[2]) > 0.9 and radius < KNOB_RADIUS
            self.mode = "twist" if knob else "push"
        self.sign = art.sign
        self.attempt = 0
        self.done = False
        self.history: list[str] = []
        self.hands_on = False  # finished with its goal unmet: the expert does it again
        self._start()

    # --- geometry ---

    def _art(self) -> Articulation:
        return self.scene.articulation(self.goal)

    def _motion(self, art: Articulation, point: np.ndarray) -> np.ndarray:
        """Unit world direction a point of the moving body takes when the joint moves towards the goal."""
        if art.kind == "slide":
            return _unit(self.sign * art.axis)
        r = point - art.anchor
        return _unit(self.sign * np.cross(art.axis, r))

    def _to_body(self, art: Articulation, point: np.ndarray) -> np.ndarray:
        s = self.scene
        return s.d.xmat[art.body].reshape(3, 3).T @ (point - s.d.xpos[art.body])

    def _to_world(self, art: Articulation, local: np.ndarray) -> np.ndarray:
        s = self.scene
        return s.d.xpos[art.body] + s.d.xmat[art.body].reshape(3, 3) @ local

    def _contact(self, art: Articulation) -> np.ndarray:
        """Where the grip site goes now: on the handle (pull), or behind the lever point along its
        current motion at the push height (push); follows the part as it moves."""
        lever = self._to_world(art, self.lever_local)
        if self.mode in ("pull", "twist"):
            return lever
        if self.tilted:
            return lever + self.tip_offset
        motion = self._motion(art, lever)
        motion[2] = 0.0
        point = lever - _unit(motion) * self.behind
        point[2] = self.height
        return point

    def _lever(self, art: Articulation) -> int:
        """The moving body's geom to push, pull or twist (see the module docstring)."""
        s = self.scene
        centres = s.d.geom_xpos[art.geoms]
        if self.mode == "twist":  # the knob's grip: its tallest part
            tops = [c[2] + _support(s, g, UP) for g, c in zip(art.geoms, centres, strict=True)]
            return int(art.geoms[int(np.argmax(tops))])
        if self.mode == "pull":
            direction = self._motion(art, centres.mean(axis=0))
            return int(art.geoms[int(np.argmax(centres @ direction))])
        tops = np.array([c[2] + _support(s, g, UP) for g, c in zip(art.geoms, centres, strict=True)])
        tall = tops >= tops.max() - 0.03  # the part standing up (a knob's pointer, not its dial ticks)
        if art.kind == "slide":
            direction = self._motion(art, centres.mean(axis=0))
            score = -(centres @ direction)  # the face the push meets first
        else:
            rel = centres - art.anchor
            score = np.linalg.norm(rel - np.outer(rel @ art.axis, art.axis), axis=1)
        score = np.where(tall, score, -np.inf)
        return int(art.geoms[int(np.argmax(score))])

    def _twist_grasp(self, art: Articulation, lever: int) -> np.ndarray:
        """Twist: the grasp point on the knob's grip (nearest its axis, pads under its top) and the
        closing axis across the grip's narrow side, kept in the knob's frame."""
        s = self.scene
        rot = s.d.geom_xmat[lever].reshape(3, 3)
        half = s.m.geom_aabb[lever][3:]
        centre = s.d.geom_xpos[lever].copy()
        horizontal = [k for k in np.argsort(np.abs(rot[2]))[:2]]  # the box axes nearest the table plane
        narrow, long = sorted(horizontal, key=lambda k: half[k])
        along = _unit(np.array([rot[0, long], rot[1, long], 0.0]))
        across = _unit(np.array([rot[0, narrow], rot[1, narrow], 0.0]))
        offset = float(np.clip((art.anchor - centre) @ along, -0.6 * half[long], 0.6 * half[long]))
        top = centre[2] + _support(s, lever, UP)
        point = centre + along * offset
        point[2] = max(top - TWIST_DEPTH, centre[2])
        self.closing_local = s.d.xmat[art.body].reshape(3, 3).T @ across
        self.grip_width = 2 * _support(s, lever, across)
        return point

    def _twist_axis(self, art: Articulation) -> np.ndarray:
        """The wanted closing axis: the grasped one turned on towards the goal by at most TWIST_STEP."""
        s = self.scene
        current = s.d.xmat[art.body].reshape(3, 3) @ self.closing_local
        turn = float(np.clip(art.goal_qpos - art.qpos, -TWIST_STEP, TWIST_STEP)) * float(np.sign(art.axis[2]))
        c, si = np.cos(turn), np.sin(turn)
        return _unit(np.array([c * current[0] - si * current[1], si * current[0] + c * current[1], 0.0]))

    # --- phases ---

    def _start(self) -> None:
        s = self.scene
        art = self._art()
        lever = self._lever(art)
        centre = s.d.geom_xpos[lever].copy()
        if self.mode == "twist":
            centre = self._twist_grasp(art, lever)
        if self.mode == "push" and art.kind == "hinge":
            # The fingers' outer edge near the lever's tip: the most torque without reaching past it.
            rel = centre - art.anchor
            radial = rel - (rel @ art.axis) * art.axis
            dist = float(np.linalg.norm(radial))
            u = radial / max(dist, 1e-9)
            centre = centre + u * (_support(s, lever, u) - FINGER_ACROSS - PUSH_GAP / 2)
            # a door (knobs are twisted) swings its tip away from fingers held at the tip, and they
            # slip past its end
            centre = centre - u * DOOR_INSET
            self.push_radius = dist + _support(s, lever, u) - FINGER_ACROSS - PUSH_GAP / 2 - DOOR_INSET
        motion = self._motion(art, centre)
        motion[2] = 0.0
        self.motion0 = _unit(motion)
        self.lever_local = self._to_body(art, centre)
        self.height = centre[2] + FINGER_BELOW - TIP_OVER  # push: the grip site's height
        if self.mode == "push" and art.kind == "hinge":
            # a door is pushed by its upper edge: lower, the hand over the fingers meets its top
            top = float(s.corners(art.geoms).reshape(-1, 3)[:, 2].max())
            self.height = max(self.height, top + DOOR_HAND_GAP - HAND_ABOVE)
        self.behind = _support(s, lever, self.motion0) + FINGER_HALF + PUSH_GAP
        # A drawer is pushed shut with the fingers tilted into the cabinet, side by side across the push:
        # pointing down, the forearm over the hand meets the cabinet's top edge before the drawer is in.
        self.tilted = self.mode == "push" and art.kind == "slide"
        if self.tilted:
            self.approach = _unit(self.motion0 * np.sin(PUSH_TILT) + DOWN * np.cos(PUSH_TILT))
            face = self.motion0 * np.cos(PUSH_TILT) + UP * np.sin(PUSH_TILT)  # the closed fingers' front
            front = -self.motion0 * (_support(s, lever, self.motion0) + PUSH_GAP)  # before the handle
            self.tip_offset = front - face * FINGER_ACROSS - self.approach * FINGER_BELOW
        if self.mode == "pull":
            self.handle_width = 2 * _support(s, lever, UP)
        start = self._contact(art)
        if self.mode == "pull":
            start = start + self.motion0 * STANDOFF
        top = s.top_along(s.eef(), start, exclude=(), half_width=CORRIDOR)
        self.travel_z = max(top + CLEARANCE + FINGER_BELOW, start[2] + 0.05)
        if self.mode == "pull":
            self.travel_z = max(start[2], s.eef()[2])  # the hand turns at the handle's height
        self.q_mark, self.mark_count = art.qpos, 0
        self._enter("rise")

    def _retry(self) -> None:
        self.attempt += 1
        self._enter("release")

    def _stuck(self, art: Articulation) -> bool:
        self.mark_count += 1
        if abs(art.qpos - self.q_mark) > STUCK_MOVE[art.kind]:
            self.q_mark, self.mark_count = art.qpos, 0
        return self.mark_count > STUCK_STEPS

    def _reached(self, art: Articulation) -> bool:
        """The predicate holds and the joint is at (or past) the aimed value."""
        return self.scene.holds(self.goal) and self.sign * (art.goal_qpos - art.qpos) <= REACHED_TOL[art.kind]

    def _grasped_axis(self) -> np.ndarray:
        art = self._art()
        return _unit(self.scene.d.xmat[art.body].reshape(3, 3) @ self.closing_local)

    def _shape(self, width: float) -> float:
        """Gripper command that brings the open fingers to ``width`` (robosuite's PandaGripper integrates
        the command's sign into ``current_action``, -1 open to +1 closed)."""
        closure = float(np.atleast_1d(self.scene.gripper.current_action)[-1])
        error = (1.0 - 2.0 * width / MAX_OPENING) - closure
        return 1.0 if error > 0.13 else -1.0 if error < -0.13 else 0.0

    def plan(self) -> SkillCommand:
        """Advance the phases; return (grip-site target, approach axis, closing axis or None, gripper)."""
        eef = self.scene.eef()
        pull = self.mode == "pull"
        approach = -self.motion0 if pull else self.approach if self.tilted else DOWN
        closing = UP if pull else _unit(np.cross(UP, self.motion0)) if self.tilted else self.motion0
        # Pull: the fingers open only so far round the handle, the upper one clear of the part above.
        grip = self._shape(self.handle_width + PULL_OPENING_MARGIN) if pull else 1.0
        if self.mode == "twist":
            closing = self._twist_axis(self._art()) if self.phase == "move" else self._grasped_axis()
            grip = self._shape(self.grip_width + PULL_OPENING_MARGIN)
        return self._advance(10, (eef, approach, None, grip), eef, approach, closing, grip)

    # Each phase steps with the hand's position and the step's approach axis, closing axis and gripper
    # command (read once per control step, before any phase change).

    def _start_point(self) -> np.ndarray:
        """Where the hand comes down to: the contact point, or for a pull the standoff before it."""
        point = self._contact(self._art())
        return point + self.motion0 * STANDOFF if self.mode == "pull" else point

    def _rise(self, eef, approach, closing, grip) -> SkillCommand | None:
        if eef[2] >= self.travel_z - 0.02 or self.count > MAX_PHASE_STEPS:
            self._enter("over")
            return None
        return np.array([eef[0], eef[1], self.travel_z]), approach, closing, grip

    def _over(self, eef, approach, closing, grip) -> SkillCommand | None:
        s = self.scene
        start = self._start_point()
        aligned = float(s.eef_mat()[:, 2] @ approach) > np.cos(ALIGN_TOL)
        if self.mode == "twist":
            aligned = aligned and abs(yaw_error(s.closing_axis(), closing)) < ALIGN_TOL
        if (np.linalg.norm(eef[:2] - start[:2]) < POS_TOL * 1.5 and aligned) or self.count > MAX_PHASE_STEPS:
            self._enter("descend")
            return None
        return np.array([start[0], start[1], self.travel_z]), approach, closing, grip

    def _descend(self, eef, approach, closing, grip) -> SkillCommand | None:
        start = self._start_point()
        if np.linalg.norm(eef - start) < POS_TOL or self.count > MAX_PHASE_STEPS:
            self._enter({"pull": "approach", "twist": "close"}.get(self.mode, "move"))
            return None
        target = start.copy()
        if np.linalg.norm(eef[:2] - start[:2]) > DESCEND_XY_TOL:
            target[2] = max(eef[2], start[2])  # the arm drifts when it drops: wait over the point
        return target, approach, closing, grip

    def _approach(self, eef, approach, closing, grip) -> SkillCommand | None:
        """Pull only: in along the approach axis, fingers open."""
        point = self._contact(self._art())
        if np.linalg.norm(eef - point) < POS_TOL or self.count > MAX_PHASE_STEPS:
            self._enter("close")
            return None
        return point, approach, closing, grip

    def _close(self, eef, approach, closing, grip) -> SkillCommand | None:
        art = self._art()
        if self.count > CLOSE_STEPS:
            self.q_mark, self.mark_count = art.qpos, 0
            self._enter("move")
            return None
        return self._contact(art), approach, None if self.mode == "twist" else closing, 1.0

    def _move(self, eef, approach, closing, grip) -> SkillCommand | None:
        """Move the joint towards the goal: pull the handle, twist the knob, or push the lever."""
        art = self._art()
        point = self._contact(art)
        pull = self.mode == "pull"
        if self._reached(art):
            self._enter("release")
            self.done = True
            return None
        if self._stuck(art) or (pull and np.linalg.norm(eef - point) > 0.04):
            self._retry()
            return None
        if self.mode == "twist":
            return point, approach, self._twist_axis(art), 1.0
        lead = self._motion(art, self._to_world(art, self.lever_local))
        target = point + lead * (PULL_LEAD if pull else PUSH_LEAD)
        if art.kind == "hinge" and not self.tilted:  # a door: the fingers turn with its swing
            closing = _unit(lead * np.array([1.0, 1.0, 0.0]))
            # ...and the hand, pressed on its panel, leads itself along the swing at the push
            # point's radius (the panel's face lies ahead of the tip geom the point is set by)
            rel = eef - art.anchor
            rel = rel - (rel @ art.axis) * art.axis
            radius = float(np.linalg.norm(rel))
            target = eef + lead * DOOR_LEAD + rel / max(radius, 1e-9) * (self.push_radius - radius)
            target[2] = self.height
        return target, approach, closing, 1.0

    def _release(self, eef, approach, closing, grip) -> SkillCommand | None:
        if self.count > OPEN_STEPS or self.mode not in ("pull", "twist"):
            self._enter("back")
            return None
        return eef, approach, None, -1.0

    def _back(self, eef, approach, closing, grip) -> SkillCommand | None:
        """A fixed retreat from where the fingers let go."""
        if self.count == 1:
            pull, twist = self.mode == "pull", self.mode == "twist"
            back = (self.motion0 if pull else np.zeros(3) if twist else -self.motion0) * RETREAT
            self.back_to = eef + back + (0 if pull else UP * (RETREAT if twist else 0.03))
        if self.count > 20:
            if self.done:
                return self.back_to + UP * RETREAT, approach, None, -1.0
            self._start()
            return None
        return self.back_to, approach, None, -1.0

    PHASES = {
        "rise": _rise,
        "over": _over,
        "descend": _descend,
        "approach": _approach,
        "close": _close,
        "move": _move,
        "release": _release,
        "back": _back,
    }

    @property
    def finished(self) -> bool:
        """Done and backed away (at the retreat point, or after 20 steps): the expert may take the next
        subgoal."""
        if not (self.done and self.phase == "back"):
            return False
        there = self.count > 3 and np.linalg.norm(self.scene.eef() - self.back_to) < BACK_TOL
        return there or self.count > 20
