"""Benchmark: the paper's four COLD splits on both grid sources (the floor map, the robot's map).

Builds (or reads) the COLD place dataset twice, with the same places and labels:

* ``map``: each place's grid from the ground-truth floor map seen from the place
  (``dashkb dataset cold``);
* ``drive``: each place's grid from the robot's own map along a simulated drive of its
  sequence (``dashkb dataset cold --grids drive``,
  :func:`dashkb.tbox.map_dataset.build_cold_drive_dataset`; ``--slam``: the graph SLAM by
  default, or the RBPF), as COLD-PlaceScans made its grids
  from the robot's local maps;

then runs :func:`dashkb.tbox.evaluation.evaluate_cold` (the DGSM's default recipe, SVM and
one-class SVM baselines) on each and prints the table of the four splits. Sequences' grids are
cached under ``--cache`` so a long build resumes.

Usage::

    .venv/bin/python benchmarks/cold_grid_sources.py --cache /tmp/drive [--slam graph|rbpf] [--particles 10] \\
        [--linear-update 0.5] [--jobs 1] [--map-dataset FILE] [--drive-dataset FILE] [--sources map drive] \\
        [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    from dashkb.perception.io import atomic_write_text, default_data_dir
    from dashkb.perception.pose_graph import GraphSlamConfig
    from dashkb.perception.slam import SlamConfig
    from dashkb.tbox.dataset import build_cold_place_dataset, load_dataset, save_dataset
    from dashkb.tbox.evaluation import evaluate_cold, format_table
    from dashkb.tbox.map_dataset import build_cold_drive_dataset

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", default=None)
    p.add_argument("--cache", required=True, help="folder for the per-sequence drive grids")
    p.add_argument("--map-dataset", help="the map-grid dataset file (read, or written when absent)")
    p.add_argument("--drive-dataset", help="the drive-grid dataset file (read, or written when absent)")
    p.add_argument("--sources", nargs="+", default=["map", "drive"])
    p.add_argument("--sequences", nargs="+", help="only these sequences (both sources; default all 42)")
    p.add_argument("--slam", choices=("graph", "rbpf"), default="graph", help="the drive's SLAM (default graph)")
    p.add_argument("--particles", type=int, default=30, help="with --slam rbpf (default 30)")
    p.add_argument("--linear-update", type=float, default=0.25, help="the SLAM's node/update distance (m)")
    p.add_argument("--angular-update", type=float, default=None,
                   help="the SLAM's update angle (rad; default the drive's: 0.2 graph, 0.25 rbpf)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--jobs", type=int, default=1, help="sequences driven at once (processes)")
    p.add_argument("--build-only", action="store_true", help="build the datasets, skip the evaluation")
    p.add_argument("--json", metavar="FILE")
    args = p.parse_args(argv)
    root = (Path(args.data) if args.data else default_data_dir()) / "cold-graphspn"
    out: dict = {"sources": {}}
    for source in args.sources:
        t0 = time.perf_counter()
        file = Path(args.map_dataset if source == "map" else args.drive_dataset or "") if (
            args.map_dataset if source == "map" else args.drive_dataset) else None
        if file is not None and file.is_file():
            ds = load_dataset(file)
        elif source == "map":
            ds = build_cold_place_dataset(root, progress=True)
        else:
            if args.slam == "rbpf":
                slam = SlamConfig(particles=args.particles, linear_update=args.linear_update,
                                  angular_update=0.25 if args.angular_update is None else args.angular_update)
            else:
                slam = GraphSlamConfig(linear_update=args.linear_update,
                                       **({} if args.angular_update is None else {"angular_update": args.angular_update}))
            ds = build_cold_drive_dataset(root, rng=args.seed, cache_dir=args.cache, slam=slam, progress=True,
                                          sequences=args.sequences, jobs=args.jobs)
        if file is not None and not file.is_file():
            save_dataset(ds, file)
        if args.sequences:
            ds = ds.subset(np.isin(ds.sequences, args.sequences))
        entry_sequences = sorted(set(ds.sequences.tolist()))
        build_s = time.perf_counter() - t0
        entry = {"places": len(ds), "sequences": entry_sequences, "build_s": round(build_s, 1), "params": {k: v for k, v in ds.params.items()
                                                                              if k != "sequences"}}
        if source == "drive":
            seqs = ds.params.get("sequences", {})
            errs = [v["pose_error_m"]["mean"] for v in seqs.values() if v["pose_error_m"]["mean"] is not None]
            entry["pose_error_m_mean"] = float(np.mean(errs)) if errs else None
            entry["skipped_points"] = int(sum(v.get("skipped_points", 0) for v in seqs.values()))
            entry["slam_cpu_s"] = round(float(sum(v.get("slam_s", 0.0) for v in seqs.values())), 1)
        states = np.bincount(ds.cells.ravel(), minlength=3) / ds.cells.size
        entry["cell_states"] = {"free": float(states[0]), "occupied": float(states[1]), "unknown": float(states[2])}
        print(f"{source}: {len(ds)} places in {build_s:.0f} s; cells free/occupied/unknown "
              f"{states[0]:.3f}/{states[1]:.3f}/{states[2]:.3f}", flush=True)
        if not args.build_only:
            result = evaluate_cold(ds, cold_root=root, completion_rng=args.seed, progress=True)
            print(f"-- grids from the {source}:")
            print(format_table(result), flush=True)
            entry["evaluation"] = result
        out["sources"][source] = entry
    if args.json:
        from dashkb.perception.io import json_default

        atomic_write_text(args.json, json.dumps(out, indent=2, default=json_default) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
