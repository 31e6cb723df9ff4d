"""All tests run torch single-threaded, and read motion only from the repository.

Most kernels under test are many small elementwise ops; on a shared 2-core machine torch's
intra-op threads then spend more time contending than computing (measured 10-30x slower
with 2 threads under load). The previous setting is restored after each test.
"""

import pytest
import torch


@pytest.fixture(autouse=True)
def _single_thread_torch():
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


@pytest.fixture(autouse=True)
def _shipped_mocap_only(monkeypatch):
    """Tests read the repository's own clips, whatever ``IMUPOSE_MOCAP_DIR`` says outside."""
    monkeypatch.delenv("IMUPOSE_MOCAP_DIR", raising=False)
