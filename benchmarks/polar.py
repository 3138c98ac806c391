"""Benchmark: polar grids per second from a 0.02 m COLD floor map, and the time to build the
whole COLD-Stockholm place dataset.

Usage::

    .venv/bin/python benchmarks/polar.py [--data DIR] [--floor 4] [--places 400]
                                         [--full] [--json FILE]

Without ``--full`` the whole-dataset time is an *extrapolation*: the measured time per place
(visibility + polar transform, on the nodes of the chosen floor) times the number of places
of the building, plus the measured time to load one floor map times the number of floors.
With ``--full`` the dataset is really built (``build_cold_place_dataset``) and timed.
Timings are wall-clock on one core (the code is single-threaded).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
import warnings
from pathlib import Path

import numpy as np


def _cold_root(data: str | None) -> Path:
    from dashkb.perception.io import default_data_dir

    base = Path(data) if data else default_data_dir()
    return base / "cold-graphspn" if (base / "cold-graphspn").is_dir() else base


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=None, help="shared data folder (default: $DASHKB_DATA, else ../shared/data)")
    ap.add_argument("--building", default="Stockholm")
    ap.add_argument("--floor", default="4", help="floor whose map and nodes are timed (default 4)")
    ap.add_argument("--places", type=int, default=400, help="places timed per measurement (default 400)")
    ap.add_argument("--full", action="store_true", help="really build the whole dataset and time it")
    ap.add_argument("--json", default=None, metavar="FILE", help="also write the figures to FILE as JSON")
    args = ap.parse_args(argv)

    from dashkb.perception.cold import cold_floor_world, list_topomaps, load_topomap
    from dashkb.perception.polar import local_grid_at, polar_assignment, polar_grid_from_occupancy_map, ring_edges
    from dashkb.perception.visibility import visibility_mask

    root = _cold_root(args.data)
    if not (root / "topomaps").is_dir():
        print(f"COLD data absent under {root}", file=sys.stderr)
        return 2
    logging.getLogger("dashkb.perception.maps").setLevel(logging.ERROR)
    warnings.simplefilter("ignore")

    t0 = time.perf_counter()
    world = cold_floor_world(root, args.building, args.floor)
    load_s = time.perf_counter() - t0
    grid = world.map
    seqs = list_topomaps(root, args.building)
    all_places = 0
    floors = set()
    poses = []
    for name, folder in seqs.items():
        topo = load_topomap(folder)
        all_places += int((~topo.placeholder).sum())
        floors.add(topo.floor or name)
        if topo.floor == str(args.floor):
            poses.extend(topo.poses[~topo.placeholder].tolist())
    if not poses:
        print(f"no places on floor {args.floor}", file=sys.stderr)
        return 2
    poses = np.array(poses)[: args.places]
    n = len(poses)

    t0 = time.perf_counter()
    from dashkb.perception import polar as polar_mod

    polar_mod._assignment_cached.cache_clear()
    polar_assignment(grid.resolution, ring_edges(), 56, 0.0)
    assign_s = time.perf_counter() - t0
    polar_grid_from_occupancy_map(grid, poses[0])  # compile the numba kernels (cached on disk)

    def timed(fn) -> float:
        t = time.perf_counter()
        for p in poses:
            fn(p)
        return (time.perf_counter() - t) / n

    rows = []
    per_full = timed(lambda p: polar_grid_from_occupancy_map(grid, p, heading=0.0))
    per_blind = timed(lambda p: polar_grid_from_occupancy_map(grid, p, heading=0.0, visible=False))
    local = [local_grid_at(grid, p, visible=False) for p in poses[:50]]
    t = time.perf_counter()
    for g, p in zip(local, poses[:50]):
        visibility_mask(g, (g.origin[0] + (g.shape[1] / 2) * g.resolution, g.origin[1] + (g.shape[0] / 2) * g.resolution))
    per_vis = (time.perf_counter() - t) / len(local)
    rows.append(("polar grid, visibility first (the recipe)", per_full))
    rows.append(("polar grid, no visibility", per_blind))
    rows.append(("visibility only (509 x 509 local grid)", per_vis))

    n_floors = len(floors)
    extrapolated = all_places * per_full + n_floors * load_s
    result = {
        "building": args.building,
        "floor": str(args.floor),
        "resolution_m": grid.resolution,
        "map_shape": list(grid.shape),
        "places_timed": n,
        "ms_per_place": {name: round(1000 * s, 3) for name, s in rows},
        "grids_per_second": round(1.0 / per_full, 1),
        "grids_per_second_no_visibility": round(1.0 / per_blind, 1),
        "assignment_build_s": round(assign_s, 4),
        "floor_map_load_s": round(load_s, 3),
        "dataset_places": all_places,
        "dataset_floors": n_floors,
        "dataset_build_s_extrapolated": round(extrapolated, 1),
        "target_s": 120,
    }
    if args.full:
        from dashkb.tbox.dataset import build_cold_place_dataset

        t = time.perf_counter()
        ds = build_cold_place_dataset(root, args.building, progress=True)
        result["dataset_build_s_measured"] = round(time.perf_counter() - t, 1)
        result["dataset_places_built"] = len(ds)

    print(f"COLD {args.building} floor {args.floor}: map {grid.shape[1]} x {grid.shape[0]} at {grid.resolution} m, "
          f"{n} places timed")
    print(f"{'step':<46} {'ms/place':>10} {'per second':>11}")
    for name, s in rows:
        print(f"{name:<46} {1000 * s:>10.2f} {1 / s:>11.1f}")
    print(f"{'pixel -> cell assignment (once, cached)':<46} {1000 * assign_s:>10.2f}")
    print(f"{'floor map load (once per floor)':<46} {1000 * load_s:>10.2f}")
    print(f"whole dataset: {all_places} places on {n_floors} floors -> "
          f"{extrapolated:.1f} s extrapolated ({all_places} x {1000 * per_full:.2f} ms + {n_floors} x {load_s:.2f} s)"
          f"; target 120 s")
    if args.full:
        print(f"whole dataset measured: {result['dataset_build_s_measured']:.1f} s "
              f"({result['dataset_places_built']} places)")
    if args.json:
        from dashkb.perception.io import atomic_write_text

        atomic_write_text(args.json, json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
