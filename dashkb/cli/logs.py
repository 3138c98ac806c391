"""``dashkb info`` and ``dashkb map``: what a laser log or bag holds, and its occupancy-grid map."""

from __future__ import annotations

import argparse

from dashkb.cli.common import add_json, add_pose_options, print_poses, write_json


def _cmd_info(args: argparse.Namespace) -> int:
    from dashkb.perception.diagnosis import diagnose_odometry
    from dashkb.perception.sensors import SensorStream
    from dashkb.perception.sources import open_source, summarize

    stream = open_source(args.path, scan_topic=args.scan_topic, odom_topic=args.odom_topic)
    messages = list(stream)
    summary = summarize(SensorStream(messages, source=stream.source, meta=stream.meta, problems=stream.problems))
    # the odometry diagnosis: {"line": None, "time": t or None, "message"} after the reader's lines
    summary["problems"] = summary["problems"] + diagnose_odometry(messages)
    print(f"{args.path}")
    print(f"  format:      {summary['format']}")
    print(f"  scans:       {summary['scans']}")
    print(f"  odometry:    {summary['odometry']}")
    b = summary["beams"]
    if b:
        print(f"  beams:       {b['count']} from {b['angle_min_deg']:.2f} to {b['angle_max_deg']:.2f} deg, "
              f"range {b['range_min_m']:.2f}-{b['range_max_m']:.2f} m, no return {100 * b['no_return_fraction']:.1f} %")
    span = summary["time_span_s"]
    print(f"  time span:   {'unknown (the file has no clock)' if span is None else f'{span:.3f} s'}")
    print(f"  reference:   {'yes' if summary['reference_poses'] else 'no'}")
    shown = {"format", "scans", "odometry", "beams", "time_span_s"}
    details = {k: v for k, v in summary.get("meta", {}).items() if k not in shown}
    if details:
        print("  details:     " + ", ".join(f"{k}={v}" for k, v in details.items()))
    probs = summary["problems"]
    print(f"  problems:    {len(probs)}")
    for p in probs[:50]:
        where = (f"line {p['line']}" if p.get("line") is not None
                 else f"t={p['time']:.3f} s" if p.get("time") is not None else "log")
        print(f"    {where}: {p['message']}")
    if len(probs) > 50:
        print(f"    ... and {len(probs) - 50} more (all are in --json)")
    write_json(args.json, summary)
    return 0


def _cmd_map(args: argparse.Namespace) -> int:
    from dashkb.errors import InvalidInputError
    from dashkb.perception.slam import SlamConfig, default_slam_config, run_slam, slam_summary, write_slam_outputs
    from dashkb.perception.poses import map_with_poses, pose_summary
    from dashkb.perception.sources import external_poses, odometry_topic_beside, open_source

    track = external_poses(args.path, args.poses, args.pose_topic)
    if args.slam == "graph":
        bad = [f"--{k}" for k, v in (("particles", args.particles), ("kernel", args.kernel), ("preset", args.preset))
               if v is not None]
        if bad and track is None:
            raise InvalidInputError(f"{', '.join(bad)} apply to --slam rbpf only")
        overrides = {"resolution": args.resolution, "linear_update": args.linear_update,
                     "angular_update": args.angular_update}
        config = default_slam_config("graph", **{k: v for k, v in overrides.items() if v is not None})
    else:
        overrides = {"particles": args.particles, "resolution": args.resolution,
                     "linear_update": args.linear_update, "angular_update": args.angular_update,
                     "kernel_size": args.kernel}
        overrides = {k: v for k, v in overrides.items() if v is not None}
        # the RBPF's default is the configuration that processes every scan (thinned logs and
        # dense ones alike: see dashkb.perception.slam); gmapping is one flag away
        config = SlamConfig(**overrides) if args.preset == "gmapping" else default_slam_config("rbpf", **overrides)
    odom_topic = odometry_topic_beside(args.path, args.pose_topic, args.odom_topic)
    stream = open_source(args.path, scan_topic=args.scan_topic, odom_topic=odom_topic)
    if track is not None:  # the user's own poses: every scan integrated at them, no SLAM
        known = {"particles": 1, "linear_update": 0.0, "angular_update": 0.0}
        res_only = {"resolution": args.resolution} if args.resolution is not None else {}
        result, skipped = map_with_poses(stream, track, SlamConfig(**{**res_only, **known}), progress=True,
                                         max_scans=args.max_scans)
    else:
        result = run_slam(stream, config, rng=args.seed, progress=True, max_scans=args.max_scans)
    paths = write_slam_outputs(result, args.out)
    summary = slam_summary(result)
    if track is not None:
        summary["poses"] = pose_summary(track, skipped)
        print_poses(summary["poses"])
    print(f"{args.path}: {summary['method']} SLAM, {summary['scans']} scans, {summary['processed']} processed, "
          f"{summary['ms_per_scan']:.1f} ms per processed scan (SLAM CPU), {summary['wall_s']:.1f} s wall")
    for key in ("slam", "odometry"):
        if key in summary:
            e = summary[key]
            print(f"  {key:<9} relative error: {e['trans_err_m']['mean']:.3f} +- {e['trans_err_m']['std']:.3f} m, "
                  f"{e['rot_err_deg']['mean']:.2f} +- {e['rot_err_deg']['std']:.2f} deg ({e['pairs']} pairs 1-10 m apart)")
    if result.method == "graph":
        st = summary["stats"]
        print(f"  loop closures: {st['loop_closures']} accepted of {st['loop_attempts']} searches, "
              f"{st['loops_rejected']} rejected by the robust kernel")
    warns = summary["warnings"]
    print(f"  warnings:  {len(warns)}")
    for w in warns[:10]:
        print(f"    scan {w['scan']}: {w['message']}")
    if len(warns) > 10:
        print(f"    ... and {len(warns) - 10} more (all are in --json)")
    for p in paths.values():
        print(f"  wrote {p}")
    write_json(args.json, summary)
    return 0


def add_info(sub) -> None:
    """The ``info`` command and its options."""
    p = sub.add_parser("info", help="print what a laser log or bag holds (sensors, counts, problems)")
    p.add_argument("path", help="a CARMEN log (.log, .log.gz, .clf) or a ROS 1/2 bag")
    p.add_argument("--scan-topic", default=None, help="bag topic of sensor_msgs/LaserScan (default: the only one)")
    p.add_argument("--odom-topic", default=None, help="bag topic of nav_msgs/Odometry (default: the only one)")
    add_json(p)
    p.set_defaults(func=_cmd_info)


def add_map(sub) -> None:
    """The ``map`` command and its options."""
    p = sub.add_parser("map", help="build an occupancy-grid map from a laser log or bag (graph SLAM on GTSAM, or RBPF)")
    p.add_argument("path", help="a CARMEN log (.log, .log.gz, .clf) or a ROS 1/2 bag")
    p.add_argument("--out", required=True, help="output folder: map.yaml + map.pgm, map.png, trajectory.csv")
    p.add_argument("--slam", choices=("graph", "rbpf"), default="graph",
                   help="graph: correlative scan matching and loop closure on a GTSAM pose graph (default); "
                        "rbpf: the Rao-Blackwellized particle filter (GMapping)")
    p.add_argument("--particles", type=int, default=None, help="rbpf: number of particles (default 30)")
    p.add_argument("--resolution", type=float, default=None, help="cell size in m (default 0.05)")
    p.add_argument("--max-scans", type=int, default=None, help="stop after this many scans")
    p.add_argument("--seed", type=int, default=0, help="seed of the filter's randomness (default 0)")
    p.add_argument("--linear-update", type=float, default=None,
                   help="process a scan after this much travel in m (graph 0.25, rbpf 0 = every scan; "
                        "always when the odometry is missing or stale)")
    p.add_argument("--angular-update", type=float, default=None,
                   help="... or this much turning in rad (graph 0.2, rbpf 0)")
    p.add_argument("--preset", choices=("gmapping", "thinned"), default=None,
                   help="rbpf: parameters: GMapping's defaults, or thinned (every scan processed, 2-cell kernel, "
                        "motion per odometry reading; the default)")
    p.add_argument("--kernel", type=int, default=None, help="rbpf: scan-matching search kernel in cells (default 2)")
    p.add_argument("--scan-topic", default=None, help="bag topic of sensor_msgs/LaserScan (default: the only one)")
    p.add_argument("--odom-topic", default=None, help="bag topic of nav_msgs/Odometry (default: the only one)")
    add_pose_options(p)
    add_json(p)
    p.set_defaults(func=_cmd_map)
