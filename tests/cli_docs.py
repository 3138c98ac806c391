"""What docs/cli.md says about the JSON of each command, for tests that run a command with
``--json``: :func:`assert_json_documented` fails on a key the page does not name.

The page's "JSON keys" part is a list with one bullet per command or group of commands; a
bullet names its commands as `` `cmd`: `` (several as `` `a`, `b`: ``, or after ``; ``) and every
key it documents in backticks (``dgsm.accuracy.{mean,std}`` names ``dgsm``, ``accuracy``,
``mean`` and ``std``).
"""

from __future__ import annotations

import re
from pathlib import Path

DOC = Path(__file__).resolve().parents[1] / "docs" / "cli.md"


def command_names() -> set[str]:
    """Every leaf command, without the leading ``dashkb`` (``show map``, ``explore``, ...)."""
    from dashkb.cli.reference import commands

    return {name.removeprefix("dashkb ") for name, _, _ in commands()}


def json_sections(text: str | None = None) -> dict[str, str]:
    """Command -> the text the "JSON keys" part gives it."""
    text = DOC.read_text() if text is None else text
    part = text[text.index("## JSON keys"):]
    names = command_names()
    marker = re.compile(r"((?:`[a-z][a-z ]*`(?:, )?)+)(?: \([^)]*\))?:")
    out: dict[str, str] = {}
    for bullet in re.split(r"^\* ", part, flags=re.M)[1:]:
        bullet = " ".join(bullet.split())
        spots = [m for m in marker.finditer(bullet)
                 if all(n in names for n in re.findall(r"`([^`]+)`", m.group(1)))
                 and (m.start() == 0 or bullet[:m.start()].rstrip().endswith(";"))]
        for i, m in enumerate(spots):
            end = spots[i + 1].start() if i + 1 < len(spots) else len(bullet)
            for name in re.findall(r"`([^`]+)`", m.group(1)):
                out[name] = out.get(name, "") + " " + bullet[m.end():end]
    return out


def documented_keys(command: str) -> set[str]:
    """The names the page's bullet for ``command`` puts in backticks (each part of dotted and
    braced names). ``demo`` writes the keys of ``explore``."""
    sections = json_sections()
    text = sections.get(command, "")
    if command == "demo":
        text += sections.get("explore", "")
    keys: set[str] = set()
    for token in re.findall(r"`([^`]+)`", text):
        keys.update(w for w in re.split(r"[^A-Za-z0-9_]+", token) if w)
    return keys


def assert_json_documented(command: str, payload: dict) -> None:
    """Every top-level key of a command's JSON is named in its bullet of docs/cli.md."""
    documented = documented_keys(command)
    assert documented, f"docs/cli.md has no JSON keys bullet for `{command}`"
    missing = sorted(k for k in payload if k not in documented)
    assert not missing, f"docs/cli.md's JSON keys of `{command}` do not name {missing}"
