import subprocess
import sys

import numpy as np
import pytest

from avatar.cli import main


def test_help_and_version(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    assert "motion2avatar" in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.startswith("motion2avatar 0.")


def test_fit_help_says_how_many_views_an_iteration_takes(capsys):
    from avatar.fit.train import VIEWS_PER_ITERATION

    with pytest.raises(SystemExit):
        main(["fit", "--help"])
    assert f"each on {VIEWS_PER_ITERATION} views of one frame" in " ".join(capsys.readouterr().out.split())


def test_unknown_verb_is_a_user_error(capsys):
    with pytest.raises(SystemExit) as e:
        main(["no-such-verb"])
    assert e.value.code == 2
    assert "no-such-verb" in capsys.readouterr().err


def test_console_script_module_runs():
    out = subprocess.run([sys.executable, "-m", "avatar.cli", "--version"], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.startswith("motion2avatar")


def test_convert_and_info(tmp_path, capsys):
    import numpy as np

    from bridge.skeleton import NEUTRAL_REST_JOINTS

    joints = NEUTRAL_REST_JOINTS[None, :22] + np.linspace(0, 1, 10)[:, None, None] * [0, 0, 1]
    np.save(tmp_path / "walk.npy", joints)
    assert main(["convert", str(tmp_path / "walk.npy"), str(tmp_path / "walk.bvh"), "--fps", "40"]) == 0
    assert "19 frames at 40 fps" in capsys.readouterr().out
    assert main(["info", str(tmp_path / "walk.bvh")]) == 0
    assert '"frames": 19' in capsys.readouterr().out


def test_convert_user_errors_exit_2(tmp_path, capsys):
    assert main(["convert", str(tmp_path / "none.npy"), str(tmp_path / "x.bvh")]) == 2
    assert "none.npy: no such file" in capsys.readouterr().err
    import numpy as np

    np.save(tmp_path / "j.npy", np.zeros((3, 22, 3)) + np.arange(22)[None, :, None])
    assert main(["convert", str(tmp_path / "j.npy"), str(tmp_path / "x.mp4")]) == 2
    assert "cannot write extension '.mp4'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["convert", "a", "b", "--fps", "-3"])
    assert e.value.code == 2


FAST = ["--size", "32", "--gaussians", "1000", "--fps", "2"]


@pytest.fixture
def two_frames(tmp_path):
    import numpy as np

    from bridge.skeleton import NEUTRAL_REST_JOINTS

    path = tmp_path / "m.npy"
    np.save(path, NEUTRAL_REST_JOINTS[None, :22] + np.linspace(0, 0.1, 2)[:, None, None])
    return path


def test_render_never_deletes_user_files(tmp_path, two_frames, capsys, monkeypatch):
    """#16: rendering into a folder holding user files, the current folder, or onto a file."""
    v = tmp_path / "v"
    v.mkdir()
    (v / "thesis.txt").write_text("keep")
    motion = v / "m.npy"
    motion.write_bytes(two_frames.read_bytes())
    assert main(["render", str(motion), "--out", str(v)] + FAST) == 2
    assert "did not write" in capsys.readouterr().err
    monkeypatch.chdir(v)
    assert main(["render", "m.npy", "--out", "."] + FAST) == 2
    readme = tmp_path / "README"
    readme.write_text("notes")
    assert main(["render", str(two_frames), "--out", str(readme)] + FAST) == 2
    assert sorted(p.name for p in v.iterdir()) == ["m.npy", "thesis.txt"]
    assert (v / "thesis.txt").read_text() == "keep" and readme.read_text() == "notes"
    # a folder of frames rendered earlier is ours to replace; a video never replaces a folder
    frames = tmp_path / "frames"
    assert main(["render", str(two_frames), "--out", str(frames)] + FAST) == 0
    assert main(["render", str(two_frames), "--out", str(frames)] + FAST) == 0
    assert sorted(p.name for p in frames.iterdir()) == [".motion2avatar", "000000.png"]
    (tmp_path / "clip.mp4").mkdir()
    assert main(["render", str(two_frames), "--out", str(tmp_path / "clip.mp4")] + FAST) == 2
    assert not [p for p in tmp_path.rglob(".*") if p.name != ".motion2avatar"]


def test_outputs_on_top_of_inputs_are_refused(tmp_path, two_frames, capsys):
    bvh = tmp_path / "x.bvh"
    assert main(["convert", str(two_frames), str(bvh)]) == 0
    before = bvh.read_bytes()
    assert main(["convert", str(bvh), str(bvh)]) == 2
    assert "is the input" in capsys.readouterr().err
    assert bvh.read_bytes() == before
    assert main(["render", str(two_frames), "--out", str(two_frames)] + FAST) == 2
    assert main(["mesh", str(bvh), "--out", str(tmp_path / "meshes")]) == 0
    (tmp_path / "meshes" / "notes.txt").write_text("mine")
    assert main(["mesh", str(bvh), "--out", str(tmp_path / "meshes")]) == 2


def test_read_only_or_full_destinations_are_one_line_errors(tmp_path, capsys, monkeypatch):
    """EROFS / ENOSPC while writing: exit 2 with the path and the reason, no traceback, no
    leftovers."""
    import errno
    import os

    import numpy as np

    from bridge import outputs
    from bridge.skeleton import NEUTRAL_REST_JOINTS

    np.save(tmp_path / "j.npy", NEUTRAL_REST_JOINTS[None, :22].repeat(2, 0))
    for code in (errno.EROFS, errno.ENOSPC):
        def refuse(*args, **kw):
            raise OSError(code, os.strerror(code), str(tmp_path / "out.bvh"))

        monkeypatch.setattr(outputs, "publish", refuse)
        assert main(["convert", str(tmp_path / "j.npy"), str(tmp_path / "out.bvh")]) == 2
        err = capsys.readouterr().err
        assert "out.bvh" in err and os.strerror(code) in err and "Traceback" not in err
        assert sorted(p.name for p in tmp_path.iterdir()) == ["j.npy"]


def test_the_command_sets_thread_settings_before_torch_loads(tmp_path):
    """As a command, motion2avatar sets OMP_WAIT_POLICY=PASSIVE before torch is imported (an
    OpenMP setting read once, at load), unless the environment says otherwise."""
    import os

    import numpy as np

    from bridge.skeleton import NEUTRAL_REST_JOINTS

    np.save(tmp_path / "j.npy", NEUTRAL_REST_JOINTS[None, :22].repeat(2, 0))
    code = ("import os, sys; from avatar.cli import main; main(['info', sys.argv[1]]); "
            "print(os.environ.get('OMP_WAIT_POLICY'))")
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "j.npy")], env=env, capture_output=True,
                         text=True, check=True).stdout
    assert out.split()[-1] == "PASSIVE"
    env["OMP_WAIT_POLICY"] = "ACTIVE"
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "j.npy")], env=env, capture_output=True,
                         text=True, check=True).stdout
    assert out.split()[-1] == "ACTIVE"


def test_the_parsers_floors_are_the_renderers():
    import avatar.cli
    import avatar.render

    assert avatar.cli.FLOORS == avatar.render.FLOORS


def test_each_verb_is_found_by_its_name():
    """A verb's handler is cmd_VERB in the module of its family, and no CLI module outgrows a
    reader's view (300 lines)."""
    import argparse
    from pathlib import Path

    import avatar.cli
    from avatar.cli import build_parser

    verbs = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    for verb, parser in verbs.choices.items():
        run = parser.get_default("run")
        assert run.__name__ == "cmd_" + verb.replace("-", "_") and run.__module__.startswith("avatar.cli.")
    for module in Path(avatar.cli.__file__).parent.glob("*.py"):
        assert len(module.read_text().splitlines()) <= 300, module


def test_edit_writes_what_convert_writes_and_names_its_errors(tmp_path, capsys):
    from bridge.editing.edit import mirror
    from bridge.formats import load_motion, save_motion
    from bridge.motion import Motion

    rng = np.random.default_rng(0)
    m = Motion(poses=0.2 * rng.standard_normal((40, 24, 3)), trans=0.1 * rng.standard_normal((40, 3)), fps=20.0)
    save_motion(m, tmp_path / "m.npz")
    assert main(["edit", str(tmp_path / "m.npz"), str(tmp_path / "e.npz"), "--mirror", "--trim", "5:25"]) == 0
    back, ref = load_motion(tmp_path / "e.npz"), mirror(load_motion(tmp_path / "m.npz"))
    np.testing.assert_allclose(back.joints(), ref.joints()[5:25], atol=1e-6)
    assert main(["edit", str(tmp_path / "m.npz"), str(tmp_path / "x.npz")]) == 2
    assert "nothing to do" in capsys.readouterr().err
    assert main(["edit", str(tmp_path / "m.npz"), str(tmp_path / "x.npz"), "--trim", "30:90"]) == 2
    assert "the clip has 40 frames" in capsys.readouterr().err and not (tmp_path / "x.npz").exists()


def test_info_quality_reports_the_flaws(tmp_path, capsys):
    import json

    from bridge.formats import save_motion
    from bridge.motion import Motion

    m = Motion(poses=np.zeros((30, 24, 3)), trans=np.c_[np.zeros(30), np.zeros(30), np.linspace(0, 1.5, 30)], fps=20.0)
    save_motion(m, tmp_path / "glide.npz")
    assert main(["info", str(tmp_path / "glide.npz"), "--quality"]) == 0
    q = json.loads(capsys.readouterr().out)["quality"]
    assert q["skating_ratio"] > 0.8 and q["sliding_mm"] > 50  # a body gliding 1 m/s on its feet
