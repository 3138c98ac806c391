"""The simulator demo: drive through every room of a world and draw what the laser saw.

:func:`simulate_world_drive` resolves a world by name, plans a route through its rooms
(:func:`~dashkb.perception.simulator.route_through_rooms`), drives it with the simulator
(default laser and odometry noise), and writes ``<out_dir>/<world>-scans.png``: the map with
the room outlines, the true trajectory, the odometry trajectory and the scan end points
(placed with the true poses, so they lie on the walls).
"""

from __future__ import annotations

import math
import os
import re
import sys
import time
from pathlib import Path

import numpy as np

from dashkb.errors import InvalidInputError
from dashkb.perception.sensors import LaserScan, Odometry

__all__ = ["simulate_world_drive", "png_name_from_world"]

#: At most this many scan end points are drawn (every k-th scan, every j-th beam).
_MAX_POINTS = 60_000


def png_name_from_world(world_name: str) -> str:
    """The PNG file name of a world's drive: ``<world>-scans.png`` with the name made file-safe.

    Examples:
        >>> png_name_from_world("cold:stockholm-5")
        'cold-stockholm-5-scans.png'
        >>> png_name_from_world("/data/floor/map.yaml")
        'floor-map-scans.png'
    """
    p = Path(world_name)
    if p.suffix in (".yaml", ".yml"):
        base = f"{p.parent.name}-{p.stem}" if p.parent.name else p.stem
    else:
        base = world_name
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "-", base).strip("-.") or "world"
    return f"{safe}-scans.png"


def _route_without_rooms(pg, rng, n_points: int = 6) -> np.ndarray:
    """A route through a few random reachable points, for a world without rooms."""
    from dashkb.perception.simulator import route_through_points

    sizes = np.bincount(pg.component)
    members = np.flatnonzero(pg.component == int(np.argmax(sizes)))
    picks = rng.choice(members, size=min(n_points, members.size), replace=False)
    return route_through_points(pg, pg.centres(picks))


def simulate_world_drive(
    world_name: str,
    out_dir: str | os.PathLike,
    *,
    data_dir: str | os.PathLike | None = None,
    seed: int = 0,
    max_scans: int | None = None,
) -> dict:
    """Drive through every room of a world with the simulator and draw the scans.

    Args:
        world_name: a world name (:func:`~dashkb.perception.world.world_from_name`).
        out_dir: where ``<world>-scans.png`` is written.
        data_dir: the shared data folder for ``cold:`` worlds.
        seed: seeds the route's start, the laser noise and the odometry noise.
        max_scans: stop after this many scans.

    Returns:
        A summary: ``world``, ``png`` (path), ``rooms`` (annotated), ``route_waypoints``,
        ``route_length_m``, ``scans``, ``odometry`` (messages), ``distance_m`` (driven, from
        the true poses), ``wall_s`` (the drive: ray casting and messages, after the set-up),
        ``setup_s`` (world, distance field, path grid, route), ``scans_per_s``,
        ``final_odometry_drift_m`` (distance between the last odometry pose and the true pose)
        and ``final_heading_drift_rad``.
    """
    from dashkb.perception.io import progress_bar

    from dashkb.perception.raycast import distance_field_from_map
    from dashkb.perception.simulator import LaserConfig, path_grid_from_map, route_through_rooms, simulate_drive
    from dashkb.perception.world import world_from_name

    if max_scans is not None and (int(max_scans) != max_scans or max_scans < 1):
        raise InvalidInputError(f"max_scans must be an integer >= 1 or None, got {max_scans!r}")
    t_setup = time.perf_counter()
    world = world_from_name(world_name, data_dir)
    field = distance_field_from_map(world.map, "obstacle")
    pg = path_grid_from_map(world.map, field=field)
    rng = np.random.default_rng(seed)
    if world.rooms:
        route = route_through_rooms(world, rng=rng, path_grid=pg)
    else:
        route = _route_without_rooms(pg, rng)
    laser = LaserConfig()
    stream = simulate_drive(world, route, laser=laser, rng=rng, max_scans=max_scans, field=field)
    setup_s = time.perf_counter() - t_setup

    n_scans_total = stream.meta["scans"]
    scan_every = max(1, math.ceil(n_scans_total * laser.n_beams / _MAX_POINTS / 4))
    beam_every = 4
    true_xy, odo_xy, points = [], [], []
    n_scans = n_odo = 0
    last_odo: Odometry | None = None
    t0 = time.perf_counter()
    bar = progress_bar(n_scans_total, desc=f"simulating {world_name}", unit="scan")
    for msg in stream:
        if isinstance(msg, LaserScan):
            if n_scans % scan_every == 0:
                pts = msg.end_points(msg.reference_pose)
                points.append(pts[::beam_every])
            n_scans += 1
            bar.update(1)
        else:
            n_odo += 1
            last_odo = msg
            true_xy.append((msg.reference_pose.x, msg.reference_pose.y))
            odo_xy.append((msg.pose.x, msg.pose.y))
    bar.close()
    wall_s = time.perf_counter() - t0
    true_xy_a = np.array(true_xy).reshape(-1, 2)
    odo_xy_a = np.array(odo_xy).reshape(-1, 2)
    distance = float(np.hypot(*np.diff(true_xy_a, axis=0).T).sum()) if len(true_xy_a) > 1 else 0.0
    drift = heading = 0.0
    if last_odo is not None:
        drift = math.hypot(last_odo.pose.x - last_odo.reference_pose.x, last_odo.pose.y - last_odo.reference_pose.y)
        heading = abs(float(np.mod(last_odo.pose.theta - last_odo.reference_pose.theta + np.pi, 2 * np.pi) - np.pi))

    out = Path(out_dir) / png_name_from_world(world_name)
    pts_all = np.vstack(points) if points else np.zeros((0, 2))
    _draw(world, out, true_xy_a, odo_xy_a, pts_all, route)
    return {
        "world": world_name,
        "png": str(out),
        "rooms": len(world.rooms),
        "route_waypoints": int(len(route)),
        "route_length_m": float(stream.meta["route_length_m"]),
        "scans": n_scans,
        "odometry": n_odo,
        "distance_m": distance,
        "wall_s": wall_s,
        "setup_s": setup_s,
        "scans_per_s": n_scans / wall_s if wall_s > 0 else float("inf"),
        "final_odometry_drift_m": drift,
        "final_heading_drift_rad": heading,
    }


def _draw(world, out: Path, true_xy: np.ndarray, odo_xy: np.ndarray, points: np.ndarray,
          route: np.ndarray) -> None:
    from matplotlib.figure import Figure

    from dashkb.perception.figures import draw_world

    shown = np.vstack([route, true_xy]) if len(true_xy) else route
    if world.rooms:
        poly = np.vstack([r.polygon for r in world.rooms])
        shown = np.vstack([shown, poly])
    lo, hi = shown.min(axis=0) - 1.5, shown.max(axis=0) + 1.5
    w, h = hi - lo
    long_side = 11.0
    size = (long_side, max(4.0, long_side * h / w)) if w >= h else (max(4.0, long_side * w / h), long_side)
    fig = Figure(figsize=(size[0] + 0.8, size[1] + 1.0), dpi=120, layout="constrained")
    ax = fig.add_subplot()
    if len(points):
        ax.scatter(points[:, 0], points[:, 1], s=0.6, c="#ff7f00", linewidths=0, zorder=6,
                   label="scan end points (true pose)")
    if len(odo_xy):
        ax.plot(odo_xy[:, 0], odo_xy[:, 1], "--", color="#984ea3", linewidth=1.0, zorder=7, label="odometry")
    if len(true_xy):
        ax.plot(true_xy[:, 0], true_xy[:, 1], "-", color="#377eb8", linewidth=1.6, zorder=8,
                label="true trajectory")
        ax.plot(*true_xy[0], "o", color="#4daf4a", markersize=6, zorder=9, label="start")
    from matplotlib.lines import Line2D

    handles, _ = ax.get_legend_handles_labels()
    if len(points):  # the dots are tiny: a legible stand-in for the legend
        handles[0] = Line2D([], [], linestyle="none", marker="o", markersize=4, color="#ff7f00",
                            label="scan end points (true pose)")
    ax.legend(handles=handles, loc="lower left", fontsize=8, framealpha=0.85)
    draw_world(world, out, ax=ax, labels=False)
    # draw_world frames the rooms (or the known cells): frame what was driven instead
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    from dashkb.perception.io import atomic_write

    atomic_write(out, lambda f: fig.savefig(f, format="png", dpi=120))
