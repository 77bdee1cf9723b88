"""The scripted LIBERO expert's clearing moves: an object that a drawer about to open would hang over,
pushed out from under it before the drawer opens, and slid out from under a moving part before it is
lifted.

LIBERO-Goal's "open the top drawer and put the bowl inside": the bowl stands in front of the closed top
drawer. Opened as far as ``Open`` needs, the drawer's underside hangs 10 cm over the bowl's
cabinet-side half, and the hand's bar, over a rim grasp on any side, meets it: the bowl cannot be
picked any more. So before an ``Open``, the expert asks of each object a later subgoal picks: with the
drawer at the end of its joint range that way (a pull overshoots its goal value; kinematics only, the
simulator's arrays are put back afterwards), does the object still have a clear top-down grasp
(:meth:`Scene.grasps`, cost 0 or less, not reached in from the side)? If not,
:func:`clearing_destination` finds the nearest point of the same table where it would, and
:class:`capfloor.tasksets.libero_push.PushSkill` pushes the object there by its wall, the closed
fingers just over its floor (only a dish, which has one, is pushed; anything else is left to the
slide-in grasp). Pushed clear of the grasp, the bowl may still lie partly under the opened drawer:
:func:`escape_point` is where the expert slides it, just off the table, before lifting it.
"""

from __future__ import annotations

from contextlib import contextmanager

import numpy as np

from capfloor.tasksets.libero_push import dish_floor, sweep_hits
from capfloor.tasksets.libero_scene import Articulation, Goal, Scene

__all__ = ["CLEAR_PRESS", "SLIDE_LIFT", "clearing_destination", "escape_point", "posed"]

# The kinematic arrays that Scene reads: saved before a trial pose, written back after it, so the
# simulator's data is exactly what it was (mj_kinematics recomputes only these from qpos).
_KINEMATICS = (
    "qpos",
    "xpos",
    "xquat",
    "xmat",
    "xipos",
    "ximat",
    "xanchor",
    "xaxis",
    "geom_xpos",
    "geom_xmat",
    "site_xpos",
    "site_xmat",
)
DISTANCES = np.arange(0.02, 0.161, 0.01)  # pushes tried, shortest first
DIRECTIONS = 16
MARGIN = 0.02  # the push aims this far past the shortest clear distance (and stops within CENTRED)
CLEAR_PRESS = -0.008  # a clearing push: the fingertips this far over the floor push the wall (a
# bowl pressed on its floor drags on the table instead)
BUMP_GAP = 0.005  # an escape: its box this far from any geom's
SLIDE_LIFT = 0.01  # ...slid this far off its support
ESCAPE_MAX = 0.1  # ...and no further than this (a longer slide drags it across the table)
LIFT_GAP = 0.015  # an escape: the held object's footprint this far clear of the overhang's
OVERSHOOT = 0.02  # a joint without limits: checked this far past its goal value
ON_TABLE = 0.01  # the surface under the destination: the same body, within this of the height now


@contextmanager
def posed(
    scene: Scene,
    joint: int | None = None,
    q: float = 0.0,
    body: str | None = None,
    shift: np.ndarray | None = None,
):
    """The scene with ``joint`` at ``q`` and object ``body`` moved by ``shift`` (kinematics only)."""
    import mujoco

    m, d = scene.m, scene.d
    saved = {name: getattr(d, name).copy() for name in _KINEMATICS}
    try:
        if joint is not None:
            d.qpos[m.jnt_qposadr[joint]] = q
        if body is not None:
            adr = m.jnt_qposadr[m.body_jntadr[scene.bodies[body]]]  # the object's free joint
            d.qpos[adr : adr + 3] += shift
        mujoco.mj_kinematics(m, d)
        yield
    finally:
        for name, value in saved.items():
            getattr(d, name)[:] = value


def _clear(scene: Scene, name: str) -> bool:
    """Whether the object (as posed now) has a clear top-down grasp."""
    best = scene.grasps(name, prefer_from=scene.eef())[0]
    return best.cost <= 0 and best.entry is None


def _surface(scene: Scene, name: str, shift: np.ndarray) -> tuple[int, float]:
    """The root body and height of the collision surface under the object's centre moved by ``shift``
    (a ray down from over it, the object's own body left out); ``(-1, nan)`` where it meets none."""
    import mujoco

    _, hi = scene.box(name)
    start = scene.pos(name) + shift
    start[2] = hi[2] + 0.05
    hit = np.array([-1], dtype=np.int32)
    collision = np.array([1, 0, 0, 0, 0, 0], dtype=np.uint8)  # robosuite's collision geoms: group 0
    dist = mujoco.mj_ray(
        scene.m, scene.d, start, np.array([0.0, 0.0, -1.0]), collision, 1, scene.bodies[name], hit
    )
    if hit[0] < 0:
        return -1, float("nan")
    return int(scene.m.body_rootid[scene.m.geom_bodyid[hit[0]]]), float(start[2] - dist)


def clearing_destination(scene: Scene, art: Articulation, later: list[Goal]):
    """``(object, destination (2,))`` to push before an ``Open`` moves ``art`` (checked at the end of the
    joint's range that way), or
    None when every object that a subgoal in ``later`` picks keeps a clear grasp (or none is a dish)."""
    picked = [g.obj for g in later if g.relation in ("in", "on") and g.obj in scene.geoms]
    # as far as the joint goes that way: a pull overshoots its goal value (to -0.160 for -0.152)
    lo, hi = (float(v) for v in scene.m.jnt_range[art.joint])
    q = (
        (lo if art.sign < 0 else hi)
        if scene.m.jnt_limited[art.joint]
        else art.goal_qpos + art.sign * OVERSHOOT
    )
    for name in dict.fromkeys(picked):
        with posed(scene, art.joint, q):
            if _clear(scene, name):
                continue
        if dish_floor(scene, name) is None:
            continue
        start = scene.pos(name)[:2]
        table, height = _surface(scene, name, np.zeros(3))
        for distance in DISTANCES:
            for k in range(DIRECTIONS):
                theta = 2 * np.pi * k / DIRECTIONS
                u = np.array([np.cos(theta), np.sin(theta), 0.0])
                shift = u * distance
                under, z = _surface(scene, name, shift)
                if under != table or not abs(z - height) < ON_TABLE:
                    continue  # off the table's edge, or onto something else
                if sweep_hits(scene, name, start, start + shift[:2], closer_only=True):
                    continue
                with posed(scene, art.joint, q, name, shift):
                    clear = _clear(scene, name)
                if clear:
                    return name, start + u[:2] * (distance + MARGIN)
    return None


def escape_point(scene: Scene, name: str, lift: float) -> np.ndarray | None:
    """Where to slide a just-grasped object first, ``(2,)`` of its centre, when a moving part (an
    opened drawer: a body on a slide or hinge joint) hangs over it within ``lift`` of its top, so its
    rim grasp is clear but its straight lift is not: the shortest move along a world axis that takes
    its footprint LIFT_GAP clear of the overhang, at most ESCAPE_MAX, and, just off its support, meets
    no geom it does not touch now (None: nothing over it, or no such move; a fixed overhang, a
    cabinet's top over a bowl inside its drawer, is left alone: the object is lifted straight up)."""
    lo, hi = scene.box(name)
    over_lo, over_hi = None, None
    for other, geoms in scene.geoms.items():
        if other == name:
            continue
        for geom, corners in zip(geoms, scene.corners(geoms), strict=True):
            g_lo, g_hi = corners.min(axis=0), corners.max(axis=0)
            above = hi[2] < g_lo[2] < hi[2] + lift
            if above and np.all((g_lo[:2] < hi[:2]) & (g_hi[:2] > lo[:2])) and _moving(scene, geom):
                over_lo = g_lo if over_lo is None else np.minimum(over_lo, g_lo)
                over_hi = g_hi if over_hi is None else np.maximum(over_hi, g_hi)
    if over_lo is None:
        return None
    moves = []
    for k in range(2):
        for sign in (-1.0, 1.0):
            # how far along this axis until the footprint's near edge passes the overhang's far edge
            need = (over_hi[k] - lo[k]) if sign > 0 else (hi[k] - over_lo[k])
            shift = np.zeros(2)
            shift[k] = sign * (need + LIFT_GAP)
            moves.append(shift)
    moves.sort(key=lambda m: float(np.abs(m).sum()))
    for shift in moves:
        if np.abs(shift).sum() <= ESCAPE_MAX and not _bumps(scene, name, lo, hi, shift):
            return scene.pos(name)[:2] + shift
    return None


def _moving(scene: Scene, geom: int) -> bool:
    """Whether the geom's body moves on a slide or hinge joint (a drawer, a door)."""
    import mujoco

    m = scene.m
    body = m.geom_bodyid[geom]
    first, count = m.body_jntadr[body], m.body_jntnum[body]
    kinds = (int(mujoco.mjtJoint.mjJNT_SLIDE), int(mujoco.mjtJoint.mjJNT_HINGE))
    return count > 0 and any(int(m.jnt_type[j]) in kinds for j in range(first, first + count))


def _bumps(scene: Scene, name: str, lo: np.ndarray, hi: np.ndarray, shift: np.ndarray) -> bool:
    """Whether the object's box, raised SLIDE_LIFT off its support and moved by ``shift`` (xy), comes
    within BUMP_GAP of a collision geom (a neighbour, a drawer's wall) that it is not that close to
    now."""
    corners = scene.corners(scene.obstacle_geoms(exclude=(name,)))  # (G, 8, 3)
    g_lo, g_hi = corners.min(axis=1), corners.max(axis=1)
    level = (g_hi[:, 2] > lo[2] + SLIDE_LIFT) & (g_lo[:, 2] < hi[2] + SLIDE_LIFT)

    def near(d: np.ndarray) -> np.ndarray:
        return level & np.all(
            (g_lo[:, :2] - BUMP_GAP < hi[:2] + d) & (g_hi[:, :2] + BUMP_GAP > lo[:2] + d), axis=1
        )

    return bool((near(shift) & ~near(np.zeros(2))).any())
