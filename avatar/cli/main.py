"""The ``motion2avatar`` command line: the parser, and running a verb with the errors, signals
and messages every verb shares.

User errors (bad arguments, unreadable or malformed inputs) exit with status 2 and a message
that names the argument or file; this is argparse's convention and the one every verb keeps.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import os
import signal
import sys
from importlib.metadata import PackageNotFoundError, version

from avatar.cli import editing, fitting, motion_files, rendering


def _version() -> str:
    try:
        return version("motion2avatar")
    except PackageNotFoundError:  # running from a source tree that was not installed
        return "unknown"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="motion2avatar",
        description=(
            "Turn the output of text-to-motion models (MDM, MoMask, T2M-GPT, MLD, ...) into "
            "SMPL poses and render it on a 3D Gaussian avatar, on the CPU."
        ),
        epilog="Run 'motion2avatar VERB --help' for the options of one verb.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    verbs = parser.add_subparsers(dest="verb", metavar="VERB")
    for family in (motion_files, editing, rendering, fitting):
        family.add_verbs(verbs)
    return parser


# Thread settings per verb, beside OMP_WAIT_POLICY=PASSIVE for all (idle OpenMP workers sleep
# instead of spinning on the cores the rasterizer's threads need). Chosen with benchmarks/load.py,
# quiet and beside a busy process (benchmarks/RESULTS.md): PASSIVE alone suits fit; the renderers
# also run torch on one thread, which their few small torch ops do not miss.
THREADS = {"render": {"torch_threads": 1}, "demo": {"torch_threads": 1}, "eval": {"torch_threads": 1},
           "view": {"torch_threads": 1}}

# where the user pointed us at a place that cannot take the output (a read-only mount, a full
# disk, a name too long): their error to fix, not a bug, so one line and exit 2
_USER_OS_ERRORS = {errno.EROFS, errno.ENOSPC, errno.EDQUOT, errno.ENAMETOOLONG, errno.EISDIR, errno.ENOTDIR,
                   errno.ELOOP}


def main(argv: list[str] | None = None) -> int:
    if "torch" not in sys.modules:  # as a command: thread settings before torch loads (splat_cpu/_threads.py)
        from splat_cpu import configure_threads

        argv_ = sys.argv[1:] if argv is None else argv
        verb = next((a for a in argv_ if not a.startswith("-")), None)
        configure_threads(**THREADS.get(verb, {}))
    from bridge.errors import Interrupted, UserError

    parser = build_parser()
    args = parser.parse_args(argv)
    if args.verb is None:
        parser.print_help()
        return 0
    previous = _raise_on_signals()
    try:
        with _quiet_libraries(args.verb):
            return args.run(args)
    except (UserError, FileNotFoundError, PermissionError) as e:
        print(f"motion2avatar {args.verb}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        if e.errno not in _USER_OS_ERRORS:
            raise
        print(f"motion2avatar {args.verb}: error: {e.filename or ''}: cannot write or read there: "
              f"{os.strerror(e.errno)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"motion2avatar {args.verb}: interrupted; nothing partial was left", file=sys.stderr)
        return 130
    except Interrupted as e:
        print(f"motion2avatar {args.verb}: stopped by signal {e.signum}; nothing partial was left", file=sys.stderr)
        return 128 + e.signum
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


@contextlib.contextmanager
def _quiet_libraries(verb: str):
    """What the tool says goes to stderr as one line per fact, prefixed like its errors: the
    library's notes (units and axes it inferred) through logging; numerical libraries'
    RuntimeWarnings (with their source lines) are not for users, whose bad input gets an error.
    Both as long as the verb runs (main may be called again in one process, as tests do)."""
    import logging
    import warnings

    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(f"motion2avatar {verb}: %(message)s"))
    logger = logging.getLogger("motion2avatar")
    saved = logger.handlers[:], logger.propagate
    logger.handlers[:] = [handler]
    logger.propagate = False
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            yield
    finally:
        logger.handlers[:], logger.propagate = saved


def _raise_on_signals() -> dict:
    """SIGTERM (timeout, docker stop) and SIGHUP (a closed terminal) unwind like Ctrl-C, so
    temporaries are removed and a fit checkpoints; returns the handlers replaced."""
    from bridge.errors import interrupt

    previous = {}
    for signum in (signal.SIGTERM, signal.SIGHUP):
        try:
            previous[signum] = signal.signal(signum, interrupt)
        except ValueError:  # not the main thread: leave signals alone
            pass
    return previous


if __name__ == "__main__":
    sys.exit(main())
