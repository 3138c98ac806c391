"""Generate ``docs/results.md`` from the ``--json`` outputs of the evaluations and benchmarks.

Every table of the results page is made here, from JSON files only: one section per file of
the folder given (``dashkb evaluate cold --json``, ``dashkb demo --json``, ``benchmarks/*.py
--json``, ...), in file-name order. The commit the figures were measured at is named once, at
the top. The page is regenerated as a whole, never appended to.

Rendering: the scalar values of an object become a two-column table (nested objects flattened
to dotted keys); a list of objects becomes one table with a row per object; a list of
numbers or strings becomes one cell. Numbers are written by :func:`fmt_number` only (integers
as they are, other numbers to 4 significant digits), so every number of the page is one of
the JSON files' numbers (``tests/benchmarks/test_report.py`` checks this).

Usage::

    .venv/bin/python benchmarks/report.py docs/results --commit abc1234 [--out docs/results.md]
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path

#: Section titles of the known JSON files (by file stem); any other file gets its stem.
TITLES = {
    "cold": "COLD leave-one-floor-out: DGSM and SVM classification, novelty, completion "
            "(`dashkb evaluate cold --json`)",
    "cold_drive": "COLD leave-one-floor-out with each place's grid from the robot's own map along a simulated "
                  "drive of its sequence (`dashkb evaluate cold --grids drive --json`)",
    "demo": "The demo: plan and explore on a generated floor (`dashkb demo --json`)",
    "demo_frontier": "The demo under `--policy frontier`, the heuristic the bets replaced (`dashkb demo --policy "
                     "frontier --json`)",
    "explore": "Plan and explore (`dashkb explore --json`)",
    "explore_floor7": "COLD floor 7, explore everything (`dashkb explore --world cold:stockholm-7 --goal explore "
                      "--json`)",
    "spn": "The SPN engine (`benchmarks/spn.py --json`)",
    "slam": "SLAM (`benchmarks/slam.py --json`)",
    "kb": "The knowledge base (`benchmarks/kb.py --json`)",
    "planning": "Planning (`benchmarks/planning.py --json`)",
    "polar": "Polar grids (`benchmarks/polar.py --json`)",
    "sim": "The simulator (`benchmarks/sim.py --json`)",
    "topology_logs": "The topological layer of `dashkb build --log` on the real logs (`benchmarks/topology_logs.py --json`)",
    "adaptation": "Adapting a trained DGSM with one labelled room per class (`benchmarks/adaptation.py --json`)",
    "explore_starts": "Floor 5, `find-room:small_office` from 5 starts x 2 seeds: the frontier with expectations, "
                      "the bets, the nearest frontier (`benchmarks/explore_starts.py --bets --json`)",
    "cold_grid_sources": "COLD splits on both grid sources, floor map and the robot's own map "
                         "(`benchmarks/cold_grid_sources.py --json`)",
}

#: A list of more scalars than this is left out of a cell (it is a curve, not a figure).
MAX_LIST = 12
#: Strings longer than this are cut (with an ellipsis).
MAX_TEXT = 120


def fmt_number(v: int | float) -> str:
    """The one way a number is written: integers as they are, others to 4 significant digits."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if math.isnan(v):
        return "NaN"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    if float(v).is_integer() and abs(v) < 1e15:
        return str(int(v))
    return f"{v:.4g}"


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, (bool, int, float)):
        return fmt_number(v)
    if isinstance(v, str):
        s = v if len(v) <= MAX_TEXT else v[:MAX_TEXT - 1] + "…"
        return s.replace("|", "\\|").replace("\n", " ")
    if isinstance(v, list) and all(not isinstance(x, (dict, list)) for x in v):
        if len(v) > MAX_LIST:
            return "(a list, left out)"
        return ", ".join(_cell(x) for x in v)
    return "(nested, left out)"


def _flatten(obj: dict, prefix: str = "") -> tuple[list[tuple[str, object]], list[tuple[str, list]]]:
    """(scalar items with dotted keys, lists of objects with their keys)."""
    scalars, tables = [], []
    for k, v in obj.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            s, t = _flatten(v, key + ".")
            scalars += s
            tables += t
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            tables.append((key, v))
        else:
            scalars.append((key, v))
    return scalars, tables


def _table(rows: list[dict]) -> list[str]:
    cols: list[str] = []
    flat = []
    for r in rows:
        s, _ = _flatten(r)
        d = dict(s)
        flat.append(d)
        for k in d:
            if k not in cols:
                cols.append(k)
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for d in flat:
        out.append("| " + " | ".join(_cell(d.get(c)) for c in cols) + " |")
    return out


def section(name: str, data) -> list[str]:
    """The markdown lines of one JSON file's section."""
    lines = [f"## {TITLES.get(name, name)}", "", f"From `{name}.json`.", ""]
    if isinstance(data, list) and all(isinstance(x, dict) for x in data):
        return lines + _table(data) + [""]
    if not isinstance(data, dict):
        return lines + [_cell(data), ""]
    scalars, tables = _flatten(data)
    if scalars:
        lines += ["| figure | value |", "|---|---|"]
        lines += [f"| {k} | {_cell(v)} |" for k, v in scalars]
        lines.append("")
    for key, rows in tables:
        lines += [f"### {key}", ""] + _table(rows) + [""]
    return lines


def report(folder: Path, commit: str) -> str:
    """The whole results page from the JSON files of ``folder``."""
    files = sorted(folder.glob("*.json"))
    if not files:
        raise SystemExit(f"report: no JSON files in {folder}")
    lines = [
        "# Results",
        "",
        f"The figures of every evaluation and benchmark at commit `{commit}`, generated by "
        f"`benchmarks/report.py` from the JSON files in `{folder.as_posix()}`. Do not edit: "
        "re-run the measurements with `--json` and regenerate. Figures measured earlier, of which "
        "no JSON was kept, are in [measured.md](measured.md), each with its commit.",
        "",
    ]
    for f in files:
        try:
            data = json.loads(f.read_text())
        except json.JSONDecodeError as e:
            raise SystemExit(f"report: {f}: not JSON ({e})") from None
        lines += section(f.stem, data)
    return "\n".join(lines).rstrip("\n") + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("folder", type=Path, help="folder of the JSON files (one section each)")
    ap.add_argument("--commit", default=None,
                    help="the commit the figures were measured at (default: git rev-parse --short HEAD)")
    ap.add_argument("--out", type=Path, default=Path("docs/results.md"), help="the page to write")
    args = ap.parse_args(argv)
    commit = args.commit or subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                                           text=True, check=True).stdout.strip()
    text = report(args.folder, commit)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(f"wrote {args.out} ({len(text)} characters)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
