"""``tabletop``: the embedded default task set, four MuJoCo suites that mirror LIBERO's four kinds.

- ``tabletop_spatial``: three identical red cubes and a plate; the task names the cube by where it is
  (left, middle, right, nearest, farthest).
- ``tabletop_object``: five different objects and a plate; the task names the object to move.
- ``tabletop_goal``: one scene (a red and a green cube, a blue and a yellow pad), five goals; only the
  task id tells them apart.
- ``tabletop_long``: the goal scene with two-stage tasks that chain subgoals.

Every task runs the same interface as LIBERO: views ``("image", "wrist_image")`` at 64 px, an 8-D
state (eef position, axis-angle, two finger positions), a 7-D action in [-1, 1] (delta position,
delta rotation of which only yaw acts, gripper -1 open / +1 close), 20 Hz control, success from a goal
predicate, 50 fixed evaluation init states per task and a separate stream of demo init states.
A full action moves the gripper target 3 cm and turns it 0.15 rad per step; the hand follows the
target through a soft weld, so the observed eef position lags it by up to about a centimetre.
The scripted expert needs about 33 steps for one pick-and-place and about 70 for a long task; the
step limits are 80 and 150.

As in LIBERO, each task has a nominal layout (the goal suite shares one scene; every other task has
its own, drawn once from the scene's wide distribution, which for the spatial suite keeps the relation
the instruction names), and its init states move every object and pad by up to 1.5 cm around it and
the gripper start by up to 2 cm. Init states are regenerated from
``(seed, task_id, stream, index)``, so they need no stored files and evaluation states never coincide
with demo states (different streams of the same generator).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from capfloor.common.errors import CapfloorError
from capfloor.tasksets.base import OBS_STATE, Task, TaskSetBase, image_key
from capfloor.tasksets.registry import register_taskset
from capfloor.tasksets.tabletop.scene import CONTROL_HZ, HOME, ObjectSpec, PadSpec, SceneSpec, TabletopPhysics

__all__ = [
    "SUITES",
    "EVAL_STREAM",
    "DEMO_STREAM",
    "LAYOUT_STREAM",
    "INIT_JITTER",
    "init_jitter",
    "nominal_layout",
    "jitter_init",
    "init_state",
    "sample_init",
    "Subgoal",
    "TabletopInit",
    "TabletopTask",
    "TabletopEnv",
    "TabletopTaskSet",
    "make_tabletop",
]

SUITES = ("tabletop_spatial", "tabletop_object", "tabletop_goal", "tabletop_long")
EVAL_STREAM, DEMO_STREAM, LAYOUT_STREAM = 0, 1, 2
# Like LIBERO, every task has a nominal layout and its init states vary objects and pads around it
# within a few centimetres; a task's scene is learnt from its demos, not inferred from scratch.
INIT_JITTER = 0.015  # metres, in x and in y
# The object suite asks which object to move, not how precisely: its cylinders, squeezed out along x
# by an off-centre grasp, would otherwise make the jitter's edge the test.
SUITE_JITTER = {"tabletop_object": 0.01}
HAND_JITTER = np.array([0.02, 0.02, 0.01])  # gripper start, metres in x, y, z
_SHARED_LAYOUT_KEY = 1000
DEFAULT_SEED = 0
OBJECT_LOW, OBJECT_HIGH = (-0.14, -0.19), (0.16, 0.19)  # object centres (x, y), metres
PAD_LOW, PAD_HIGH = (-0.06, -0.17), (0.16, 0.17)
# The open fingers reach 5.9 cm either side of the grasped object's centre along y: objects closer
# than this would be struck while grasping a neighbour.
OBJECT_GAP = 0.09
PAD_OBJECT_GAP = 0.085  # objects start off the pads
PAD_GAP = 0.14
# Fingers closing along y squeeze a round object out along x when they grip it off centre: a 2 cm
# cylinder is lost beyond 1 cm of grasp error, where a 2 cm cube holds at 2 cm. At 2.5 cm the
# cylinders forgive a 1.5-2 cm error (benchmarks/tabletop_grasp_tolerance.py).
CYLINDER_HALF = 0.025
MAX_STEPS = {"tabletop_spatial": 80, "tabletop_object": 80, "tabletop_goal": 80, "tabletop_long": 150}

RED = (0.9, 0.12, 0.1, 1.0)
GREEN = (0.1, 0.75, 0.15, 1.0)
BLUE = (0.12, 0.25, 0.95, 1.0)
YELLOW = (0.95, 0.85, 0.1, 1.0)
MAGENTA = (0.85, 0.1, 0.8, 1.0)
WHITE = (0.95, 0.95, 0.95, 1.0)

_SCENES = {
    "spatial": SceneSpec(
        objects=tuple(ObjectSpec(f"cube_{i}", "box", RED) for i in range(3)),
        pads=(PadSpec("plate", WHITE),),
    ),
    "object": SceneSpec(
        objects=(
            ObjectSpec("red_cube", "box", RED),
            ObjectSpec("green_cube", "box", GREEN),
            ObjectSpec("blue_cylinder", "cylinder", BLUE, half=CYLINDER_HALF),
            ObjectSpec("yellow_cube", "box", YELLOW),
            ObjectSpec("magenta_cylinder", "cylinder", MAGENTA, half=CYLINDER_HALF),
        ),
        pads=(PadSpec("plate", WHITE),),
    ),
    "goal": SceneSpec(
        objects=(ObjectSpec("red_cube", "box", RED), ObjectSpec("green_cube", "box", GREEN)),
        pads=(PadSpec("blue_pad", BLUE), PadSpec("yellow_pad", YELLOW)),
    ),
}


@dataclass(frozen=True)
class Subgoal:
    """Move ``obj`` onto pad ``onto`` or on top of object ``onto`` (``stack=True``), offset by ``offset``."""

    obj: str
    onto: str
    stack: bool = False
    offset: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True)
class TabletopTask(Task):
    """A :class:`Task` plus its scene and the subgoals that must all hold at once for success."""

    scene: str = "goal"
    subgoals: tuple[Subgoal, ...] = field(default_factory=tuple)
    layout: str = "free"  # spatial tasks: which relation the target cube (``cube_0``) satisfies


@dataclass(frozen=True)
class TabletopInit:
    """One init state: object and pad ``(x, y)`` positions and the gripper start ``(x, y, z)``."""

    objects: dict[str, np.ndarray]
    pads: dict[str, np.ndarray]
    hand: np.ndarray


def _tasks() -> list[TabletopTask]:
    specs: list[tuple[str, str, str, tuple[Subgoal, ...], str]] = []
    spatial = [
        ("left", "pick up the leftmost red cube and place it on the plate"),
        ("middle", "pick up the middle red cube and place it on the plate"),
        ("right", "pick up the rightmost red cube and place it on the plate"),
        ("nearest", "pick up the red cube nearest to you and place it on the plate"),
        ("farthest", "pick up the red cube farthest from you and place it on the plate"),
    ]
    for layout, text in spatial:
        specs.append(
            ("tabletop_spatial", f"{layout}_cube_to_plate", text, (Subgoal("cube_0", "plate"),), layout)
        )
    for obj in _SCENES["object"].objects:
        words = obj.name.replace("_", " ")
        specs.append(
            (
                "tabletop_object",
                f"{obj.name}_to_plate",
                f"put the {words} on the plate",
                (Subgoal(obj.name, "plate"),),
                "free",
            )
        )
    goal = [
        ("red_to_blue", "put the red cube on the blue pad", (Subgoal("red_cube", "blue_pad"),)),
        ("red_to_yellow", "put the red cube on the yellow pad", (Subgoal("red_cube", "yellow_pad"),)),
        ("green_to_blue", "put the green cube on the blue pad", (Subgoal("green_cube", "blue_pad"),)),
        ("green_to_yellow", "put the green cube on the yellow pad", (Subgoal("green_cube", "yellow_pad"),)),
        (
            "red_on_green",
            "stack the red cube on the green cube",
            (Subgoal("red_cube", "green_cube", stack=True),),
        ),
    ]
    for name, text, subgoals in goal:
        specs.append(("tabletop_goal", name, text, subgoals, "free"))
    long = [
        (
            "red_blue_then_green_yellow",
            "put the red cube on the blue pad and then the green cube on the yellow pad",
            (Subgoal("red_cube", "blue_pad"), Subgoal("green_cube", "yellow_pad")),
        ),
        (
            "green_blue_then_red_yellow",
            "put the green cube on the blue pad and then the red cube on the yellow pad",
            (Subgoal("green_cube", "blue_pad"), Subgoal("red_cube", "yellow_pad")),
        ),
        (
            "red_blue_then_green_on_red",
            "put the red cube on the blue pad and then stack the green cube on it",
            (Subgoal("red_cube", "blue_pad"), Subgoal("green_cube", "red_cube", stack=True)),
        ),
        (
            "green_yellow_then_red_on_green",
            "put the green cube on the yellow pad and then stack the red cube on it",
            (Subgoal("green_cube", "yellow_pad"), Subgoal("red_cube", "green_cube", stack=True)),
        ),
        # Each second stage goes somewhere the first did not. A former "both cubes onto the yellow pad"
        # task (side by side, 2.8 cm off its centre) left a scene after its first stage that looked
        # done: the 0.54M policy placed red and then hovered over it (5/50 with 50 demos per task).
        (
            "red_yellow_then_green_blue",
            "put the red cube on the yellow pad and then the green cube on the blue pad",
            (Subgoal("red_cube", "yellow_pad"), Subgoal("green_cube", "blue_pad")),
        ),
    ]
    for name, text, subgoals in long:
        specs.append(("tabletop_long", name, text, subgoals, "free"))
    tasks = []
    for task_id, (suite, name, text, subgoals, layout) in enumerate(specs):
        scene = suite.removeprefix("tabletop_")
        scene = "goal" if scene == "long" else scene
        tasks.append(
            TabletopTask(
                task_id=task_id,
                suite=suite,
                name=name,
                instruction=text,
                max_steps=MAX_STEPS[suite],
                scene=scene,
                subgoals=subgoals,
                layout=layout,
            )
        )
    return tasks


def _far_enough(p: np.ndarray, others: list[np.ndarray], gap: float) -> bool:
    return all(np.linalg.norm(p - q) >= gap for q in others)


def _sample_free(
    rng: np.random.Generator, n: int, low, high, placed: list[np.ndarray], gap: float
) -> list[np.ndarray]:
    out: list[np.ndarray] = []
    for _ in range(n):
        for _attempt in range(1000):
            p = rng.uniform(low, high)
            if _far_enough(p, placed + out, gap):
                break
        else:  # pragma: no cover - the regions are sized so that this cannot happen
            raise RuntimeError("init-state sampler found no free spot")
        out.append(p)
    return out


def _spaced(rng: np.random.Generator, n: int, low: float, high: float, gap: float) -> np.ndarray:
    """``n`` sorted values in [low, high], consecutive gaps at least ``gap`` (uniform over such sets)."""
    slack = (high - low) - gap * (n - 1)
    u = np.sort(rng.uniform(0.0, slack, size=n))
    return low + u + gap * np.arange(n)


def sample_init(task: TabletopTask, rng: np.random.Generator) -> TabletopInit:
    """Draw one init state for ``task`` (object layout, pad positions, gripper start)."""
    hand = HOME + rng.uniform([-0.03, -0.05, -0.02], [0.03, 0.05, 0.02])
    if task.scene == "spatial":
        ys = _spaced(rng, 3, -0.17, 0.17, 0.09)  # ascending: right to left
        xs = _spaced(rng, 3, -0.15, 0.03, 0.065)  # ascending: near to far
        order_x = rng.permutation(3)
        cubes = [np.array([xs[order_x[i]], ys[i]]) for i in range(3)]
        by_y = list(np.argsort([c[1] for c in cubes]))  # right .. left
        by_x = list(np.argsort([c[0] for c in cubes]))  # near .. far
        target = {
            "left": by_y[2],
            "middle": by_y[1],
            "right": by_y[0],
            "nearest": by_x[0],
            "farthest": by_x[2],
        }[task.layout]
        rest = [c for i, c in enumerate(cubes) if i != target]
        rest = [rest[i] for i in rng.permutation(2)]
        objects = {"cube_0": cubes[target], "cube_1": rest[0], "cube_2": rest[1]}
        plate = np.array([rng.uniform(0.12, 0.17), rng.uniform(-0.12, 0.12)])
        return TabletopInit(objects=objects, pads={"plate": plate}, hand=hand)
    spec = _SCENES[task.scene]
    pad_xy = _sample_free(rng, len(spec.pads), PAD_LOW, PAD_HIGH, [], PAD_GAP)
    obj_xy: list[np.ndarray] = []
    for _ in spec.objects:
        for _attempt in range(1000):
            p = rng.uniform(OBJECT_LOW, OBJECT_HIGH)
            if _far_enough(p, obj_xy, OBJECT_GAP) and _far_enough(p, pad_xy, PAD_OBJECT_GAP):
                break
        else:  # pragma: no cover - the regions are sized so that this cannot happen
            raise RuntimeError("init-state sampler found no free spot")
        obj_xy.append(p)
    return TabletopInit(
        objects={o.name: xy for o, xy in zip(spec.objects, obj_xy, strict=True)},
        pads={p.name: xy for p, xy in zip(spec.pads, pad_xy, strict=True)},
        hand=hand,
    )


def _layout_key(task: TabletopTask) -> int:
    """Which nominal layout a task uses: the goal suite shares one scene (as LIBERO-Goal does), every
    other task has its own."""
    return _SHARED_LAYOUT_KEY if task.suite == "tabletop_goal" else task.task_id


def nominal_layout(task: TabletopTask, seed: int = DEFAULT_SEED) -> TabletopInit:
    """The task's nominal layout, drawn once from the wide scene distribution (:func:`sample_init`)."""
    return sample_init(task, np.random.default_rng([seed, _layout_key(task), LAYOUT_STREAM, 0]))


def _relations_hold(task: TabletopTask, objects: dict[str, np.ndarray]) -> bool:
    if task.scene != "spatial":
        return True
    target, others = objects["cube_0"], [objects["cube_1"], objects["cube_2"]]
    ys, xs = [o[1] for o in others], [o[0] for o in others]
    return {
        "left": target[1] > max(ys),
        "right": target[1] < min(ys),
        "middle": min(ys) < target[1] < max(ys),
        "nearest": target[0] < min(xs),
        "farthest": target[0] > max(xs),
    }[task.layout]


def init_jitter(task: TabletopTask) -> float:
    """How far (metres, in x and in y) the task's init states move objects and pads off its nominal layout."""
    return SUITE_JITTER.get(task.suite, INIT_JITTER)


def jitter_init(task: TabletopTask, nominal: TabletopInit, rng: np.random.Generator) -> TabletopInit:
    """``nominal`` with every object and pad moved by up to :func:`init_jitter` in x and y.

    Rejection-sampled so that objects stay clear of each other and of the pads (gaps 1 cm looser than
    the nominal layout's) and a spatial task's target cube keeps the relation its instruction names.
    """
    hand = HOME + rng.uniform(-HAND_JITTER, HAND_JITTER)
    jitter = init_jitter(task)
    for _attempt in range(200):
        objects = {k: v + rng.uniform(-jitter, jitter, 2) for k, v in nominal.objects.items()}
        pads = {k: v + rng.uniform(-jitter, jitter, 2) for k, v in nominal.pads.items()}
        obj, pad = list(objects.values()), list(pads.values())
        ok = all(_far_enough(o, obj[:i], OBJECT_GAP - 0.01) for i, o in enumerate(obj))
        ok = ok and all(_far_enough(p, pad[:i], PAD_GAP - 0.01) for i, p in enumerate(pad))
        ok = ok and all(_far_enough(o, pad, PAD_OBJECT_GAP - 0.01) for o in obj)
        if ok and _relations_hold(task, objects):
            return TabletopInit(objects=objects, pads=pads, hand=hand)
    return TabletopInit(objects=dict(nominal.objects), pads=dict(nominal.pads), hand=hand)


def init_state(
    task: TabletopTask, index: int, stream: int = EVAL_STREAM, seed: int = DEFAULT_SEED
) -> TabletopInit:
    """Init state ``index`` of ``task`` in ``stream`` (0 evaluation, 1 demos), the same on every machine:
    the task's nominal layout with objects and pads jittered by up to :func:`init_jitter`."""
    rng = np.random.default_rng([seed, task.task_id, stream, index])
    return jitter_init(task, nominal_layout(task, seed), rng)


class TabletopEnv:
    """Closed-loop env for one tabletop task (the :class:`capfloor.tasksets.base.Env` protocol).

    ``reset(i)`` places the scene in evaluation init state ``i``; ``reset(i, stream=DEMO_STREAM)`` in demo
    state ``i``. ``step`` returns ``(obs, success, done)``; ``done`` is success or the step limit.
    """

    def __init__(
        self, task: TabletopTask, resolution: int = 64, seed: int = DEFAULT_SEED, render: bool = True
    ):
        self.task = task
        self.seed = seed
        self.render_images = render
        self.physics = TabletopPhysics(_SCENES[task.scene], resolution=resolution, render=render)
        self.steps = 0
        self.init: TabletopInit | None = None

    def reset(self, init_index: int, stream: int = EVAL_STREAM) -> dict[str, np.ndarray]:
        self.init = init_state(self.task, init_index, stream=stream, seed=self.seed)
        self.physics.reset(self.init.objects, self.init.pads, self.init.hand)
        self.steps = 0
        return self.observe()

    def reset_demo(self, index: int) -> dict[str, np.ndarray]:
        """Reset to demo init state ``index`` (a stream disjoint from the evaluation states)."""
        return self.reset(index, stream=DEMO_STREAM)

    def observe(self) -> dict[str, np.ndarray]:
        obs = {OBS_STATE: self.physics.state()}
        if self.render_images:
            for view, img in self.physics.render().items():
                obs[image_key(view)] = img
        return obs

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], bool, bool]:
        self.physics.apply(action)
        self.steps += 1
        success = self.success()
        done = success or self.steps >= self.task.max_steps
        return self.observe(), success, done

    def subgoal_done(self, goal: Subgoal) -> bool:
        """Whether ``goal`` holds now: the object rests at its target and the gripper has let go."""
        p = self.physics
        obj = p.object_pos(goal.obj)
        half = p.half
        if goal.stack:
            below = p.object_pos(goal.onto)
            centred = np.linalg.norm(obj[:2] - below[:2]) < 0.025
            resting = -0.005 < obj[2] - below[2] - half[goal.onto] - half[goal.obj] < 0.01
        else:
            target = p.pad_pos(goal.onto)[:2] + np.asarray(goal.offset)
            radius = next(pad.radius for pad in p.spec.pads if pad.name == goal.onto)
            centred = np.linalg.norm(obj[:2] - p.pad_pos(goal.onto)[:2]) < radius - 0.01
            centred = centred and np.linalg.norm(obj[:2] - target) < radius
            resting = obj[2] < half[goal.obj] + 0.01
        # holding a 2 cm cube leaves each finger at ~0.018, a 2.5 cm cylinder at ~0.023
        released = bool(np.all(p.fingers() > 0.03))
        return bool(centred and resting and released and p.object_speed(goal.obj) < 0.05)

    def success(self) -> bool:
        return all(self.subgoal_done(g) for g in self.task.subgoals)

    def close(self) -> None:
        self.physics.close()


class TabletopTaskSet(TaskSetBase):
    """The tabletop task set, or one of its suites (the :class:`capfloor.tasksets.base.TaskSet` protocol).

    Args:
        suites: suite names to include, in order; all four by default. Task ids stay global (the
            suite's position in the full set) only when all suites are included; a single suite is
            numbered from 0, as a LIBERO suite is.
        tasks: optional task names to keep (``--task``), validated against the suites' tasks.
        seed: init-state seed; evaluation and demo states are different streams of it.

    ``dataset`` is ``data/<name>`` (``data/tabletop`` for the full set), recorded on first use.
    """

    views = ("image", "wrist_image")
    state_dim = 8
    action_dim = 7
    resolution = 64
    fps = CONTROL_HZ
    n_init_states = 50
    # 2: 2.5 cm cylinders and a 1 cm init jitter in the object suite (1: 2 cm, 1.5 cm).
    version = 2

    def __init__(
        self, suites: tuple[str, ...] | list[str] | None = None, tasks=None, seed: int = DEFAULT_SEED
    ):
        suites = tuple(suites) if suites else SUITES
        bad = [s for s in suites if s not in SUITES]
        if bad:
            raise CapfloorError(f"unknown tabletop suite {bad[0]!r} (valid: {', '.join(SUITES)})")
        self.suites = suites
        self.seed = seed
        self.name = "tabletop" if suites == SUITES else "+".join(suites)
        # Relative to the working directory, as the default study's train.dataset is: `capfloor search`
        # and `capfloor train` record the demos there on first use (capfloor.demos.default_demos_study).
        self.dataset = f"data/{self.name}"
        chosen = [t for t in _tasks() if t.suite in suites]
        if tasks:
            names = [t.name for t in chosen]
            bad = [n for n in tasks if n not in names]
            if bad:
                raise CapfloorError(f"unknown task {bad[0]!r} in {self.name} (valid: {', '.join(names)})")
            chosen = [t for t in chosen if t.name in tasks]
        self.tasks = [TabletopTask(**{**t.__dict__, "task_id": i}) for i, t in enumerate(chosen)]

    def make_env(self, task: Task, resolution: int | None = None, render: bool = True) -> TabletopEnv:
        if not isinstance(task, TabletopTask) or task not in self.tasks:
            raise CapfloorError(f"task {task.name!r} is not part of {self.name} (use one of its .tasks)")
        # Init states are keyed by the task's position in the full set so that a suite alone and the
        # full set reset a task to the same states.
        full_id = next(t.task_id for t in _tasks() if t.name == task.name and t.suite == task.suite)
        keyed = TabletopTask(**{**task.__dict__, "task_id": full_id})
        return TabletopEnv(keyed, resolution=resolution or self.resolution, seed=self.seed, render=render)

    def make_expert(self, env: TabletopEnv, noise: float = 0.0, seed: int = 0):
        """A scripted expert on privileged state; ``noise`` > 0 perturbs its executed actions."""
        from capfloor.tasksets.tabletop.expert import TabletopExpert

        return TabletopExpert(env, noise=noise, seed=seed)

    def available(self) -> tuple[bool, str]:
        try:
            from capfloor.tasksets.tabletop.scene import select_gl_backend

            backend = select_gl_backend()
        except CapfloorError as exc:
            return False, str(exc)
        return True, f"embedded MuJoCo (MUJOCO_GL={backend}); record demos with `capfloor demos`"


def make_tabletop(suites=None, tasks=None, seed: int = DEFAULT_SEED) -> TabletopTaskSet:
    return TabletopTaskSet(suites=suites, tasks=tasks, seed=seed)


register_taskset("tabletop", make_tabletop)
for _suite in SUITES:
    register_taskset(_suite, lambda s=_suite: make_tabletop(suites=(s,)))
