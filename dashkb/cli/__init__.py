"""The ``dashkb`` command. Thin: it parses arguments and calls the packages.

Every command that reports figures takes ``--json FILE`` and writes them there (atomically);
docs/cli.md documents the keys of each. The parser and the exit codes are in
:mod:`dashkb.cli.app`; each command's handler and options are in one module
(:mod:`~dashkb.cli.logs`, :mod:`~dashkb.cli.figures`, :mod:`~dashkb.cli.learning`,
:mod:`~dashkb.cli.knowledge`, :mod:`~dashkb.cli.explore`), helpers they share in
:mod:`~dashkb.cli.common`.
"""

from dashkb.cli.app import build_parser, main

__all__ = ["build_parser", "main"]
