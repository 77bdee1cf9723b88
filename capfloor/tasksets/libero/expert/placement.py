"""Where the scripted LIBERO expert puts a held object in its goal region: beside the others going onto
the same region (LIBERO-10's two moka pots onto the stove), and turned to fit a region narrower than the
object is long (a book into a caddy's compartment)."""

from __future__ import annotations

import numpy as np

from capfloor.tasksets.libero.expert.scene import Goal, Scene, yaw_error

__all__ = ["fit_axis", "slot_offset"]

FIT_MARGIN = 0.01  # a held object longer than a region's narrow side less this is turned to fit it
SLOT_GAP = 0.012  # between the footprints of objects placed side by side in one region
SLOT_MARGIN = 0.01  # an object's body origin at least this far inside the region's edge


def slot_offset(scene: Scene, goal: Goal, goals: list[Goal]) -> np.ndarray:
    """Where in a region the object of ``goal`` goes, from the region's centre (``(3,)``, z 0).

    Several objects going onto one region (``On`` subgoals among ``goals`` with its target) stand side
    by side along the horizontal axis where the held object's footprint takes the least of the region,
    the i-th of the goal's objects in the i-th place, its footprint's centre there."""
    s = scene
    shift = np.zeros(3)
    if goal.relation != "on" or goal.target not in s.problem.object_sites_dict:
        return shift
    sharing = [g.obj for g in goals if g.relation == "on" and g.target == goal.target]
    if len(sharing) < 2:
        return shift
    lo, hi = s.site_region(goal.target)
    half = (hi - lo)[:2] / 2
    box_lo, box_hi = s.box(goal.obj)
    width = (box_hi - box_lo)[:2] / 2
    k = int(np.argmin(width / half))
    n, i = len(sharing), sharing.index(goal.obj)
    spacing = 2 * width[k] + SLOT_GAP
    shift[k] = float(np.clip((i - (n - 1) / 2) * spacing, -half[k] + SLOT_MARGIN, half[k] - SLOT_MARGIN))
    # the body origin (what LIBERO's check reads) is off the footprint's centre by this much
    shift[:2] -= ((box_lo + box_hi) / 2 - s.pos(goal.obj))[:2]
    shift[:2] = np.clip(shift[:2], -half + SLOT_MARGIN, half - SLOT_MARGIN)
    return shift


def fit_axis(scene: Scene, goal: Goal) -> np.ndarray | None:
    """The closing axis to carry the held object of ``goal`` with into a region narrower than the object
    is long: turned so that the object's narrow side lies along the region's. None where it fits either
    way round. Its footprint's centre then goes to the region's."""
    s = scene
    if goal.relation != "in" or goal.target not in s.problem.object_sites_dict:
        return None
    site = s.sim.model.site_name2id(goal.target)
    rot = s.d.site_xmat[site].reshape(3, 3)
    size = np.abs(np.asarray(s.problem.object_sites_dict[goal.target].size, dtype=float))
    narrow = min(np.argsort(np.abs(rot[2]))[:2], key=lambda k: size[k])  # of its two horizontal axes
    horizontal, extent, _ = s.footprint(goal.obj)
    if 2 * size[narrow] >= max(extent) + FIT_MARGIN:
        return None
    along = rot[:, narrow].copy()
    along[2] = 0.0
    along /= max(np.linalg.norm(along), 1e-9)
    # the held object's narrow axis keeps its angle to the closing axis while it turns with the hand
    turn = -yaw_error(s.closing_axis(), horizontal[int(np.argmin(extent))])
    c, si = np.cos(turn), np.sin(turn)
    return np.array([c * along[0] - si * along[1], si * along[0] + c * along[1], 0.0])
