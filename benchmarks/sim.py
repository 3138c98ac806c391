"""Benchmark: simulated laser scans per second on a 0.02 m COLD floor map, on one core.

Usage::

    .venv/bin/python benchmarks/sim.py [--data DIR] [--floor 5] [--scans 20000]
                                       [--numpy-scans 100] [--beams 360] [--max-range 30]
                                       [--unknown obstacle] [--seed 0] [--json FILE]

It loads the floor's ``map.yaml`` (default floor 5 of COLD-Stockholm under the shared data
folder), builds the distance field (timed apart), draws random poses — uniformly among the
FREE cells at least 0.2 m from any non-free cell (where a robot can stand: a SLAM map's free
cells also include thin streaks of beams through the windows), headings uniform — and casts
scans of ``--beams`` beams over 360 deg with ``--max-range`` from them with
:func:`dashkb.perception.raycast.cast_rays_batch` (numba, single-threaded: the kernel has no
parallel loop, and ``NUMBA_NUM_THREADS`` is set to 1 anyway).

As a peer on the same poses, in the same run, it times a plain vectorised-numpy ray marcher:
each beam sampled every half cell (``resolution / 2``), the range being the first sample
that falls in an obstacle cell (blocks of 256 samples at a time, stopping when every beam
has ended). It prints both rates, their ratio, and how well the two agree (the marcher is
exact only to half a cell).

Timings are wall-clock; the first numba call (compilation, or loading numba's cache) is timed
apart and not counted.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import time
import warnings
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402


def numpy_march(obstacle: np.ndarray, resolution: float, origin: tuple[float, float],
                pose: np.ndarray, angles: np.ndarray, max_range: float, block: int = 256) -> np.ndarray:
    """Ranges [m] of one scan by sampling each beam every half cell (inf: no return).

    ``obstacle`` is a bool (H, W) map (row 0 at the smallest y); a beam ends at its first
    sample in an obstacle cell (range = that sample's distance) or outside the map (no return).
    """
    h, w = obstacle.shape
    step = resolution / 2.0
    ts = np.arange(step, max_range, step)
    a = pose[2] + angles
    dx, dy = np.cos(a), np.sin(a)
    px = (pose[0] - origin[0]) / resolution
    py = (pose[1] - origin[1]) / resolution
    out = np.full(angles.shape, np.inf)
    live = np.arange(angles.size)
    for s in range(0, ts.size, block):
        t = ts[s: s + block] / resolution
        cols = np.floor(px + dx[live, None] * t[None, :]).astype(np.int64)
        rows = np.floor(py + dy[live, None] * t[None, :]).astype(np.int64)
        inside = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
        hit = np.zeros(inside.shape, bool)
        hit[inside] = obstacle[rows[inside], cols[inside]]
        ended = hit | ~inside
        first = ended.argmax(axis=1)
        done = ended[np.arange(live.size), first]
        is_hit = done & hit[np.arange(live.size), first]
        out[live[is_hit]] = ts[s + first[is_hit]]
        live = live[~done]
        if live.size == 0:
            break
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=None, help="shared data folder (default: $DASHKB_DATA, else ../shared/data)")
    ap.add_argument("--building", default="Stockholm")
    ap.add_argument("--floor", default="5", help="floor whose map is used (default 5)")
    ap.add_argument("--scans", type=int, default=20000, help="scans cast with numba (default 20000)")
    ap.add_argument("--numpy-scans", type=int, default=100, help="scans cast by the numpy peer (default 100)")
    ap.add_argument("--beams", type=int, default=360, help="beams per scan, over 360 deg (default 360)")
    ap.add_argument("--max-range", type=float, default=30.0, help="max range [m] (default 30)")
    ap.add_argument("--unknown", default="obstacle", choices=["obstacle", "no_return", "free"],
                    help="how UNKNOWN cells are treated (default obstacle)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, metavar="FILE", help="also write the figures to FILE as JSON")
    args = ap.parse_args(argv)
    if args.scans < 1 or args.numpy_scans < 1 or args.beams < 2 or not args.max_range > 0:
        ap.error("--scans and --numpy-scans must be >= 1, --beams >= 2, --max-range > 0")

    from dashkb.perception.io import default_data_dir
    from dashkb.perception.maps import FREE, OCCUPIED, load_map_yaml
    from dashkb.perception.raycast import cast_rays_batch, distance_field_from_map
    from dashkb.perception.sensors import beam_angles_carmen

    base = Path(args.data) if args.data else default_data_dir()
    root = base / "cold-graphspn" if (base / "cold-graphspn").is_dir() else base
    yaml = root / "groundtruth" / args.building / f"floor{args.floor}" / "map.yaml"
    if not yaml.is_file():
        print(f"COLD map absent: {yaml}", file=sys.stderr)
        return 2
    logging.getLogger("dashkb.perception.maps").setLevel(logging.ERROR)
    warnings.simplefilter("ignore")

    t0 = time.perf_counter()
    grid = load_map_yaml(yaml)
    load_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    field = distance_field_from_map(grid, args.unknown)
    field_s = time.perf_counter() - t0

    rng = np.random.default_rng(args.seed)
    # robot-standable poses: FREE cells >= 0.2 m from any non-free cell
    if args.unknown == "obstacle":
        clear_field = field
    else:
        clear_field = distance_field_from_map(grid, "obstacle")
    min_cells = 0.2 / grid.resolution
    rows, cols = np.nonzero(clear_field.distance >= min_cells)
    if rows.size == 0:
        print("no free cell with 0.2 m clearance in the map", file=sys.stderr)
        return 2
    pick = rng.integers(0, rows.size, args.scans)
    xy = grid.world_from_cell(rows[pick] + clear_field.offset[0], cols[pick] + clear_field.offset[1])
    xy = xy + rng.uniform(-0.5, 0.5, xy.shape) * grid.resolution  # anywhere in the cell
    poses = np.column_stack([xy, rng.uniform(-math.pi, math.pi, args.scans)])
    angles = beam_angles_carmen(args.beams, 2 * math.pi)

    t0 = time.perf_counter()
    cast_rays_batch(field, poses[:1], angles, args.max_range)
    first_call_s = time.perf_counter() - t0

    t0 = time.perf_counter()
    ranges = cast_rays_batch(field, poses, angles, args.max_range)
    numba_s = time.perf_counter() - t0
    numba_rate = args.scans / numba_s

    if args.unknown == "free":
        obstacle = grid.cells == OCCUPIED
    else:
        obstacle = grid.cells != FREE
    n_np = min(args.numpy_scans, args.scans)
    t0 = time.perf_counter()
    np_ranges = np.array([numpy_march(obstacle, grid.resolution, grid.origin, poses[i], angles, args.max_range)
                          for i in range(n_np)])
    numpy_s = time.perf_counter() - t0
    numpy_rate = n_np / numpy_s
    if args.unknown == "no_return":  # the marcher cannot tell unknown from occupied hits
        agree_note = "(the numpy peer counts unknown hits as returns)"
    else:
        agree_note = ""
    ref = ranges[:n_np]
    same_kind = np.isfinite(ref) == np.isfinite(np_ranges)
    both = np.isfinite(ref) & np.isfinite(np_ranges)
    diff = np.abs(ref[both] - np_ranges[both])
    within = float((diff <= grid.resolution).mean()) if diff.size else 1.0

    finite = np.isfinite(ranges)
    result = {
        "map": str(yaml),
        "map_shape": list(grid.shape),
        "resolution_m": grid.resolution,
        "unknown": args.unknown,
        "beams": args.beams,
        "max_range_m": args.max_range,
        "load_s": load_s,
        "field_build_s": field_s,
        "field_shape": list(field.distance.shape),
        "field_mb": field.nbytes / 1e6,
        "numba_first_call_s": first_call_s,
        "numba_scans": args.scans,
        "numba_s": numba_s,
        "numba_scans_per_s": numba_rate,
        "numba_beams_per_s": numba_rate * args.beams,
        "numpy_scans": n_np,
        "numpy_s": numpy_s,
        "numpy_scans_per_s": numpy_rate,
        "speedup": numba_rate / numpy_rate,
        "hit_fraction": float(finite.mean()),
        "mean_range_m": float(ranges[finite].mean()) if finite.any() else None,
        "agree_return_fraction": float(same_kind.mean()),
        "agree_within_1_cell_fraction": within,
        "target_scans_per_s": 5000,
    }

    print(f"map {yaml} ({grid.shape[0]} x {grid.shape[1]} cells, {grid.resolution} m/cell), "
          f"unknown = {args.unknown}")
    print(f"distance field: {field_s:.2f} s to build, window {field.distance.shape[0]} x "
          f"{field.distance.shape[1]}, {field.nbytes / 1e6:.1f} MB float32 (map load {load_s:.2f} s, "
          f"first numba call {first_call_s:.2f} s)")
    print(f"{args.beams} beams over 360 deg, max range {args.max_range} m, poses: free cells >= 0.2 m "
          f"from walls; hits {finite.mean():.3f}, mean range {result['mean_range_m'] or float('nan'):.2f} m")
    print()
    print(f"{'method':<34} {'scans':>7} {'seconds':>9} {'scans/s':>10} {'beams/s':>12}")
    print(f"{'numba sphere tracing + exact DDA':<34} {args.scans:>7d} {numba_s:>9.3f} {numba_rate:>10.0f} "
          f"{numba_rate * args.beams:>12.3g}")
    print(f"{'numpy half-cell marching':<34} {n_np:>7d} {numpy_s:>9.3f} {numpy_rate:>10.1f} "
          f"{numpy_rate * args.beams:>12.3g}")
    print(f"ratio numba / numpy: {numba_rate / numpy_rate:.0f}x; target >= 5000 scans/s: "
          f"{'met' if numba_rate >= 5000 else 'NOT met'}")
    print(f"agreement on the numpy scans: same return/no-return {same_kind.mean():.4f}, "
          f"ranges within one cell {within:.4f} {agree_note}".rstrip())
    if args.json:
        from dashkb.perception.io import atomic_write_text

        atomic_write_text(args.json, json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
