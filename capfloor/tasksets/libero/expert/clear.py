"""The scripted LIBERO expert's clearing moves: an object that a drawer about to open would hang over,
pushed out from under it before the drawer opens, and a grasped object slid out from under whatever
hangs over it before it is lifted.

LIBERO-Goal's "open the top drawer and put the bowl inside": the bowl stands in front of the closed top
drawer. Opened as far as ``Open`` needs, the drawer's underside hangs 10 cm over the bowl's
cabinet-side half, and the hand's bar, over a rim grasp on any side, meets it: the bowl cannot be
picked any more. So before an ``Open``, the expert asks of each object a later subgoal picks: with the
drawer at the end of its joint range that way (a pull overshoots its goal value; kinematics only, the
simulator's arrays are put back afterwards), does the object still have a clear top-down grasp
(:meth:`Scene.grasps`, cost 0 or less, not reached in from the side)? If not,
:func:`clearing_destination` finds the nearest point of the same table where it would, and
:class:`capfloor.tasksets.libero.expert.push.PushSkill` pushes the object there by its wall, the closed
fingers just over its floor (only a dish, which has one, is pushed; anything else is left to the
slide-in grasp). Pushed clear of the grasp, the bowl may still lie partly under the opened drawer:
:func:`escape_point` is where the expert slides it, just off the table, before lifting it. The same
slide takes LIBERO-Spatial's bowl inside an open drawer out from under the cabinet's fixed top, along
the drawer's own axis.
"""

from __future__ import annotations

from contextlib import contextmanager

import numpy as np

from capfloor.tasksets.libero.expert.push import dish_floor, sweep_hits
from capfloor.tasksets.libero.expert.scene import Articulation, Goal, Scene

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
SLIDE_LIFT = 0.01  # ...slid this far off its support
ESCAPE_MAX = 0.1  # ...and no further than this (a longer slide drags it across the table)
ESCAPE_GAP = 0.005  # an escape: the slid box this far clear of the overhang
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
    geom, height = _ray_down(scene, name, shift)
    return (int(scene.m.body_rootid[scene.m.geom_bodyid[geom]]) if geom >= 0 else -1), height


def _ray_down(scene: Scene, name: str, shift: np.ndarray, start_z: float | None = None) -> tuple[int, float]:
    """The collision geom under the object's centre moved by ``shift``, and its height there: a ray
    down from ``start_z`` (default 5 cm over the object's top; the object's own geoms are passed)."""
    import mujoco

    start = scene.pos(name) + shift
    start[2] = scene.box(name)[1][2] + 0.05 if start_z is None else start_z
    hit = np.array([-1], dtype=np.int32)
    collision = np.array([1, 0, 0, 0, 0, 0], dtype=np.uint8)  # robosuite's collision geoms: group 0
    dist = mujoco.mj_ray(
        scene.m, scene.d, start, np.array([0.0, 0.0, -1.0]), collision, 1, scene.bodies[name], hit
    )
    return (int(hit[0]), float(start[2] - dist)) if hit[0] >= 0 else (-1, float("nan"))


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


def escape_point(scene: Scene, name: str, lift: float) -> tuple[np.ndarray, float] | None:
    """Where to slide a just-grasped object first, and how far off its support, when something hangs
    over it within ``lift`` of its top (an opened drawer over a bowl on the table; a cabinet's top over
    a bowl inside its open drawer), so its rim grasp is clear but its straight lift is not:
    ``(centre (2,), raise)``, or None when nothing hangs over it or no slide clears it.

    The object is taken as its box, turned to the axes of the drawer it stands in (its slide joint's
    and the horizontal normal to it) or else to the world's; every box test is oriented
    (:meth:`Scene.box_overlaps`): a turned cabinet's world-aligned boxes would overlap the bowl inside.
    The slide is the shortest along one of those axes, at most ESCAPE_MAX, after which the raised box
    meets nothing over it up to ``lift``, and along which it meets no geom it does not touch now; it
    rises SLIDE_LIFT off its support, or less where the overhang is lower than that over it."""
    axes = _slide_axes(scene, name)
    local = scene.corners(scene.geoms[name]).reshape(-1, 3) @ axes  # the object's extent in that frame
    l_lo, l_hi = local.min(axis=0), local.max(axis=0)
    centre, half = axes @ ((l_lo + l_hi) / 2), (l_hi - l_lo) / 2
    obstacles = scene.obstacle_geoms(exclude=(name,))
    up = np.array([0.0, 0.0, 1.0])

    def column(shift: np.ndarray, rise: float, height: float, margin: float = 0.0) -> np.ndarray:
        """Obstacles in the box raised ``rise`` and stretched ``height`` upwards, moved by ``shift``."""
        h = half + np.array([0.0, 0.0, height / 2])
        return scene.box_overlaps(centre + shift + up * (rise + height / 2), axes, h, obstacles, margin)

    still = np.zeros(3)
    over = column(still, 0.002, lift) & ~column(still, 0.0, 0.0)
    if not over.any():
        return None
    rises = [r for r in (SLIDE_LIFT, SLIDE_LIFT / 2, 0.003) if not (column(still, r, 0.0) & over).any()]
    if not rises:
        return None
    touching = column(still, rises[0], 0.0)
    for distance in np.arange(0.01, ESCAPE_MAX + 1e-9, 0.005):
        for k in range(2):
            for sign in (-1.0, 1.0):
                shift = sign * distance * axes[:, k]
                if (column(shift, 0.002, lift, ESCAPE_GAP) & over).any():
                    continue  # still under it
                path = [column(shift * f, rises[0], 0.0) for f in np.linspace(0.25, 1.0, 4)]
                if not any((hit & ~touching).any() for hit in path):
                    return scene.pos(name)[:2] + shift[:2], rises[0]
    return None


def _slide_axes(scene: Scene, name: str) -> np.ndarray:
    """``(3, 3)`` columns: the horizontal axes to slide an object along (the slide joint's of the drawer
    it stands in, and the normal to it; else the world's) and up."""
    import mujoco

    m = scene.m
    underside = scene.box(name)[0][2]
    geom, _ = _ray_down(scene, name, np.zeros(3), start_z=underside + 0.01)  # what it stands on
    if geom >= 0:
        body = int(m.geom_bodyid[geom])
        for j in range(m.body_jntadr[body], m.body_jntadr[body] + m.body_jntnum[body]):
            a = scene.d.xmat[body].reshape(3, 3) @ m.jnt_axis[j]
            if int(m.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_SLIDE) and np.linalg.norm(a[:2]) > 0.7:
                a = np.array([a[0], a[1], 0.0]) / np.linalg.norm(a[:2])
                return np.stack([a, np.array([-a[1], a[0], 0.0]), np.array([0.0, 0.0, 1.0])], axis=1)
    return np.eye(3)
