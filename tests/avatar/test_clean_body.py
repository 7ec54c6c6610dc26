"""clean on the body: its mesh for the floor and above it; the clean verb and --clean."""

import sys
from pathlib import Path

import numpy as np
import pytest

from avatar.body import BodyModel
from avatar.body.motion import clean_on_body, lowest_points, sole_heights
from avatar.cli import main
from bridge.editing.quality import quality
from bridge.formats import load_motion

sys.path.insert(0, str(Path(__file__).parents[1] / "bridge"))
from test_clean import march  # noqa: E402


@pytest.fixture(scope="module")
def body():
    return BodyModel.default()


def test_lowest_points_are_the_posed_mesh_s(body):
    m = march(seconds=1.0)
    out = body.forward(m.poses.astype(np.float32), m.trans.astype(np.float32))
    np.testing.assert_allclose(lowest_points(body)(m), out.vertices[..., 1].min(1).values.numpy(), atol=2e-6)


def test_no_vertex_below_the_floor_and_feet_on_it(body):
    m = march(drift=0.05)
    m.poses[:, 1, 0] -= 0.3 * np.exp(-((np.arange(m.num_frames) / m.fps - 1.0) / 0.2) ** 2)  # a kick down through the floor
    c, report = clean_on_body(m, body)
    low = lowest_points(body)(c)
    assert low.min() >= -1e-6
    held = report.held.any(1)
    assert held.mean() > 0.5 and low[held].mean() <= 0.005  # no floating while a foot is down
    assert quality(c, 0.0, sole_heights(body))["sliding_mm"] < quality(m, None, sole_heights(body))["sliding_mm"]


def test_clean_verb_writes_every_output_and_says_what_it_found(tmp_path, capsys):
    src = tmp_path / "march.npz"
    march(drift=0.05, lift=0.02).save(src)
    for ext in (".npz", ".bvh", ".glb"):
        assert main(["clean", str(src), str(tmp_path / f"clean{ext}")]) == 0
        assert (tmp_path / f"clean{ext}").is_file()
        assert "contacts: left foot" in capsys.readouterr().err
    cleaned = load_motion(tmp_path / "clean.npz")
    assert abs(quality(cleaned)["floor_m"]) < 0.01  # the floor put at 0
    assert main(["clean", str(src), str(tmp_path / "kept.npz"), "--keep-floor", "--no-lock", "--smooth", "off"]) == 0
    assert "floor at +0.000 m" in capsys.readouterr().err
    assert main(["convert", str(src), str(tmp_path / "c.bvh"), "--clean"]) == 0
    assert "contacts:" in capsys.readouterr().err


def test_clean_verb_refuses_bad_input_in_one_line(tmp_path, capsys):
    src = tmp_path / "march.npz"
    march().save(src)
    for argv, words in ((["clean", str(src), str(tmp_path / "o.npz"), "--floor", "0.1", "--keep-floor"], "--keep-floor"),
                        (["clean", str(src), str(tmp_path / "o.txt")], "o.txt"),
                        (["clean", str(tmp_path / "missing.npz"), str(tmp_path / "o.npz")], "missing.npz"),
                        (["clean", str(src), str(tmp_path / "o.npz"), "--floor", "nan"], "--floor")):
        try:
            code = main(argv)
        except SystemExit as e:  # argparse's own refusals
            code = e.code
        assert code == 2
        last = capsys.readouterr().err.strip().splitlines()[-1]  # argparse prints its usage above
        assert last.startswith("motion2avatar clean: error:") and words in last
    assert not (tmp_path / "o.npz").exists()


@pytest.mark.parametrize("verb", ["render", "view", "batch", "convert"])
def test_clean_flag_on_the_verbs_that_show_or_write_motions(verb, capsys):
    with pytest.raises(SystemExit):
        main([verb, "--help"])
    assert "--clean" in capsys.readouterr().out
