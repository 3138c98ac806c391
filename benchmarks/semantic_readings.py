"""Benchmark: how a place's category posterior should read the UNKNOWN cells of the robot's map.

For saved knowledge bases of a COLD floor (``dashkb build --out DIR`` or ``dashkb explore --out
DIR``: ``DIR/kb``), it classifies every place's stored peripersonal grid with the floor's default
DGSM (trained on the other floors) in the three readings of
:func:`dashkb.abox.semantic.semantics_from_model` (``value``: as trained; ``marginalise``;
``both``: the product of the two) and prints, per reading, the share of places right among those
in rooms of a category the DGSM knows (the world's annotation at the place), overall and per
category.

Usage::

    .venv/bin/python benchmarks/semantic_readings.py --world cold:stockholm-7 KB_DIR [KB_DIR ...] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--world", required=True, help="the COLD floor the knowledge bases map (cold:stockholm-N)")
    ap.add_argument("kb", nargs="+", help="knowledge-base folders (DIR/kb of a build or explore run)")
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args(argv)

    from dashkb.abox.kb import KnowledgeBase
    from dashkb.abox.semantic import UNKNOWN_READINGS, semantics_from_model
    from dashkb.perception.io import default_data_dir
    from dashkb.perception.world import world_from_name
    from dashkb import jobs, simulation
    from dashkb.planning.view import category_key

    world = world_from_name(args.world, data_dir=default_data_dir())
    model, _ = jobs.load_model(args.world, None, default_data_dir(), None, True)
    out = []
    for path in args.kb:
        kb = KnowledgeBase.load(path)
        g = kb.topology.graph
        ids = sorted(p for p in kb.grids if g.nodes[p]["kind"] == "place")
        truth = [simulation.person_answer(world, g.nodes[p]["xy"]) for p in ids]
        grids = [kb.grids[p] for p in ids]
        row = {"kb": str(path), "places": len(ids)}
        for reading in UNKNOWN_READINGS:
            classes, proba, _ = semantics_from_model(model, grids, class_names=kb.semantics.classes, unknown=reading)
            keys = [category_key(str(c)) for c in classes]
            top = [keys[k] for k in proba.argmax(axis=1)]
            known = [i for i, t in enumerate(truth) if t in keys]
            per = {c: [top[i] == c for i in known if truth[i] == c] for c in keys}
            row[reading] = {"accuracy": float(np.mean([top[i] == truth[i] for i in known])) if known else None,
                            "places": len(known),
                            "per_category": {c: (float(np.mean(v)) if v else None, len(v)) for c, v in per.items()}}
        out.append(row)
        print(f"{path}: {row['places']} places, {row['value']['places']} in rooms of known categories")
        for reading in UNKNOWN_READINGS:
            r = row[reading]
            cats = ", ".join(f"{c} {a:.2f} ({n})" for c, (a, n) in r["per_category"].items() if a is not None)
            print(f"  {reading:<12} {r['accuracy']:.3f}   {cats}")
    if args.json:
        Path(args.json).write_text(json.dumps({"world": args.world, "runs": out}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
