"""Fixtures of the core tests (no pydrake)."""

import pytest


@pytest.fixture(scope="module")
def one_torch_thread():
    """Tiny models train faster on one thread (much faster on a busy machine): a module that
    trains them asks for it with ``pytestmark = pytest.mark.usefixtures("one_torch_thread")``."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
