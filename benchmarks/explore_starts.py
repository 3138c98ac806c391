"""Benchmark: semantic expectations against the nearest frontier, from several start points.

One run of ``dashkb explore --compare`` is one sample: which setting travels less depends on
where the robot starts and on which doors it happens to pass first. This script runs a find
goal (default ``find-room:small_office`` on COLD floor 5) from ``--starts`` poses spread along
the corridor (:func:`dashkb.simulation.corridor_poses`: the far end, the issue's start,
first), for each of ``--seeds``, with expectations on and off (same world, goal, model, start and
seed; with ``--bets`` also with expectations on under ``ExploreConfig.policy = "bets"``, every
decision the planner's, as setting ``bets``), and reports for
each run its status, distance, actions and the annotated room where it stopped (the JSON's
``runs[].actions`` hold every action as ``[action, outcome, true pose]``, to compare two
commits event for event), with
``goal_true`` (:func:`dashkb.simulation.goal_true`): a run that "succeeds" in a room of
another category (the DGSM took it for the goal's) counts as a false success, not as a find.

The summary, per setting: true finds, false successes, other outcomes, the planner's share of the
decisions (the least of any run) and the mean planning time per decision; over the (start, seed)
pairs where both settings truly found the goal, the mean and median distance and the wins, ties and losses
of expectations against the nearest frontier (ties: within 0.5 m), and of the bets against it
and against expectations (``paired_bets``, ``paired_bets_vs_expectations``).

Usage::

    .venv/bin/python benchmarks/explore_starts.py [--world cold:stockholm-5] [--goal find-room:small_office]
                                                  [--starts 5] [--max-steps 400] [--seeds 0 1 ...] [--jobs 2]
                                                  [--set NAME=VALUE ...] [--bets] [--json FILE]
                                                  [--only SETTING ...] [--start-index I ...] [--logs DIR]

Each setting names its policy (``expectations`` and ``nearest`` the frontier policy, ``bets``
the bets), whatever ``ExploreConfig``'s default. ``--only`` and ``--start-index`` run a part,
for a quick look.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TIE_M = 0.5  # [m] distances closer than this are a tie
#: The settings: the frontier policy with expectations, the bets, the nearest frontier.
SETTINGS = ("expectations", "bets", "nearest")


@functools.lru_cache(maxsize=None)
def _world_and_model(world_name: str):
    """The world and its default DGSM, loaded once per worker process."""
    from dashkb.perception.io import default_data_dir
    from dashkb.perception.world import world_from_name
    from dashkb.jobs import load_model

    world = world_from_name(world_name, data_dir=default_data_dir())
    model, info = load_model(world_name, None, default_data_dir(), None, False)
    return world, model, info


def _run(args: tuple) -> dict:
    """One run (in a worker process): (world, goal, start (x, y, theta), setting, max_steps, seed,
    ExploreConfig overrides, event-log folder or None); setting ``expectations``, ``bets`` or ``nearest``."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    world_name, goal, start, setting, max_steps, seed, overrides, logs = args
    expectations = setting != "nearest"
    # each setting names its policy: the comparison does not follow ExploreConfig's default
    overrides = {**overrides, "policy": "bets" if setting == "bets" else "frontier"}
    from dashkb.planning.loop_config import ExploreConfig
    from dashkb.simulation import explore, true_outcome

    world, model, info = _world_and_model(world_name)
    t0 = time.perf_counter()
    log = None
    if logs:  # one event log per run: DIR/<setting>-x<x>-y<y>-s<seed>.jsonl
        log = Path(logs) / f"{setting}-x{start[0]:.2f}-y{start[1]:.2f}-s{seed}.jsonl"
    res = explore(world, goal, model, start=start, log_path=log,
                  config=ExploreConfig(expectations=expectations, max_steps=max_steps, **overrides), rng=seed,
                  novelty_threshold=info.get("novelty_threshold"), temperature=float(info.get("temperature", 1.0)))
    return {"start": [round(float(v), 3) for v in start], "seed": seed, "setting": setting,
            "expectations": expectations, "status": res.status,
            "reason": res.reason, "distance_m": round(float(res.distance_m), 3), "steps": res.steps,
            "decisions": dict(res.to_dict()["decisions"]), "planning_s": res.to_dict()["planning_s"],
            "planning_cpu_s": res.to_dict()["planning_cpu_s"], "asks": len(res.answers),
            **true_outcome(world, goal, res), "wall_s": round(time.perf_counter() - t0, 1),
            "actions": [[e["action"], e["outcome"], e["true_pose"]] for e in res.events if e["event"] == "action"]}


def _share(run: dict) -> float:
    d = run["decisions"]
    n = d["planner"] + d["fallback"]
    return d["planner"] / n if n else 1.0


def _setting(run: dict) -> str:
    return run.get("setting", "expectations" if run["expectations"] else "nearest")


def _paired(runs: list[dict], a: str, b: str) -> dict:
    """Setting a against setting b over the (start, seed) pairs where both truly found the goal."""
    pairs = []
    for r in runs:
        if _setting(r) != a:
            continue
        other = next((q for q in runs if _setting(q) == b and q["start"] == r["start"] and q["seed"] == r["seed"]), None)
        if other is not None and r["goal_true"] and other["goal_true"]:
            pairs.append((r["distance_m"], other["distance_m"]))
    cmp: dict = {"both_found": len(pairs)}
    if pairs:
        e, n = zip(*pairs)
        cmp.update(mean_expectations_m=statistics.fmean(e), mean_nearest_m=statistics.fmean(n),
                   median_expectations_m=statistics.median(e), median_nearest_m=statistics.median(n),
                   wins=sum(x < y - TIE_M for x, y in pairs), ties=sum(abs(x - y) <= TIE_M for x, y in pairs),
                   losses=sum(x > y + TIE_M for x, y in pairs))
    return cmp


def summarise(runs: list[dict]) -> dict:
    """The per-setting counts and the paired comparisons (see the module docstring)."""
    out: dict = {}
    for setting in SETTINGS:
        rs = [r for r in runs if _setting(r) == setting]
        if not rs:
            continue
        n_dec = sum(r["planning_s"].get("n", 0) for r in rs)
        out[setting] = {
            "runs": len(rs),
            "true_finds": sum(r["goal_true"] is True for r in rs),
            "false_successes": sum(r["status"] == "succeeded" and r["goal_true"] is False for r in rs),
            "other": sum(r["status"] != "succeeded" for r in rs),
            # per run, the share of decisions from the planner (the rest: the frontier fallback)
            "planner_share_min": min((_share(r) for r in rs), default=None),
            "decisions": {k: sum(r["decisions"][k] for r in rs) for k in ("planner", "fallback")},
            "mean_distance_m": statistics.fmean(r["distance_m"] for r in rs) if rs else None,
            "mean_planning_s": (sum(r["planning_s"].get("total", 0.0) for r in rs) / n_dec) if n_dec else None,
            "mean_planning_cpu_s": (sum((r.get("planning_cpu_s") or {}).get("total", 0.0) for r in rs) / n_dec)
            if n_dec else None,
        }
    if "expectations" in out and "nearest" in out:
        out["paired"] = _paired(runs, "expectations", "nearest")
    if "bets" in out:
        out["paired_bets"] = _paired(runs, "bets", "nearest")
        out["paired_bets_vs_expectations"] = _paired(runs, "bets", "expectations")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--world", default="cold:stockholm-5")
    ap.add_argument("--goal", default="find-room:small_office")
    ap.add_argument("--starts", type=int, default=5, help="start poses along the corridor (default 5)")
    ap.add_argument("--max-steps", type=int, default=400)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0], metavar="SEED",
                    help="seeds of the simulator and the filter; every start runs with each (default 0)")
    ap.add_argument("--jobs", type=int, default=2, help="runs in parallel (default 2)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="an ExploreConfig field for both settings, e.g. --set min_expectation=0.3 (repeatable)")
    ap.add_argument("--bets", action="store_true",
                    help='also run with every decision the planner\'s (ExploreConfig.policy="bets"), setting "bets"')
    ap.add_argument("--only", nargs="+", choices=SETTINGS, default=None, metavar="SETTING",
                    help="run only these settings (expectations, bets, nearest), for a quick look")
    ap.add_argument("--start-index", type=int, nargs="+", default=None, metavar="I",
                    help="run only these of the --starts poses (0: the far end), for a quick look")
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--logs", metavar="DIR", help="write each run's event log (the loop's plans.jsonl) into DIR")
    args = ap.parse_args(argv)
    overrides = {}
    for item in args.set:
        name, sep, value = item.partition("=")
        if not sep:
            ap.error(f"--set needs NAME=VALUE, got {item!r}")
        try:
            overrides[name] = json.loads(value)
        except json.JSONDecodeError:
            ap.error(f"--set {name}: {value!r} is not a JSON value (a number, true, false, null or a quoted string)")

    from tqdm import tqdm

    from dashkb.errors import InvalidInputError
    from dashkb.perception.io import default_data_dir
    from dashkb.perception.world import world_from_name
    from dashkb.jobs import load_model
    from dashkb.planning.goals import parse_goal
    from dashkb.planning.loop_config import ExploreConfig
    from dashkb.simulation import corridor_poses

    goal = parse_goal(args.goal)
    if goal.kind not in ("find-place", "find-room"):
        ap.error(f"--goal must be find-place:C or find-room:C, got {args.goal!r}")
    world = world_from_name(args.world, data_dir=default_data_dir())
    load_model(args.world, None, default_data_dir(), None, True)  # train / cache once, before the workers
    # full precision: the first start is exactly the one `dashkb explore` uses (a run is chaotic in
    # its start; a heading 1e-9 rad off can end many metres apart)
    starts = [(p.x, p.y, p.theta) for p in corridor_poses(world, args.starts)]
    try:
        ExploreConfig(**overrides)
    except (TypeError, InvalidInputError) as e:
        ap.error(f"--set: {e}")
    settings = ("expectations", "bets", "nearest") if args.bets else ("expectations", "nearest")
    if args.only:
        settings = tuple(k for k in SETTINGS if k in args.only)
    if args.start_index:
        bad = [i for i in args.start_index if not 0 <= i < len(starts)]
        if bad:
            ap.error(f"--start-index {bad}: there are {len(starts)} starts (0 .. {len(starts) - 1})")
        starts = [starts[i] for i in args.start_index]
    tasks = [(args.world, str(goal), s, on, args.max_steps, seed, overrides, args.logs)
             for s in starts for seed in args.seeds for on in settings]
    t0 = time.perf_counter()
    runs: list[dict] = []
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        for r in tqdm(pool.map(_run, tasks), total=len(tasks), desc="explore runs", unit="run"):
            runs.append(r)
            if args.json:  # the runs so far, for a long benchmark's progress (the summary at the end)
                Path(args.json).write_text(json.dumps({"world": args.world, "goal": str(goal), "partial": True,
                                                       "runs": runs}, indent=1))
    wall = time.perf_counter() - t0
    summary = summarise(runs)

    print(f"{args.world} {goal}, {len(starts)} starts along the corridor, seeds {args.seeds}, {wall:.0f} s wall"
          + (f", ExploreConfig {overrides}" if overrides else ""))
    print(f"{'start (x, y)':<16} {'seed':>4} {'setting':<13} {'status':<13} {'distance':>9} {'actions':>8}  stopped in")
    for r in runs:
        room = r["final_true_room"]
        where = "(no annotated room)" if room is None else f"{room['id']} ({room['category']})"
        flag = {True: "", False: "  FALSE SUCCESS", None: ""}[r["goal_true"]] if r["status"] == "succeeded" else ""
        print(f"({r['start'][0]:6.2f}, {r['start'][1]:5.2f}) {r['seed']:>4} {_setting(r):<13} "
              f"{r['status']:<13} {r['distance_m']:>7.1f} m {r['steps']:>8}  {where}{flag}")
    for k in settings:
        s = summary[k]
        share = "-" if s["planner_share_min"] is None else f"{100 * s['planner_share_min']:.1f} %"
        mp = "-" if s["mean_planning_s"] is None else f"{s['mean_planning_s']:.3f} s"
        if s.get("mean_planning_cpu_s") is not None:
            mp += f" ({s['mean_planning_cpu_s']:.3f} s CPU)"
        print(f"{k:<13} true finds {s['true_finds']}/{s['runs']}, false successes {s['false_successes']}, "
              f"other {s['other']}; mean {s['mean_distance_m']:.1f} m; decisions {s['decisions']}, planner share "
              f">= {share} per run; planning {mp} per decision")
    for key, (a, b) in (("paired", ("expectations", "nearest")), ("paired_bets", ("bets", "nearest")),
                        ("paired_bets_vs_expectations", ("bets", "expectations"))):
        p = summary.get(key)
        if p is None:
            continue
        if p["both_found"]:
            print(f"{a} vs {b}, where both found the goal: {p['both_found']}; mean {p['mean_expectations_m']:.1f} vs "
                  f"{p['mean_nearest_m']:.1f} m (ratio {p['mean_expectations_m'] / p['mean_nearest_m']:.2f}); "
                  f"median {p['median_expectations_m']:.1f} vs {p['median_nearest_m']:.1f} m; "
                  f"{a} shorter {p['wins']}, tie {p['ties']}, longer {p['losses']}")
        else:
            print(f"{a} vs {b}: no (start, seed) where both found the goal")
    if args.json:
        Path(args.json).write_text(json.dumps({"world": args.world, "goal": str(goal), "seeds": args.seeds, "config": overrides,
                                               "starts": starts, "wall_s": wall, "runs": runs, "summary": summary},
                                              indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
