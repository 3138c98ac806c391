"""Collision-free paths for a disc-shaped robot on an occupancy map.

* :class:`PathGrid`, :func:`path_grid_from_map` — a downsampled, obstacle-inflated grid of the
  places the robot can be, with its 8-connected graph;
* :func:`grid_path` — the shortest path between two points (Dijkstra on the grid, then shortcut
  by line of sight);
* :func:`route_through_points` — a route through given points; :func:`route_through_rooms` — a
  route through every room of a :class:`~dashkb.perception.world.World`.

The simulator (:mod:`dashkb.perception.simulator`) drives these routes; the planning layer
follows its plans' moves on the same grids.

Examples:
    >>> import numpy as np
    >>> from dashkb.perception.maps import OccupancyMap
    >>> cells = np.ones((40, 60), np.uint8); cells[1:-1, 1:-1] = 0     # a 5.8 m x 3.8 m room
    >>> path = grid_path(OccupancyMap(cells, 0.1), (1.0, 1.0), (5.0, 3.0))
    >>> path[0].tolist(), path[-1].tolist()
    ([1.0, 1.0], [5.0, 3.0])
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from dashkb.errors import InvalidInputError, NoPathError
from dashkb.perception.maps import FREE, OCCUPIED, OccupancyMap
from dashkb.perception.raycast import DistanceField, cast_rays, distance_field_from_map
from dashkb.perception.sensors import ROBOT_RADIUS_M

__all__ = [
    "PathGrid",
    "path_grid_from_map",
    "grid_path",
    "route_through_points",
    "route_through_rooms",
    "positive_number",
]


def positive_number(name: str, value, *, allow_zero: bool = False) -> float:
    """``value`` as a float, checked finite and > 0 (>= 0 with ``allow_zero``); the error names it."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{name} must be a number, got {value!r}") from None
    ok = v >= 0 if allow_zero else v > 0
    if not (math.isfinite(v) and ok):
        rule = ">= 0" if allow_zero else "> 0"
        raise InvalidInputError(f"{name} must be finite and {rule}, got {value!r}")
    return v


@dataclass(frozen=True, eq=False)
class PathGrid:
    """A downsampled grid of the places a disc-shaped robot can be, with its 8-connected graph.

    A coarse cell is *traversable* when every point in it is at least ``robot_radius`` from
    every non-FREE map cell (UNKNOWN counts as blocked, and so does everything beyond the map).
    A straight segment that crosses only traversable cells is therefore collision-free.

    Attributes:
        traversable: bool (h, w), row 0 at the smallest y (the map's cell rule).
        clearance: float32 (h, w) [m]: a lower bound on the distance from any point of the cell
            to the nearest blocked map cell (negative where blocked).
        resolution: coarse cell size [m/cell] (a whole multiple of the map's).
        origin: world position (x [m], y [m]) of the lower-left corner of coarse cell (0, 0).
        robot_radius: [m].
        node: int64 (h, w): graph node of each traversable cell, -1 elsewhere.
        graph: scipy CSR matrix (n, n) of edge lengths [m] (upper triangle; undirected).
        component: int (n,): connected component of each node.
        sight: the coarse grid as a :class:`DistanceField` (traversable = FREE), for line-of-sight
            tests.
        cell_of_node: int64 (n,): flat index into ``traversable`` of each node.
    """

    traversable: np.ndarray
    clearance: np.ndarray
    resolution: float
    origin: tuple[float, float]
    robot_radius: float
    node: np.ndarray
    graph: object
    component: np.ndarray
    sight: DistanceField
    cell_of_node: np.ndarray

    def centres(self, nodes) -> np.ndarray:
        """World centres (k, 2) [m] of graph nodes."""
        rows, cols = np.divmod(self.cell_of_node[np.asarray(nodes)], self.traversable.shape[1])
        ox, oy = self.origin
        return np.stack([ox + (cols + 0.5) * self.resolution, oy + (rows + 0.5) * self.resolution], axis=1)

    def nearest_node(self, xy, max_m: float, *, component: int | None = None) -> int:
        """The graph node whose cell centre is nearest to a point [m], at most ``max_m`` from it
        (and in ``component`` when given), or -1."""
        nodes = np.arange(self.cell_of_node.size)
        if component is not None:
            nodes = nodes[self.component == component]
        if nodes.size == 0:
            return -1
        d = np.hypot(*(self.centres(nodes) - np.asarray(xy, dtype=float).reshape(2)).T)
        k = int(np.argmin(d))
        return int(nodes[k]) if d[k] <= max_m else -1

    def node_at(self, xy) -> int:
        """Graph node of the cell holding a point [m], or -1 (blocked or off the grid)."""
        x, y = (float(v) for v in np.asarray(xy, dtype=float).reshape(2))
        col = math.floor((x - self.origin[0]) / self.resolution)
        row = math.floor((y - self.origin[1]) / self.resolution)
        h, w = self.traversable.shape
        if not (0 <= row < h and 0 <= col < w):
            return -1
        return int(self.node[row, col])


def path_grid_from_map(
    grid: OccupancyMap,
    *,
    robot_radius: float = ROBOT_RADIUS_M,
    resolution: float = 0.1,
    field: DistanceField | None = None,
) -> PathGrid:
    """Build the :class:`PathGrid` of a map (once per map; :func:`grid_path` and
    :func:`route_through_rooms` take it instead of the map to skip this step).

    Args:
        grid: the occupancy map.
        robot_radius: radius [m] of the robot's disc.
        resolution: coarse cell size [m]; rounded to a whole multiple of the map's cells.
        field: the map's ``"obstacle"`` :class:`DistanceField`, if already built (saves one
            distance transform).

    Examples:
        >>> import numpy as np
        >>> cells = np.ones((50, 100), np.uint8); cells[1:-1, 1:-1] = 0   # 2 m x 1 m, 0.02 m cells
        >>> pg = path_grid_from_map(OccupancyMap(cells, 0.02), robot_radius=0.1, resolution=0.1)
        >>> pg.traversable.sum(axis=1).tolist()    # coarse cells >= 0.1 m (+ 0.03 m) off the walls
        [0, 0, 16, 16, 16, 16, 16, 16, 0, 0]
    """
    from scipy import sparse
    from scipy.sparse import csgraph

    if not isinstance(grid, OccupancyMap):
        raise InvalidInputError(f"grid must be an OccupancyMap, got {type(grid).__name__}")
    radius = positive_number("robot_radius", robot_radius, allow_zero=True)
    res_req = positive_number("resolution", resolution)
    if field is None or field.unknown != "obstacle" or field.cells is not grid.cells:
        field = distance_field_from_map(grid, "obstacle")
    k = max(1, int(round(res_req / grid.resolution)))
    res_f = grid.resolution
    res_c = k * res_f
    r0, c0 = field.offset
    h_map, w_map = grid.shape
    d = field.distance
    h, w = d.shape
    hc, wc = max(1, -(-h // k)), max(1, -(-w // k))
    # fine clearance lower bound [cells]: D - sqrt(2), with the map's outside as blocked cells
    fine = np.full((hc * k, wc * k), -np.inf, np.float32)
    if h and w:
        rows = np.arange(r0, r0 + h, dtype=np.float32)
        cols = np.arange(c0, c0 + w, dtype=np.float32)
        edge_r = np.minimum(rows + 1, h_map - rows)[:, None]
        edge_c = np.minimum(cols + 1, w_map - cols)[None, :]
        eff = np.minimum(np.minimum(d, edge_r), edge_c)
        fine[:h, :w] = np.where(d > 0, eff - math.sqrt(2.0), -np.inf)
    clearance = (fine.reshape(hc, k, wc, k).min(axis=(1, 3)) * res_f).astype(np.float32)
    trav = clearance >= radius
    node = np.full(trav.shape, -1, np.int64)
    idx = np.flatnonzero(trav)
    node.ravel()[idx] = np.arange(idx.size)
    tp = np.pad(trav, 1, constant_values=False)
    npd = np.pad(node, 1, constant_values=-1)

    def shifted(arr, di, dj):
        return arr[1 + di: 1 + di + hc, 1 + dj: 1 + dj + wc]

    src, dst, wts = [], [], []
    for di, dj in ((0, 1), (1, 0), (1, 1), (1, -1)):
        ok = trav & shifted(tp, di, dj)
        if di and dj:  # no corner cutting: both orthogonal neighbours must be traversable too
            ok &= shifted(tp, di, 0) & shifted(tp, 0, dj)
        src.append(node[ok])
        dst.append(shifted(npd, di, dj)[ok])
        wts.append(np.full(int(ok.sum()), res_c * (math.sqrt(2.0) if di and dj else 1.0)))
    n = idx.size
    graph = sparse.csr_matrix(
        (np.concatenate(wts), (np.concatenate(src), np.concatenate(dst))), shape=(n, n)
    )
    _, comp = csgraph.connected_components(graph, directed=False)
    origin = (grid.origin[0] + c0 * res_f, grid.origin[1] + r0 * res_f)
    sight_cells = np.where(trav, FREE, OCCUPIED).astype(np.uint8)
    sight = distance_field_from_map(OccupancyMap(sight_cells, res_c, origin), "obstacle")
    clearance.setflags(write=False)
    trav.setflags(write=False)
    node.setflags(write=False)
    idx.setflags(write=False)
    return PathGrid(trav, clearance, res_c, origin, radius, node, graph, comp, sight, idx)


def _as_path_grid(grid_or_pg, robot_radius: float, resolution: float) -> PathGrid:
    from dashkb.perception.world import World

    if isinstance(grid_or_pg, PathGrid):
        return grid_or_pg
    if isinstance(grid_or_pg, World):
        grid_or_pg = grid_or_pg.map
    if isinstance(grid_or_pg, OccupancyMap):
        return path_grid_from_map(grid_or_pg, robot_radius=robot_radius, resolution=resolution)
    raise InvalidInputError(f"expected an OccupancyMap, World or PathGrid, got {type(grid_or_pg).__name__}")


def _point(name: str, xy) -> np.ndarray:
    p = np.asarray(xy, dtype=float).reshape(-1)
    if p.shape != (2,) or not np.isfinite(p).all():
        raise InvalidInputError(f"{name} must be a finite (x, y) [m], got {xy!r}")
    return p


def _fmt(p: np.ndarray) -> str:
    return f"({p[0]:.3f}, {p[1]:.3f})"


def _node_or_raise(pg: PathGrid, name: str, p: np.ndarray) -> int:
    nd = pg.node_at(p)
    if nd < 0:
        raise NoPathError(
            f"{name} {_fmt(p)} m is not in free space with {pg.robot_radius} m clearance "
            f"(path grid {pg.resolution} m/cell): no collision-free path can start or end there"
        )
    return nd


def _visible(pg: PathGrid, a: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Which straight segments a -> targets[k] cross traversable cells only."""
    vec = targets - a
    length = np.hypot(vec[:, 0], vec[:, 1])
    out = np.ones(len(targets), bool)
    far = length > 0
    if far.any():
        ang = np.arctan2(vec[far, 1], vec[far, 0])
        r = cast_rays(pg.sight, a, ang, float(length[far].max()) * (1 + 1e-9) + 1e-12)
        out[far] = r >= length[far]
    return out


def _shortcut(pg: PathGrid, pts: np.ndarray, chunk: int = 64) -> np.ndarray:
    """Greedy line-of-sight shortcutting: from each kept point, jump to the farthest point up
    to which every later point is visible."""
    if len(pts) <= 2:
        return pts
    keep = [0]
    i = 0
    n = len(pts)
    while i < n - 1:
        j = i + 1  # the next point is always reachable (the unsmoothed path is collision-free)
        while j < n - 1:
            cand = pts[j + 1: min(n, j + 1 + chunk)]
            vis = _visible(pg, pts[i], cand)
            if vis.all():
                j += len(cand)
                continue
            j += int(np.argmin(vis))
            break
        keep.append(j)
        i = j
    return pts[keep]


def _path_from_pred(pg: PathGrid, pred: np.ndarray, s: int, g: int, start: np.ndarray,
                    goal: np.ndarray, smooth: bool) -> np.ndarray:
    chain = [g]
    while chain[-1] != s:
        p = int(pred[chain[-1]])
        if p < 0:
            raise NoPathError(f"no collision-free path from start {_fmt(start)} m to goal {_fmt(goal)} m")
        chain.append(p)
    nodes = np.array(chain[::-1])
    centres = pg.centres(nodes)
    pts = np.vstack([start[None], centres[1:-1], goal[None]]) if len(nodes) > 1 else np.vstack([start, goal])
    return _shortcut(pg, pts) if smooth else pts


def grid_path(
    grid: OccupancyMap | PathGrid,
    start_xy,
    goal_xy,
    *,
    robot_radius: float = ROBOT_RADIUS_M,
    resolution: float = 0.1,
    smooth: bool = True,
) -> np.ndarray:
    """A collision-free path (K, 2) [m] from ``start_xy`` to ``goal_xy`` for a disc robot.

    The map is downsampled to ``resolution`` and inflated by ``robot_radius``
    (:func:`path_grid_from_map`; UNKNOWN is blocked); Dijkstra on the 8-connected coarse grid
    (no corner cutting) finds the shortest cell path, whose cell centres, framed by the exact
    start and goal, are then shortcut by line of sight (``smooth``). Every segment of the
    result crosses traversable cells only, so the disc never touches a non-free map cell.

    Args:
        grid: the occupancy map, or its :class:`PathGrid` (then ``robot_radius`` and
            ``resolution`` are the grid's).
        start_xy, goal_xy: (x, y) [m].

    Returns:
        (K, 2) waypoints [m], ``K >= 2``, starting at ``start_xy`` and ending at ``goal_xy``.

    Raises:
        NoPathError: naming the start and goal, when either is not in free space with the
            robot's clearance, or no path joins them.
    """
    from scipy.sparse import csgraph

    pg = _as_path_grid(grid, robot_radius, resolution)
    start = _point("start_xy", start_xy)
    goal = _point("goal_xy", goal_xy)
    s = _node_or_raise(pg, "start", start)
    g = _node_or_raise(pg, "goal", goal)
    if pg.component[s] != pg.component[g]:
        raise NoPathError(
            f"no collision-free path from start {_fmt(start)} m to goal {_fmt(goal)} m for a robot "
            f"of radius {pg.robot_radius} m: they lie in separate free regions"
        )
    if s == g:
        return np.vstack([start, goal])
    _, pred = csgraph.dijkstra(pg.graph, directed=False, indices=s, return_predecessors=True)
    return _path_from_pred(pg, pred, s, g, start, goal, smooth)


def _sample_polyline(pts: np.ndarray, step: float) -> np.ndarray:
    out = [pts[:1]]
    for a, b in zip(pts[:-1], pts[1:]):
        n = max(1, int(math.ceil(np.hypot(*(b - a)) / step)))
        f = np.arange(1, n + 1)[:, None] / n
        out.append(a + f * (b - a))
    return np.vstack(out)


def route_through_points(grid: OccupancyMap | PathGrid, points, *, robot_radius: float = ROBOT_RADIUS_M,
                         resolution: float = 0.1) -> np.ndarray:
    """A route (K, 2) [m] through points in the order given, each leg a :func:`grid_path`.

    Raises:
        NoPathError: naming the two points of the first leg that has no path.

    Examples:
        >>> import numpy as np
        >>> cells = np.ones((40, 60), np.uint8); cells[1:-1, 1:-1] = 0
        >>> r = route_through_points(OccupancyMap(cells, 0.1), [(1, 1), (5, 1), (5, 3)])
        >>> r.tolist()
        [[1.0, 1.0], [5.0, 1.0], [5.0, 3.0]]
    """
    pg = _as_path_grid(grid, robot_radius, resolution)
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 1 or not np.isfinite(pts).all():
        raise InvalidInputError(f"points must be a finite array of shape (K>=1, 2), got {pts.shape}")
    route = [pts[:1]]
    for a, b in zip(pts[:-1], pts[1:]):
        route.append(grid_path(pg, a, b)[1:])
    return np.vstack(route)


def route_through_rooms(
    world,
    start_xy=None,
    rng: np.random.Generator | int | None = None,
    *,
    robot_radius: float = ROBOT_RADIUS_M,
    resolution: float = 0.1,
    path_grid: PathGrid | None = None,
    pass_radius: float = 0.5,
) -> np.ndarray:
    """A route (K, 2) [m] through every room of a world.

    Each room gets one target: the reachable traversable cell centre inside its polygon with
    the most clearance. From the start, the route goes to the nearest target by path length
    (one Dijkstra per leg), joined by a :func:`grid_path`, and so on (greedy nearest-next). A
    target that an earlier leg already passed within ``pass_radius`` of (a doorway on the way
    into a room, typically) counts as visited and is not driven to again. A room with no
    reachable point (a closed door, a door too narrow for the robot, a polygon off the map)
    is skipped with a warning naming it.

    Args:
        world: a :class:`~dashkb.perception.world.World` (its ``map`` and ``rooms``).
        start_xy: where the route starts [m]; by default a traversable cell centre drawn with
            ``rng`` from the largest free region.
        rng: randomness for the default start.
        robot_radius, resolution: as for :func:`grid_path` (ignored with ``path_grid``).
        path_grid: the map's :class:`PathGrid`, if already built.
        pass_radius: [m], see above.

    Returns:
        (K, 2) waypoints [m], starting at the start.

    Raises:
        NoPathError: the start is not in free space with the robot's clearance.
    """
    from scipy.sparse import csgraph

    from dashkb.perception.world import World

    if not isinstance(world, World):
        raise InvalidInputError(f"world must be a World, got {type(world).__name__}")
    pg = path_grid if path_grid is not None else path_grid_from_map(
        world.map, robot_radius=robot_radius, resolution=resolution)
    n_nodes = pg.graph.shape[0]
    if start_xy is None:
        if n_nodes == 0:
            raise NoPathError(f"world {world.name!r} has no free space with {pg.robot_radius} m clearance")
        sizes = np.bincount(pg.component)
        members = np.flatnonzero(pg.component == int(np.argmax(sizes)))
        s = int(np.random.default_rng(rng).choice(members))
        start = pg.centres(np.array([s]))[0]
    else:
        start = _point("start_xy", start_xy)
        s = _node_or_raise(pg, "start", start)
    comp = pg.component[s]
    reach = np.flatnonzero(pg.component == comp)
    reach_xy = pg.centres(reach)
    clear = pg.clearance.ravel()[pg.cell_of_node[reach]]
    targets: dict[int, int] = {}
    skipped = []
    for i, room in enumerate(world.rooms):
        lo, hi = room.polygon.min(axis=0), room.polygon.max(axis=0)
        box = np.flatnonzero((reach_xy[:, 0] >= lo[0]) & (reach_xy[:, 0] <= hi[0])
                             & (reach_xy[:, 1] >= lo[1]) & (reach_xy[:, 1] <= hi[1]))
        inside = box[room.contains(reach_xy[box])] if box.size else box
        if inside.size == 0:
            skipped.append(room.id)
            continue
        targets[i] = int(reach[inside[int(np.argmax(clear[inside]))]])
    if skipped:
        warnings.warn(
            f"route_through_rooms: no reachable point with {pg.robot_radius} m clearance in "
            f"room(s) {', '.join(skipped)} of {world.name!r}; they are not visited",
            stacklevel=2,
        )
    pass_radius = positive_number("pass_radius", pass_radius, allow_zero=True)
    target_xy = {i: pg.centres(np.array([nd]))[0] for i, nd in targets.items()}

    def drop_passed(pending: dict, samples: np.ndarray) -> None:
        for k in list(pending):
            d = np.hypot(samples[:, 0] - target_xy[k][0], samples[:, 1] - target_xy[k][1])
            if d.min() <= pass_radius:
                del pending[k]

    route = [start[None]]
    here, here_xy = s, start
    pending = dict(targets)
    drop_passed(pending, start[None])
    while pending:
        dist, pred = csgraph.dijkstra(pg.graph, directed=False, indices=here, return_predecessors=True)
        i = min(pending, key=lambda k: (dist[pending[k]], k))
        g = pending.pop(i)
        goal = pg.centres(np.array([g]))[0]
        leg = np.vstack([here_xy, goal]) if g == here else _path_from_pred(pg, pred, here, g, here_xy, goal, True)
        route.append(leg[1:])
        drop_passed(pending, _sample_polyline(leg, pg.resolution / 2))
        here, here_xy = g, goal
    return np.vstack(route)
