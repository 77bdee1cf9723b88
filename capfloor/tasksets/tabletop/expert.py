"""A scripted tabletop expert on privileged state (object and pad positions read from the simulator).

For each subgoal it runs approach -> descend -> grasp -> lift -> carry -> lower -> release -> retreat,
with a saturated proportional controller on the mocap target. It re-plans from the current state every
step, so a dropped object sends it back to the approach phase: with ``noise > 0`` the executed actions
are perturbed and the demos contain such recoveries, while :attr:`TabletopExpert.label` keeps the clean
action for the same state (the label a dataset should record, DART-style).
"""

from __future__ import annotations

import numpy as np

from capfloor.tasksets.tabletop.scene import MAX_DELTA_POS, MAX_DELTA_YAW

__all__ = ["TabletopExpert", "run_expert_episode"]

CARRY_Z = 0.10  # gripper height while moving between objects
SPEED = 0.8  # fraction of the maximum step the expert uses
GRASP_STEPS = 3
RELEASE_STEPS = 2
# The open fingers reach 5.9 cm either side of the object along the gripper's opening axis (y at yaw
# 0), so a neighbouring object whose centre lies within this box (plus the neighbour's half-size)
# is struck on the way down: the expert then grasps with the gripper turned 90 degrees.
SWEEP_REACH, SWEEP_HALF_WIDTH = 0.07, 0.02
YAW_TOL = 0.05


class TabletopExpert:
    """Scripted policy for a :class:`capfloor.tasksets.tabletop.TabletopEnv`.

    Args:
        env: the env it acts in (read for privileged state: objects, pads, gripper).
        noise: std of Gaussian noise on the executed position/yaw action (action units).
        seed: seed of the noise.
    """

    def __init__(self, env, noise: float = 0.0, seed: int = 0):
        self.env = env
        self.noise = noise
        self.rng = np.random.default_rng(seed)
        self.label = np.zeros(7, dtype=np.float32)
        self.yaw = 0.0
        self.reset()

    def reset(self) -> None:
        self.goal_index = 0
        self.phase = "approach"
        self.count = 0

    def _in_hand(self, obj_pos: np.ndarray, eef: np.ndarray) -> bool:
        return bool(np.linalg.norm(obj_pos[:2] - eef[:2]) < 0.025 and abs(obj_pos[2] - eef[2]) < 0.02)

    def _goal_xyz(self, goal) -> np.ndarray:
        """Where the held object's centre is released: 3 mm above its resting height."""
        p = self.env.physics
        half = p.half
        if goal.stack:
            below = p.object_pos(goal.onto)
            return np.array([below[0], below[1], below[2] + half[goal.onto] + half[goal.obj] + 0.003])
        xy = p.pad_pos(goal.onto)[:2] + np.asarray(goal.offset)
        return np.array([xy[0], xy[1], half[goal.obj] + 0.003])

    def _grasp_yaw(self, name: str) -> float:
        """0, or 90 degrees when a neighbour sits where the open fingers would sweep at yaw 0."""
        p = self.env.physics
        obj = p.object_pos(name)[:2]

        def crowded(axis: int) -> bool:
            for other in p.spec.objects:
                if other.name != name:
                    d = np.abs(p.object_pos(other.name)[:2] - obj)
                    reach, width = SWEEP_REACH + other.half, SWEEP_HALF_WIDTH + other.half
                    if d[axis] < reach and d[1 - axis] < width:
                        return True
            return False

        return np.pi / 2 if crowded(1) and not crowded(0) else 0.0

    def _plan(self) -> tuple[np.ndarray, float]:
        """Advance the phase machine; return the gripper target position and the gripper command
        (the gripper yaw it steers to is left in :attr:`yaw`)."""
        goals = self.env.task.subgoals
        p = self.env.physics
        eef = p.eef_pos()
        self.yaw = 0.0
        while True:
            if self.goal_index >= len(goals):
                return np.array([eef[0], eef[1], CARRY_Z]), -1.0
            goal = goals[self.goal_index]
            obj = p.object_pos(goal.obj)
            dest = self._goal_xyz(goal)
            above_obj = np.array([obj[0], obj[1], CARRY_Z])
            # Grasp turned when crowded; carry, place and release at yaw 0 (fingers open along y).
            self.yaw = self._grasp_yaw(goal.obj) if self.phase in ("approach", "descend", "grasp") else 0.0
            yaw_ready = abs(p.target_yaw - self.yaw) < YAW_TOL
            if self.phase == "approach":
                if self.env.subgoal_done(goal) and self.goal_index < len(goals) - 1:
                    self.goal_index += 1
                    continue
                if np.linalg.norm(eef[:2] - obj[:2]) < 0.01 and yaw_ready:
                    self.phase = "descend"
                    continue
                # Rise first when low, so the fingers do not sweep other objects.
                target = above_obj if eef[2] > CARRY_Z - 0.03 else np.array([eef[0], eef[1], CARRY_Z])
                return target, -1.0
            if self.phase == "descend":
                if np.linalg.norm(eef[:2] - obj[:2]) > 0.02:
                    self.phase = "approach"
                    continue
                target = np.array([obj[0], obj[1], obj[2]])
                if np.linalg.norm(eef - target) < 0.006:
                    self.phase, self.count = "grasp", 0
                    continue
                return target, -1.0
            if self.phase == "grasp":
                if self.count >= GRASP_STEPS:
                    self.phase = "lift"
                    continue
                self.count += 1
                return eef.copy(), 1.0
            if self.phase in ("lift", "carry", "lower"):
                if not self._in_hand(obj, eef):
                    self.phase = "approach"
                    continue
                if self.phase == "lift":
                    if eef[2] > CARRY_Z - 0.015:
                        self.phase = "carry"
                        continue
                    return np.array([eef[0], eef[1], CARRY_Z]), 1.0
                if self.phase == "carry":
                    if np.linalg.norm(eef[:2] - dest[:2]) < 0.006 and yaw_ready:
                        self.phase = "lower"
                        continue
                    return np.array([dest[0], dest[1], CARRY_Z]), 1.0
                if abs(eef[2] - dest[2]) < 0.005 and np.linalg.norm(eef[:2] - dest[:2]) < 0.01:
                    self.phase, self.count = "release", 0
                    continue
                return dest, 1.0
            if self.phase == "release":
                if self.count >= RELEASE_STEPS:
                    self.phase = "retreat"
                    continue
                self.count += 1
                return eef.copy(), -1.0
            if self.phase == "retreat":
                if eef[2] > CARRY_Z - 0.04:
                    # A placement that did not hold (toppled, slid off) is simply tried again.
                    self.goal_index += int(self.env.subgoal_done(goal))
                    self.phase = "approach"
                    continue
                return np.array([eef[0], eef[1], CARRY_Z]), -1.0
            raise AssertionError(f"unknown phase {self.phase}")

    def act(self, obs=None) -> np.ndarray:
        """The executed action ``(7,)`` in [-1, 1]; :attr:`label` holds its noise-free version."""
        target, grip = self._plan()
        p = self.env.physics
        # Steer the commanded target, not the lagging hand, so the weld's lag causes no overshoot.
        delta = (target - p.target_pos) / MAX_DELTA_POS
        norm = np.linalg.norm(delta)
        if norm > SPEED:
            delta *= SPEED / norm
        label = np.zeros(7)
        label[:3] = delta
        label[5] = np.clip((self.yaw - p.target_yaw) / MAX_DELTA_YAW, -1.0, 1.0)
        label[6] = grip
        self.label = np.clip(label, -1.0, 1.0).astype(np.float32)
        action = label.copy()
        if self.noise > 0:
            action[:3] += self.rng.normal(0.0, self.noise, size=3)
            action[5] += self.rng.normal(0.0, self.noise)
        return np.clip(action, -1.0, 1.0).astype(np.float32)


def run_expert_episode(env, expert: TabletopExpert, init_index: int) -> bool:
    """Reset ``env`` to evaluation init state ``init_index`` and let ``expert`` act until the episode
    ends; whether it succeeded (``env.steps`` then holds its length)."""
    obs = env.reset(init_index)
    expert.reset()
    done = success = False
    while not done:
        obs, success, done = env.step(expert.act(obs))
    return bool(success)
