"""minerva_models tests run their tiny models on one thread: at these sizes a second thread only adds
synchronisation cost, and the machine's cores are shared with other test processes."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(autouse=True)
def _one_torch_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
