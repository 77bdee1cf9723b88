"""The process's EGL display, held by every renderer of both task sets and reset when the last closes.

Two libraries open the display: ``mujoco.egl`` (tabletop's contexts, any ``mujoco.Renderer``)
initialises it when it is imported, and robosuite's ``egl_context`` (LIBERO's cameras) when its first
env renders. Mesa hands both the same display of the device, so terminating it for one breaks the
other: after a LIBERO env closed and terminated "its" display, a tabletop render in the same process
failed ("Default framebuffer is not complete"), and a ``mujoco.Renderer`` in a forked child failed
with ``EGL_NOT_INITIALIZED``. That is why the test order mattered.

Mesa's software rasteriser starts threads once a context has rendered, and a process forked while
they exist hangs on its first render in the child. A display that was terminated and initialised
again has none, and a child forked then renders (both measured with llvmpipe).

So every renderer :func:`hold` s the display while it lives and :func:`release` s it when it closes.
When the last one lets go, the display is reset: the closed contexts are freed, and the display is
terminated (Mesa's threads go with it) and initialised again in place, since both modules keep the
handle they opened. An env closed and made anew costs about 30 ms more for it (tabletop, AVX2 host).
Renderers that capfloor did not make are not counted: close your own ``mujoco.Renderer`` before
capfloor's last env closes. A forked child starts with no holders: its parent's renderers are not
its own.
"""

from __future__ import annotations

import contextlib
import gc
import os
import sys

__all__ = ["hold", "holders", "release"]

_MUJOCO_EGL = "mujoco.egl"
_ROBOSUITE_EGL = "robosuite.renderers.context.egl_context"

_holders = 0


def hold() -> None:
    """Count one more live renderer (call it before the renderer's context is made)."""
    global _holders
    _holders += 1


def release() -> None:
    """Count one renderer fewer (after its context is freed); the last one resets the display."""
    global _holders
    _holders = max(0, _holders - 1)
    if _holders == 0:
        _reset_display()


def holders() -> int:
    """How many of capfloor's renderers hold the display in this process."""
    return _holders


def _forget_parent_holders() -> None:
    global _holders
    _holders = 0


os.register_at_fork(after_in_child=_forget_parent_holders)


def _reset_display() -> None:
    displays = {}
    for name in (_MUJOCO_EGL, _ROBOSUITE_EGL):
        module = sys.modules.get(name)
        display = getattr(module, "EGL_DISPLAY", None)
        if display is not None:
            displays[name] = (module.EGL, display)
    if not displays:
        return  # EGL was never opened (OSMesa, or no camera yet)
    if _ROBOSUITE_EGL in displays:
        gc.collect()  # robosuite frees a closed env's context when it is collected; before the reset
    with contextlib.suppress(Exception):  # a display torn down at interpreter exit
        for egl, display in displays.values():
            egl.eglTerminate(display)
        # Initialised again in place: both modules open their display once and keep it (each
        # registers an eglTerminate at exit when it does).
        for egl, display in displays.values():
            egl.eglInitialize(display, None, None)
