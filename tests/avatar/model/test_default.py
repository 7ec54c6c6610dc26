import numpy as np
import pytest

from avatar.model import default


def test_the_even_samples_are_kept_between_runs_and_read_back_unchanged(tmp_path, monkeypatch):
    monkeypatch.setenv("MOTION2AVATAR_CACHE", str(tmp_path))
    first = default.build_default_avatar(num_gaussians=2000)
    (kept,) = tmp_path.glob("even_samples_*.npz")

    def thin_again(*a, **k):
        raise AssertionError("sampled again instead of reading the cache")

    monkeypatch.setattr(default.blue_noise, "sample_surface_evenly", thin_again)
    second = default.build_default_avatar(num_gaussians=2000)
    for name in ("means", "rotations", "scales", "colors", "weights"):
        np.testing.assert_array_equal(getattr(first, name), getattr(second, name))
    # another count or seed is another result
    with pytest.raises(AssertionError, match="sampled again"):
        default.build_default_avatar(num_gaussians=2000, seed=1)
    # a damaged file is sampled again (and rewritten), not trusted
    monkeypatch.undo()
    monkeypatch.setenv("MOTION2AVATAR_CACHE", str(tmp_path))
    kept.write_bytes(b"not an npz")
    third = default.build_default_avatar(num_gaussians=2000)
    np.testing.assert_array_equal(first.means, third.means)
    assert np.load(kept)["faces"].shape == (2000,)


def test_an_unwritable_cache_costs_only_time(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv("MOTION2AVATAR_CACHE", str(blocker / "cache"))  # cannot be made
    assert default.build_default_avatar(num_gaussians=2000).means.shape == (2000, 3)
