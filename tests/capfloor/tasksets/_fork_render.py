"""Render in a forked child: the check that a process is safe to fork after its envs closed."""

from __future__ import annotations

import multiprocessing as mp
import queue


def _render_cube(results) -> None:
    import mujoco

    model = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><light pos='0 0 1'/><geom type='box' size='.1 .1 .1' rgba='1 0 0 1'/>"
        "</worldbody></mujoco>"
    )
    try:
        with mujoco.Renderer(model, 32, 32) as renderer:
            data = mujoco.MjData(model)
            mujoco.mj_forward(model, data)
            renderer.update_scene(data)
            results.put(float(renderer.render().mean()))
    except Exception as exc:  # noqa: BLE001 - the parent reports whatever the child hit
        results.put(repr(exc))


def render_in_forked_child(timeout: float = 60.0) -> float | str:
    """The mean pixel of a cube a forked child renders with ``mujoco.Renderer``; the child's error
    as text if it raised, ``"hung"`` if it gave nothing within ``timeout`` seconds."""
    ctx = mp.get_context("fork")
    results = ctx.Queue()
    child = ctx.Process(target=_render_cube, args=(results,))
    child.start()
    try:
        return results.get(timeout=timeout)
    except queue.Empty:
        return "hung"
    finally:
        child.join(5)
        if child.is_alive():
            child.kill()
