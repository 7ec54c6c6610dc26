import numpy as np
import pytest
import torch


@pytest.fixture(autouse=True, scope="session")
def _own_cache(tmp_path_factory):
    """The tests keep motion2avatar's cache (and their subprocesses') out of the user's home."""
    import os

    os.environ.setdefault("MOTION2AVATAR_CACHE", str(tmp_path_factory.mktemp("cache")))


@pytest.fixture(autouse=True)
def _seeded():
    """Every test starts from the same random state: its result does not depend on which
    tests ran before it, or on luck."""
    torch.manual_seed(0)
    np.random.seed(0)
