import pytest


@pytest.fixture
def shared_fixture():
    from pathlib import Path

    path = Path(__file__).resolve().parents[2].parent / "shared" / "fixtures" / "mdm_humanml3d_results.npy"
    if not path.exists():
        pytest.skip("../shared/fixtures is absent")
    return path
