"""Fixtures shared by the tests of ``sg``."""

import pytest
import torch


@pytest.fixture(autouse=True)
def _one_thread():
    """Single-threaded torch: faster and steadier on a shared 2-core machine."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
