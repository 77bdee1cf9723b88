"""The demo source of ``capfloor demos libero*``: the scripted expert's episodes, rendered.

The expert (:class:`capfloor.tasksets.libero.expert.expert.LiberoExpert`) runs in a cameras-off env from a
fresh bddl placement, the sim state before every action is kept, and only a successful episode is
replayed state by state in a camera env at the requested resolution.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from capfloor.tasksets.base import ACTION, OBS_STATE
from capfloor.tasksets.libero.expert.expert import LiberoExpert

__all__ = ["LiberoDemoSource", "Recording"]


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
