import pytest
import torch


@pytest.fixture(autouse=True, scope="session")
def _one_thread():
    # The solvers run many small ops; with 2 intra-op threads on a busy 2-core machine they
    # were measured to slow down 10-20x at random (thread contention). One thread is steady.
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
