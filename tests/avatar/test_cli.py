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
