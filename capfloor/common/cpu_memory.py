"""Keep freed memory in the process: a training step at 128 px then stops paying for page faults.

glibc's malloc serves every request above its mmap threshold (at most 32 MiB on 64-bit) with a fresh
``mmap`` and returns it with ``munmap`` on free. At LIBERO's resolution (144 px images, 128 px crops,
batch 32, two views, two observation steps) a 0.54M training step's early feature maps are 64 MiB
each, so every step mapped them anew and the kernel zeroed every page on first touch: measured here
(2 threads), 527k minor page faults and 1.1 s of kernel time in a 1.4 s step. With mmap off and the
heap's top kept, the same step took 0.59 s with 6k faults. At 64 px every buffer is under the
threshold and nothing changes. Only where memory lives changes, never a value the model computes.
"""

from __future__ import annotations

import ctypes

__all__ = ["retain_freed_memory"]

_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4

_state: dict[str, bool] = {}


def retain_freed_memory() -> bool:
    """Serve large buffers from the heap and keep up to 1 GiB of freed heap in the process
    (``mallopt(M_MMAP_MAX, 0)``, ``mallopt(M_TRIM_THRESHOLD, 1 GiB)``); once per process.

    The process's resident memory then stays at its peak instead of falling between steps, which a
    training process reaches again at its next step anyway. Returns whether it took effect (False on
    a C library other than glibc)."""
    if "done" not in _state:
        try:
            libc = ctypes.CDLL("libc.so.6")
            _state["done"] = bool(libc.mallopt(_M_MMAP_MAX, 0)) and bool(
                libc.mallopt(_M_TRIM_THRESHOLD, 1 << 30)
            )
        except (OSError, AttributeError):  # not glibc
            _state["done"] = False
    return _state["done"]
