"""``dashkb demo``, ``dashkb explore`` and ``dashkb plan``: the plan-and-explore loop and one plan
on a saved knowledge base (keys in docs/cli.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

from dashkb.cli.common import add_data, add_json, model_line, write_json


def _cmd_demo(args: argparse.Namespace) -> int:
    from dashkb.jobs import run_demo

    summary = run_demo(args.out, world=args.world, data_dir=args.data, seed=args.seed, policy=args.policy,
                       progress=not getattr(args, "quiet", False))
    _print_explore(summary)
    print(f"  summary: {Path(args.out) / 'summary.json'}")
    write_json(args.json, summary)
    return 0


def _print_explore(summary: dict) -> None:
    ps = summary["planning_s"]
    mean = "-" if ps["mean"] is None else f"{ps['mean']:.2f}"
    mx = "-" if ps["max"] is None else f"{ps['max']:.2f}"
    print(f"{summary['world']} {summary['goal']}: {summary['status']} ({summary['reason']})")
    if summary.get("goal_true") is False and summary["status"] == "succeeded":
        room = summary["final_true_room"]
        print(f"  but the world's annotation disagrees: the robot stopped in {room['id']} ({room['category']})")
    print(f"  distance {summary['distance_m']:.1f} m, {summary['steps']} actions, {summary['replans']} replans, "
          f"planning {mean} s mean / {mx} s max per plan ({summary['planner_calls']} planner calls), "
          f"{summary['places']} places, {summary['wall_s']:.0f} s")
    d = summary.get("decisions") or {}
    if d:
        why = ", ".join(f"{k} {v}" for k, v in (summary.get("fallback_for") or {}).items())
        print(f"  decisions: {d['planner']} from the planner, {d['fallback']} from the frontier fallback"
              + (f" ({why})" if why else ""))
    if summary["novel_places"]:
        n_aff = sum(1 for a in summary["ask_affordances"] if a["affordance"])
        print(f"  novel places {summary['novel_places']} ({n_aff} with a human-interaction affordance)")
    thr = summary.get("novelty_threshold")
    print(f"{model_line(summary.get('model'))}; novelty threshold: {'none' if thr is None else f'{thr:.2f}'} "
          "(log-likelihood)")
    for a in summary.get("asked", []):
        who = f" ({a['who']})" if a.get("who") else ""
        print(f"  asked a person at n{a['place']}{who}: {a['answer'] if a['answer'] is not None else 'did not know'}")
    if "compare" in summary:
        c = summary["compare"]
        e, n = c["expectations"], c["nearest_placeholder"]
        def _truth(r):
            return "" if r.get("goal_true") is not False or r["status"] != "succeeded" else \
                f" (in truth {r['final_true_room']['category']})"

        print(f"  with semantic expectations: {e['status']}{_truth(e)}, {e['distance_m']:.1f} m; nearest placeholder: "
              f"{n['status']}{_truth(n)}, {n['distance_m']:.1f} m")
    print(f"  knowledge base: {summary['kb']}")
    for f in summary["figures"]:
        print(f"  figure: {f}")
    print(f"  plans: {summary['plans_log']}, problems: {summary['pddl']}")


def _explore_taps(args: argparse.Namespace) -> tuple[list, object, object]:
    """The observers of ``--record`` and ``--live``: (observers, recorder, live server)."""
    from dashkb.errors import InvalidInputError

    if args.live_host is not None and args.live is None:
        raise InvalidInputError("--live-host goes with --live [PORT]")
    recorder = server = None
    sinks = []
    if args.record:
        from dashkb.abox.recording import Recorder

        recorder = Recorder(args.record, overwrite=True)
        sinks.append(recorder)
    if args.live is not None:
        from dashkb.planning.live import LOOPBACK, LiveServer

        server = LiveServer(args.live, host=args.live_host or LOOPBACK)
        print(f"live view: {server.url} (Foxglove: open a Foxglove WebSocket connection there)")
        sinks.append(server)
    if not sinks:
        return [], None, None
    from dashkb.planning.recording import Fanout, LoopTap

    return [LoopTap(Fanout(sinks))], recorder, server


def _cmd_explore(args: argparse.Namespace) -> int:
    from dashkb.jobs import run_explore
    from dashkb.planning.solve import check_planner

    check_planner(args.planner)  # before the world and the model: a wrong name fails fast
    observers, recorder, server = _explore_taps(args)
    try:
        summary = run_explore(world=args.world, goal=args.goal, out_dir=args.out, planner=args.planner,
                              expectations=not args.no_expectations, start=args.start, model_path=args.model,
                              data_dir=args.data, seed=args.seed, max_steps=args.max_steps, compare=args.compare,
                              particles=args.particles, novelty_threshold=args.novelty_threshold,
                              ask=args.ask, observers=observers, policy=args.policy,
                              progress=not getattr(args, "quiet", False))
    finally:
        for tap in observers:
            tap.close()
    if recorder is not None:
        summary["recording"] = {"path": str(recorder.path), "topics": dict(recorder.counts)}
    if server is not None:
        summary["live"] = {"url": server.url, "topics": dict(server.counts)}
    _print_explore(summary)
    if recorder is not None:
        print(f"  recording: {recorder.path}")
    write_json(args.json, summary)
    return 0


def _cmd_plan(args: argparse.Namespace) -> int:
    from dashkb.jobs import run_plan
    from dashkb.planning.solve import check_planner

    check_planner(args.planner)

    res, summary = run_plan(args.kb, args.goal, planner=args.planner, pddl_out=args.pddl_out, robot=args.robot,
                            method=args.method, expectations=not args.no_expectations, timeout=args.timeout)
    print(f"{args.kb}: {summary['goal']} from n{summary['robot']} ({summary['places']} places, "
          f"{summary['placeholders']} placeholders): {summary['status']}"
          + (f", cost {summary['cost']}" if summary["cost"] is not None else ""))
    if summary["reason"]:
        print(f"  {summary['reason']}")
    for a in summary["actions"]:
        print(f"  {a}")
    if "pddl" in summary:
        print(f"  wrote {summary['pddl']['domain']} and {summary['pddl']['problem']}")
    write_json(args.json, summary)
    return 0


def add_demo(sub) -> None:
    """The ``demo`` command and its options."""
    p = sub.add_parser("demo", help="the main job (what `make demo` runs): plan and explore a generated office "
                       "floor from scratch to find a meeting room")
    p.add_argument("--out", default="demo-out", help="output folder (default: demo-out)")
    p.add_argument("--world", default="generated:0", help="the world (default generated:0; e.g. cold:stockholm-7 "
                   "with the COLD data)")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulator and the particle filter (default 0)")
    _add_policy(p)
    add_data(p)
    add_json(p)
    p.set_defaults(func=_cmd_demo)


def _add_policy(p) -> None:
    p.add_argument("--policy", choices=("bets", "frontier"), default=None,
                   help="how the loop decides where to explore (default bets): bets, the planner decides every "
                   "step on bets priced by the DGSM; frontier, the nearest-placeholder rules where there is no plan")


def add_explore(sub) -> None:
    """The ``explore`` command and its options."""
    p = sub.add_parser("explore", help="plan and explore a world with a simulated robot until a goal holds")
    p.add_argument("--world", required=True, help="generated[:SEED] | tiny:NAME | cold:stockholm-N | map.yaml")
    p.add_argument("--goal", required=True, help="at:PLACE | find-place:CATEGORY | find-room:CATEGORY | explore | "
                   "ask[:PLACE]")
    p.add_argument("--planner", default="fast-downward", help="unified-planning planner (default fast-downward; "
                   "pyperplan, enhsp, ... when installed)")
    p.add_argument("--no-expectations", action="store_true", help="plan without the DGSM's expected categories at "
                   "placeholders (plain nearest-placeholder exploration when the goal is not known)")
    p.add_argument("--compare", action="store_true", help="also run with the other setting of --no-expectations "
                   "(same world, start, goal and seed) and report both distances")
    p.add_argument("--start", type=float, nargs=2, metavar=("X", "Y"), default=None,
                   help="start position in m (default: the world's start; COLD: the far end of the corridor)")
    p.add_argument("--model", default=None, help="a trained DGSM (default: the cached default model for the world)")
    p.add_argument("--out", required=True, help="output folder: knowledge.png, kb/, pddl/, plans.jsonl")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulator and the particle filter (default 0)")
    _add_policy(p)
    p.add_argument("--max-steps", type=int, default=None, help="fail after this many actions (default 2000)")
    p.add_argument("--particles", type=int, default=None, help="particles of the filter (default 30)")
    p.add_argument("--novelty-threshold", type=float, default=None,
                   help="log-likelihood below which a place is novel (default: the model's)")
    p.add_argument("--ask", choices=("simulated", "terminal", "none"), default="simulated",
                   help="who answers the robot's questions: the world's annotation (default), a person at the "
                   "terminal, or nobody (no questions)")
    p.add_argument("--record", metavar="FILE", default=None,
                   help="record the run as a ROS 2 bag: FILE.mcap one MCAP file, else a rosbag2 folder")
    p.add_argument("--live", type=int, nargs="?", const=8765, default=None, metavar="PORT",
                   help="stream the run to Foxglove over its WebSocket protocol on PORT (default 8765; 0 = any "
                        "free port), bound to 127.0.0.1")
    p.add_argument("--live-host", default=None, metavar="ADDRESS",
                   help="bind the live view to this address instead of 127.0.0.1 (exposes it to that network)")
    add_data(p)
    add_json(p)
    p.set_defaults(func=_cmd_explore)


def add_plan(sub) -> None:
    """The ``plan`` command and its options."""
    p = sub.add_parser("plan", help="plan one goal on a saved knowledge base; write the PDDL and the plan")
    p.add_argument("kb", help="the saved knowledge base folder")
    p.add_argument("--goal", required=True, help="at:PLACE | find-place:CATEGORY | find-room:CATEGORY | explore | "
                   "ask[:PLACE]")
    p.add_argument("--planner", default="fast-downward", help="unified-planning planner (default fast-downward)")
    p.add_argument("--method", choices=("auto", "flat", "hierarchical"), default="auto",
                   help="flat, hierarchical, or auto (hierarchical from 400 nodes on)")
    p.add_argument("--robot", type=int, default=None, help="plan from this place (default: the robot's)")
    p.add_argument("--no-expectations", action="store_true", help="ignore the expected categories at placeholders")
    p.add_argument("--timeout", type=float, default=60.0, help="planner time limit in s (default 60)")
    p.add_argument("--pddl-out", default=None, metavar="DIR", help="write domain.pddl and problem.pddl there")
    add_json(p)
    p.set_defaults(func=_cmd_plan)
