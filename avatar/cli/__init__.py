"""The ``motion2avatar`` command line, one module per family of verbs:

- :mod:`avatar.cli.motion_files`: ``info``, ``convert``, ``mesh``;
- :mod:`avatar.cli.editing`: ``edit``;
- :mod:`avatar.cli.rendering`: ``render``, ``batch``, ``view``, ``demo``;
- :mod:`avatar.cli.fitting`: ``synth``, ``fit``, ``eval``, ``export-ply``.

Each defines its verbs' parsers in ``add_verbs`` and a handler ``cmd_VERB`` per verb;
:mod:`avatar.cli.options` holds what several verbs share, :mod:`avatar.cli.main` the parser
and :func:`main`, which runs a verb.
"""

from avatar.cli.main import THREADS, build_parser, main
from avatar.cli.options import FLOORS

__all__ = ["main", "build_parser", "THREADS", "FLOORS"]
