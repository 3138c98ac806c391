"""Benchmark: planning problems from the knowledge base on office floors of 100, 1,000, 10,000 places.

For each size (a synthetic office floor, :func:`dashkb.planning.synthetic.office_view`: rooms of
lattice places on both sides of corridors, doorways, unexplored rooms behind placeholders,
novel rooms) and each goal, it measures:

* ``kb_view_s``: the planning view from the knowledge base's layers (a TopologicalLayer and a
  SemanticLayer holding the floor, :func:`planning_view_from_layers`);
* ``fast_s``: problem generation with the fast writer (facts + PDDL text);
* ``pddlwriter_s``: the same problem through a unified-planning ``Problem`` and its
  ``PDDLWriter``, in a subprocess killed after ``--writer-timeout`` seconds (60; not tried
  again at larger sizes once it ran out of time), and whether its text states the same problem
  as the fast writer's (``same``); ``ratio`` = pddlwriter_s / fast_s;
* ``flat_s``: one place-level plan by Fast Downward (problem, translate, search), with
  ``flat_planner_s`` the planner process alone; ``hier_s``: the hierarchical plan (regions,
  room-level plan, room-by-room refinement); ``speedup`` = flat_s / hier_s; the costs of both;
* ``kb_to_plan_s`` = kb_view_s + the faster of the two plans' times.

Targets: 10,000 places from knowledge base to plan in under 10 s; hierarchical at least 5x
faster than flat at 10,000. Timings are wall-clock; the planner runs in its own processes.

Usage::

    .venv/bin/python benchmarks/planning.py [--sizes 100 1000 10000] [--goals at:far find-room:meeting_room]
                                            [--seed 0] [--writer-timeout 60] [--no-flat] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _goal(text: str, view) -> str:
    """``at:far``: the place farthest (straight line) from the robot."""
    if text == "at:far":
        d = np.linalg.norm(view.xy - view.position(view.robot), axis=1)
        d[view.placeholder] = -1
        return f"at:{int(view.nodes[int(np.argmax(d))])}"
    return text


def layers_from_view(view):
    """A TopologicalLayer and a SemanticLayer holding a view's facts (the knowledge base's layers)."""
    from dashkb.abox.semantic import SemanticLayer
    from dashkb.abox.topological import TopologicalLayer

    topo = TopologicalLayer()
    g = topo.graph
    for n, h, xy in zip(view.nodes.tolist(), view.placeholder.tolist(), view.xy.tolist()):
        g.add_node(n, kind="placeholder" if h else "place", xy=tuple(xy), lattice=(n, 0), created=0,
                   visited=None if h else 0)
    for (a, b), p, length in zip(view.edges.tolist(), view.probability.tolist(), view.length_m.tolist()):
        g.add_edge(a, b, probability=p, travelled=False, length_m=length, views={})
    topo.current_place = view.robot
    sem = SemanticLayer(novelty_threshold=-500.0)
    for n, d in view.categories.items():
        sem.set(n, [d.get(c, 0.0) for c in sem.classes], log_likelihood=-1000.0 if n in view.novel else -100.0)
    return topo, sem


def _writer_child(n: int, seed: int, goal: str) -> int:
    """Subprocess: build the same problem, print READY, then time Problem + PDDLWriter."""
    from dashkb.planning.problems import pddl_from_facts, pddl_problem_signature, place_facts, problem_from_facts
    from dashkb.planning.synthetic import office_view

    import unified_planning.io  # noqa: F401  (imported before the clock starts)

    view = office_view(n, rng=seed)
    facts = place_facts(view, _goal(goal, view))
    fast = pddl_problem_signature(pddl_from_facts(facts))
    print("READY", flush=True)
    t0 = time.perf_counter()
    problem = problem_from_facts(facts)
    t1 = time.perf_counter()
    from unified_planning.io import PDDLWriter

    text = PDDLWriter(problem).get_problem()
    t2 = time.perf_counter()
    print(json.dumps({"up_problem_s": t1 - t0, "writer_s": t2 - t1, "total_s": t2 - t0,
                      "same": pddl_problem_signature(text) == fast}), flush=True)
    return 0


def _pddlwriter(n: int, seed: int, goal: str, timeout: float) -> dict:
    proc = subprocess.Popen([sys.executable, __file__, "--writer-child", str(n), str(seed), goal],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        line = proc.stdout.readline()
        if line.strip() != "READY":
            proc.kill()
            return {"status": "error"}
        t0 = time.perf_counter()
        out, _ = proc.communicate(timeout=timeout)
        res = json.loads(out.strip().splitlines()[-1])
        res["status"] = "ok"
        res["wall_s"] = time.perf_counter() - t0
        return res
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        return {"status": f"> {timeout:g} s"}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[100, 1000, 10000])
    ap.add_argument("--goals", nargs="+", default=["at:far", "find-room:meeting_room"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--writer-timeout", type=float, default=60.0, help="PDDLWriter's time limit [s] (60)")
    ap.add_argument("--no-flat", action="store_true", help="skip the flat plans (slow at 10,000)")
    ap.add_argument("--json", default=None, metavar="FILE", help="also write the figures to FILE as JSON")
    ap.add_argument("--writer-child", nargs=3, metavar=("N", "SEED", "GOAL"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.writer_child:
        n, seed, goal = args.writer_child
        return _writer_child(int(n), int(seed), goal)

    from dashkb.planning.hierarchy import solve_hierarchical
    from dashkb.planning.rooms import room_graph_from_view
    from dashkb.planning.problems import pddl_from_facts, place_facts
    from dashkb.planning.solve import solve_flat
    from dashkb.planning.synthetic import office_view
    from dashkb.planning.view import planning_view_from_layers

    rows = []
    writer_failed: dict[str, int] = {}  # goal -> the size at which PDDLWriter ran out of time
    for n in sorted(args.sizes):
        view0 = office_view(n, rng=args.seed)
        topo, sem = layers_from_view(view0)
        t0 = time.perf_counter()
        view = planning_view_from_layers(topo, sem, expectations=view0.expectations,
                                         novel_answers=view0.novel_answers)
        kb_view_s = time.perf_counter() - t0
        regions = len(room_graph_from_view(view).regions)
        for goal_text in args.goals:
            goal = _goal(goal_text, view)
            t0 = time.perf_counter()
            facts = place_facts(view, goal)
            text = pddl_from_facts(facts)
            fast_s = time.perf_counter() - t0
            if goal_text in writer_failed and n > writer_failed[goal_text]:
                w = {"status": f"> {args.writer_timeout:g} s at {writer_failed[goal_text]}"}
            else:
                w = _pddlwriter(n, args.seed, goal_text, args.writer_timeout)
                if w["status"] != "ok":
                    writer_failed[goal_text] = n
            row = {"size": n, "nodes": view.n_nodes, "places": view.n_places, "placeholders": view.n_placeholders,
                   "paths": view.n_paths, "regions": regions, "goal": goal_text, "facts": facts.n_facts,
                   "pddl_bytes": len(text), "kb_view_s": kb_view_s, "fast_s": fast_s,
                   "pddlwriter": w["status"], "pddlwriter_s": w.get("total_s"),
                   "pddlwriter_same": w.get("same"),
                   "ratio": (w["total_s"] / fast_s) if w.get("total_s") else None}
            if not args.no_flat:
                t0 = time.perf_counter()
                flat = solve_flat(view, goal, validate=False, timeout=900)
                row.update(flat_s=time.perf_counter() - t0, flat_planner_s=flat.timings.get("planner_s"),
                           flat_status=flat.status.value, flat_cost=flat.cost)
            t0 = time.perf_counter()
            hier = solve_hierarchical(view, goal, timeout=900, validate=False)
            row.update(hier_s=time.perf_counter() - t0, hier_status=hier.status.value, hier_cost=hier.cost,
                       hier_rooms_s=hier.timings.get("rooms_s"), hier_refine_s=hier.timings.get("refine_s"),
                       room_steps=len(hier.room_steps), segments=len(hier.segments))
            if row.get("flat_s"):
                row["speedup"] = row["flat_s"] / row["hier_s"]
            row["kb_to_plan_s"] = kb_view_s + min(row["hier_s"], row.get("flat_s") or np.inf)
            rows.append(row)
            print(f"  {n:>6} {goal_text:<24} done", file=sys.stderr, flush=True)

    def f(v, fmt="{:.2f}"):
        return "-" if v is None else (fmt.format(v) if isinstance(v, float) else str(v))

    head = ("size", "nodes", "goal", "facts", "fast_s", "pddlwriter_s", "same", "ratio", "flat_s", "planner_s",
            "hier_s", "speedup", "cost flat/hier", "kb->plan_s")
    print(" | ".join(head))
    print(" | ".join("---" for _ in head))
    for r in rows:
        pw = f(r["pddlwriter_s"]) if r["pddlwriter"] == "ok" else r["pddlwriter"]
        print(" | ".join([str(r["size"]), str(r["nodes"]), r["goal"], str(r["facts"]), f(r["fast_s"], "{:.3f}"), pw,
                          f(r["pddlwriter_same"]),
                          f(r["ratio"], "{:.0f}x"), f(r.get("flat_s")), f(r.get("flat_planner_s")), f(r["hier_s"]),
                          f(r.get("speedup"), "{:.1f}x"), f"{f(r.get('flat_cost'))}/{f(r['hier_cost'])}",
                          f(r["kb_to_plan_s"])]))
    big = [r for r in rows if r["size"] == max(args.sizes)]
    for r in big:
        ok_time = r["kb_to_plan_s"] < 10.0
        ok_speed = r.get("speedup") is None or r["speedup"] >= 5.0
        print(f"targets at {r['size']} ({r['goal']}): kb->plan {r['kb_to_plan_s']:.2f} s "
              f"({'<' if ok_time else '>='} 10 s), hierarchical {f(r.get('speedup'), '{:.1f}x')} faster than flat "
              f"({'>=' if ok_speed else '<'} 5x)")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "seed": args.seed}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
