"""Model tests run torch on one intra-op thread.

On the shared 2-core machine two threads stall at every parallel-region barrier whenever another
process holds a core (measured: the model tests take 45 s instead of 7 s).
"""

import pytest
import torch


@pytest.fixture(autouse=True)
def _one_torch_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
