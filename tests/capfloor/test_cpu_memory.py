"""capfloor.common.cpu_memory: freed 64 MiB buffers are served again without touching fresh pages."""

from __future__ import annotations

import subprocess
import sys

_PROBE = """
import resource, sys
import torch
from capfloor.common.cpu_memory import retain_freed_memory

if sys.argv[1] == "retain":
    assert retain_freed_memory()

def faults():
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt

def step():  # a 128 px training step's feature maps: 64 MiB of float32 each, written, then freed
    a = torch.empty(16 << 20).fill_(1.0)
    b = torch.empty(16 << 20).fill_(2.0)
    del a, b

for _ in range(30):  # the heap grows to what the step needs (aligned requests take a few steps)
    step()
before = faults()
for _ in range(5):
    step()
print((faults() - before) // 5)
"""


def _faults_per_step(mode: str) -> int:
    done = subprocess.run([sys.executable, "-c", _PROBE, mode], capture_output=True, text=True, check=True)
    return int(done.stdout.strip().splitlines()[-1])


def test_a_large_freed_buffer_is_reused_without_page_faults():
    # glibc's default maps every buffer over its threshold afresh: one fault per 4 KiB page written
    assert _faults_per_step("default") > 16000  # two 64 MiB buffers: 32,768 pages
    assert _faults_per_step("retain") < 400
