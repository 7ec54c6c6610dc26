"""The project's user-error types. The CLI answers every `UserError` with exit status 2 and its
message (one line naming the file, key or argument); anything else is a bug and shows a
traceback."""

from __future__ import annotations


class UserError(ValueError):
    """Bad input from the user: a file, key, argument or output path that cannot be used."""


class UsageError(UserError):
    """A command-line flag or option value that cannot be used."""


class OutputError(UserError):
    """An output path that would replace or delete something this tool did not write."""


class Interrupted(BaseException):
    """SIGTERM or SIGHUP, raised where the process is, as Ctrl-C raises KeyboardInterrupt, so that
    every temporary output is removed on the way out. `signum`: the signal's number."""

    def __init__(self, signum: int):
        super().__init__(f"signal {signum}")
        self.signum = signum


def interrupt(signum: int, frame) -> None:
    """A signal handler's body: raise Interrupted(signum) where the process is, except inside a
    finaliser (`__del__`, as warp's arrays have), where Python would print the exception and
    carry on without it; there the signal is sent again, to be taken as soon as the finaliser
    returns."""
    import os

    while frame is not None:
        if frame.f_code.co_name == "__del__":
            os.kill(os.getpid(), signum)
            return
        frame = frame.f_back
    raise Interrupted(signum)


class UnreadableFileError(UserError):
    """A file that is not what its extension says, is truncated, or claims more data than it holds."""


class MotionFormatError(UserError):
    """A motion file or array is not what its format promises (names file, key, expected, found)."""
