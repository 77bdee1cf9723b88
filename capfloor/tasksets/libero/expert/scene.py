"""Privileged reads of a LIBERO scene for the scripted expert: poses, contacts, geom boxes, grasps.

:class:`Scene` wraps the robosuite env inside a LIBERO ``ControlEnv``: the grip site and fingers, every
object's and fixture's collision geoms (MuJoCo's ``geom_aabb`` boxes, from which extents, grasps and
safe travel heights follow), the bddl goal's predicates (:class:`Goal`) and LIBERO's own check of each,
the containment sites of regions, and the articulated joints (drawers, doors, knobs) that the
``Open``/``Close``/``Turnon``/``Turnoff`` predicates read.

Grasps (:meth:`Scene.grasps`):

- top grasps for boxes, cans and bottles: the fingers close across the narrower horizontal side of the
  object's box, the pads a few centimetres below its top (or just above the ground for flat ones);
- rim grasps for bowls and mugs: one finger inside, one outside the rim, closing radially; of 16 sides
  around the bowl the one whose finger and hand volumes hit the fewest obstacle geoms wins (drawer walls,
  a stove, a neighbouring bowl, a mug's own handle), with a slight preference for the side facing the
  robot. A mug's rim is the circle fitted through its wall geoms (its box includes the handle).

Both kinds also count the obstacles that the arm's wrist link (the box of the first arm link over the
hand, 20 cm above the grip site when it points down) would rest on at the grasp: an opened drawer's wall
beside a bowl stops the arm there, the fingers 4 cm over the rim.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from capfloor.common.errors import CapfloorError
from capfloor.tasksets.libero.sim import mujoco_handles

__all__ = ["Goal", "Grasp", "Scene", "gripper_points", "problem_of", "yaw_error"]

MAX_OPENING = 0.08  # both fingers open (0.04 each, panda_gripper.xml)
# Rim grasps descend with the fingers part open, so the outer one fits between a bowl and a drawer wall.
RIM_OPENING = 0.05
# Grip-site geometry of the Panda hand (panda_gripper.xml): the pads span +-8 mm around the grip
# site's height, the fingertips reach FINGER_BELOW under it, and the hand starts HAND_ABOVE over it.
FINGER_BELOW = 0.015
HAND_ABOVE = 0.04
# A finger's thickness behind its pad (mj_ray on the Panda's finger mesh): 1.6 cm at the tip, 2.0 cm up
# to 2 cm over the grip site, 2.4 cm above that (its back lands on a drawer's wall beside a bowl).
FINGER_THICK_TO = (0.0, 0.02)
FINGER_THICK = (0.016, 0.02, 0.024)
GRASP_DEPTH = 0.03  # top grasps: pad centre this far under the object's top
MIN_PAD_HEIGHT = 0.017  # ...but the pads no lower than this over the object's underside
RIM_DEPTH = 0.026  # rim grasps: pad centre under the rim
RIM_WALL = 0.006  # the rim's half thickness
RELEASE_GAP = 0.012  # held object's underside over the goal surface when released
N_RIM_SIDES = 16
RING_BAND = 0.03  # a cup's wall geoms: those whose tops lie this close under its highest
RING_TOL = 0.01  # ...and this close to the circle fitted through them
SLIDE_OVER = 0.003  # slide-in rim grasps: fingertips this far over the rim while sliding in
SLIDE_ENTRIES = (0.04, 0.06, 0.08)  # ...coming down this far out of the grasp point
SLIDE_PATH = (0.0, 0.35, 0.7)  # the slide checked at these fractions of the way out to the entry
PAD_HALF = 0.012  # half the finger pads' width: an off-centre top grasp keeps them this far on the object
OFF_CENTRE_COST = 1.5  # an off-centre top grasp ranks after the other axis' centred one
# How far past the predicate's threshold an articulated goal aims (metres for a slide, rad for a hinge).
ARTICULATION_REACH = {"slide": 0.03, "hinge": 0.3}
SKIP_ENTITIES = ("main_table", "floor", "countertop", "coffee_table")
_CORNERS = np.array(list(itertools.product((-1.0, 1.0), repeat=3)))  # (8, 3)


@dataclass
class Grasp:
    """A grasp in the object's body frame (so it follows the object if it is nudged)."""

    point: np.ndarray  # (3,) grip-site position
    axis: np.ndarray  # (3,) finger closing direction
    kind: str  # "top" or "rim"
    width: float = MAX_OPENING  # finger opening to descend with
    cost: float = 0.0  # obstacle points the open gripper would hit there (less a preference term)
    # Under an overhang (an open drawer over part of a bowl): the hand comes down at ``entry`` (body
    # frame, outward of the rim) to the grip site height ``entry[2]``, slides in over the rim, then
    # descends. None: straight down.
    entry: np.ndarray | None = None


@dataclass
class Goal:
    """One predicate of a bddl goal: ``(relation obj target)``, or ``(relation obj)`` for a unary one."""

    relation: str  # "in" (a site region), "on" (an object or region), "open", "close", "turnon", "turnoff"
    obj: str  # the object moved, or the articulated region/fixture (a drawer region, a microwave, a stove)
    target: str | None = None

    def predicate(self) -> list[str]:
        return [self.relation, self.obj] + ([self.target] if self.target is not None else [])


@dataclass
class Articulation:
    """The joint an ``Open``/``Close``/``Turnon``/``Turnoff`` predicate reads, in world coordinates now.

    ``goal_qpos`` is where the predicate holds with a margin, from the LIBERO object's own
    ``object_properties["articulation"]`` ranges (the ones its ``is_open``/``turn_on`` test), inside the
    joint's range.
    """

    joint: int  # MuJoCo joint id
    body: int  # the body the joint moves
    kind: str  # "slide" or "hinge"
    axis: np.ndarray  # (3,) world joint axis
    anchor: np.ndarray  # (3,) world point on the axis
    qpos: float
    goal_qpos: float
    geoms: np.ndarray  # collision geoms of the moving body

    @property
    def sign(self) -> float:
        """+1 when the predicate needs the joint value to grow, -1 when it must shrink."""
        return 1.0 if self.goal_qpos > self.qpos else -1.0


class Scene:
    """Privileged reads of one LIBERO problem (the robosuite env inside ``ControlEnv``)."""

    def __init__(self, problem):
        self.problem = problem
        sim = problem.sim
        self.sim = sim
        self.m, self.d = mujoco_handles(sim)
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
        self.base = self.d.xpos[sim.model.body_name2id(robot.robot_model.root_body)].copy()
        self._wrist = self._wrist_box(collide)

    # --- robot ---

    def eef(self) -> np.ndarray:
        return self.d.site_xpos[self.grip_site].copy()

    def eef_mat(self) -> np.ndarray:
        return self.d.site_xmat[self.grip_site].reshape(3, 3).copy()

    def closing_axis(self) -> np.ndarray:
        """Unit vector from one finger pad to the other (the direction the fingers close along)."""
        v = self.d.geom_xpos[self.pads[0]] - self.d.geom_xpos[self.pads[1]]
        return v / max(np.linalg.norm(v), 1e-9)

    def _wrist_box(self, collide: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """The arm's first link with collision geoms above the gripper (the Panda's link 6: 20 cm over the
        grip site, reaching 12 cm back towards the base) as oriented boxes, one per geom: ``(centres
        relative to the grip site (K, 3), axes (K, 3, 3) as columns, half sizes (K, 3), the grip site's
        azimuth from the robot's base)``, read now (at a reset the hand points down)."""
        m = self.m
        body, geoms = int(m.site_bodyid[self.grip_site]), np.zeros(0, dtype=int)
        while body > 0 and len(geoms) == 0:  # up the chain from the hand, past the gripper's own bodies
            if not m.body(body).name.startswith(self.gripper.naming_prefix):
                geoms = np.flatnonzero(collide & (m.geom_bodyid == body))
            body = int(m.body_parentid[body])
        rot = self.d.geom_xmat[geoms].reshape(-1, 3, 3).copy()
        centres = self.d.geom_xpos[geoms] + np.einsum("kij,kj->ki", rot, m.geom_aabb[geoms, :3])
        eef = self.eef()
        return centres - eef, rot, m.geom_aabb[geoms, 3:].copy(), self._azimuth(eef)

    def _azimuth(self, point: np.ndarray) -> float:
        return float(np.arctan2(point[1] - self.base[1], point[0] - self.base[0]))

    def wrist_hits(self, grip: np.ndarray, obstacles: np.ndarray, margin: float = 0.004) -> int:
        """How many obstacle geoms' boxes the wrist's boxes overlap, the hand pointing down with its grip
        site at ``grip``: the reset pose's wrist turned about the vertical by the change of azimuth from
        the base (the arm's first joint swings it). Boxes, not sample points: a drawer's 6 mm wall
        passes between points spread over a 20 cm link."""
        rel, axes, half, azimuth = self._wrist
        if len(obstacles) == 0:
            return 0
        turn = self._azimuth(grip) - azimuth
        c, s = np.cos(turn), np.sin(turn)
        spin = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        hit = np.zeros(len(obstacles), dtype=bool)
        for k in range(len(half)):  # columns: the wrist box's axes
            hit |= self.box_overlaps(grip + spin @ rel[k], spin @ axes[k], half[k], obstacles, margin)
        return int(hit.sum())

    def box_overlaps(
        self, centre: np.ndarray, axes: np.ndarray, half: np.ndarray, geoms: np.ndarray, margin: float = 0.0
    ) -> np.ndarray:
        """``(G,)`` whether an oriented box (``centre``, ``axes`` as columns, ``half`` sizes) comes within
        ``margin`` of each geom's oriented bounding box (separating axis test over the 3 + 3 face
        normals and their 9 cross products; world boxes of a turned cabinet's walls overlap whatever
        stands inside it)."""
        if len(geoms) == 0:
            return np.zeros(0, dtype=bool)
        aabb = self.m.geom_aabb[geoms]
        b_axes = self.d.geom_xmat[geoms].reshape(-1, 3, 3)  # (G, 3, 3), columns: each box's axes
        b_centre = self.d.geom_xpos[geoms] + np.einsum("gij,gj->gi", b_axes, aabb[:, :3])
        b_half = aabb[:, 3:] + margin
        a_rows, b_rows = axes.T, np.swapaxes(b_axes, 1, 2)  # axes as rows: (3, 3), (G, 3, 3)
        cross = np.cross(a_rows[None, :, None, :], b_rows[:, None, :, :]).reshape(-1, 9, 3)
        tests = np.concatenate([np.broadcast_to(a_rows, b_rows.shape), b_rows, cross], axis=1)  # (G, 15, 3)
        r_a = np.abs(tests @ axes) @ half  # (G, 15)
        r_b = np.einsum("glk,gk->gl", np.abs(tests @ b_axes), b_half)
        gap = np.abs(np.einsum("gli,gi->gl", tests, b_centre - centre)) - r_a - r_b
        real = np.linalg.norm(tests, axis=-1) > 1e-9  # parallel axes have no cross product
        return ~((gap > 0) & real).any(axis=1)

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

    def goals(self) -> list[Goal]:
        """The bddl goal's predicates, in order (unchecked: :mod:`libero_planner` decides what it can do)."""
        states = self.problem.parsed_problem["goal_state"]
        return [Goal(st[0].lower(), *st[1:]) for st in states if 2 <= len(st) <= 3]

    def holds(self, goal: Goal) -> bool:
        """Whether LIBERO's own check of this one predicate passes now."""
        # _eval_predicate is the env's only per-predicate check (its public _check_success needs all)
        return bool(self.problem._eval_predicate(goal.predicate()))

    def entity_of(self, name: str) -> str:
        """The object or fixture a site (a drawer's region) belongs to; an entity is its own."""
        site = self.problem.object_sites_dict.get(name)
        return getattr(site, "parent_name", None) or name if site is not None else name

    def joint_names(self, name: str) -> list[str]:
        """The joints LIBERO's ``Open``/``Close``/``Turnon`` check of ``name`` reads (a site's own, or
        the object's)."""
        site = self.problem.object_sites_dict.get(name)
        if site is not None and site.joints:
            return list(site.joints)
        obj = {**self.problem.objects_dict, **self.problem.fixtures_dict}.get(name)
        return list(getattr(obj, "joints", None) or []) if obj is not None else []

    def articulation(self, goal: Goal) -> Articulation | None:
        """The joint of an articulated goal and the value that satisfies it (None: nothing to move)."""
        import mujoco

        entity = {**self.problem.objects_dict, **self.problem.fixtures_dict}.get(self.entity_of(goal.obj))
        props = getattr(entity, "object_properties", {}).get("articulation", {})
        wanted = props.get(f"default_{goal.relation}_ranges")
        names = [
            n
            for n in self.joint_names(goal.obj)
            if self.m.jnt_type[self.sim.model.joint_name2id(n)]
            in (int(mujoco.mjtJoint.mjJNT_SLIDE), int(mujoco.mjtJoint.mjJNT_HINGE))
        ]
        if not wanted or not names:
            return None
        j = self.sim.model.joint_name2id(names[0])
        lo, hi = (float(v) for v in self.m.jnt_range[j])
        w_lo, w_hi = float(min(wanted)), float(max(wanted))
        other = {"open": "close", "close": "open", "turnon": "turnoff", "turnoff": "turnon"}[goal.relation]
        away = props.get(f"default_{other}_ranges")
        if not away:
            return None
        q = float(self.d.qpos[self.m.jnt_qposadr[j]])
        # The predicate tests the wanted range's edge that faces the other state's range: aim past it,
        # most of the way into the range but no further than ARTICULATION_REACH (a 2 rad stove range
        # needs only a quarter turn).
        near, far = (w_hi, w_lo) if float(np.mean(away)) > (w_lo + w_hi) / 2 else (w_lo, w_hi)
        kind = "slide" if self.m.jnt_type[j] == int(mujoco.mjtJoint.mjJNT_SLIDE) else "hinge"
        step = float(np.clip(0.6 * (far - near), -ARTICULATION_REACH[kind], ARTICULATION_REACH[kind]))
        goal_qpos = float(np.clip(near + step, lo, hi))
        body = int(self.m.jnt_bodyid[j])
        xmat = self.d.xmat[body].reshape(3, 3)
        collide = (self.m.geom_contype > 0) | (self.m.geom_conaffinity > 0)
        return Articulation(
            joint=j,
            body=body,
            kind=kind,
            axis=xmat @ self.m.jnt_axis[j],
            anchor=self.d.xanchor[j].copy(),
            qpos=q,
            goal_qpos=goal_qpos,
            geoms=np.flatnonzero(collide & (self.m.geom_bodyid == body)),
        )

    def goal_point(self, goal: Goal) -> tuple[np.ndarray, float]:
        """Where the held object's body centre goes (xy) and the height its underside is released at."""
        if goal.relation == "in" or goal.target in self.problem.object_sites_dict:
            # a region (a basket's inside, a stove's cook plate, a spot on the table)
            lo, hi = self.site_region(goal.target)
            return (lo + hi) / 2, lo[2] + 0.01 + RELEASE_GAP
        if goal.target not in self.geoms:
            raise CapfloorError(f"goal target {goal.target!r} has no collision geoms in the scene")
        _, hi = self.box(goal.target)
        return self.pos(goal.target), hi[2] + RELEASE_GAP

    def ring(self, name: str) -> tuple[np.ndarray, float, np.ndarray]:
        """A cup's rim from its collision geoms: the circle through the centres of the geoms reaching
        near its top (a least-squares fit, refitted without the ones off it), as ``(centre_xy, radius,
        geoms outside it)``, the last being a handle."""
        geoms = self.geoms[name]
        corners = self.corners(geoms)  # (G, 8, 3)
        centres, tops = corners.mean(axis=1)[:, :2], corners[:, :, 2].max(axis=1)
        band = tops >= tops.max() - RING_BAND
        for _ in range(2):
            x, y = centres[band, 0], centres[band, 1]
            a = np.stack([x, y, np.ones_like(x)], axis=1)
            (p, q, r), *_ = np.linalg.lstsq(a, -(x * x + y * y), rcond=None)
            centre = np.array([-p / 2, -q / 2])
            radius = float(np.sqrt(max(centre @ centre - r, 0.0)))
            dist = np.linalg.norm(centres - centre, axis=1)
            kept = band & (np.abs(dist - radius) < RING_TOL)
            if kept.sum() < 4:
                break
            band = kept
        return centre, radius, geoms[dist > radius + RING_TOL]

    def footprint(self, name: str) -> tuple[list[np.ndarray], list[float], np.ndarray]:
        """An object's two horizontal body axes (world, unit), its extent along each, and the xy centre
        of its geoms' box in that frame."""
        corners = self.corners(self.geoms[name]).reshape(-1, 3)
        rot = self.mat(name)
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
        return horizontal, extent, centre_xy

    def category(self, name: str) -> str:
        return getattr(self.problem.objects_dict.get(name), "category_name", name)

    def _slide_in(
        self, name: str, point: np.ndarray, u: np.ndarray, top: float, obstacles: np.ndarray
    ) -> Grasp | None:
        """A rim grasp reached from the side: the column over ``entry`` (this far out along ``u``) and
        the slide from it, fingertips just over the rim, hit nothing (None: no such entry)."""
        height = top + FINGER_BELOW + SLIDE_OVER - point[2]
        for out in SLIDE_ENTRIES:
            entry = point + u * out
            entry[2] += height
            pose, sweep = gripper_points(entry, u, RIM_OPENING, split=True)
            over = point + np.array([0.0, 0.0, height])
            path = [
                gripper_points(over + (entry - over) * f, u, RIM_OPENING, split=True)[0] for f in SLIDE_PATH
            ]
            if not any(self.points_in_geoms(p, obstacles).any() for p in (pose, sweep, *path)):
                rot, pos = self.mat(name), self.pos(name)
                return Grasp(
                    point=rot.T @ (point - pos),
                    axis=rot.T @ u,
                    kind="rim",
                    width=RIM_OPENING,
                    entry=rot.T @ (entry - pos),
                )
        return None

    def width_at(self, name: str, point: np.ndarray, axis: np.ndarray) -> float:
        """The object's width along ``axis`` (horizontal, unit) where the finger pads of a grip site at
        ``point`` would close on it: its collision boxes sampled every millimetre along the axis,
        across the pads' width and height (an octagonal moka pot is 8 cm across its middle, 6.5 cm 2 cm
        off it)."""
        t = np.array([-axis[1], axis[0], 0.0])
        steps = np.arange(-0.08, 0.0805, 0.001)
        offsets = [
            dt * t + np.array([0.0, 0.0, dz]) for dt in (-PAD_HALF, 0.0, PAD_HALF) for dz in (-0.008, 0.008)
        ]
        points = np.concatenate([point + o + steps[:, None] * axis for o in offsets])
        inside = self.points_in_geoms(points, self.geoms[name], margin=0.0).reshape(len(offsets), -1)
        if not inside.any():
            return 0.0
        hit = steps[inside.any(axis=0)]
        return float(hit.max() - hit.min())

    def grasps(self, name: str, prefer_from: np.ndarray) -> list[Grasp]:
        """Ranked grasps of object ``name`` in its body frame; ``prefer_from`` is where the hand is."""
        corners = self.corners(self.geoms[name]).reshape(-1, 3)
        pos, rot = self.pos(name), self.mat(name)
        lo, hi = corners.min(axis=0), corners.max(axis=0)
        horizontal, extent, centre_xy = self.footprint(name)
        toward_hand = prefer_from[:2] - centre_xy
        toward_hand /= max(np.linalg.norm(toward_hand), 1e-9)

        def to_body(point: np.ndarray, axis: np.ndarray, kind: str, width: float = MAX_OPENING) -> Grasp:
            return Grasp(point=rot.T @ (point - pos), axis=rot.T @ axis, kind=kind, width=width)

        category = self.category(name)
        if "bowl" in category or "mug" in category:
            radius = float(np.mean(extent)) / 2
            obstacles = self.obstacle_geoms(exclude=(name,))
            if "mug" in category:
                # a mug's box includes its handle: the rim is the circle of its wall geoms, the handle an
                # obstacle of its own
                centre_xy, wall, handle = self.ring(name)
                radius = wall + RIM_WALL / 2
                obstacles = np.concatenate([obstacles, handle])
            z = max(hi[2] - RIM_DEPTH, lo[2] + MIN_PAD_HEIGHT)
            scored, under = [], []
            for k in range(N_RIM_SIDES):
                theta = 2 * np.pi * k / N_RIM_SIDES
                u = np.array([np.cos(theta), np.sin(theta), 0.0])
                point = np.array([*(centre_xy + (radius - RIM_WALL) * u[:2]), z])
                pose, sweep = gripper_points(point, u, RIM_OPENING, split=True)
                at, above = (int(self.points_in_geoms(p, obstacles).sum()) for p in (pose, sweep))
                at += self.wrist_hits(point, obstacles)
                facing = 0.5 * float(u[:2] @ toward_hand)
                scored.append((at + above - facing, to_body(point, u, "rim", RIM_OPENING)))
                if at == 0 and above > 0:
                    under.append((facing, point, u))
            scored.sort(key=lambda item: item[0])
            if scored[0][0] > 0:  # every side's way down is blocked: reach in under the overhang
                for facing, p, u in under:
                    g = self._slide_in(name, p, u, hi[2], obstacles)
                    if g is not None:
                        scored.append((0.5 - facing, g))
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
            # Off the centre along the object's other axis (the pads still on it), the hand's bar may clear
            # a tall neighbour that the centred one hits (a milk carton beside a flat cream cheese box).
            along, reach = horizontal[1 - k], max(extent[1 - k] / 2 - PAD_HALF, 0.0)
            centred = None
            for shift in (0.0, 0.5, -0.5, 1.0, -1.0):
                p = point + along * shift * reach
                hits = int(
                    self.points_in_geoms(gripper_points(p, horizontal[k], MAX_OPENING), obstacles).sum()
                ) + self.wrist_hits(p, obstacles)
                grasp = to_body(p, horizontal[k], "top")
                grasp.cost = float(hits)  # as a rim grasp's: what the open gripper would hit there
                if centred is None:
                    centred = hits
                    options.append((hits + rank, grasp))
                    if hits == 0:
                        break
                elif hits < centred:
                    options.append((hits + rank + OFF_CENTRE_COST, grasp))
        options.sort(key=lambda item: item[0])
        return [g for _, g in options]


def gripper_points(point: np.ndarray, axis: np.ndarray, width: float, split: bool = False):
    """Sample points of the open fingers and the hand for a grip-site ``point`` closing along ``axis``,
    and of the column they descend through (with ``split``: those two apart, ``(pose, column)``)."""
    u = axis / max(np.linalg.norm(axis), 1e-9)
    t = np.array([-u[1], u[0], 0.0])
    z = np.array([0.0, 0.0, 1.0])
    pts = []
    finger_heights = (-FINGER_BELOW, 0.0, 0.02, 0.04, 0.08, 0.12)
    for side in (-1.0, 1.0):  # the two open fingers, from the pad's face out to the finger's back
        for dt, dz in itertools.product((-0.01, 0.0, 0.01), finger_heights):
            thick = FINGER_THICK[int(np.searchsorted(FINGER_THICK_TO, dz))]
            for du in (width / 2, width / 2 + thick / 2, width / 2 + thick):
                pts.append(point + side * du * u + dt * t + dz * z)
    hand_heights = (HAND_ABOVE, HAND_ABOVE + 0.02, 0.08, 0.12, 0.16)
    # every 1 cm along the bar: a drawer's 3 mm front panel passes between samples 2.5 cm apart
    for du, dt, dz in itertools.product(np.linspace(-0.1, 0.1, 21), (-0.03, 0.0, 0.03), hand_heights):
        pts.append(point + du * u + dt * t + dz * z)
    pts = np.array(pts)
    if not split:
        return pts
    # the fingers up to 0.04 and the hand up to 0.08 over the grip site are the pose; the rest is the
    # column the hand comes down through
    heights = pts[:, 2] - point[2]
    fingers = np.arange(len(pts)) < 2 * 3 * 3 * len(finger_heights)
    pose = np.where(fingers, heights <= 0.04 + 1e-9, heights <= 0.08 + 1e-9)
    return pts[pose], pts[~pose]


def problem_of(env):
    """The LIBERO problem of a :class:`capfloor.tasksets.libero.LiberoEnv` (or of a raw ``ControlEnv``)."""
    raw = env.raw_env if hasattr(env, "raw_env") else env
    return raw.env


def yaw_error(current: np.ndarray, wanted: np.ndarray) -> float:
    """Signed rotation about z taking the closing axis ``current`` to ``wanted`` (either sign), in
    [-pi/2, pi/2): the fingers are symmetric."""
    angle = np.arctan2(
        current[0] * wanted[1] - current[1] * wanted[0], current[0] * wanted[0] + current[1] * wanted[1]
    )
    return float((angle + np.pi / 2) % np.pi - np.pi / 2)
