"""Benchmark: how well the DGSM's expectations at placeholders predict the category of the room
behind them, in a plan-and-explore run.

It runs the loop (``find-room:CATEGORY`` on a world, the default model for that world, the
default start) and records every calibrated expectation the loop computes
(:func:`dashkb.planning.frontier.expectations_from_window`, before ``min_expectation``). Each
placeholder is then labelled with the true category of the room at its position (the world's
annotation, as a person would name it, :func:`dashkb.simulation.person_answer`). It prints,
per true category: the placeholders, the mean and largest P(goal category) (each placeholder's
last expectation, the most informed one), how many reach ``min_expectation`` (bets the
planner would make) and the categories expected most; and the ROC AUC of P(goal) for "the room there is of the goal category",
over all placeholders and over those in rooms only (not corridors, doorways or outside the
annotated rooms: the choice that matters, which door to go through).
An AUC near 0.5 means the expectations cannot steer the search; the planner then gains nothing
over the nearest frontier.

Usage::

    .venv/bin/python benchmarks/expectations.py [--world cold:stockholm-5] [--goal find-room:small_office]
                                                [--max-steps 90] [--seed 0] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--world", default="cold:stockholm-5")
    ap.add_argument("--goal", default="find-room:small_office")
    ap.add_argument("--max-steps", type=int, default=90)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args(argv)

    from sklearn.metrics import roc_auc_score

    from dashkb.perception.io import default_data_dir
    from dashkb.perception.world import world_from_name
    from dashkb import jobs, simulation
    from dashkb.planning.frontier import CONNECTOR_CATEGORIES
    from dashkb.planning.goals import parse_goal
    from dashkb.planning.loop_config import ExploreConfig

    goal = parse_goal(args.goal)
    if goal.kind not in ("find-place", "find-room"):
        ap.error(f"--goal must be find-place:C or find-room:C, got {args.goal!r}")
    world = world_from_name(args.world, data_dir=default_data_dir())
    model, info = jobs.load_model(args.world, None, default_data_dir(), None, True)
    records: list[tuple[int, int, tuple, dict]] = []  # (call, node, xy, expectation)

    config = ExploreConfig(max_steps=args.max_steps)
    t0 = time.perf_counter()
    loop, robot, person = simulation.simulated_loop(
        world, goal, model, start=simulation.default_start_pose(world), config=config, rng=args.seed,
        novelty_threshold=info.get("novelty_threshold"), temperature=float(info.get("temperature", 1.0)), progress=True)
    window_expectations = loop._window_expectations

    def recording(holders):
        out = window_expectations(holders)
        call = len({r[0] for r in records})
        records.extend((call, int(n), tuple(holders[n]), d) for n, d in out.items())
        return out

    loop._window_expectations = recording
    res = loop.run(robot, person)
    wall = time.perf_counter() - t0

    last: dict[int, tuple] = {}
    for call, n, xy, d in records:
        last[n] = (xy, d)
    by_cat: dict[str, list[float]] = defaultdict(list)
    tops: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    labels, scores = [], []
    for n, (xy, d) in last.items():
        truth = simulation.person_answer(world, xy) or "(no room)"
        p = float(d.get(goal.category, 0.0))
        by_cat[truth].append(p)
        if d:
            tops[truth][max(d, key=d.get)] += 1
        labels.append(truth == goal.category)
        scores.append(p)
    lo = config.min_expectation
    rows = []
    for cat, ps in sorted(by_cat.items(), key=lambda kv: -len(kv[1])):
        a = np.array(ps)
        rows.append({"true_category": cat, "placeholders": len(a), "mean_p": float(a.mean()), "max_p": float(a.max()),
                     "bets": int((a >= lo).sum()), "top_expected": dict(tops[cat])})
    def _auc(keep):
        y = [lab for lab, k in zip(labels, keep) if k]
        p = [sc for sc, k in zip(scores, keep) if k]
        return float(roc_auc_score(y, p)) if 0 < sum(y) < len(y) else None

    truths = [simulation.person_answer(world, xy) for xy, _ in last.values()]
    auc = _auc([True] * len(labels))
    auc_rooms = _auc([t is not None and t not in CONNECTOR_CATEGORIES for t in truths])
    summary = {"world": args.world, "goal": str(goal), "status": res.status, "distance_m": res.distance_m,
               "steps": res.steps, "wall_s": wall, "expectation_calls": len({r[0] for r in records}),
               "placeholders": len(last), "min_expectation": lo, "auc": auc, "auc_rooms": auc_rooms,
               "by_true_category": rows}

    print(f"{args.world} {goal}: {res.status}, {res.distance_m:.1f} m, {res.steps} actions, {wall:.0f} s; "
          f"{summary['expectation_calls']} expectation passes over {len(last)} placeholders")
    print(f"{'true category':<16} {'placeholders':>12} {'mean P':>8} {'max P':>7} {'>= ' + str(lo):>8}  top expected category")
    for r in rows:
        top = ", ".join(f"{k} {v}" for k, v in sorted(r["top_expected"].items(), key=lambda kv: -kv[1]))
        print(f"{r['true_category']:<16} {r['placeholders']:>12} {r['mean_p']:>8.3f} {r['max_p']:>7.3f} {r['bets']:>8}  {top}")
    def _fmt(v):
        return "n/a (one class only)" if v is None else f"{v:.3f}"

    print(f"ROC AUC of P({goal.category}) for a room of that category: all placeholders {_fmt(auc)}, "
          f"placeholders in rooms {_fmt(auc_rooms)}")
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
