"""A scripted LIBERO expert on privileged simulator state, and the demo source built on it.

The expert solves pick-and-place goals read from the task's parsed bddl problem: an ``In`` (an object
into a region: LIBERO-Object's ``(In obj basket_1_contain_region)``) or an ``On`` (onto an object:
LIBERO-Spatial's ``(On bowl plate)``; or onto a region: a stove's cook plate, a spot on the table), or a
conjunction of them (LIBERO-10's "put both ... in the basket"), which it works through in order, each
time on the first predicate that does not hold. Goals with a drawer, a door or a knob (``Open``,
``Close``, ``Turnon``) raise a one-line error. It sees what the simulator knows: body poses, contact
pairs, and every object's collision geoms (MuJoCo's ``geom_aabb`` boxes), from which it derives object
extents, grasps and safe heights. Per attempt it runs

    rise -> over -> descend -> close -> lift -> carry -> lower -> open -> retreat

with proportional OSC_POSE delta actions (a full +1 asks for 5 cm, of which the arm covers about
1.2 cm in one 20 Hz step, so the commanded offset is a multiple of the remaining error). An empty or
slipping grasp opens, rises and retries with the next grasp candidate; a failed placement picks again.

Grasps:

- top grasps for boxes, cans and bottles: the fingers close across the narrower horizontal side of the
  object's box, the pads a few centimetres below its top (or just above the ground for flat ones);
- rim grasps for bowls: one finger inside, one outside the rim, closing radially; of 16 sides around the
  bowl the one whose finger and hand volumes hit the fewest obstacle geoms wins (drawer walls, a stove,
  a neighbouring bowl), with a slight preference for the side facing the robot.

Travel heights clear every geom under the corridor of the coming move (the open fingers on the way to
a grasp, the held object's underside on the way to the goal).

With ``noise > 0`` the executed actions are perturbed and the grasp point and heights jittered per
attempt (diverse demos with recoveries), while :attr:`LiberoExpert.label` keeps the clean action for the
same state, the label a dataset records.

:class:`LiberoDemoSource` is the fast demo path of ``capfloor demos libero_object|libero_spatial``: the
expert runs in a cameras-off env from a fresh bddl placement, the sim state before every action is kept,
and only a successful episode is replayed state by state in a camera env at the requested resolution.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from capfloor.errors import CapfloorError
from capfloor.tasksets.base import ACTION, OBS_STATE

__all__ = ["LiberoExpert", "LiberoDemoSource", "Recording", "SUPPORTED_GOALS"]

SUPPORTED_GOALS = ("in", "on")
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
MAX_OPENING = 0.08  # both fingers open (0.04 each, panda_gripper.xml)
# Rim grasps descend with the fingers part open, so the outer one fits between a bowl and a drawer wall.
RIM_OPENING = 0.05
# Fingers closer than this hold nothing (a bowl's rim wall alone leaves about 4-8 mm between them).
CLOSED_OPENING = 0.002
# Grip-site geometry of the Panda hand (panda_gripper.xml): the pads span +-8 mm around the grip
# site's height, the fingertips reach FINGER_BELOW under it, and the hand starts HAND_ABOVE over it.
FINGER_BELOW = 0.015
HAND_ABOVE = 0.04
GRASP_DEPTH = 0.03  # top grasps: pad centre this far under the object's top
MIN_PAD_HEIGHT = 0.017  # ...but the pads no lower than this over the object's underside
RIM_DEPTH = 0.026  # rim grasps: pad centre under the rim
# A bowl held by its rim swings if jerked: lift and carry it at this fraction of full speed.
RIM_SPEED = 0.8
RIM_WALL = 0.006  # the rim's half thickness
CLEARANCE = 0.035  # vertical margin over obstacles when travelling
CORRIDOR = 0.06  # half width of the swept corridor
RELEASE_GAP = 0.012  # held object's underside over the goal surface when released
TRAVEL_CAP = 0.35  # travel at most this far above the starting grip height
N_RIM_SIDES = 16
DESCEND_SPEED = 0.7
DESCEND_XY_TOL = 0.006
NOISE_SCALE = {"descend": 0.3, "close": 0.3, "lower": 0.5, "open": 0.3}
SKIP_ENTITIES = ("main_table", "floor", "countertop", "coffee_table")
_CORNERS = np.array(list(itertools.product((-1.0, 1.0), repeat=3)))  # (8, 3)


@dataclass
class _Grasp:
    """A grasp in the object's body frame (so it follows the object if it is nudged)."""

    point: np.ndarray  # (3,) grip-site position
    axis: np.ndarray  # (3,) finger closing direction
    kind: str  # "top" or "rim"
    width: float = MAX_OPENING  # finger opening to descend with
    cost: float = 0.0  # obstacle points the open gripper would hit there (less a preference term)


@dataclass
class _Goal:
    relation: str  # "in" (a site region) or "on" (an object)
    obj: str
    target: str


class _Scene:
    """Privileged reads of one LIBERO problem (the robosuite env inside ``ControlEnv``)."""

    def __init__(self, problem):
        self.problem = problem
        sim = problem.sim
        self.sim = sim
        self.m = sim.model._model
        self.d = sim.data._data
        robot = problem.robots[0]
        self.gripper = robot.gripper
        self.grip_site = sim.model.site_name2id(robot.gripper.important_sites["grip_site"])
        pads = robot.gripper.important_geoms
        self.pads = [sim.model.geom_name2id(pads[k][0]) for k in ("left_fingerpad", "right_fingerpad")]
        self.fingers = [{sim.model.geom_name2id(g) for g in pads[k]} for k in ("left_finger", "right_finger")]
        self.finger_qpos = [sim.model.get_joint_qpos_addr(j) for j in robot.gripper.joints]
        m = self.m
        collide = (m.geom_contype > 0) | (m.geom_conaffinity > 0)
        root_of_geom = m.body_rootid[m.geom_bodyid]
        self.bodies: dict[str, int] = {}
        self.geoms: dict[str, np.ndarray] = {}
        for name, obj in {**problem.objects_dict, **problem.fixtures_dict}.items():
            if name in SKIP_ENTITIES:
                continue
            body = sim.model.body_name2id(obj.root_body)
            geoms = np.flatnonzero(collide & (root_of_geom == body))
            if len(geoms):
                self.bodies[name] = body
                self.geoms[name] = geoms

    # --- robot ---

    def eef(self) -> np.ndarray:
        return self.d.site_xpos[self.grip_site].copy()

    def eef_mat(self) -> np.ndarray:
        return self.d.site_xmat[self.grip_site].reshape(3, 3).copy()

    def closing_axis(self) -> np.ndarray:
        """Unit vector from one finger pad to the other (the direction the fingers close along)."""
        v = self.d.geom_xpos[self.pads[0]] - self.d.geom_xpos[self.pads[1]]
        return v / max(np.linalg.norm(v), 1e-9)

    def opening(self) -> float:
        q = self.d.qpos[self.finger_qpos]
        return float(q[0] - q[1])

    # --- objects ---

    def pos(self, name: str) -> np.ndarray:
        return self.d.xpos[self.bodies[name]].copy()

    def mat(self, name: str) -> np.ndarray:
        return self.d.xmat[self.bodies[name]].reshape(3, 3).copy()

    def corners(self, geoms: np.ndarray) -> np.ndarray:
        """``(G, 8, 3)`` world corners of the geoms' bounding boxes."""
        aabb = self.m.geom_aabb[geoms]  # (G, 6): centre and half size in the geom frame
        local = aabb[:, None, :3] + _CORNERS[None] * aabb[:, None, 3:]  # (G, 8, 3)
        rot = self.d.geom_xmat[geoms].reshape(-1, 3, 3)
        return np.einsum("gij,gkj->gki", rot, local) + self.d.geom_xpos[geoms][:, None]

    def box(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """World axis-aligned bounds ``(lo, hi)`` of an object's collision geoms."""
        c = self.corners(self.geoms[name]).reshape(-1, 3)
        return c.min(axis=0), c.max(axis=0)

    def obstacle_geoms(self, exclude: tuple[str, ...]) -> np.ndarray:
        kept = [g for name, g in self.geoms.items() if name not in exclude]
        return np.concatenate(kept) if kept else np.zeros(0, dtype=int)

    def points_in_geoms(self, points: np.ndarray, geoms: np.ndarray, margin: float = 0.004) -> np.ndarray:
        """``(P,)`` whether each world point lies in any of the geoms' (oriented) boxes."""
        if len(geoms) == 0:
            return np.zeros(len(points), dtype=bool)
        aabb = self.m.geom_aabb[geoms]
        rot = self.d.geom_xmat[geoms].reshape(-1, 3, 3)
        rel = points[None] - self.d.geom_xpos[geoms][:, None]  # (G, P, 3)
        local = np.einsum("gji,gpj->gpi", rot, rel) - aabb[:, None, :3]
        inside = np.all(np.abs(local) <= aabb[:, None, 3:] + margin, axis=-1)  # (G, P)
        return inside.any(axis=0)

    def top_along(
        self, start: np.ndarray, end: np.ndarray, exclude: tuple[str, ...], half_width: float
    ) -> float:
        """Highest obstacle top whose bounds come within ``half_width`` of the xy segment start-end."""
        geoms = self.obstacle_geoms(exclude)
        if len(geoms) == 0:
            return -np.inf
        c = self.corners(geoms)
        lo, hi = c.min(axis=1), c.max(axis=1)  # (G, 3)
        n = max(2, int(np.linalg.norm(end[:2] - start[:2]) / 0.01) + 1)
        path = np.linspace(start[:2], end[:2], n)  # (n, 2)
        gap = np.maximum(lo[None, :, :2] - path[:, None], 0) + np.maximum(path[:, None] - hi[None, :, :2], 0)
        near = (np.linalg.norm(gap, axis=-1) <= half_width).any(axis=0)  # (G,)
        return float(hi[near, 2].max()) if near.any() else -np.inf

    def touching(self, name: str) -> tuple[bool, bool]:
        """Whether each finger (pad or finger body) touches the object's geoms."""
        n = self.d.ncon
        if n == 0:
            return False, False
        pairs = np.asarray(self.d.contact.geom)[:n]  # (n, 2) geom ids
        obj = set(self.geoms[name].tolist())
        others = {int(b) if int(a) in obj else int(a) for a, b in pairs if int(a) in obj or int(b) in obj}
        return bool(others & self.fingers[0]), bool(others & self.fingers[1])

    def site_region(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """``(lo, hi)`` of a containment site as LIBERO's ``SiteObject.in_box`` tests it."""
        site = self.sim.model.site_name2id(name)
        centre = self.d.site_xpos[site].copy()
        half = np.abs(
            self.d.site_xmat[site].reshape(3, 3) @ np.asarray(self.problem.object_sites_dict[name].size)
        )
        lo, hi = centre - half, centre + half
        lo[2] -= 0.01
        return lo, hi

    # --- the task ---

    def goals(self) -> list[_Goal]:
        """The bddl goal's predicates, in order; every one must be an ``In`` or an ``On``."""
        states = self.problem.parsed_problem["goal_state"]
        unsupported = [st for st in states if len(st) != 3 or st[0].lower() not in SUPPORTED_GOALS]
        if not states or unsupported:
            raise CapfloorError(
                f"the LIBERO expert solves goals made of (In obj region) and (On obj other) predicates, "
                f"not {unsupported or states} (record demos for this task another way)"
            )
        goals = []
        for relation, obj, target in states:
            if obj not in self.geoms:
                raise CapfloorError(f"goal object {obj!r} has no collision geoms in the scene")
            goals.append(_Goal(relation.lower(), obj, target))
        return goals

    def holds(self, goal: _Goal) -> bool:
        """Whether LIBERO's own check of this one predicate passes now."""
        return bool(self.problem._eval_predicate([goal.relation, goal.obj, goal.target]))

    def goal_point(self, goal: _Goal) -> tuple[np.ndarray, float]:
        """Where the held object's body centre goes (xy) and the height its underside is released at."""
        if goal.relation == "in" or goal.target in self.problem.object_sites_dict:
            # a region (a basket's inside, a stove's cook plate, a spot on the table)
            lo, hi = self.site_region(goal.target)
            return (lo + hi) / 2, lo[2] + 0.01 + RELEASE_GAP
        if goal.target not in self.geoms:
            raise CapfloorError(f"goal target {goal.target!r} has no collision geoms in the scene")
        _, hi = self.box(goal.target)
        return self.pos(goal.target), hi[2] + RELEASE_GAP

    def grasps(self, name: str, prefer_from: np.ndarray) -> list[_Grasp]:
        """Ranked grasps of object ``name`` in its body frame; ``prefer_from`` is where the hand is."""
        corners = self.corners(self.geoms[name]).reshape(-1, 3)
        pos, rot = self.pos(name), self.mat(name)
        lo, hi = corners.min(axis=0), corners.max(axis=0)
        up = int(np.argmax(np.abs(rot[2])))
        horizontal = []
        for k in range(3):
            if k != up:
                a = rot[:, k].copy()
                a[2] = 0.0
                horizontal.append(a / max(np.linalg.norm(a), 1e-9))
        proj = [corners @ a for a in horizontal]
        extent = [float(p.max() - p.min()) for p in proj]
        centre_xy = sum(((p.max() + p.min()) / 2) * a for p, a in zip(proj, horizontal, strict=True))[:2]
        toward_hand = prefer_from[:2] - centre_xy
        toward_hand /= max(np.linalg.norm(toward_hand), 1e-9)

        def to_body(point: np.ndarray, axis: np.ndarray, kind: str, width: float = MAX_OPENING) -> _Grasp:
            return _Grasp(point=rot.T @ (point - pos), axis=rot.T @ axis, kind=kind, width=width)

        category = getattr(self.problem.objects_dict.get(name), "category_name", name)
        if "bowl" in category:
            radius = float(np.mean(extent)) / 2
            z = max(hi[2] - RIM_DEPTH, lo[2] + MIN_PAD_HEIGHT)
            obstacles = self.obstacle_geoms(exclude=(name,))
            scored = []
            for k in range(N_RIM_SIDES):
                theta = 2 * np.pi * k / N_RIM_SIDES
                u = np.array([np.cos(theta), np.sin(theta), 0.0])
                point = np.array([*(centre_xy + (radius - RIM_WALL) * u[:2]), z])
                hits = int(self.points_in_geoms(_gripper_points(point, u, RIM_OPENING), obstacles).sum())
                scored.append(
                    (hits - 0.5 * float(u[:2] @ toward_hand), to_body(point, u, "rim", RIM_OPENING))
                )
            scored.sort(key=lambda item: item[0])
            for cost, g in scored:
                g.cost = cost
            return [g for _, g in scored]
        z = max(hi[2] - GRASP_DEPTH, lo[2] + MIN_PAD_HEIGHT)
        point = np.array([*centre_xy, min(z, hi[2] - 0.005)])
        order = np.argsort(extent)
        obstacles = self.obstacle_geoms(exclude=(name,))
        options = []
        for rank, k in enumerate(order):
            if rank > 0 and extent[k] > MAX_OPENING - 0.01:
                continue
            hits = int(
                self.points_in_geoms(_gripper_points(point, horizontal[k], MAX_OPENING), obstacles).sum()
            )
            options.append((hits + rank, to_body(point, horizontal[k], "top")))
        options.sort(key=lambda item: item[0])
        return [g for _, g in options]


def _gripper_points(point: np.ndarray, axis: np.ndarray, width: float) -> np.ndarray:
    """Sample points of the open fingers and the hand for a grip-site ``point`` closing along ``axis``,
    and of the column they descend through."""
    u = axis / max(np.linalg.norm(axis), 1e-9)
    t = np.array([-u[1], u[0], 0.0])
    z = np.array([0.0, 0.0, 1.0])
    pts = []
    finger_heights = (-FINGER_BELOW, 0.0, 0.02, 0.04, 0.08, 0.12)
    for side in (-1.0, 1.0):  # the two open fingers
        for du, dt, dz in itertools.product(
            (width / 2, width / 2 + 0.01), (-0.01, 0.0, 0.01), finger_heights
        ):
            pts.append(point + side * du * u + dt * t + dz * z)
    hand_heights = (HAND_ABOVE, HAND_ABOVE + 0.02, 0.08, 0.12, 0.16)
    for du, dt, dz in itertools.product(np.linspace(-0.1, 0.1, 9), (-0.03, 0.0, 0.03), hand_heights):
        pts.append(point + du * u + dt * t + dz * z)
    return np.array(pts)


def _problem(env):
    """The LIBERO problem of a :class:`capfloor.tasksets.libero.LiberoEnv` (or of a raw ``ControlEnv``)."""
    raw = env.raw_env if hasattr(env, "raw_env") else env
    return raw.env


def _yaw_error(current: np.ndarray, wanted: np.ndarray) -> float:
    """Signed rotation about z taking the closing axis ``current`` to ``wanted`` (either sign), in
    [-pi/2, pi/2): the fingers are symmetric."""
    angle = np.arctan2(
        current[0] * wanted[1] - current[1] * wanted[0], current[0] * wanted[0] + current[1] * wanted[1]
    )
    return float((angle + np.pi / 2) % np.pi - np.pi / 2)


def _clip_norm(v: np.ndarray, limit: float = 1.0) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v * (limit / n) if n > limit else v


class LiberoExpert:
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
        self.scene: _Scene | None = None
        self.phase = "rise"
        self.attempt = 0
        self.count = 0
        self.steps = 0
        self.history: list[str] = []

    def reset(self) -> None:
        """Read the new episode's scene and goal; start the first attempt."""
        self.scene = _Scene(_problem(self.env))
        self.goals = self.scene.goals()
        self.goal = self._next_goal() or self.goals[0]
        self.attempt = 0
        self.steps = 0
        self.history = []
        self._start_attempt()
        self.hold_axis = self._grasp_axis()

    def _next_goal(self) -> _Goal | None:
        """The first predicate of the goal that does not hold (None: all hold)."""
        return next((g for g in self.goals if not self.scene.holds(g)), None)

    # --- attempts ---

    def _start_attempt(self) -> None:
        s = self.scene
        candidates = s.grasps(self.goal.obj, prefer_from=s.eef())
        self.grasp = candidates[self.attempt % len(candidates)]
        self.jitter = np.zeros(3)
        self.travel_extra = 0.0
        if self.noise > 0:
            self.jitter = np.array([*self.rng.normal(0.0, 0.003, size=2), 0.0])
            self.travel_extra = float(self.rng.uniform(0.0, 0.03))
        eef = s.eef()
        grasp = self._grasp_point()
        top = s.top_along(eef, grasp, exclude=(), half_width=CORRIDOR)
        self.pick_z = min(
            max(top + FINGER_BELOW + CLEARANCE, grasp[2] + 0.06) + self.travel_extra, grasp[2] + TRAVEL_CAP
        )
        self.lost = 0
        self._enter("rise")

    def _fail(self) -> None:
        """Give up this attempt: open, back off upwards, then pick again with the next grasp."""
        self.attempt += 1
        self._enter("back_off")

    def _enter(self, phase: str) -> None:
        self.phase = phase
        self.count = 0
        self.history.append(phase)

    def _grasp_point(self) -> np.ndarray:
        s = self.scene
        return s.pos(self.goal.obj) + s.mat(self.goal.obj) @ self.grasp.point + self.jitter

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

    def _plan(self) -> tuple[np.ndarray, np.ndarray | None, float]:
        """Advance the phases; return the grip-site target, the wanted closing axis (None: keep) and the
        gripper command (-1 open, +1 close)."""
        s = self.scene
        eef = s.eef()
        for _ in range(12):  # phase changes within one step (bounded: each branch either returns or moves on)
            self.count += 1
            c = self.count
            if self.phase == "rise":
                if eef[2] >= self.pick_z - 0.02 or c > 40:
                    self._enter("over")
                    continue
                return np.array([eef[0], eef[1], self.pick_z]), self._grasp_axis(), self._shape()
            if self.phase == "over":
                grasp = self._grasp_point()
                yaw = abs(_yaw_error(s.closing_axis(), self._grasp_axis()))
                if (np.linalg.norm(eef[:2] - grasp[:2]) < 0.01 and yaw < YAW_TOL) or c > 80:
                    self._enter("descend")
                    continue
                return np.array([grasp[0], grasp[1], self.pick_z]), self._grasp_axis(), self._shape()
            if self.phase == "descend":
                grasp = self._grasp_point()
                if np.linalg.norm(eef[:2] - grasp[:2]) > 0.03:
                    self._enter("over")
                    continue
                over = np.linalg.norm(eef[:2] - grasp[:2]) <= DESCEND_XY_TOL
                if c == 1 or not over:
                    self.descend_from, self.descend_count = eef[2], 0  # window restarts while paused
                self.descend_count += 1
                stalled = False
                if self.descend_count > 5:  # blocked on the way down
                    stalled = self.descend_from - eef[2] < 0.002
                    self.descend_from, self.descend_count = eef[2], 0
                if stalled and eef[2] - grasp[2] > 0.015:
                    self._fail()
                    continue
                if np.linalg.norm(eef - grasp) < POS_TOL or stalled or c > 50:
                    self.close_at = eef.copy()
                    self._enter("close")
                    continue
                # The arm drifts sideways when it drops fast: pause the descent until it is back over
                # the grasp point (close to a rim or a drawer wall a centimetre matters).
                target = grasp.copy()
                if not over:
                    target[2] = max(eef[2], grasp[2])
                return target, self._grasp_axis(), self._shape()
            if self.phase == "close":
                if c > CLOSE_STEPS:
                    if not self._held():
                        self._fail()
                        continue
                    self.grasp_eef = eef.copy()
                    self.offset = s.pos(self.goal.obj) - eef  # held object's centre relative to the grip site
                    lo, _ = s.box(self.goal.obj)
                    self.below = eef[2] - lo[2]  # grip site over the held object's underside
                    self.obj_z0 = s.pos(self.goal.obj)[2]
                    self.lost = 0
                    dest, _ = s.goal_point(self.goal)
                    top = s.top_along(
                        s.pos(self.goal.obj), dest, exclude=(self.goal.obj,), half_width=CORRIDOR
                    )
                    carry = max(top + CLEARANCE + self.below, eef[2] + 0.08) + self.travel_extra
                    self.carry_z = min(carry, eef[2] + TRAVEL_CAP)
                    self._enter("lift")
                    continue
                return self.close_at, None, 1.0
            if self.phase == "lift":
                rose = eef[2] - self.grasp_eef[2]
                slipping = rose > 0.03 and (s.pos(self.goal.obj)[2] - self.obj_z0) < 0.5 * rose
                if slipping or self._lost():
                    self._fail()
                    continue
                if eef[2] >= self.carry_z - 0.015 or c > 60:
                    self._enter("carry")
                    continue
                return np.array([self.grasp_eef[0], self.grasp_eef[1], self.carry_z]), None, 1.0
            if self.phase in ("carry", "lower"):
                if self._lost():
                    self._fail()
                    continue
                dest, release = s.goal_point(self.goal)
                offset = s.pos(self.goal.obj) - eef
                target_xy = dest[:2] - offset[:2]
                if self.phase == "carry":
                    if np.linalg.norm(eef[:2] - target_xy) < 0.008 or c > 90:
                        self._enter("lower")
                        continue
                    return np.array([target_xy[0], target_xy[1], self.carry_z]), None, 1.0
                lo, _ = s.box(self.goal.obj)
                target = np.array([target_xy[0], target_xy[1], eef[2] + release - lo[2]])
                if c % 5 == 1:
                    stalled = c > 1 and self.lower_from - eef[2] < 0.002  # set down on something
                    self.lower_from = eef[2]
                else:
                    stalled = False
                if abs(lo[2] - release) < POS_TOL or stalled or c > 50:
                    self.release_eef = eef.copy()
                    self._enter("open")
                    continue
                return target, None, 1.0
            if self.phase == "open":
                if c > OPEN_STEPS:
                    self._enter("retreat")
                    continue
                return self.release_eef, None, -1.0
            if self.phase == "retreat":
                up = self.release_eef[2] + 0.08
                if (eef[2] >= up - 0.015 and c > SETTLE_STEPS) or c > 50:
                    # Still here: either this predicate holds and another does not (a two-object goal:
                    # go on to the first that does not), or it did not hold (the object bounced off):
                    # pick the same object up again.
                    following = self._next_goal() if s.holds(self.goal) else None
                    if following is not None:
                        self.goal, self.attempt = following, 0
                    else:
                        self.attempt += 1
                    self._start_attempt()
                    continue
                return np.array([self.release_eef[0], self.release_eef[1], up]), None, -1.0
            if self.phase == "back_off":
                if c > OPEN_STEPS + 12:
                    self._start_attempt()
                    continue
                target = eef.copy() if c <= OPEN_STEPS else np.array([eef[0], eef[1], eef[2] + 0.05])
                return target, None, -1.0
            raise AssertionError(f"unknown phase {self.phase}")
        return eef, None, -1.0

    def act(self, obs=None) -> np.ndarray:
        """The executed action ``(7,)`` in [-1, 1]; :attr:`label` holds its noise-free version."""
        if self.scene is None:
            raise RuntimeError("call reset() after the env's reset, before act()")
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
        # Keep the fingers pointing down (grip-site z to world -z) and turn them to the wanted axis.
        rot_err = np.cross(rot[:, 2], np.array([0.0, 0.0, -1.0]))
        if axis is None:
            axis = self.hold_axis
        self.hold_axis = axis
        rot_err[2] += _yaw_error(s.closing_axis(), axis)
        label[3:6] = _clip_norm(rot_err * KP_ROT / ROT_SCALE)
        label[6] = grip
        self.label = np.clip(label, -1.0, 1.0).astype(np.float32)
        action = label.copy()
        if self.noise > 0:
            # Less noise where the fingers work close to things (into a drawer, onto a rim).
            noise = self.noise * NOISE_SCALE.get(self.phase, 1.0)
            action[:3] += self.rng.normal(0.0, noise, size=3)
            action[5] += self.rng.normal(0.0, noise)
        return np.clip(action, -1.0, 1.0).astype(np.float32)


@dataclass
class Recording:
    """One expert episode of the cameras-off env: the sim state before each action and its label."""

    states: np.ndarray  # (T, S) flattened MuJoCo states
    actions: np.ndarray  # (T, 7) clean action labels
    observed: np.ndarray  # (T, 8) the cameras-off env's observation.state at each step
    fixture_poses: np.ndarray  # (F, 7) fixture placements of the episode (see LiberoEnv.fixture_poses)
    success: bool
    attempts: int


class LiberoDemoSource:
    """Demo episodes of one LIBERO task (``record_demos``'s per-task source).

    ``episode(i)`` rolls the expert out from demo init state ``i`` (a fresh bddl placement) with the
    cameras off, keeping the sim states; a successful episode is replayed in a camera env at
    ``resolution`` and returned as frames (observation + action label), a failed one as None.
    """

    def __init__(self, taskset, task, resolution: int, noise: float = 0.0, seed: int = 0):
        self.task = task
        self.physics = taskset.make_env(task, cameras=False)
        self.camera = taskset.make_env(task, resolution=resolution)
        self.expert = LiberoExpert(self.physics, noise=noise, seed=seed)

    def rollout(self, index: int, eval_init: bool = False) -> Recording:
        """The expert's episode from demo init state ``index`` (evaluation init state with ``eval_init``)."""
        env = self.physics
        obs = env.reset(index) if eval_init else env.reset_demo(index)
        self.expert.reset()
        states, actions, observed = [], [], []
        success = False
        for _ in range(self.task.max_steps):
            states.append(env.sim_state())
            observed.append(obs[OBS_STATE])
            executed = self.expert.act()
            actions.append(self.expert.label.copy())
            obs, success, done = env.step(executed)
            if done:
                break
        return Recording(
            states=np.asarray(states),
            actions=np.asarray(actions, dtype=np.float32),
            observed=np.asarray(observed, dtype=np.float32),
            fixture_poses=env.fixture_poses(),
            success=bool(success),
            attempts=self.expert.attempt + 1,
        )

    def render(self, recording: Recording) -> list[dict[str, np.ndarray]]:
        """The recording's frames (both views at the resolution, state, action label)."""
        return [
            {**self.camera.render_state(state, recording.fixture_poses), ACTION: action}
            for state, action in zip(recording.states, recording.actions, strict=True)
        ]

    def episode(self, index: int) -> list[dict[str, np.ndarray]] | None:
        recording = self.rollout(index)
        return self.render(recording) if recording.success else None

    def close(self) -> None:
        self.physics.close()
        self.camera.close()
