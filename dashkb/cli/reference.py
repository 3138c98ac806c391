"""The "Options" part of ``docs/cli.md``, made from the parser: one section per command with
its one-line help, its usage, a table of its arguments and options (each with its help text)
and, where the command has one, its epilog. ``tests/test_cli_docs.py`` checks that the page
holds exactly this text, so an option added to a command must be added to the page too:

    python -m dashkb.cli.reference docs/cli.md     # rewrite the part in place
    python -m dashkb.cli.reference --check docs/cli.md
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from pathlib import Path

__all__ = ["BEGIN", "END", "commands", "common_options_line", "options_markdown", "replace_options", "main"]

#: The heading that opens the generated part of docs/cli.md, and the one that follows it.
BEGIN, END = "## Options\n", "## JSON keys\n"


class _OneLine(argparse.HelpFormatter):
    def __init__(self, prog: str) -> None:
        super().__init__(prog, width=100_000)


def commands(parser: argparse.ArgumentParser | None = None, name: str = "dashkb",
             help_text: str | None = None) -> Iterator[tuple[str, str | None, argparse.ArgumentParser]]:
    """``(command, its help, its parser)`` of every leaf command (``dashkb show map``, ...), in
    the order of ``--help``."""
    if parser is None:
        from dashkb.cli.app import build_parser

        parser = build_parser()
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield name, help_text, parser
        return
    for action in subs:
        helps = {ca.dest: ca.help for ca in action._choices_actions}
        for key, sub in action.choices.items():
            yield from commands(sub, f"{name} {key}", helps.get(key))


def _sentence(text: str | None) -> str:
    text = (text or "").strip()
    if not text:
        return ""
    text = text[0].upper() + text[1:]
    return text if text.endswith(".") else text + "."


def _cell(text: str | None) -> str:
    return " ".join((text or "").split()).replace("|", "\\|")


def _argument_name(action: argparse.Action) -> str:
    return max(action.option_strings, key=len) if action.option_strings else action.dest


def options_markdown(parser: argparse.ArgumentParser | None = None) -> str:
    """The generated part of docs/cli.md, from ``BEGIN`` up to (not including) ``END``."""
    out = [BEGIN, "\n", common_options_line()]
    for name, help_text, p in commands(parser):
        p.formatter_class = _OneLine
        usage = p.format_usage().strip().removeprefix("usage: ")
        out += [f"\n### `{name}`\n\n"]
        if help_text:
            out += [f"{_sentence(help_text)}\n\n"]
        out += ["```\n", usage, "\n```\n\n", "| option | meaning |\n", "|---|---|\n"]
        for action in p._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            out.append(f"| `{_argument_name(action)}` | {_cell(action.help)} |\n")
        if p.epilog:
            out += ["\n```\n", p.epilog.rstrip(), "\n```\n"]
    return "".join(out) + "\n\n"


def common_options_line() -> str:
    """The options every command takes (``--debug``, ``--quiet``), from the top parser."""
    from dashkb.cli.app import add_common_options

    top = argparse.ArgumentParser(add_help=False)
    add_common_options(top, top=True)
    parts = [f"`{_argument_name(a)}`: {_cell(a.help)}" for a in top._actions]
    return "Every command also takes these options, before or after its name: " + "; ".join(parts) + ".\n"


def replace_options(page: str, parser: argparse.ArgumentParser | None = None) -> str:
    """``page`` (the text of docs/cli.md) with its generated part made anew."""
    try:
        a = page.index(BEGIN)
        b = page.index(END, a)
    except ValueError:
        raise ValueError(f"docs/cli.md must hold the headings {BEGIN.strip()!r} and then {END.strip()!r}") from None
    return page[:a] + options_markdown(parser) + page[b:]


def main(argv: list[str] | None = None) -> int:
    """``python -m dashkb.cli.reference [--check] docs/cli.md``."""
    ap = argparse.ArgumentParser(prog="python -m dashkb.cli.reference", description=__doc__.split("\n")[0])
    ap.add_argument("page", help="docs/cli.md")
    ap.add_argument("--check", action="store_true", help="exit 1 when the page is not up to date; write nothing")
    args = ap.parse_args(argv)
    path = Path(args.page)
    text = path.read_text(encoding="utf-8")
    new = replace_options(text)
    if args.check:
        if new != text:
            print(f"{path} is not up to date: run python -m dashkb.cli.reference {path}", file=sys.stderr)
            return 1
        return 0
    if new != text:
        path.write_text(new, encoding="utf-8")
        print(f"rewrote the options of {path}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
