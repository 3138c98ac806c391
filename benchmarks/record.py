"""Benchmark: what recording a plan-and-explore run costs (``dashkb explore ... --record``).

Runs the loop on one world, goal and seed (by default the main job's: ``dashkb demo``'s world,
goal and model), without and with a recording (an MCAP ROS 2 bag
through :class:`dashkb.planning.recording.LoopTap`), ``--repeats`` times each, in the order
without / with / with / without / ... so that a drift of the machine's load falls on both, in
one process (the world and the DGSM loaded once). It reports each run's loop wall time, the time
spent inside the recording's observers (measured around every call: building the messages,
serialising them, writing the bag), the bag's size and message counts, and checks that the runs
took the same actions (the recording observes, it changes nothing).

Figures: ``overhead_wall`` = mean wall time with / mean wall time without - 1 (the issue's
target: under 10 %), ``overhead_in_observers`` = time in the observers / wall time of the runs
with a recording (the part of the loop's time the recording itself takes; less noisy when other
jobs share the machine).

Usage::

    .venv/bin/python benchmarks/record.py [--world generated:0] [--goal find-room:meeting_room]
                                          [--seed 0] [--max-steps 400] [--repeats 1]
                                          [--period 1.0] [--budget 0.05] [--out DIR] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


class _Timed:
    """An observer whose calls' wall time [s] is added up in ``clock[0]``."""

    def __init__(self, fn, clock: list):
        self.fn, self.clock = fn, clock

    def __call__(self, *args):
        t = time.perf_counter()
        try:
            return self.fn(*args)
        finally:
            self.clock[0] += time.perf_counter() - t

    def __getattr__(self, name):  # finish() and the like
        return getattr(self.fn, name)


def _one(world, model, info, args, bag: Path | None) -> dict:
    from dashkb.planning.loop_config import ExploreConfig
    from dashkb.planning.recording import LoopTap
    from dashkb.simulation import default_start_pose, simulated_loop

    clock = [0.0]
    observers, tap = [], None
    if bag is not None:
        tap = LoopTap.to_file(bag, period_s=args.period, budget=args.budget)
        tap.tap = _Timed(tap.tap, clock)  # the mapping loop's observer
        observers = [_Timed(tap, clock)]  # the explore loop's observer
    loop, robot, person = simulated_loop(
        world, args.goal, model, start=default_start_pose(world), config=ExploreConfig(max_steps=args.max_steps),
        rng=args.seed, novelty_threshold=info.get("novelty_threshold", getattr(model, "novelty_threshold_", None)),
        temperature=float(info.get("temperature", 1.0)), observers=observers)
    t0 = time.perf_counter()
    res = loop.run(robot, person)
    wall = time.perf_counter() - t0
    out = {"recording": bag is not None, "status": res.status, "steps": res.steps, "distance_m": res.distance_m,
           "wall_s": wall, "observers_s": clock[0],
           "actions": [(e["action"], e["outcome"]) for e in res.events if e["event"] == "action"]}
    if tap is not None:
        t = time.perf_counter()
        tap.close()
        out["close_s"] = time.perf_counter() - t
        out["bag_bytes"] = bag.stat().st_size
        out["messages"] = dict(tap.sink.counts)
        out["full_snapshots"] = tap.tap.fn.full_sends
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--world", default="generated:0")
    ap.add_argument("--goal", default="find-room:meeting_room")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-steps", type=int, default=400)
    ap.add_argument("--repeats", type=int, default=1, help="pairs of runs (without, with)")
    ap.add_argument("--period", type=float, default=1.0, help="the recording's period of the large messages [s]")
    ap.add_argument("--budget", type=float, default=0.05,
                    help="the recording's share of the loop's wall time for the large messages")
    ap.add_argument("--out", default=None, help="folder for the bags (default: a temporary one)")
    ap.add_argument("--json", default=None, metavar="FILE")
    args = ap.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")

    from dashkb.perception.world import world_from_name
    from dashkb.tbox.models import default_model

    world = world_from_name(args.world)
    # the DGSM `dashkb demo` uses: generated worlds with the shipped model of generated floors
    model, info = default_model(args.world, training="generated" if not args.world.startswith("cold:") else "auto",
                                progress=False)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="dashkb-record-"))
    out.mkdir(parents=True, exist_ok=True)
    runs = []
    order = []
    for i in range(args.repeats):
        order += [False, True] if i % 2 == 0 else [True, False]
    for k, rec in enumerate(order):
        bag = out / f"run-{k}.mcap" if rec else None
        if bag is not None and bag.exists():
            bag.unlink()
        r = _one(world, model, info, args, bag)
        runs.append(r)
        print(f"run {k}: {'with' if rec else 'without'} recording: {r['status']}, {r['steps']} actions, "
              f"{r['wall_s']:.1f} s wall" + (f", {r['observers_s']:.2f} s in the recording's observers, "
                                             f"{r['bag_bytes'] / 1e6:.1f} MB" if rec else ""), flush=True)
    without = [r["wall_s"] for r in runs if not r["recording"]]
    with_ = [r["wall_s"] for r in runs if r["recording"]]
    obs = sum(r["observers_s"] + r.get("close_s", 0.0) for r in runs if r["recording"])
    same = all(r["actions"] == runs[0]["actions"] for r in runs)
    summary = {
        "world": args.world, "goal": args.goal, "seed": args.seed, "period_s": args.period, "budget": args.budget,
        "runs": [{k: v for k, v in r.items() if k != "actions"} for r in runs],
        "wall_without_s": statistics.mean(without), "wall_with_s": statistics.mean(with_),
        "overhead_wall": statistics.mean(with_) / statistics.mean(without) - 1.0,
        "overhead_in_observers": obs / sum(with_),
        "same_actions": same,
        "load_average": os.getloadavg(),
    }
    print(f"loop wall time {summary['wall_without_s']:.1f} s without, {summary['wall_with_s']:.1f} s with the "
          f"recording: overhead {100 * summary['overhead_wall']:+.1f} % of wall time; "
          f"{100 * summary['overhead_in_observers']:.1f} % of the recorded runs' time inside the recording; "
          f"same actions in every run: {same}; load average {summary['load_average'][0]:.1f}")
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
