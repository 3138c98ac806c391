"""Benchmark: the perceptual layer on the simulator along a route through a COLD floor, against
the real floor map.

Usage::

    .venv/bin/python benchmarks/perceptual_window.py [--data DIR] [--floor 5] [--particles 30]
                                                     [--resolution 0.05] [--window 10]
                                                     [--every 5] [--seed 0] [--max-scans N]
                                                     [--json FILE]

The simulator (``dashkb.perception.simulator``, default laser: 361 beams over 180 deg, 30 m,
1 cm range noise; default odometry noise) drives ``route_through_rooms`` through
COLD-Stockholm floor N (``world_from_name('cold:stockholm-N')``). The RBPF (GMapping's
defaults: this stream is dense, 10 scans/s at 0.5 m/s) maps it, and every ``--every``-th
processed scan the perceptual layer (the best particle's grid cropped to the window centred
on the robot) is compared with the real floor map at the same place
(:func:`dashkb.abox.perceptual.window_agreement`: the window's known cells are taken into the
map frame by the transform that puts the estimated robot pose on the true one, so the figure
measures local correctness, not global drift). Printed: the mean (and min) over the windows
of the agreement of known cells (strict, and with occupied cells counting within 0.1 m of a
map wall), of free and occupied cells, the window's known fraction; and the relative pose
error of the SLAM trajectory and of odometry against the true poses.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=None, help="shared data folder (default: $DASHKB_DATA, else ../shared/data)")
    ap.add_argument("--floor", default="5")
    ap.add_argument("--particles", type=int, default=30)
    ap.add_argument("--resolution", type=float, default=0.05)
    ap.add_argument("--window", type=float, default=10.0, help="window side [m] (default 10)")
    ap.add_argument("--every", type=int, default=5, help="evaluate every N-th processed scan (default 5)")
    ap.add_argument("--tolerance", type=float, default=0.1, help="[m] for the tolerant occupied figure")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-scans", type=int, default=None)
    ap.add_argument("--json", default=None, metavar="FILE")
    args = ap.parse_args(argv)

    from tqdm import tqdm

    from dashkb.abox.perceptual import perceptual_layer_from_slam, window_agreement
    from dashkb.perception.evaluation import relative_pose_errors
    from dashkb.perception.io import atomic_write_text
    from dashkb.perception.sensors import LaserScan, Odometry
    from dashkb.perception.simulator import route_through_rooms, simulate_drive
    from dashkb.perception.slam import RbpfSlam, SlamConfig
    from dashkb.perception.world import world_from_name

    warnings.simplefilter("ignore")
    name = f"cold:stockholm-{args.floor}"
    t0 = time.perf_counter()
    try:
        world = world_from_name(name, data_dir=args.data)
    except FileNotFoundError as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 2
    route = route_through_rooms(world, rng=args.seed)
    stream = simulate_drive(world, route, rng=args.seed, max_scans=args.max_scans)
    setup_s = time.perf_counter() - t0
    length = float(np.hypot(*np.diff(route, axis=0).T).sum())

    slam = RbpfSlam(SlamConfig(particles=args.particles, resolution=args.resolution), rng=args.seed)
    rows, est, odo, ref = [], [], [], []
    last_odom = None
    t1 = time.perf_counter()
    bar = tqdm(unit="scan", desc="simulate+slam", leave=False, disable=None)
    for msg in stream:
        if isinstance(msg, Odometry):
            last_odom = msg.pose
        if not slam.add(msg):
            if isinstance(msg, LaserScan):
                bar.update(1)
            continue
        bar.update(1)
        est.append(slam.best_pose().as_array())
        odo.append(last_odom.as_array())
        ref.append(msg.reference_pose.as_array())
        if (slam.processed - 1) % args.every == 0:
            layer = perceptual_layer_from_slam(slam, size=args.window, timestamp=msg.timestamp)
            a = window_agreement(layer, world.map, reference_pose=msg.reference_pose, tolerance=args.tolerance)
            rows.append({"scan": slam.scans, "processed": slam.processed, "known_fraction": layer.known_fraction(),
                         **a.as_dict()})
    bar.close()
    run_s = time.perf_counter() - t1
    # the window at the very end, too
    keys = ("agreement", "agreement_with_tolerance", "free_agreement", "occupied_agreement",
            "occupied_within_tolerance", "known_fraction")
    stats = {k: {"mean": float(np.nanmean([r[k] for r in rows])), "min": float(np.nanmin([r[k] for r in rows]))}
             for k in keys} if rows else {}
    traj = slam.best_trajectory()
    ref_a = np.array(ref)
    e_slam = relative_pose_errors(traj, ref_a).as_dict()
    e_odo = relative_pose_errors(np.array(odo), ref_a).as_dict()
    print()
    print(f"{name}: route {length:.1f} m through {len(world.rooms)} rooms, {slam.scans} scans, "
          f"{slam.processed} processed, {args.particles} particles at {args.resolution} m, "
          f"window {args.window} m, {len(rows)} windows compared")
    print(f"  setup {setup_s:.1f} s, simulate + SLAM {run_s:.1f} s wall, "
          f"{1000 * slam.slam_s / max(slam.processed, 1):.1f} ms filter CPU per processed scan")
    print(f"  {'figure':<28} {'mean':>7} {'min':>7}")
    for k in keys:
        print(f"  {k:<28} {stats[k]['mean']:>7.3f} {stats[k]['min']:>7.3f}")
    for label, e in (("SLAM", e_slam), ("odometry", e_odo)):
        print(f"  {label:<9} relative error {e['trans_err_m']['mean']:.3f} +- {e['trans_err_m']['std']:.3f} m, "
              f"{e['rot_err_deg']['mean']:.2f} +- {e['rot_err_deg']['std']:.2f} deg ({e['pairs']} pairs)")
    if args.json:
        atomic_write_text(args.json, json.dumps({
            "world": name, "route_m": length, "scans": slam.scans, "processed": slam.processed,
            "particles": args.particles, "resolution": args.resolution, "window_m": args.window,
            "tolerance_m": args.tolerance, "windows": len(rows), "agreement": stats, "per_window": rows,
            "slam": e_slam, "odometry": e_odo, "setup_s": setup_s, "run_s": run_s,
            "ms_per_scan": 1000 * slam.slam_s / max(slam.processed, 1),
        }, indent=2, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
