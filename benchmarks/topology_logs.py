"""Benchmark: the topological layer that ``dashkb build --log`` makes on the real laser logs.

For each log of ``../shared/data/carmen-radish-corrected`` it runs the mapping loop (the SLAM
``build`` runs, ``--slam graph|rbpf``, default graph; the default DGSM) and prints: scans,
processed scans, places, placeholders, ``components`` (connected pieces of the graph of places
and the paths between them), ``long`` (travelled paths between places that are not lattice
neighbours), ``moved`` (node moves made to follow the SLAM's corrections of the poses the nodes
are anchored to), ``outside`` (share of places whose position lies outside their own lattice
cell at the end), where the places lie in the final map (share of places on a FREE, OCCUPIED
or UNKNOWN cell: a place left in unknown space beside a corridor is one the map has moved away
from), loop closures, wall and CPU time and CPU ms per processed scan.

Options:

* ``--no-follow`` turns the anchoring off (``MappingConfig.follow_corrections = False``);
* ``--poses ref`` maps at the logs' reference poses instead of running a SLAM (known poses:
  nothing moves);
* ``--drive-links cells|path`` (``TopologyParams.drive_links``): a place in every lattice cell
  a drive crosses, or one travelled path between consecutive places;
* ``--thin K`` keeps every K-th scan of the log (all odometry kept): a dense log made as thin
  as the thinned ones, to compare its places with those of the dense run;
* ``--reference FILE``: a JSON of this benchmark (the dense run) whose places the rows are
  compared with: ``recall`` (share of the reference's places with a place of the row within
  0.8 m, one to one) and ``precision`` (the other way round).

Usage::

    .venv/bin/python benchmarks/topology_logs.py [--logs intel aces freiburg-079] [--slam graph|rbpf]
                                                 [--drive-links cells|path] [--thin K] [--no-follow]
                                                 [--poses filter|ref] [--max-scans N] [--particles N]
                                                 [--reference FILE] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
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


def _thinned(stream, every: int):
    """The stream with every ``every``-th scan kept (odometry and other messages all kept)."""
    from dashkb.perception.sensors import LaserScan, SensorStream

    msgs, k = [], 0
    for m in stream:
        if isinstance(m, LaserScan):
            k += 1
            if (k - 1) % every:
                continue
        msgs.append(m)
    return SensorStream(msgs, source=stream.source, meta={**stream.meta, "scans": None})


def run_one(log: Path, model, threshold, *, follow: bool, max_scans, particles, poses: bool, slam: str = "graph",
            drive_links: str = "cells", thin: int = 1) -> dict:
    from dashkb.abox.mapping import build_knowledge_base, mapping_config
    from dashkb.abox.topological import TopologyParams
    from dashkb.perception.maps import FREE, OCCUPIED
    from dashkb.perception.sources import open_source

    config = mapping_config(slam, particles=particles, follow_corrections=follow,
                            topology=TopologyParams(drive_links=drive_links))
    track = _reference_track(log) if poses else None
    stream = open_source(log)
    if thin > 1:
        stream = _thinned(stream, thin)
    t0, c0 = time.perf_counter(), time.process_time()
    res = build_knowledge_base(stream, model, config=config, progress=False, max_scans=max_scans,
                               novelty_threshold=threshold, poses=track)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    kb = res.kb
    topo = kb.topology
    g = topo.graph
    places = topo.places()
    xy = np.array([g.nodes[p]["xy"] for p in places]).reshape(-1, 2)
    states = res.global_map.state_at(xy) if len(xy) else np.zeros(0, np.uint8)
    cells = topo.lattice.index_of(xy) if len(xy) else np.zeros((0, 2), int)
    own = np.array([g.nodes[p]["lattice"] for p in places]).reshape(-1, 2)
    outside = float((cells != own).any(axis=1).mean()) if len(xy) else 0.0
    long_paths = [(a, b) for a, b, d in g.edges(data=True)
                  if np.abs(np.subtract(g.nodes[a]["lattice"], g.nodes[b]["lattice"])).max() > 1]
    comps = topo.components()
    n = max(len(places), 1)
    return {
        "log": log.name, "slam": "poses" if poses else slam, "drive_links": drive_links, "thin": thin,
        "scans": res.scans, "processed": res.processed, "places": len(places),
        "placeholders": len(topo.placeholders()), "components": len(comps),
        "component_sizes": [len(c) for c in comps][:10], "long_paths": len(long_paths),
        "long_path_max_m": max((float(np.hypot(*np.subtract(g.nodes[a]["xy"], g.nodes[b]["xy"])))
                                for a, b in long_paths), default=0.0),
        "moved": res.moved, "places_outside_cell": outside, "loop_closures": res.loop_closures,
        "places_free": float((states == FREE).sum() / n), "places_occupied": float((states == OCCUPIED).sum() / n),
        "places_unknown": float((states == 2).sum() / n), "wall_s": wall, "cpu_s": cpu,
        "ms_per_update_cpu": 1000.0 * cpu / max(res.processed, 1),
        "place_xy": np.round(xy, 3).tolist(),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--logs", nargs="+", default=["intel", "aces", "freiburg-079"],
                    help="log names (NAME-corrected.log.gz); 'all' for the nine")
    ap.add_argument("--data", default=None, help="shared data folder (default ../shared/data)")
    ap.add_argument("--no-follow", action="store_true", help="nodes do not follow the filter's corrections")
    ap.add_argument("--poses", choices=("filter", "ref"), default="filter",
                    help="run the filter (default) or map at the logs' reference poses")
    ap.add_argument("--slam", choices=("graph", "rbpf"), default="graph", help="the SLAM (default graph, as build)")
    ap.add_argument("--drive-links", choices=("cells", "path"), default="cells",
                    help="TopologyParams.drive_links (default cells)")
    ap.add_argument("--thin", type=int, default=1, help="keep every K-th scan (default 1: all)")
    ap.add_argument("--reference", metavar="FILE", default=None,
                    help="a JSON of this benchmark whose places the rows are compared with (recall, precision)")
    ap.add_argument("--max-scans", type=int, default=None)
    ap.add_argument("--particles", type=int, default=None, help="RBPF particles (--slam rbpf)")
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args(argv)
    if args.thin < 1:
        ap.error("--thin must be >= 1")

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
    reference = {}
    if args.reference:
        reference = {r["log"]: np.asarray(r["place_xy"], float).reshape(-1, 2)
                     for r in json.loads(Path(args.reference).read_text())["rows"]}
    from dashkb.abox.mapping import place_match_rate

    rows = []
    head = (f"{'log':<18}{'scans':>6}{'proc':>6}{'places':>7}{'phold':>6}{'comp':>5}{'long':>5}{'moved':>7}"
            f"{'outside':>8}{'loops':>6}{'free':>6}{'occ':>6}{'unkn':>6}{'wall s':>8}{'cpu s':>7}{'ms/upd':>7}"
            + (f"{'recall':>7}{'prec':>6}" if reference else ""))
    print(f"slam: {args.slam if args.poses == 'filter' else 'reference poses'}; drive links: {args.drive_links}; "
          f"thin: every {args.thin}; follow corrections: {not args.no_follow}")
    print(head)
    for name in names:
        log = folder / f"{name}-corrected.log.gz"
        r = run_one(log, model, threshold, follow=not args.no_follow, max_scans=args.max_scans,
                    particles=args.particles, poses=args.poses == "ref", slam=args.slam,
                    drive_links=args.drive_links, thin=args.thin)
        extra = ""
        if log.name in reference:
            mine = np.asarray(r["place_xy"], float).reshape(-1, 2)
            r["recall"] = place_match_rate(reference[log.name], mine)
            r["precision"] = place_match_rate(mine, reference[log.name])
            extra = f"{r['recall']:>7.2f}{r['precision']:>6.2f}"
        rows.append(r)
        print(f"{name:<18}{r['scans']:>6}{r['processed']:>6}{r['places']:>7}{r['placeholders']:>6}"
              f"{r['components']:>5}{r['long_paths']:>5}{r['moved']:>7}{r['places_outside_cell']:>8.2f}"
              f"{r['loop_closures']:>6}{r['places_free']:>6.2f}{r['places_occupied']:>6.2f}"
              f"{r['places_unknown']:>6.2f}{r['wall_s']:>8.0f}{r['cpu_s']:>7.0f}{r['ms_per_update_cpu']:>7.0f}{extra}",
              flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps({"slam": args.slam, "drive_links": args.drive_links, "thin": args.thin,
                                               "reference": args.reference,
                                               "follow_corrections": not args.no_follow, "poses": args.poses,
                                               "max_scans": args.max_scans, "particles": args.particles,
                                               "model": {k: v for k, v in info.items()
                                                         if isinstance(v, (str, int, float, bool))},
                                               "rows": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
