"""The embedded tabletop suites: a MuJoCo scene (:mod:`.scene`), its scripted expert
(:mod:`.expert`) and the task set (:mod:`.taskset`, registered as ``tabletop``, ``tabletop_long``, ...)."""

from capfloor.tasksets.tabletop.taskset import (
    DEMO_STREAM,
    EVAL_STREAM,
    INIT_JITTER,
    LAYOUT_STREAM,
    SUITES,
    Subgoal,
    TabletopEnv,
    TabletopInit,
    TabletopTask,
    TabletopTaskSet,
    init_jitter,
    init_state,
    jitter_init,
    make_tabletop,
    nominal_layout,
    sample_init,
)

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
