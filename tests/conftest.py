import numpy as np
import pytest
import torch


@pytest.fixture(autouse=True)
def _seeded():
    """Every test starts from the same random state: its result does not depend on which
    tests ran before it, or on luck."""
    torch.manual_seed(0)
    np.random.seed(0)
