"""The ``dashkb`` command's parser and its last resort: the exit codes and the one-line error.

Each command's options are defined by one function of the module that runs it
(``add_info`` in :mod:`dashkb.cli.logs`, ``add_explore`` in :mod:`dashkb.cli.explore`, ...);
:func:`build_parser` calls them in the order of ``dashkb --help``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dashkb import __version__
from dashkb.cli import explore, figures, knowledge, learning, logs
from dashkb.errors import DashkbError

__all__ = ["EXIT_ERROR", "EXIT_INTERNAL", "EXIT_INTERRUPTED", "EXIT_OK", "EXIT_OS", "add_common_options", "build_parser",
           "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dashkb",
        description="dashkb: a planner-facing spatial knowledge base (DASH) for mobile robots.",
    )
    parser.add_argument("--version", action="version", version=f"dashkb {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    logs.add_info(sub)
    figures.add_show(sub)
    figures.add_simulate(sub)
    explore.add_demo(sub)
    learning.add_dataset(sub)
    learning.add_evaluate(sub)
    learning.add_train(sub)
    learning.add_test(sub)
    logs.add_map(sub)
    knowledge.add_query(sub)
    knowledge.add_build(sub)
    knowledge.add_export(sub)
    explore.add_explore(sub)
    explore.add_plan(sub)
    return parser


#: Exit codes of ``dashkb`` (the README's "Bad input" section lists them).
EXIT_OK = 0
EXIT_ERROR = 2        # bad input or a refused request (a DashkbError), or bad arguments (argparse)
EXIT_OS = 74          # the system refused: a file cannot be read or written (sysexits EX_IOERR)
EXIT_INTERNAL = 70    # an unexpected failure inside dashkb (sysexits EX_SOFTWARE)
EXIT_INTERRUPTED = 130

_INPUT_ARGS = ("path", "world", "log", "kb", "dataset", "model", "sparql", "out")


def add_common_options(parser: argparse.ArgumentParser, *, top: bool = False) -> None:
    """``--debug`` and ``--quiet`` on the top parser and on every subcommand (either place works)."""
    default = {} if top else {"default": argparse.SUPPRESS}
    parser.add_argument("--debug", action="store_true", help="on an error, show the full Python traceback",
                        **({"default": False} if top else default))
    parser.add_argument("--quiet", action="store_true", help="no progress bars (they show only on a terminal)",
                        **({"default": False} if top else default))
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in set(action.choices.values()):
                add_common_options(sub)


def _inputs(args: argparse.Namespace) -> str:
    """The inputs a command was given (for the last-resort message)."""
    parts = [f"{k} {getattr(args, k)}" for k in _INPUT_ARGS if getattr(args, k, None) not in (None, "", [])]
    return ", ".join(parts) or "no input"


def _where(exc: BaseException) -> str:
    """``module.py:LINE (function)`` of the innermost frame of dashkb in a traceback."""
    import traceback

    frames = [f for f in traceback.extract_tb(exc.__traceback__) if f"{Path('dashkb')}" in f.filename]
    if not frames:
        return ""
    f = frames[-1]
    name = f.filename[f.filename.rfind("dashkb"):]
    return f" at {name}:{f.lineno} ({f.name})"


def main(argv: list[str] | None = None) -> int:
    """Run ``dashkb``; return the exit code.

    Exit codes: 0 done; 2 bad input or arguments (the message names the file, line or field);
    74 the system refused a file (permissions, disk full); 70 an unexpected failure inside dashkb
    (one line, and ``--debug`` shows the traceback); 130 interrupted.
    """
    parser = build_parser()
    add_common_options(parser, top=True)
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_OK if args.command is None else EXIT_ERROR
    from dashkb.perception.io import set_quiet

    set_quiet(args.quiet)
    command = " ".join(x for x in (args.command, getattr(args, "what", None)) if x)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # output piped into `head` and the like
        sys.stderr.close()
        return EXIT_OK
    except Exception as exc:  # noqa: BLE001 - the last resort: one line, never a traceback
        if args.debug:
            raise
        if isinstance(exc, DashkbError):
            print(f"dashkb {command}: error: {exc}", file=sys.stderr)
            return EXIT_ERROR
        if isinstance(exc, OSError):
            what = exc.strerror or str(exc) or type(exc).__name__
            name = f": {exc.filename}" if exc.filename else ""
            print(f"dashkb {command}: error: {what}{name} (on {_inputs(args)})", file=sys.stderr)
            return EXIT_OS
        text = str(exc).splitlines()[0] if str(exc) else ""
        print(f"dashkb {command}: internal error: {type(exc).__name__}{': ' + text if text else ''}{_where(exc)} "
              f"(on {_inputs(args)}); run with --debug for the traceback", file=sys.stderr)
        return EXIT_INTERNAL
    finally:
        set_quiet(False)

