"""One LIBERO task in the simulator (:class:`LiberoEnv`), stepped with lerobot's evaluation protocol,
and its observations (both cameras, the 8-D state of :func:`libero_state`).

Also the envs' lifetime: live envs are closed at exit before robosuite's EGL teardown, and a camera
env holds the process's EGL display (:mod:`capfloor.tasksets.egl_display`) until it closes.
"""

from __future__ import annotations

import atexit
import contextlib
import weakref
from xml.etree import ElementTree

import numpy as np

from capfloor.common.errors import CapfloorError
from capfloor.tasksets import egl_display
from capfloor.tasksets.base import OBS_STATE, image_key
from capfloor.tasksets.libero.init_states import (
    DEMO_DRAWS,
    DEMO_SETTLE_TOL,
    demo_seed,
    eval_seed,
    fixture_body_ids,
    fixture_file_poses,
)
from capfloor.tasksets.libero.sim import control_env_class, import_libero, quiet
from capfloor.tasksets.libero.suites import LiberoTask

__all__ = [
    "CAMERAS",
    "CONTROL_HZ",
    "DEFAULT_RESOLUTION",
    "NOOP_ACTION",
    "NUM_WAIT_STEPS",
    "LiberoEnv",
    "libero_state",
    "no_msaa",
    "quat_to_axis_angle",
]

# After reset and set_init_state the objects settle for ten steps of the dummy action (zero motion,
# gripper open): lerobot's LiberoEnv(num_steps_wait=10) and get_libero_dummy_action(), and
# openvla-oft's num_steps_wait=10 in experiments/robot/libero/run_libero_eval.py.
NUM_WAIT_STEPS = 10
NOOP_ACTION = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0)
# Our view name -> robosuite camera observation (lerobot maps agentview_image / robot0_eye_in_hand_image
# the same way; the lerobot/libero dataset calls them image / wrist_image).
CAMERAS = {"image": "agentview_image", "wrist_image": "robot0_eye_in_hand_image"}
CONTROL_HZ = 20  # OSC_POSE controller at LIBERO's control_freq=20
DEFAULT_RESOLUTION = 256  # lerobot/libero's frames are 256 x 256


def quat_to_axis_angle(quat: np.ndarray) -> np.ndarray:
    """Quaternion ``(x, y, z, w)`` (robosuite's order) -> axis-angle ``(3,)``, angle in [0, 2 pi).

    The same map as robosuite's ``transform_utils.quat2axisangle`` and lerobot's
    ``LiberoProcessorStep._quat2axisangle`` (processor/env_processor.py), which built the dataset's
    states: no sign canonicalisation, zero vector for the identity.
    """
    quat = np.asarray(quat, dtype=np.float64)
    w = float(np.clip(quat[3], -1.0, 1.0))
    sin_half = np.sqrt(max(1.0 - w * w, 0.0))
    if sin_half < 1e-10:
        return np.zeros(3)
    return quat[:3] / sin_half * (2.0 * np.arccos(w))


def libero_state(raw_obs: dict[str, np.ndarray]) -> np.ndarray:
    """The 8-D ``observation.state``: eef position (3), axis-angle of the eef quaternion (3), the two
    gripper finger positions (2), float32 (lerobot's processor/env_processor.py LiberoProcessorStep)."""
    return np.concatenate(
        [
            np.asarray(raw_obs["robot0_eef_pos"], dtype=np.float64),
            quat_to_axis_angle(raw_obs["robot0_eef_quat"]),
            np.asarray(raw_obs["robot0_gripper_qpos"], dtype=np.float64),
        ]
    ).astype(np.float32)


_LIVE_ENVS: weakref.WeakSet = weakref.WeakSet()


def _close_live_envs() -> None:
    for env in list(_LIVE_ENVS):
        env.close()


def _track(env: LiberoEnv) -> None:
    # robosuite registers eglTerminate with atexit when it opens its EGL display; a context freed
    # after that (by the garbage collector at shutdown) prints EGLError tracebacks. Re-registering our
    # closer after every env creation keeps it last, so it runs first (atexit is last-in, first-out).
    _LIVE_ENVS.add(env)
    atexit.unregister(_close_live_envs)
    atexit.register(_close_live_envs)


def no_msaa(xml: str) -> str:
    """The MJCF ``xml`` with the offscreen buffer's multisampling off (``<visual><quality
    offsamples="0"/>``; MuJoCo's default is 4).

    On llvmpipe MSAA is about 40% of a 64 px render (docs/results.md, LIBERO sizing), and a render is
    most of a LIBERO step. The frames change (edges are not smoothed), so demos and rollouts of one
    study must render alike: the ``*_noaa`` task sets render both this way.
    """
    root = ElementTree.fromstring(xml)
    visual = root.find("visual")
    if visual is None:
        visual = ElementTree.SubElement(root, "visual")
    quality = visual.find("quality")
    if quality is None:
        quality = ElementTree.SubElement(visual, "quality")
    quality.set("offsamples", "0")
    return ElementTree.tostring(root, encoding="unicode")


def _black_sensor(frame: np.ndarray, modality: str):
    """A robosuite sensor (a function of the observation cache with a ``__modality__``) returning
    ``frame``."""

    def sensor(obs_cache):
        return frame

    sensor.__modality__ = modality
    return sensor


class LiberoEnv:
    """One LIBERO task in the simulator, stepped with lerobot's evaluation protocol.

    - ``reset(i)``: a hard reset (robosuite rebuilds the scene: ``hard_reset=True``, as lerobot), then
      init state ``i`` of the task's 50 (``suite.get_task_init_states``), then :data:`NUM_WAIT_STEPS`
      no-op steps for the objects to settle; the controller stays in delta mode (lerobot's
      ``control_mode="relative"``).
    - ``step(a)``: a 7-D OSC_POSE delta action in [-1, 1] (position, axis-angle rotation, gripper
      -1 open / +1 close); ``success`` is the env's ``done`` (the bddl goal check) and the episode ends
      on success or after ``task.max_steps`` steps.
    - Observations: both cameras at ``resolution`` px, rotated 180 degrees (``img[::-1, ::-1]``, as
      lerobot's LiberoProcessorStep does, because the dataset's frames are stored that way), and the 8-D
      state of :func:`libero_state`.

    The robosuite env (and its EGL context) is created on the first ``reset``, in the process that
    steps it, so an env made before forking a worker is safe to use in the worker.

    With ``cameras=False`` nothing is rendered (no EGL context either) and observations hold only the
    state; resets are soft (the scene is not rebuilt), which makes the env about as fast as its physics.
    Scripted demos are rolled out that way, their sim states kept (:meth:`sim_state`,
    :meth:`fixture_poses`) and replayed in a camera env (:meth:`render_state`).
    """

    def __init__(
        self,
        task: LiberoTask,
        bddl_file: str,
        init_states: np.ndarray,
        resolution: int,
        cameras: bool = True,
        msaa: bool = True,
    ):
        self.task = task
        self.resolution = int(resolution)
        self.cameras = bool(cameras)
        self.msaa = bool(msaa)
        self._bddl_file = bddl_file
        self._init_states = np.asarray(init_states)
        self._env = None
        self._steps = 0
        # The flattened sim state right after the init state was set (before the settle steps), and
        # the robosuite observation behind the last returned one; for tests and inspection.
        self.reset_state: np.ndarray | None = None
        self.last_raw_obs: dict[str, np.ndarray] | None = None

    @property
    def raw_env(self):
        """The underlying ``OffScreenRenderEnv`` (``ControlEnv`` without cameras), created on first use."""
        if self._env is None:
            _, offscreen_env, _ = import_libero()
            with quiet():
                if self.cameras:
                    self._env = offscreen_env(
                        bddl_file_name=self._bddl_file,
                        camera_heights=self.resolution,
                        camera_widths=self.resolution,
                    )
                    if not self.msaa:
                        # robosuite's public hook on the scene XML of every (hard) reset; the reset
                        # rebuilds the sim and its render context from it.
                        self._env.env.set_xml_processor(no_msaa)
                        self._env.reset()
                else:
                    self._env = control_env_class()(
                        bddl_file_name=self._bddl_file,
                        use_camera_obs=False,
                        has_offscreen_renderer=False,
                        hard_reset=False,
                    )
            if self.cameras:
                egl_display.hold()
            _track(self)
        return self._env

    @property
    def language_instruction(self) -> str:
        """The instruction the simulator states (LIBERO-PRO's perturbed one on ``_lan`` / ``_task``)."""
        return self.raw_env.language_instruction

    def reset(self, init_index: int) -> dict[str, np.ndarray]:
        if not 0 <= init_index < len(self._init_states):
            raise CapfloorError(
                f"init state {init_index} out of range for {self.task.name!r} "
                f"(it has {len(self._init_states)}: use 0..{len(self._init_states) - 1})"
            )
        env = self.raw_env
        np.random.seed(eval_seed(self.task, init_index))
        with quiet():
            env.reset()
            with self._cameras_blank():  # its observation is replaced by the settle steps'
                env.set_init_state(self._init_states[init_index])
        return self._settle()

    def reset_demo(self, index: int) -> dict[str, np.ndarray]:
        """Reset to demo init state ``index``: objects and fixtures placed afresh in their bddl regions
        (LIBERO's own placement samplers, seeded by :func:`demo_seed`), then the same settle steps.

        LIBERO's samplers now and then place objects overlapping, and the settle steps fling one away
        (off the table, into the robot); such a draw is replaced by the next seed of the same index. Some
        scenes slide on every draw tried (the bowl on the ramekin of LIBERO-Spatial); then the steadiest
        draw is used.
        """
        if index < 0:
            raise CapfloorError(f"demo init state index must be >= 0, got {index}")
        best = (np.inf, 0)
        for attempt in range(DEMO_DRAWS):
            obs = self._draw_demo(index, attempt)
            moved = self._settle_displacement()
            if moved < DEMO_SETTLE_TOL:
                return obs
            best = min(best, (moved, attempt))
        return self._draw_demo(index, best[1])

    def _settle_displacement(self) -> float:
        """How far the farthest movable object slid during the settle steps (m, horizontally: LIBERO
        drops every object a few centimetres onto its support)."""
        problem = self.raw_env.env
        sim = problem.sim
        start = 1  # the flattened state is (time, qpos, qvel)
        moved = 0.0
        for obj in problem.objects_dict.values():
            if not obj.joints:
                continue
            addr, _ = sim.model.get_joint_qpos_addr(obj.joints[-1])
            before = self.reset_state[start + addr : start + addr + 2]
            moved = max(moved, float(np.linalg.norm(sim.data.qpos[addr : addr + 2] - before)))
        return moved

    def _draw_demo(self, index: int, attempt: int) -> dict[str, np.ndarray]:
        env = self.raw_env
        if not env.env.hard_reset:
            # LIBERO places objects on a fixture's site (a cabinet top, a stove) at the site's world
            # position rotated and shifted by the fixture's new pose, which is right only while the
            # fixture stands at its model-file pose, as after a hard reset. Put it back there first.
            ids = fixture_body_ids(env.env)
            default = fixture_file_poses(env.env)
            env.sim.model.body_pos[ids] = default[:, :3]
            env.sim.model.body_quat[ids] = default[:, 3:]
        # LIBERO's placement samplers draw from numpy's global generator.
        np.random.seed(demo_seed(self.task, index, attempt))
        with quiet():
            env.reset()
        return self._settle()

    def _settle(self) -> dict[str, np.ndarray]:
        env = self.raw_env
        with quiet():
            self.reset_state = env.get_sim_state()
            with self._cameras_blank():
                for _ in range(NUM_WAIT_STEPS - 1):
                    env.step(np.asarray(NOOP_ACTION))
            raw, _, _, _ = env.step(np.asarray(NOOP_ACTION))
        for robot in env.robots:
            robot.controller.use_delta = True
        self._steps = 0
        return self._observation(raw)

    @contextlib.contextmanager
    def _cameras_blank(self):
        """The cameras return a black frame instead of rendering, for the duration.

        The frames of ``set_init_state`` and of all settle steps but the last are thrown away, and
        rendering them was half of a reset (``benchmarks/libero_rollout.py``). Only the sensor is
        swapped: the observables' sampling clocks run as before, so the next frame rendered is the one
        the env would have returned anyway.
        """
        problem = self.raw_env.env
        # robosuite's Observable has set_sensor() but no getter, and set_sensor() renders once to learn
        # the frame's shape; the private attribute is read and written here only, for that reason.
        cameras = [problem._observables[name] for name in CAMERAS.values() if name in problem._observables]
        originals = [camera._sensor for camera in cameras]
        black = np.zeros((self.resolution, self.resolution, 3), dtype=np.uint8)
        try:
            for camera, original in zip(cameras, originals, strict=True):
                camera._sensor = _black_sensor(black, original.__modality__)
            yield
        finally:
            for camera, original in zip(cameras, originals, strict=True):
                camera._sensor = original

    def sim_state(self) -> np.ndarray:
        """The flattened MuJoCo state (time, qpos, qvel) now."""
        return self.raw_env.get_sim_state()

    def fixture_poses(self) -> np.ndarray:
        """``(F, 7)`` position and ``(w, x, y, z)`` quaternion of each fixture, in name order.

        LIBERO places fixtures (cabinets, stoves) by editing the model's body poses at reset, so they are
        not part of :meth:`sim_state` and must be carried beside it to replay an episode.
        """
        model = self.raw_env.sim.model
        ids = fixture_body_ids(self.raw_env.env)
        return np.concatenate([model.body_pos[ids], model.body_quat[ids]], axis=1).copy()

    def render_state(self, sim_state: np.ndarray, fixture_poses: np.ndarray) -> dict[str, np.ndarray]:
        """The observation (cameras included) of a recorded state of this task's scene."""
        env = self.raw_env
        ids = fixture_body_ids(env.env)
        env.sim.model.body_pos[ids] = fixture_poses[:, :3]
        env.sim.model.body_quat[ids] = fixture_poses[:, 3:]
        with quiet():
            raw = env.regenerate_obs_from_state(np.asarray(sim_state))
        return self._observation(raw)

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], bool, bool]:
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (len(NOOP_ACTION),):
            raise ValueError(
                f"LIBERO actions are 7-D (delta pos, delta axis-angle, gripper), got {action.shape}"
            )
        if self._env is None:
            raise RuntimeError("call reset(init_index) before step()")
        raw, _, done, _ = self._env.step(np.clip(action, -1.0, 1.0))
        self._steps += 1
        success = bool(done)
        return self._observation(raw), success, success or self._steps >= self.task.max_steps

    def _observation(self, raw: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        self.last_raw_obs = raw
        obs = {}
        if self.cameras:
            obs = {
                image_key(view): np.ascontiguousarray(raw[camera][::-1, ::-1])
                for view, camera in CAMERAS.items()
            }
        obs[OBS_STATE] = libero_state(raw)
        return obs

    def close(self) -> None:
        env, self._env = self._env, None
        _LIVE_ENVS.discard(self)
        if env is not None:
            with quiet(), contextlib.suppress(Exception):
                env.close()
            del env
            if self.cameras:
                egl_display.release()
