"""Outputs that appear under their name only when complete, and never replace what this tool
did not write.

Files and folders are written under a temporary name beside the target and renamed at the end.
Temporaries are named `.NAME.m2a-PID-XXXXXXXX.tmp[SUFFIX]`: a run that writes to a place sweeps
the ones whose process is gone (a SIGKILL leaves them behind; every other exit removes its own).

Rules (each broken rule is an `OutputError`, which the CLI answers with exit status 2):
- an output never resolves to one of the verb's inputs;
- a file output replaces a file, never a folder;
- a folder output is new, empty, or a folder of frames this tool wrote, recognised by the
  marker file it leaves there (`MARKER`) and by holding nothing else but its frames. Such a
  folder is replaced by moving it aside, renaming the new one in, then deleting the old: a
  failure at any step leaves one complete version under the name.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import secrets
import shutil
from pathlib import Path

from bridge.errors import OutputError

__all__ = ["atomic_output", "atomic_folder", "publish", "check_not_input", "check_file_target",
           "check_folder_target", "sweep_temporaries", "temp_path", "remove", "MARKER"]

MARKER = ".motion2avatar"  # written in every folder of frames; its presence makes the folder ours
_TMP = re.compile(r"^\.(?P<name>.+)\.m2a-(?P<pid>\d+)-[0-9a-f]{8}\.tmp")


def check_not_input(path, inputs) -> None:
    """OutputError if `path` is (or resolves to) one of `inputs` (paths of files or folders)."""
    out = Path(path)
    resolved = out.resolve()
    for inp in inputs:
        if inp is None:
            continue
        inp = Path(inp)
        same = resolved == inp.resolve()
        if not same and out.exists() and inp.exists():
            same = os.path.samefile(out, inp)
        if same:
            raise OutputError(f"{out}: the output is the input {inp}; choose another output path")


def _check_parent(path: Path) -> None:
    parent = path.parent
    if not parent.exists():
        raise OutputError(f"{path}: folder {parent} does not exist")
    if not parent.is_dir():
        raise OutputError(f"{path}: {parent} is not a folder")
    if not os.access(parent, os.W_OK):
        raise OutputError(f"{path}: folder {parent} is not writable")


def check_file_target(path, inputs=()) -> Path:
    """A file output: its folder exists and is writable, it is not an input, not a folder."""
    path = Path(path)
    _check_parent(path)
    check_not_input(path, inputs)
    if path.is_dir():
        raise OutputError(f"{path}: is a folder; a file output never replaces a folder")
    return path


def check_folder_target(path, is_frame=None, inputs=()) -> Path:
    """A folder output: new, empty, or holding only `MARKER` and names `is_frame(name)` accepts
    (the frames an earlier run of this tool wrote)."""
    path = Path(path)
    _check_parent(path)
    check_not_input(path, inputs)
    if path.exists() or path.is_symlink():
        if not path.is_dir() or path.is_symlink():
            raise OutputError(f"{path}: exists and is not a folder; a folder output never replaces a file")
        _refuse_unless_ours(path, os.listdir(path), is_frame)
    return path


def _refuse_unless_ours(path: Path, names, is_frame) -> None:
    if names and not (MARKER in names and is_frame is not None and all(n == MARKER or is_frame(n) for n in names)):
        raise OutputError(f"{path}: the folder exists and holds files this tool did not write; "
                          "give a new or empty folder")


def temp_path(path: Path, suffix: str = "") -> Path:
    """A fresh temporary name beside `path`, recognisable by `sweep_temporaries`."""
    return path.parent / f".{path.name}.m2a-{os.getpid()}-{secrets.token_hex(4)}.tmp{suffix}"


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def sweep_temporaries(path) -> list[Path]:
    """Remove the temporaries of `path` that a killed process left beside it; returns them."""
    path = Path(path)
    removed = []
    try:
        entries = os.listdir(path.parent)
    except OSError:
        return removed
    for name in entries:
        if not name.startswith("."):  # a folder of thousands of outputs: skip them cheaply
            continue
        m = _TMP.match(name)
        if m is None or m.group("name") != path.name or _alive(int(m.group("pid"))):
            continue
        p = path.parent / name
        try:
            shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()
            removed.append(p)
        except OSError:
            pass
    return removed


def _umask_mode(tmp) -> None:
    # mkstemp / mkdtemp make their results private to the owner; outputs get the usual mode
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(tmp, (0o777 if os.path.isdir(tmp) else 0o666) & ~mask)


def _listing(path: Path):
    """The names in the folder at `path`, or None when the folder listed is no longer the one
    there: a racing writer can move a folder aside and delete its files while it is being
    read, and the listing then shows a part of it (the marker gone, the frames not yet)."""
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        listed = os.fstat(fd)
        names = os.listdir(fd)
    finally:
        os.close(fd)
    try:
        now = os.stat(path)
    except FileNotFoundError:
        return None
    return names if (now.st_ino, now.st_dev) == (listed.st_ino, listed.st_dev) else None


def publish(tmp, path, is_frame=None) -> None:
    """Move a finished temporary file or folder to `path`. A folder replaces only an empty
    folder or one of ours (see the module docstring); a racing writer that published the same
    folder first is moved aside in turn, so both finish and one complete output remains."""
    tmp, path = Path(tmp), Path(path)
    _umask_mode(tmp)
    if not tmp.is_dir():
        if path.is_dir():
            raise OutputError(f"{path}: is a folder; a file output never replaces a folder")
        os.replace(tmp, path)
        return
    for _ in range(20):
        try:
            os.rename(tmp, path)  # succeeds onto a missing or empty folder
            return
        except OSError as e:
            if e.errno not in (errno.ENOTEMPTY, errno.EEXIST):
                raise
        try:
            names = _listing(path)
        except FileNotFoundError:  # a racing writer moved it aside meanwhile
            continue
        if names is None:  # listed while a racing writer moved it aside and emptied it
            continue
        _refuse_unless_ours(path, names, is_frame)
        old = temp_path(path)
        try:
            os.rename(path, old)
        except FileNotFoundError:  # another writer moved it aside first
            continue
        try:
            os.rename(tmp, path)
        except OSError as e:
            if e.errno in (errno.ENOTEMPTY, errno.EEXIST):  # a racing writer published first
                shutil.rmtree(old, ignore_errors=True)
                continue
            with contextlib.suppress(OSError):
                os.rename(old, path)
            raise
        shutil.rmtree(old, ignore_errors=True)
        return
    raise OutputError(f"{path}: other processes kept replacing this folder; not written")


def remove(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p, ignore_errors=True)
    elif p.exists() or p.is_symlink():
        with contextlib.suppress(OSError):
            p.unlink()


@contextlib.contextmanager
def atomic_output(path, inputs=()):
    """Yield a temporary file path beside `path`; it becomes `path` only if the block succeeds.
    `inputs`: paths the output must not be."""
    path = check_file_target(path, inputs)
    sweep_temporaries(path)
    tmp = temp_path(path, path.suffix)
    tmp.touch()
    try:
        yield tmp
        publish(tmp, path)
    finally:
        remove(tmp)


@contextlib.contextmanager
def atomic_folder(path, is_frame=None, inputs=()):
    """Yield a new temporary folder beside `path` (holding `MARKER` when `is_frame` is given,
    so a later run may replace it); it becomes `path` only if the block succeeds."""
    path = check_folder_target(path, is_frame, inputs)
    sweep_temporaries(path)
    tmp = temp_path(path)
    tmp.mkdir()
    try:
        if is_frame is not None:
            (tmp / MARKER).write_text("frames written by motion2avatar; this folder may be replaced by it\n")
        yield tmp
        publish(tmp, path, is_frame)
    finally:
        remove(tmp)
