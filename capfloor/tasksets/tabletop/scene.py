"""The tabletop scene: a MuJoCo model built from primitives, its physics step and its two cameras.

A floating gripper (a mocap body, no arm) carries two slide fingers, a wrist camera and the end-effector
frame; a fixed agent-view camera looks at the table from behind the gripper. Objects are boxes and
cylinders with free joints; target pads are flat discs without collision. Rendering uses MuJoCo's own
OpenGL renderer (``MUJOCO_GL=egl`` by default, ``osmesa`` as the fallback) and draws both views into
one framebuffer, so a step costs one pixel read.

Coordinates: the table top is ``z = 0``; ``+x`` points away from the robot (the agent camera looks along
``+x``), ``+y`` is the robot's left.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes.util
import os
import sys
import threading
from dataclasses import dataclass

import numpy as np

from capfloor.common.errors import CapfloorError
from capfloor.tasksets import egl_display

__all__ = ["ObjectSpec", "PadSpec", "SceneSpec", "TabletopPhysics", "select_gl_backend"]

CONTROL_HZ = 20
SUBSTEPS = 10  # physics timestep 5 ms, 10 per 20 Hz control step
MAX_DELTA_POS = 0.03  # metres per control step at |action| = 1 (0.6 m/s)
MAX_DELTA_YAW = 0.15  # radians per control step at |action| = 1
FINGER_OPEN = 0.045  # slide-joint opening of each finger when fully open
WORKSPACE_LOW = np.array([-0.28, -0.28, 0.015])
WORKSPACE_HIGH = np.array([0.28, 0.28, 0.25])
HOME = np.array([-0.16, 0.0, 0.12])  # gripper start; init states jitter around it


def select_gl_backend() -> str:
    """Pick ``MUJOCO_GL`` before mujoco's renderer loads: the user's choice, else EGL, else OSMesa.

    Raises :class:`CapfloorError` naming the missing library when neither is installed.
    """
    chosen = os.environ.get("MUJOCO_GL")
    if chosen:
        return chosen
    if ctypes.util.find_library("EGL"):
        backend = "egl"
    elif ctypes.util.find_library("OSMesa"):
        backend = "osmesa"
    else:
        raise CapfloorError(
            "no OpenGL library for headless rendering: neither libEGL nor libOSMesa is installed "
            "(apt-get install libegl1 libgl1-mesa-dri, or libosmesa6; or set MUJOCO_GL)"
        )
    os.environ["MUJOCO_GL"] = backend
    os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    return backend


@dataclass(frozen=True)
class ObjectSpec:
    """A graspable object: ``shape`` is ``box`` or ``cylinder``; ``half`` its half-width = half-height."""

    name: str
    shape: str
    rgba: tuple[float, float, float, float]
    half: float = 0.02


@dataclass(frozen=True)
class PadSpec:
    """A flat target disc on the table (visual only)."""

    name: str
    rgba: tuple[float, float, float, float]
    radius: float = 0.055


@dataclass(frozen=True)
class SceneSpec:
    objects: tuple[ObjectSpec, ...]
    pads: tuple[PadSpec, ...]


_AGENT_CAM_POS = np.array([-0.36, 0.0, 0.52])
_AGENT_CAM_TARGET = np.array([0.02, 0.0, 0.0])  # centre of the object region


def _look_at_xyaxes() -> str:
    """MuJoCo ``xyaxes`` of a camera at ``_AGENT_CAM_POS`` looking at ``_AGENT_CAM_TARGET``, level."""
    forward = _AGENT_CAM_TARGET - _AGENT_CAM_POS
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return " ".join(f"{v:.4f}" for v in (*right, *up))


def _scene_xml(spec: SceneSpec, resolution: int) -> str:
    objects = []
    for obj in spec.objects:
        rgba = " ".join(f"{c:.3f}" for c in obj.rgba)
        if obj.shape == "box":
            geom = f'type="box" size="{obj.half} {obj.half} {obj.half}"'
        else:
            geom = f'type="cylinder" size="{obj.half} {obj.half}"'
        objects.append(
            f'<body name="{obj.name}" pos="0 0 {obj.half}"><freejoint name="{obj.name}"/>'
            f'<geom name="{obj.name}" {geom} rgba="{rgba}" mass="0.05" friction="1.5 0.01 0.001" '
            f'condim="4"/></body>'
        )
    pads = []
    for pad in spec.pads:
        rgba = " ".join(f"{c:.3f}" for c in pad.rgba)
        pads.append(
            f'<body name="{pad.name}" mocap="true" pos="0 0 0.001"><geom type="cylinder" '
            f'size="{pad.radius} 0.001" rgba="{rgba}" contype="0" conaffinity="0"/></body>'
        )
    finger = (
        'type="box" size="0.012 0.006 0.03" pos="0 0 0.02" rgba="0.25 0.25 0.28 1" friction="2 0.01 0.001"'
    )
    return f"""<mujoco model="tabletop">
  <compiler angle="radian"/>
  <option timestep="{1.0 / (CONTROL_HZ * SUBSTEPS)}" integrator="implicitfast" cone="elliptic"/>
  <visual>
    <global offwidth="{2 * resolution}" offheight="{resolution}" fovy="45"/>
    <!-- Coarse tessellation: at 64 px it looks the same and renders several times faster. -->
    <quality shadowsize="0" offsamples="0" numslices="12" numstacks="4" numquads="1"/>
    <headlight ambient="0.4 0.4 0.4" diffuse="0.7 0.7 0.7" specular="0 0 0"/>
    <map znear="0.01" zfar="3"/>
  </visual>
  <default><geom solref="0.004 1" solimp="0.95 0.99 0.001"/></default>
  <worldbody>
    <!-- Collide with a plane (cheaper contacts), draw a box (a plane renders as many quads). -->
    <geom name="table" type="plane" size="0.4 0.4 0.01" group="3"/>
    <geom type="box" pos="0 0 -0.01" size="0.4 0.4 0.01" rgba="0.62 0.55 0.47 1" contype="0" conaffinity="0"/>
    <camera name="image" pos="{" ".join(map(str, _AGENT_CAM_POS))}" xyaxes="{_look_at_xyaxes()}" fovy="48"/>
    {"".join(pads)}
    {"".join(objects)}
    <body name="hand_target" mocap="true" pos="{HOME[0]} {HOME[1]} {HOME[2]}"/>
    <body name="hand" pos="{HOME[0]} {HOME[1]} {HOME[2]}" gravcomp="1">
      <freejoint name="hand"/>
      <inertial pos="0 0 0.05" mass="0.4" diaginertia="0.002 0.002 0.002"/>
      <geom name="palm" type="box" size="0.015 0.06 0.01" pos="0 0 0.06" rgba="0.2 0.2 0.22 1" mass="0"/>
      <geom type="box" size="0.01 0.01 0.02" pos="0 0 0.09" rgba="0.2 0.2 0.22 1" mass="0"/>
      <camera name="wrist_image" pos="-0.03 0 0.045" xyaxes="0 -1 0 0.94 0 0.34" fovy="80"/>
      <body name="finger_left" pos="0 0.008 0" gravcomp="1">
        <joint name="finger_left" type="slide" axis="0 1 0" range="0 {FINGER_OPEN}" damping="2"/>
        <geom name="finger_left" {finger} mass="0.02"/>
      </body>
      <body name="finger_right" pos="0 -0.008 0" gravcomp="1">
        <joint name="finger_right" type="slide" axis="0 -1 0" range="0 {FINGER_OPEN}" damping="2"/>
        <geom name="finger_right" {finger} mass="0.02"/>
      </body>
    </body>
  </worldbody>
  <equality>
    <!-- A dynamic hand welded to the mocap target: contacts then see the hand's real velocity, so
         friction carries a grasped object (a bare mocap body would teleport out of its grasp). -->
    <weld body1="hand_target" body2="hand" solref="0.01 1" solimp="0.95 0.99 0.001"/>
  </equality>
  <contact><exclude body1="hand" body2="finger_left"/><exclude body1="hand" body2="finger_right"/></contact>
  <actuator>
    <position name="finger_left" joint="finger_left" kp="300" forcerange="-8 8"
      ctrlrange="0 {FINGER_OPEN}"/>
    <position name="finger_right" joint="finger_right" kp="300" forcerange="-8 8"
      ctrlrange="0 {FINGER_OPEN}"/>
  </actuator>
</mujoco>"""


_SHARED_GL: dict[tuple[int, int], object] = {}
_SHARED_USERS: dict[tuple[int, int], int] = {}


def _gl_key() -> tuple[int, int]:
    # Keyed by process too: a forked child must never draw through its parent's context.
    return (os.getpid(), threading.get_ident())


def _shared_gl_context():
    """One OpenGL context per thread, shared by the envs in it while any of them is open.

    Several live contexts in one thread corrupt each other's renders under Mesa's EGL, and a
    context per env costs a driver setup each; each env instead keeps its own ``MjrContext``. The
    context holds the EGL display (:mod:`capfloor.tasksets.egl_display`) and is freed when the
    thread's last env closes (:func:`_release_shared_gl`), which makes the process safe to fork.
    """
    import mujoco

    key = _gl_key()
    ctx = _SHARED_GL.get(key)
    if ctx is None:
        backend = select_gl_backend()
        egl_display.hold()
        try:
            # By backend, not mujoco.GLContext: that one is fixed when mujoco is first imported,
            # which may have happened before MUJOCO_GL was chosen.
            if backend == "egl":
                from mujoco.egl import GLContext
            elif backend == "osmesa":
                from mujoco.osmesa import GLContext
            else:
                GLContext = mujoco.GLContext
            ctx = GLContext(512, 512)
            ctx.make_current()
        except Exception as exc:  # noqa: BLE001 - GL failures come as many types; one line for the user
            egl_display.release()
            raise CapfloorError(
                f"cannot create a MUJOCO_GL={backend} rendering context: {exc} "
                "(install libegl1 + libgl1-mesa-dri for egl, or libosmesa6 and set MUJOCO_GL=osmesa)"
            ) from exc
        _SHARED_GL[key] = ctx
        if sum(k[0] == key[0] for k in _SHARED_GL) == 1:
            # Runs before mujoco's own atexit eglTerminate (LIFO), so teardown prints nothing.
            atexit.register(_free_shared_gl)
    _SHARED_USERS[key] = _SHARED_USERS.get(key, 0) + 1
    return ctx


def _release_shared_gl(key: tuple[int, int]) -> None:
    """One env of thread ``key`` closed; the thread's last frees the shared context and the display."""
    users = _SHARED_USERS.get(key, 0) - 1
    if users > 0:
        _SHARED_USERS[key] = users
        return
    _SHARED_USERS.pop(key, None)
    ctx = _SHARED_GL.pop(key, None)
    if ctx is not None:
        ctx.free()
        egl_display.release()


def _free_shared_gl() -> None:
    for key, ctx in list(_SHARED_GL.items()):
        if key[0] != os.getpid():
            continue  # inherited through fork: the parent frees it
        try:
            ctx.free()
        except Exception:  # noqa: BLE001 - best effort at interpreter exit
            pass
    _SHARED_GL.clear()
    _SHARED_USERS.clear()


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


class TabletopPhysics:
    """Physics + rendering of one scene. Holds no task logic: the env on top of it does.

    Args:
        spec: objects and pads of the scene.
        resolution: square camera resolution in pixels.
        render: build the renderer (False for physics-only use, e.g. expert checks without images).
    """

    views = ("image", "wrist_image")

    def __init__(self, spec: SceneSpec, resolution: int = 64, render: bool = True):
        if render:
            select_gl_backend()
        import mujoco

        self._mj = mujoco
        self.spec = spec
        self.half = {o.name: o.half for o in spec.objects}  # half-size of each object, metres
        self.resolution = resolution
        self.model = mujoco.MjModel.from_xml_string(_scene_xml(spec, resolution))
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._obj_qpos = {
            o.name: m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, o.name)]
            for o in spec.objects
        }
        self._obj_dof = {
            o.name: m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, o.name)]
            for o in spec.objects
        }
        self._pad_mocap = {
            p.name: m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, p.name)] for p in spec.pads
        }
        self._hand_mocap = m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "hand_target")]
        self._hand_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "hand")
        self._hand_qpos = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "hand")]
        self._finger_qpos = [
            m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)]
            for n in ("finger_left", "finger_right")
        ]
        self._cams = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, v) for v in self.views]
        self.target_pos = HOME.copy()
        self.target_yaw = 0.0
        self._ctx = None
        if render:
            self._init_renderer()

    def _init_renderer(self) -> None:
        mujoco = self._mj
        self._ctx = _shared_gl_context()
        self._scene = mujoco.MjvScene(self.model, maxgeom=200)
        self._opt = mujoco.MjvOption()
        self._opt.geomgroup[3] = 0  # the collision plane
        self._pert = mujoco.MjvPerturb()
        self._con = mujoco.MjrContext(self.model, mujoco.mjtFontScale.mjFONTSCALE_50)
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        r = self.resolution
        self._viewports = [mujoco.MjrRect(0, 0, r, r), mujoco.MjrRect(r, 0, r, r)]
        self._full = mujoco.MjrRect(0, 0, 2 * r, r)
        self._rgb = np.empty((r, 2 * r, 3), dtype=np.uint8)

    def close(self) -> None:
        if self._ctx is not None:
            key = _gl_key()
            if _SHARED_GL.get(key) is self._ctx:
                self._ctx.make_current()
                self._con.free()
                _release_shared_gl(key)
            # Closed from another thread (the garbage collector's): the context stays until exit.
            self._ctx = None

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter teardown (EGL/OSMesa already unloaded)
            pass

    def reset(self, objects: dict[str, np.ndarray], pads: dict[str, np.ndarray], hand: np.ndarray) -> None:
        """Place objects at ``(x, y)`` (resting on the table), pads at ``(x, y)``, the gripper at ``hand``."""
        mujoco = self._mj
        mujoco.mj_resetData(self.model, self.data)
        d = self.data
        for obj in self.spec.objects:
            a = self._obj_qpos[obj.name]
            x, y = objects[obj.name]
            d.qpos[a : a + 7] = (x, y, obj.half, 1.0, 0.0, 0.0, 0.0)
        for name, xy in pads.items():
            d.mocap_pos[self._pad_mocap[name]] = (xy[0], xy[1], 0.001)
        for a in self._finger_qpos:
            d.qpos[a] = FINGER_OPEN
        d.ctrl[:] = FINGER_OPEN
        self.target_pos = np.asarray(hand, dtype=np.float64).copy()
        self.target_yaw = 0.0
        d.mocap_pos[self._hand_mocap] = self.target_pos
        d.mocap_quat[self._hand_mocap] = _yaw_quat(0.0)
        a = self._hand_qpos
        d.qpos[a : a + 7] = (*self.target_pos, 1.0, 0.0, 0.0, 0.0)
        mujoco.mj_forward(self.model, d)

    def apply(self, action: np.ndarray) -> None:
        """One 20 Hz control step: move the mocap target by the scaled delta, set the finger targets."""
        mujoco = self._mj
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        start = self.target_pos.copy()
        start_yaw = self.target_yaw
        self.target_pos = np.clip(start + a[:3] * MAX_DELTA_POS, WORKSPACE_LOW, WORKSPACE_HIGH)
        # Only yaw is actuated: a top-down gripper with roll/pitch would need an arm's kinematics.
        self.target_yaw = float(np.clip(start_yaw + a[5] * MAX_DELTA_YAW, -np.pi / 2, np.pi / 2))
        self.data.ctrl[:] = FINGER_OPEN * (1.0 - a[6]) / 2.0
        hand = self._hand_mocap
        for k in range(1, SUBSTEPS + 1):
            # Interpolate the kinematic gripper so a grasped object is carried, not kicked.
            f = k / SUBSTEPS
            self.data.mocap_pos[hand] = start + f * (self.target_pos - start)
            self.data.mocap_quat[hand] = _yaw_quat(start_yaw + f * (self.target_yaw - start_yaw))
            mujoco.mj_step(self.model, self.data)

    def eef_pos(self) -> np.ndarray:
        return self.data.xpos[self._hand_body].copy()

    def eef_axis_angle(self) -> np.ndarray:
        out = np.zeros(3)
        self._mj.mju_quat2Vel(out, self.data.xquat[self._hand_body], 1.0)
        return out

    def eef_yaw(self) -> float:
        q = self.data.xquat[self._hand_body]
        return float(2.0 * np.arctan2(q[3], q[0]))

    def fingers(self) -> np.ndarray:
        """Finger slide positions ``(left, right)``; each ``FINGER_OPEN`` when open, 0 when shut."""
        return np.array([self.data.qpos[a] for a in self._finger_qpos])

    def object_pos(self, name: str) -> np.ndarray:
        a = self._obj_qpos[name]
        return self.data.qpos[a : a + 3].copy()

    def object_speed(self, name: str) -> float:
        a = self._obj_dof[name]
        return float(np.linalg.norm(self.data.qvel[a : a + 3]))

    def pad_pos(self, name: str) -> np.ndarray:
        return self.data.mocap_pos[self._pad_mocap[name]].copy()

    def state(self) -> np.ndarray:
        """``(8,)`` float32: eef position, eef axis-angle, finger positions (left +, right -)."""
        f = self.fingers()
        return np.array([*self.eef_pos(), *self.eef_axis_angle(), f[0], -f[1]], dtype=np.float32)

    def render(self) -> dict[str, np.ndarray]:
        """Both views, ``{view: (H, W, 3) uint8}``, drawn side by side and read back once."""
        mujoco = self._mj
        if self._ctx is None:
            raise CapfloorError("this physics was built with render=False (build it with render=True)")
        self._ctx.make_current()
        # Each env owns an offscreen framebuffer inside the shared context; bind ours.
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        for cam_id, viewport in zip(self._cams, self._viewports, strict=True):
            self._cam.fixedcamid = cam_id
            mujoco.mjv_updateScene(
                self.model,
                self.data,
                self._opt,
                self._pert,
                self._cam,
                mujoco.mjtCatBit.mjCAT_ALL,
                self._scene,
            )
            mujoco.mjr_render(viewport, self._scene, self._con)
        mujoco.mjr_readPixels(self._rgb, None, self._full, self._con)
        r = self.resolution
        # OpenGL rows start at the bottom.
        flipped = self._rgb[::-1]
        return {
            view: np.ascontiguousarray(flipped[:, i * r : (i + 1) * r]) for i, view in enumerate(self.views)
        }


if sys.platform == "darwin":  # pragma: no cover - macOS renders through CGL, which needs no library check
    os.environ.setdefault("MUJOCO_GL", "cgl")
elif "MUJOCO_GL" not in os.environ:
    # Choose now, before anything imports mujoco (which fixes its GL backend at import); a missing
    # library is reported when an env first renders, not on import.
    with contextlib.suppress(CapfloorError):
        select_gl_backend()
