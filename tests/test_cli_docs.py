"""docs/cli.md covers the command: every option of every command (read from the argparse parser)
and a JSON-keys bullet for every command that writes JSON. The tests that run a command with
``--json`` check its keys against that bullet (:func:`tests.cli_docs.assert_json_documented`)."""

import argparse
import re

from dashkb.cli.reference import commands, replace_options
from tests.cli_docs import DOC, documented_keys, json_sections


def _section(text: str, name: str) -> str:
    m = re.search(rf"^### `{re.escape(name)}`\n(.*?)(?=^### |^## )", text, re.S | re.M)
    assert m, f"docs/cli.md has no section ### `{name}`"
    return m.group(1)


def test_the_options_part_is_the_parsers_own():
    text = DOC.read_text()
    assert replace_options(text) == text, "docs/cli.md's options are stale: run python -m dashkb.cli.reference docs/cli.md"


def test_every_option_of_every_command_has_its_row_with_its_help():
    text = DOC.read_text()
    n = 0
    for name, _, parser in commands():
        section = _section(text, name)
        for action in parser._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            rows = [ln for ln in section.splitlines()
                    if any(ln.startswith(f"| `{o}` |") for o in action.option_strings or [action.dest])]
            assert len(rows) == 1, f"`{name}`: no row for {action.option_strings or action.dest}"
            assert " ".join((action.help or "").split()).replace("|", "\\|") in rows[0]
            n += 1
    assert n > 150  # every command's options, not a few


def test_every_command_that_writes_json_has_its_keys_documented():
    sections = json_sections()
    for name, _, parser in commands():
        writes_json = any("--json" in a.option_strings for a in parser._actions)
        short = name.removeprefix("dashkb ")
        assert (short in sections) == writes_json or short == "demo", short
        if writes_json:
            assert documented_keys(short), short


def test_the_json_bullets_are_read_per_command():
    text = ("## JSON keys\n\n* `info`: `source`, `beams` (`count`).\n"
            "* `evaluate cold` (fractions): `dgsm.accuracy.{mean,std}`; `test`: `accuracy`; `train`: `x`.\n"
            "* `export`: `out`; `show kb`: `places`.\n")
    s = json_sections(text)
    assert sorted(s) == ["evaluate cold", "export", "info", "show kb", "test", "train"]
    assert "`dgsm.accuracy.{mean,std}`" in s["evaluate cold"] and "`x`" not in s["test"]
