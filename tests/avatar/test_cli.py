import subprocess
import sys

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
