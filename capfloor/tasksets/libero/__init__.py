"""LIBERO and LIBERO-PRO in the real simulator: the task set (:mod:`.taskset`), its env, suites and
init states, and the scripted expert that records demos (:mod:`.expert`)."""

from capfloor.tasksets.libero.env import (
    CAMERAS,
    CONTROL_HZ,
    DEFAULT_RESOLUTION,
    NOOP_ACTION,
    NUM_WAIT_STEPS,
    LiberoEnv,
    libero_state,
    quat_to_axis_angle,
)
from capfloor.tasksets.libero.init_states import (
    DEMO_DRAWS,
    DEMO_SEED,
    DEMO_SETTLE_TOL,
    EVAL_SEED,
    N_INIT_STATES,
    demo_seed,
    eval_seed,
)
from capfloor.tasksets.libero.sim import INSTALL_HINT
from capfloor.tasksets.libero.suites import (
    PRO_PERTURBATIONS,
    STANDARD_SUITES,
    SUITE_MAX_STEPS,
    LiberoTask,
    taskset_names,
)
from capfloor.tasksets.libero.taskset import DATASET_REPO, LiberoTaskSet, find_libero_dataset, make_libero

__all__ = [
    "STANDARD_SUITES",
    "PRO_PERTURBATIONS",
    "SUITE_MAX_STEPS",
    "NUM_WAIT_STEPS",
    "NOOP_ACTION",
    "CAMERAS",
    "INSTALL_HINT",
    "DATASET_REPO",
    "LiberoTask",
    "LiberoEnv",
    "LiberoTaskSet",
    "make_libero",
    "quat_to_axis_angle",
    "libero_state",
    "find_libero_dataset",
    "taskset_names",
    "demo_seed",
    "eval_seed",
    "N_INIT_STATES",
    "CONTROL_HZ",
    "DEFAULT_RESOLUTION",
    "DEMO_SEED",
    "EVAL_SEED",
    "DEMO_DRAWS",
    "DEMO_SETTLE_TOL",
]
