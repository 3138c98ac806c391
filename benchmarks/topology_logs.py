"""Benchmark: the topological layer that ``dashkb build --log`` makes on the real laser logs.

For each log of ``../shared/data/carmen-radish-corrected`` it runs the mapping loop (the RBPF
with the mapping loop's defaults, the default DGSM) and prints: scans, processed scans, places,
placeholders, ``components`` (connected pieces of the graph of places and the paths between
them), ``moved`` (node moves made to follow the filter's corrections of the poses the nodes are
anchored to), where the places lie in the final map of the best particle (share of places on a
FREE, OCCUPIED or UNKNOWN cell: a place left in unknown space beside a corridor is one the map
has moved away from), wall and CPU time. ``--no-follow`` turns the anchoring off
(``MappingConfig.follow_corrections = False``) to measure what it changes; ``--poses ref``
maps at the logs' reference poses instead of running the filter (known poses: nothing moves).

Usage::

    .venv/bin/python benchmarks/topology_logs.py [--logs intel aces freiburg-079] [--no-follow]
                                                 [--max-scans N] [--particles N] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _reference_track(path):
    from dashkb.perception.carmen import read_carmen
    from dashkb.perception.poses import PoseTrack
    from dashkb.perception.sensors import LaserScan

    t, p = [], []
    for m in read_carmen(path):
        if isinstance(m, LaserScan) and m.reference_pose is not None and (not t or m.timestamp > t[-1]):
            t.append(m.timestamp)
            p.append(m.reference_pose.as_array())
    return PoseTrack(np.array(t), np.array(p), source=f"{path} (reference poses)")


def run_one(log: Path, model, threshold, *, follow: bool, max_scans, particles, poses: bool) -> dict:
    from dashkb.abox.mapping import MappingConfig, build_knowledge_base
    from dashkb.perception.maps import FREE, OCCUPIED
    from dashkb.perception.sources import open_source

    config = MappingConfig(follow_corrections=follow)
    if particles is not None:
        config = replace(config, slam=replace(config.slam, particles=int(particles)))
    track = _reference_track(log) if poses else None
    t0, c0 = time.perf_counter(), time.process_time()
    res = build_knowledge_base(open_source(log), model, config=config, progress=False, max_scans=max_scans,
                               novelty_threshold=threshold, poses=track)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    kb = res.kb
    g = kb.topology.graph
    places = kb.topology.places()
    xy = np.array([g.nodes[p]["xy"] for p in places]).reshape(-1, 2)
    states = res.global_map.state_at(xy) if len(xy) else np.zeros(0, np.uint8)
    comps = kb.topology.components()
    n = max(len(places), 1)
    return {
        "log": log.name, "scans": res.scans, "processed": res.processed, "places": len(places),
        "placeholders": len(kb.topology.placeholders()), "components": len(comps),
        "component_sizes": [len(c) for c in comps][:10], "moved": res.moved,
        "places_free": float((states == FREE).sum() / n), "places_occupied": float((states == OCCUPIED).sum() / n),
        "places_unknown": float((states == 2).sum() / n), "wall_s": wall, "cpu_s": cpu,
        "ms_per_update_cpu": 1000.0 * cpu / max(res.processed, 1),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--logs", nargs="+", default=["intel", "aces", "freiburg-079"],
                    help="log names (NAME-corrected.log.gz); 'all' for the nine")
    ap.add_argument("--data", default=None, help="shared data folder (default ../shared/data)")
    ap.add_argument("--no-follow", action="store_true", help="nodes do not follow the filter's corrections")
    ap.add_argument("--poses", choices=("filter", "ref"), default="filter",
                    help="run the filter (default) or map at the logs' reference poses")
    ap.add_argument("--max-scans", type=int, default=None)
    ap.add_argument("--particles", type=int, default=None)
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args(argv)

    from dashkb.perception.io import default_data_dir
    from dashkb.tbox.models import default_model

    folder = (Path(args.data) if args.data else default_data_dir()) / "carmen-radish-corrected"
    if not folder.is_dir():
        print(f"no data: {folder} is absent", file=sys.stderr)
        return 1
    names = sorted(p.name.split("-corrected")[0] for p in folder.glob("*-corrected.log.gz")) \
        if args.logs == ["all"] else args.logs
    model, info = default_model(None, progress=False)
    threshold = info.get("novelty_threshold")
    rows = []
    head = (f"{'log':<18}{'scans':>6}{'proc':>6}{'places':>7}{'phold':>6}{'comp':>5}{'moved':>7}"
            f"{'free':>6}{'occ':>6}{'unkn':>6}{'wall s':>8}{'cpu s':>7}{'ms/upd':>7}")
    print(f"follow corrections: {not args.no_follow}; poses: {args.poses}")
    print(head)
    for name in names:
        log = folder / f"{name}-corrected.log.gz"
        r = run_one(log, model, threshold, follow=not args.no_follow, max_scans=args.max_scans,
                    particles=args.particles, poses=args.poses == "ref")
        rows.append(r)
        print(f"{name:<18}{r['scans']:>6}{r['processed']:>6}{r['places']:>7}{r['placeholders']:>6}"
              f"{r['components']:>5}{r['moved']:>7}{r['places_free']:>6.2f}{r['places_occupied']:>6.2f}"
              f"{r['places_unknown']:>6.2f}{r['wall_s']:>8.0f}{r['cpu_s']:>7.0f}{r['ms_per_update_cpu']:>7.0f}",
              flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps({"follow_corrections": not args.no_follow, "poses": args.poses,
                                               "max_scans": args.max_scans, "particles": args.particles,
                                               "model": {k: v for k, v in info.items()
                                                         if isinstance(v, (str, int, float, bool))},
                                               "rows": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
