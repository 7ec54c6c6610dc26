"""Outputs never replace or delete what the tool did not write; temporaries never outlive a run."""

from __future__ import annotations

import os
import subprocess
import sys
import threading

import pytest

from bridge.errors import OutputError
from bridge.outputs import (MARKER, atomic_folder, atomic_output, check_file_target, check_folder_target,
                            publish, sweep_temporaries, temp_path)


def frame(name):
    return name.endswith(".png") and name[:-4].isdigit()


def test_file_output_replaces_a_file_never_a_folder(tmp_path):
    (tmp_path / "a.txt").write_text("old")
    with atomic_output(tmp_path / "a.txt") as tmp:
        tmp.write_text("new")
    assert (tmp_path / "a.txt").read_text() == "new"
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "thesis.txt").write_text("keep")
    with pytest.raises(OutputError, match="is a folder"):
        with atomic_output(tmp_path / "d"):
            pass
    assert (tmp_path / "d" / "thesis.txt").read_text() == "keep"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "d"]


def test_output_that_is_an_input_is_refused(tmp_path):
    (tmp_path / "x.bvh").write_text("motion")
    os.symlink(tmp_path / "x.bvh", tmp_path / "link.bvh")
    for out in (tmp_path / "x.bvh", tmp_path / "link.bvh", tmp_path / "." / "x.bvh"):
        with pytest.raises(OutputError, match="is the input"):
            check_file_target(out, [tmp_path / "x.bvh"])
    assert (tmp_path / "x.bvh").read_text() == "motion"


def test_folder_output_must_be_new_empty_or_ours(tmp_path):
    user = tmp_path / "v"
    user.mkdir()
    (user / "thesis.txt").write_text("keep")
    with pytest.raises(OutputError, match="did not write"):
        check_folder_target(user, frame)
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputError, match="not a folder"):
        check_folder_target(tmp_path / "file", frame)
    # frames without our marker are not ours either
    (tmp_path / "frames").mkdir()
    (tmp_path / "frames" / "000000.png").write_text("someone's")
    with pytest.raises(OutputError, match="did not write"):
        check_folder_target(tmp_path / "frames", frame)
    # ours: written, then replaced by a second run
    out = tmp_path / "ours"
    for run in ("first", "second"):
        with atomic_folder(out, frame) as tmp:
            (tmp / "000000.png").write_text(run)
        assert (out / "000000.png").read_text() == run and (out / MARKER).exists()
    # empty folders are fine
    (tmp_path / "empty").mkdir()
    with atomic_folder(tmp_path / "empty", frame) as tmp:
        (tmp / "000001.png").write_text("x")
    assert (tmp_path / "empty" / "000001.png").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_failed_block_leaves_the_old_output_and_no_temporary(tmp_path):
    out = tmp_path / "ours"
    with atomic_folder(out, frame) as tmp:
        (tmp / "000000.png").write_text("good")
    with pytest.raises(RuntimeError):
        with atomic_folder(out, frame) as tmp:
            (tmp / "000000.png").write_text("half")
            raise RuntimeError("interrupted")
    assert (out / "000000.png").read_text() == "good"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ours"]


def test_racing_folder_publishers_both_finish(tmp_path):
    out = tmp_path / "race"
    errors = []
    barrier = threading.Barrier(8)

    def worker(i):
        try:
            tmp = temp_path(out)
            tmp.mkdir()
            (tmp / MARKER).write_text("")
            (tmp / "000000.png").write_text(str(i))
            barrier.wait()
            publish(tmp, out, frame)
        except Exception as e:  # noqa: BLE001 - collected for the assertion
            errors.append(e)

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "000000.png"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["race"]


def test_killed_runs_temporaries_are_swept(tmp_path):
    out = tmp_path / "walk.mp4"
    # a process that makes a temporary and dies without cleaning up
    code = ("import os, sys; sys.path.insert(0, %r); from bridge.outputs import temp_path; from pathlib import Path; "
            "t = temp_path(Path(%r), '.mp4'); t.write_text('partial'); os._exit(9)") % (os.getcwd(), str(out))
    subprocess.run([sys.executable, "-c", code])
    left = [p for p in tmp_path.iterdir()]
    assert len(left) == 1 and ".m2a-" in left[0].name
    mine = temp_path(out)  # this process's own temporaries are never swept
    mine.write_text("in use")
    (tmp_path / ".walk.mp4.notours.tmp").write_text("unrelated")
    assert sweep_temporaries(out) == left
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([mine.name, ".walk.mp4.notours.tmp"])


def test_a_signal_inside_a_finaliser_is_taken_again_after_it(monkeypatch):
    """Python prints and drops an exception raised in __del__: a SIGTERM landing in one of
    warp's array finalisers must not be lost (the job would carry on)."""
    import os
    import sys

    from bridge.errors import Interrupted, interrupt

    sent = []
    monkeypatch.setattr(os, "kill", lambda pid, signum: sent.append((pid, signum)))

    def nested():
        interrupt(15, sys._getframe())

    class Finalised:
        armed = True

        def __del__(self):
            if self.armed:
                nested()

    kept = Finalised()
    kept.__del__()
    kept.armed = False  # its real finalisation, later, must not signal the test process
    assert sent == [(os.getpid(), 15)]
    with pytest.raises(Interrupted) as e:
        nested()
    assert e.value.signum == 15
