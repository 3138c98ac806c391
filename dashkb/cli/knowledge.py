"""``dashkb query``, ``dashkb build`` and ``dashkb export``: building a knowledge base, querying a
saved one and writing it as a ROS 2 bag."""

from __future__ import annotations

import argparse
import sys

from dashkb.cli.common import add_data, add_json, add_pose_options, model_line, print_poses, write_json


def _query_epilog() -> str:
    from dashkb.abox.queries import NAMED_QUERIES

    lines = ["named queries (arguments in order, or as name=value):"]
    for q in NAMED_QUERIES.values():
        lines.append(f"  {q.usage()}")
        lines.append(f"      {q.summary}")
        for prm in q.params:
            lines.append(f"      {prm.name}: {prm.help}")
    lines.append("--sparql FILE runs a read-only SPARQL query over the ABox and the ontology "
                 "(prefixes dash, rdf, rdfs, owl, xsd, skos predeclared).")
    return "\n".join(lines)


def _cmd_query(args: argparse.Namespace) -> int:
    from dashkb.abox.kb import KnowledgeBase
    from dashkb.abox.queries import named_query

    if (args.name is None) == (args.sparql is None):
        print("dashkb query: error: give a query NAME or --sparql FILE (not both); "
              "`dashkb query --help` lists the named queries", file=sys.stderr)
        return 2
    if args.sparql is None:
        q = named_query(args.name)  # before loading: a wrong name fails fast
        names = {prm.name for prm in q.params}
        positional, keywords = [], {}
        for a in args.args:
            key, eq, value = a.partition("=")
            if eq and key in names:
                keywords[key] = value
            else:
                positional.append(a)
    elif args.args:
        print("dashkb query: error: --sparql takes no query arguments", file=sys.stderr)
        return 2
    kb = KnowledgeBase.load(args.kb, verify_rdf=False)
    if args.sparql is not None:
        result = kb.sparql_file(args.sparql, allow_service=args.allow_service)
        what = {"sparql": str(args.sparql)}
    else:
        result = kb.query(args.name, *positional, **keywords)
        what = {"query": args.name, "args": list(args.args)}
    print(result.table(max_rows=args.limit))
    write_json(args.json, {"kb": str(args.kb), **what, **result.to_json()})
    return 0


def _cmd_build(args: argparse.Namespace) -> int:
    from dashkb.abox.mapping import run_build

    summary = run_build(world=args.world, log=args.log, model_path=args.model, out_dir=args.out,
                        data_dir=args.data, seed=args.seed, route_seed=args.route_seed, max_scans=args.max_scans,
                        particles=args.particles, scan_topic=args.scan_topic, odom_topic=args.odom_topic,
                        novelty_threshold=args.novelty_threshold, poses=args.poses, pose_topic=args.pose_topic,
                        record=args.record, slam=args.slam)
    if "poses" in summary:
        print_poses(summary["poses"])
    print(f"{summary['source']}: {summary['method']} SLAM, {summary['scans']} scans ({summary['processed']} processed), "
          f"{summary['places']} places in {summary['components']} connected piece(s), "
          f"{summary['placeholders']} placeholders, "
          f"{summary['update_ms']:.0f} ms per update, {summary['wall_s']:.1f} s")
    for key in ("mean_spacing_m", "coverage", "semantic_accuracy"):
        if summary.get(key) is not None:
            print(f"  {key}: {summary[key]:.3f}")
    if summary["method"] == "graph":
        print(f"  loop closures: {summary['loop_closures']}; places moved with the corrections: "
              f"{summary['moved_nodes']}")
    warns = summary["warnings"]
    if warns:
        print(f"  warnings: {len(warns)}")
        for w in warns[:10]:
            print(f"    scan {w['scan']}: {w['message']}")
        if len(warns) > 10:
            print(f"    ... and {len(warns) - 10} more (all are in --json)")
    if "novelty" in summary:
        nv = summary["novelty"]
        fmt = lambda v: "n/a" if v is None else f"{v:.3f}"  # noqa: E731
        print(f"  novelty: recall {fmt(nv['recall'])}, precision {fmt(nv['precision'])} "
              f"({nv['novel_places']} places in novel rooms, {nv['flagged']} flagged)")
    if "authors_places" in summary:
        print(f"  the authors' topological maps of this floor hold {summary['authors_places']['mean']:.0f} places "
              f"on average ({len(summary['authors_places']['sequences'])} sequences)")
    print(model_line(summary.get("model")))
    print(f"  knowledge base: {summary['kb']}")
    for f in summary["figures"]:
        print(f"  figure: {f}")
    if "recording" in summary:
        print(f"  recording: {summary['recording']['path']}")
    write_json(args.json, summary)
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from dashkb.abox.recording import export_kb

    res = export_kb(args.kb, args.mcap, map_path=args.map, events_path=args.events,
                    trajectory_path=args.trajectory, overwrite=True)
    print(f"{args.kb} -> {res['out']}: " + ", ".join(f"{t} {n}" for t, n in sorted(res["topics"].items())))
    for key in ("map", "trajectory", "events"):
        print(f"  {key}: {res[key] or 'none found beside the knowledge base'}")
    write_json(args.json, res)
    return 0


def add_query(sub) -> None:
    """The ``query`` command and its options."""
    p = sub.add_parser("query", help="run a named affordance query or a SPARQL file on a saved knowledge base",
                       description="Run a named affordance query, or a SPARQL query from a file, on a knowledge "
                                   "base saved by dashkb (a folder with manifest.json); print a table.",
                       epilog=_query_epilog(), formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("kb", help="the saved knowledge base folder")
    p.add_argument("name", nargs="?", default=None, help="a named query (listed below)")
    p.add_argument("args", nargs="*", help="its arguments, in order or as name=value")
    p.add_argument("--sparql", metavar="FILE", default=None, help="run the SPARQL query in FILE instead")
    p.add_argument("--allow-service", action="store_true",
                   help="let --sparql's SERVICE clauses query other servers over the network (refused by default)")
    p.add_argument("--limit", type=int, default=None, metavar="N", help="print at most N rows (JSON has all)")
    add_json(p)
    p.set_defaults(func=_cmd_query)


def add_build(sub) -> None:
    """The ``build`` command and its options."""
    p = sub.add_parser("build", help="build the knowledge base (all four layers) from a world or a log")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--world", help="simulate a drive through every room of a world: generated[:SEED] | "
                     "tiny:NAME | cold:stockholm-N | map.yaml")
    src.add_argument("--log", metavar="LOG_OR_BAG", help="a CARMEN log or a ROS 1/2 bag")
    p.add_argument("--model", default=None, help="a trained DGSM (default: the cached default model for the "
                   "world, trained on first use)")
    p.add_argument("--out", required=True, help="output folder (knowledge base in OUT/kb, figures)")
    p.add_argument("--seed", type=int, default=0, help="seed of the laser and odometry noise and the particle "
                   "filter (default 0)")
    p.add_argument("--route-seed", type=int, default=None,
                   help="seed of the route's start (default: --seed; give the same one to compare noise seeds "
                        "on one route)")
    p.add_argument("--max-scans", type=int, default=None, help="stop after this many scans")
    p.add_argument("--slam", choices=("graph", "rbpf"), default="graph",
                   help="the SLAM of the mapping loop: graph (default, GTSAM pose graph with loop closure) or rbpf")
    p.add_argument("--particles", type=int, default=None, help="particles of the RBPF (--slam rbpf; default 30)")
    p.add_argument("--novelty-threshold", type=float, default=None,
                   help="log-likelihood below which a place is novel (default: the model's, chosen on its training data)")
    p.add_argument("--scan-topic", default=None, help="bag topic of the laser scans")
    p.add_argument("--odom-topic", default=None, help="bag topic of the odometry")
    add_pose_options(p)
    p.add_argument("--record", metavar="FILE", default=None,
                   help="also record the run as a ROS 2 bag: FILE.mcap one MCAP file, else a rosbag2 folder")
    add_data(p)
    add_json(p)
    p.set_defaults(func=_cmd_build)


def add_export(sub) -> None:
    """The ``export`` command and its options."""
    p = sub.add_parser("export", help="write a saved knowledge base as an MCAP ROS 2 bag (rviz2, Foxglove)")
    p.add_argument("kb", help="the saved knowledge base folder")
    p.add_argument("--mcap", required=True, metavar="FILE", help="the bag to write (FILE.mcap: one MCAP file)")
    p.add_argument("--map", default=None, metavar="MAP_YAML",
                   help="the global map (default: map.yaml beside the knowledge base, if any)")
    p.add_argument("--events", default=None, metavar="JSONL",
                   help="the loop's event log (default: plans.jsonl beside the knowledge base, if any)")
    p.add_argument("--trajectory", default=None, metavar="CSV",
                   help="the trajectory (default: trajectory.csv beside the knowledge base, if any)")
    add_json(p)
    p.set_defaults(func=_cmd_export)
