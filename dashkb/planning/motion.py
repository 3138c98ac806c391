"""Paths in the robot's own map: how the loop turns a move to a node into a path to drive.

The path is planned in the robot's SLAM map around it (UNKNOWN blocked) with the robot's
radius, from where the robot believes it is (:func:`path_in_own_map`); the loop gives it to
the robot in the robot's body frame (:class:`~dashkb.planning.protocols.FollowPath`).
:func:`reachable_in_own_map` tells, by the same rule, which of many nodes a drive from where the
robot stands would reach (optimistically, unseen space free): the loop plans only on those.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from scipy.spatial import cKDTree

from dashkb.errors import NoPathError
from dashkb.perception.maps import FREE, UNKNOWN, OccupancyMap
from dashkb.perception.occupancy import occupancy_map_from_log_odds
from dashkb.perception.paths import grid_path, path_grid_from_map

__all__ = ["path_in_own_map", "reachable_in_own_map", "ESCAPE_M"]

#: [m] how far the robot may step straight to the nearest cell with clearance in its own map
#: when its estimated position has none (the true world still checks the step).
ESCAPE_M = 0.6


def _own_map(mapper, points) -> tuple[np.ndarray, OccupancyMap]:
    """The robot's estimated position and its own map (UNKNOWN where unseen) over the box of it
    and the points [m], with 2 m around."""
    pose = mapper.slam.best_pose()
    a = np.array([pose.x, pose.y])
    pts = np.vstack([a[None]] + [np.asarray(p, dtype=float).reshape(1, 2) for p in points])
    lo = pts.min(axis=0) - 2.0
    hi = pts.max(axis=0) + 2.0
    return a, occupancy_map_from_log_odds(mapper.slam.best_crop(lo[0], lo[1], hi[0], hi[1]), name="slam")


def _start_node(pg, a: np.ndarray) -> int:
    """The path grid's node a drive from ``a`` starts at: the cell holding it, else the nearest
    clear cell within ``ESCAPE_M``; -1 when there is none (the robot is stuck at this radius)."""
    s = pg.node_at(a)
    return s if s >= 0 else pg.nearest_node(a, ESCAPE_M)


def path_in_own_map(mapper, aims: list[np.ndarray], robot_radius: float) -> tuple[np.ndarray | None, bool]:
    """A path in the robot's own map (the SLAM map around it of ``mapper``, a
    :class:`~dashkb.abox.mapping.Mapper`; UNKNOWN blocked), from its estimated pose to the first of the points [m] it reaches, with the robot's radius,
    else with half of it. Returns ``(path, stuck)``: the path or None, and whether the
    robot is stuck: its own position lacks the clearance at both radii and no traversable
    cell lies within ``ESCAPE_M`` (when one does, the path starts with the straight step to
    it; the true world still checks that step). A robot that can get clear but finds no
    way to the points is not stuck: the way, not its position, is the problem. When no
    point has the clearance itself, the path ends at the clear cell nearest to the first
    point, at most the topological layer's snap distance from it
    (:attr:`~dashkb.abox.placement.PlacementParams.snap_radius_m`), as the layer's
    navigability reaches a node whose point lies in a wall's clearance.
    """
    a, own = _own_map(mapper, aims)
    snap = mapper.config.topology.placement.snap_radius_m
    stuck = True
    for radius in (robot_radius, 0.5 * robot_radius):
        pg = path_grid_from_map(own, robot_radius=radius, resolution=0.1)
        s = _start_node(pg, a)
        if s < 0:
            continue
        start, prefix = (a, None) if pg.node_at(a) == s else (pg.centres([s])[0], a)
        stuck = False
        goals = list(aims)
        if all(pg.node_at(p) < 0 for p in aims):
            # the clear cell nearest to the node, as the layer's navigability snaps to it
            near = pg.nearest_node(aims[0], snap, component=int(pg.component[s])) if snap > 0 else -1
            goals = [pg.centres([near])[0]] if near >= 0 else []
        for goal_xy in goals:
            try:
                path = grid_path(pg, start, goal_xy)
            except NoPathError:
                continue
            return (np.vstack([prefix[None], path]) if prefix is not None else path), stuck
    return None, stuck


def reachable_in_own_map(mapper, targets: Mapping[int, list[np.ndarray]], robot_radius: float, *,
                         unknown_free: bool = False) -> set[int] | None:
    """The targets (id -> the points a drive to it aims at [m], as for :func:`path_in_own_map`)
    that a drive from the robot's estimated pose reaches in its own map by the rule of
    :func:`path_in_own_map`: at the robot's radius or half of it, an aim with clearance in the
    robot's connected part of the map, or (no aim with clearance) a clear cell of that part within
    the topological layer's snap distance of the first aim. With ``unknown_free`` the cells never
    seen count as free (the frontier's optimistic rule: only what the robot has seen, a wall,
    keeps it from a target; a target in unseen space is reached by going closer and looking).
    One map and one connected-component labelling per radius for all targets. None when the
    robot is stuck (no clear cell near it at either radius: nothing can be told)."""
    if not targets:
        return set()
    a, own = _own_map(mapper, [p for aims in targets.values() for p in aims])
    if unknown_free:  # a frontier in unseen space is reached by going there and looking
        own = OccupancyMap(np.where(own.cells == UNKNOWN, FREE, own.cells).astype(np.uint8), own.resolution,
                           own.origin, name=own.name)
    snap = mapper.config.topology.placement.snap_radius_m
    out: set[int] = set()
    seen = False
    for radius in (robot_radius, 0.5 * robot_radius):
        pg = path_grid_from_map(own, robot_radius=radius, resolution=0.1)
        s = _start_node(pg, a)
        if s < 0:
            continue
        seen = True
        comp = int(pg.component[s])
        members = np.flatnonzero(pg.component == comp)
        tree = cKDTree(pg.centres(members)) if snap > 0 else None
        for t, aims in targets.items():
            if t in out:
                continue
            nodes = [pg.node_at(p) for p in aims]
            if all(n < 0 for n in nodes):
                ok = tree is not None and np.isfinite(tree.query(np.asarray(aims[0], dtype=float), distance_upper_bound=snap + 1e-9)[0])
            else:
                ok = any(n >= 0 and int(pg.component[n]) == comp for n in nodes)
            if ok:
                out.add(int(t))
    return out if seen else None
