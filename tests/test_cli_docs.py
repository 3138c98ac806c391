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


def test_the_json_of_train_and_simulate_is_documented(tmp_path):
    """The two commands no other test runs with --json, on a tiny world and a tiny DGSM."""
    import json

    from dashkb.cli import main
    from dashkb.perception.tiny_worlds import tiny_world
    from dashkb.tbox.dataset_file import save_dataset
    from dashkb.tbox.map_dataset import build_world_place_dataset
    from tests.cli_docs import assert_json_documented

    save_dataset(build_world_place_dataset([tiny_world("office_corridor")], spacing=0.8), tmp_path / "ds.npz")
    small = [a for kv in ("n_view_components=2", "view_mixtures=1", "place_decomps=1", "place_mixtures=1",
                          "max_epochs=1") for a in ("--hyper", kv)]
    assert main(["train", "--dataset", str(tmp_path / "ds.npz"), "--out", str(tmp_path / "m.dgsm"), *small,
                 "--json", str(tmp_path / "t.json"), "--quiet"]) == 0
    trained = json.loads((tmp_path / "t.json").read_text())
    assert trained["temperature"] > 0 and trained["n_train"] > 0
    assert_json_documented("train", trained)
    assert main(["simulate", "tiny:empty_room", "--out", str(tmp_path / "sim"), "--max-scans", "5",
                 "--json", str(tmp_path / "s.json"), "--quiet"]) == 0
    simulated = json.loads((tmp_path / "s.json").read_text())
    assert simulated["scans"] == 5
    assert_json_documented("simulate", simulated)
