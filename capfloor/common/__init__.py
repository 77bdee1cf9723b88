"""What every stage shares: one-line errors, registries by name, statistics, progress bars, where
datasets are, Optuna storages and the training process's memory."""

from capfloor.common.cpu_memory import retain_freed_memory
from capfloor.common.dataset_root import cached_repo_root, looks_like_repo_id, resolve_dataset_root
from capfloor.common.errors import CapfloorError
from capfloor.common.progress import Progress
from capfloor.common.registry import Registry
from capfloor.common.stats import PairedComparison, mcnemar_p, paired_comparison, wilson_interval
from capfloor.common.storage import open_storage

__all__ = [
    "CapfloorError",
    "PairedComparison",
    "Progress",
    "Registry",
    "cached_repo_root",
    "looks_like_repo_id",
    "mcnemar_p",
    "open_storage",
    "paired_comparison",
    "resolve_dataset_root",
    "retain_freed_memory",
    "wilson_interval",
]
