"""The ``motion2avatar`` command line.

User errors (bad arguments, unreadable or malformed inputs) exit with status 2 and a message
that names the argument or file; this is argparse's convention and the one every verb keeps.
"""

from __future__ import annotations

import argparse
import sys
from importlib.metadata import PackageNotFoundError, version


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
    parser.add_subparsers(dest="verb", metavar="VERB")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.verb is None:
        parser.print_help()
        return 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
