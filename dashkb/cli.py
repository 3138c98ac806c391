"""The ``dashkb`` command. Thin: it parses arguments and calls the packages.

Every command that reports figures takes ``--json FILE`` and writes them there (atomically);
the README documents the keys of each.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from dashkb import __version__
from dashkb.errors import DashkbError

__all__ = ["main", "build_parser"]


def _write_json(path: str | None, payload: dict) -> None:
    if not path:
        return
    from dashkb.perception.io import atomic_write_text

    atomic_write_text(path, json.dumps(payload, indent=2, sort_keys=False, default=_json_default) + "\n")


def _json_default(obj):
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _add_json(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", metavar="FILE", help="also write the figures to FILE as JSON")


def _add_data(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", metavar="DIR", default=None,
                   help="folder of shared real data (default: $DASHKB_DATA, else ../shared/data)")


# ---------------------------------------------------------------------------------------------
# dashkb info
# ---------------------------------------------------------------------------------------------

def _cmd_info(args: argparse.Namespace) -> int:
    from dashkb.perception.sources import open_source, summarize

    stream = open_source(args.path, scan_topic=args.scan_topic, odom_topic=args.odom_topic)
    summary = summarize(stream)
    print(f"{args.path}")
    print(f"  format:      {summary['format']}")
    print(f"  scans:       {summary['scans']}")
    print(f"  odometry:    {summary['odometry']}")
    b = summary["beams"]
    if b:
        print(f"  beams:       {b['count']} from {b['angle_min_deg']:.2f} to {b['angle_max_deg']:.2f} deg, "
              f"range {b['range_min_m']:.2f}-{b['range_max_m']:.2f} m, no return {100 * b['no_return_fraction']:.1f} %")
    print(f"  time span:   {summary['time_span_s']:.3f} s")
    print(f"  reference:   {'yes' if summary['reference_poses'] else 'no'}")
    for key, value in summary.get("meta", {}).items():
        print(f"  {key + ':':<12} {value}")
    probs = summary["problems"]
    print(f"  problems:    {len(probs)}")
    for p in probs[:50]:
        print(f"    line {p['line']}: {p['message']}")
    if len(probs) > 50:
        print(f"    ... and {len(probs) - 50} more (all are in --json)")
    _write_json(args.json, summary)
    return 0


# ---------------------------------------------------------------------------------------------
# dashkb show
# ---------------------------------------------------------------------------------------------

def _cmd_show_map(args: argparse.Namespace) -> int:
    from dashkb.perception.world import world_from_name

    world = world_from_name(args.world, data_dir=args.data)
    from dashkb.perception.figures import draw_world

    out = draw_world(world, args.out, labels=not args.no_labels)
    print(f"wrote {out}")
    return 0


# [cli:show-commands] (helpers add `show` subcommand handlers above this line)


# ---------------------------------------------------------------------------------------------
# dashkb simulate / demo
# ---------------------------------------------------------------------------------------------

def _cmd_simulate(args: argparse.Namespace) -> int:
    from dashkb.perception.demo import simulate_world_drive

    summary = simulate_world_drive(args.world, args.out, data_dir=args.data, seed=args.seed,
                                   max_scans=args.max_scans)
    _write_json(args.json, summary)
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from dashkb.perception.demo import run_demo

    summary = run_demo(args.out, data_dir=args.data, world=args.world)
    _write_json(args.json, summary)
    return 0


# [cli:commands] (helpers add command handlers above this line)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dashkb",
        description="dashkb: a planner-facing spatial knowledge base (DASH) for mobile robots.",
    )
    parser.add_argument("--version", action="version", version=f"dashkb {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("info", help="print what a laser log or bag holds (sensors, counts, problems)")
    p.add_argument("path", help="a CARMEN log (.log, .log.gz, .clf) or a ROS 1/2 bag")
    p.add_argument("--scan-topic", default=None, help="bag topic of sensor_msgs/LaserScan (default: the only one)")
    p.add_argument("--odom-topic", default=None, help="bag topic of nav_msgs/Odometry (default: the only one)")
    _add_json(p)
    p.set_defaults(func=_cmd_info)

    show = sub.add_parser("show", help="draw figures")
    show_sub = show.add_subparsers(dest="what", metavar="WHAT")
    p = show_sub.add_parser("map", help="draw a world's map with room outlines and category names")
    p.add_argument("world", help="generated[:SEED] | tiny:NAME | cold:stockholm-N | path/to/map.yaml")
    p.add_argument("--out", required=True, help="PNG file to write")
    p.add_argument("--no-labels", action="store_true", help="do not write category names")
    _add_data(p)
    p.set_defaults(func=_cmd_show_map)
    # [cli:show-parsers] (helpers add `show` subparsers above this line)

    p = sub.add_parser("simulate", help="drive the simulated robot through every room of a world; draw the scans")
    p.add_argument("world", help="generated[:SEED] | tiny:NAME | cold:stockholm-N | path/to/map.yaml")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--seed", type=int, default=0, help="seed of the laser and odometry noise")
    p.add_argument("--max-scans", type=int, default=None, help="stop after this many scans")
    _add_data(p)
    _add_json(p)
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("demo", help="the main job on the embedded default (what `make demo` runs)")
    p.add_argument("--out", default="demo-out", help="output folder (default: demo-out)")
    p.add_argument("--world", default=None, help="run on this world only (default: a generated floor, "
                   "and COLD-Stockholm floor 5 when the data is present)")
    _add_data(p)
    _add_json(p)
    p.set_defaults(func=_cmd_demo)

    # [cli:parsers] (helpers add subparsers above this line)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0 if args.command is None else 2
    try:
        return int(args.func(args) or 0)
    except DashkbError as exc:
        print(f"dashkb {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
