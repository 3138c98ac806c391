"""The simulator: a robot with a 2-D laser and wheel odometry driving through a map.

Pieces, each usable alone:

* :class:`LaserConfig` — the laser (field of view, beams, range limits, Gaussian range noise,
  dropouts); ranges come from :mod:`dashkb.perception.raycast`.
* :class:`OdometryNoise` — the odometry motion model (Thrun, Burgard & Fox, *Probabilistic
  Robotics*, sec. 5.4: each motion between two odometry readings is a rotation ``rot1``, a
  translation ``trans`` and a rotation ``rot2``, each perturbed by zero-mean Gaussian noise)
  plus optional systematic drift.
* :func:`path_grid_from_map`, :func:`grid_path` — collision-free paths for a disc-shaped robot
  on a downsampled, obstacle-inflated grid (Dijkstra on the 8-connected grid, then shortcut by
  line of sight).
* :func:`route_through_rooms` — a route through every room of a :class:`~dashkb.perception.world.World`;
  :func:`route_through_points` — a route through given points.
* :func:`simulate_drive` — drive a route at constant speed and yield the sensor stream.

The stream is the same :class:`~dashkb.perception.sensors.SensorStream` the log and bag
readers yield: :class:`~dashkb.perception.sensors.Odometry` and
:class:`~dashkb.perception.sensors.LaserScan` messages in time order, each with the true pose
as ``reference_pose``.

Examples:
    >>> import numpy as np
    >>> from dashkb.perception.maps import OccupancyMap
    >>> cells = np.ones((40, 60), np.uint8); cells[1:-1, 1:-1] = 0     # a 5.8 m x 3.8 m room
    >>> room = OccupancyMap(cells, 0.1)
    >>> path = grid_path(room, (1.0, 1.0), (5.0, 3.0))
    >>> path[0].tolist(), path[-1].tolist()
    ([1.0, 1.0], [5.0, 3.0])
    >>> stream = simulate_drive(room, path, odometry_noise=OdometryNoise.zero(), rng=0)
    >>> msgs = list(stream)
    >>> sorted({type(m).__name__ for m in msgs})
    ['LaserScan', 'Odometry']
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterator
from dataclasses import asdict, dataclass

import numpy as np

from dashkb.errors import InvalidInputError, NoPathError
from dashkb.perception.maps import FREE, OCCUPIED, OccupancyMap
from dashkb.perception.raycast import (
    UNKNOWN_MODES,
    DistanceField,
    cast_rays,
    cast_rays_batch,
    distance_field_from_map,
)
from dashkb.perception.sensors import (
    ROBOT_RADIUS_M, LaserScan, Message, Odometry, Pose2D, SensorStream, beam_angles_carmen,
)

__all__ = [
    "LaserConfig",
    "OdometryNoise",
    "PathGrid",
    "path_grid_from_map",
    "grid_path",
    "route_through_points",
    "route_through_rooms",
    "simulate_drive",
]


def _positive(name: str, value, *, allow_zero: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{name} must be a number, got {value!r}") from None
    ok = v >= 0 if allow_zero else v > 0
    if not (math.isfinite(v) and ok):
        rule = ">= 0" if allow_zero else "> 0"
        raise InvalidInputError(f"{name} must be finite and {rule}, got {value!r}")
    return v


# -- the laser ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class LaserConfig:
    """A simulated planar laser.

    The defaults are a SICK LMS-class front laser: 361 beams over 180 deg (0.5 deg apart),
    30 m range, 1 cm range noise, 1 % dropouts. Beam angles follow the CARMEN layout
    (:func:`~dashkb.perception.sensors.beam_angles_carmen`): beam 0 at ``-fov/2`` (the right);
    an odd count covers the field inclusively, an even count leaves out ``+fov/2`` (so 360 beams
    over 360 deg, ``LaserConfig(fov=2*math.pi, n_beams=360)``, has no duplicate beam).

    Attributes:
        fov: field of view [rad], in (0, 2*pi].
        n_beams: number of beams (>= 2).
        max_range: largest range [m]; a beam that travels this far without a hit has no return.
        range_min: smallest valid range [m]; nearer returns are reported as no return.
        range_sigma: standard deviation [m] of the zero-mean Gaussian noise added to each return.
        dropout: probability in [0, 1) that a beam gives no return (``inf``) whatever it hit.

    Examples:
        >>> cfg = LaserConfig()
        >>> cfg.angles.shape, round(float(np.degrees(cfg.angles[1] - cfg.angles[0])), 6)
        ((361,), 0.5)
    """

    fov: float = math.pi
    n_beams: int = 361
    max_range: float = 30.0
    range_min: float = 0.05
    range_sigma: float = 0.01
    dropout: float = 0.01

    def __post_init__(self) -> None:
        fov = _positive("LaserConfig.fov", self.fov)
        if fov > 2 * math.pi + 1e-12:
            raise InvalidInputError(f"LaserConfig.fov must be <= 2*pi [rad], got {self.fov!r}")
        if isinstance(self.n_beams, bool) or int(self.n_beams) != self.n_beams or self.n_beams < 2:
            raise InvalidInputError(f"LaserConfig.n_beams must be an integer >= 2, got {self.n_beams!r}")
        mr = _positive("LaserConfig.max_range", self.max_range)
        rmin = _positive("LaserConfig.range_min", self.range_min, allow_zero=True)
        if rmin >= mr:
            raise InvalidInputError(
                f"LaserConfig needs range_min < max_range, got {self.range_min!r} >= {self.max_range!r}"
            )
        sigma = _positive("LaserConfig.range_sigma", self.range_sigma, allow_zero=True)
        p = float(self.dropout)
        if not (0.0 <= p < 1.0):
            raise InvalidInputError(f"LaserConfig.dropout must be in [0, 1), got {self.dropout!r}")
        for name, v in (("fov", fov), ("max_range", mr), ("range_min", rmin), ("range_sigma", sigma),
                        ("dropout", p)):
            object.__setattr__(self, name, v)
        object.__setattr__(self, "n_beams", int(self.n_beams))

    @property
    def angles(self) -> np.ndarray:
        """Beam angles (n_beams,) [rad] relative to the sensor heading."""
        return beam_angles_carmen(self.n_beams, self.fov)

    def noisy_ranges(self, true_ranges: np.ndarray, rng: np.random.Generator | int | None = None) -> np.ndarray:
        """Apply this laser's noise, dropouts and range limits to true ranges [m] (inf = no hit).

        Each finite range gets ``N(0, range_sigma**2)`` added; each beam is dropped with
        probability ``dropout``; results below ``range_min`` or at/above ``max_range`` become
        ``inf``.
        """
        g = np.random.default_rng(rng)
        r = np.array(true_ranges, dtype=np.float64)
        if self.range_sigma > 0:
            r = r + g.normal(0.0, self.range_sigma, r.shape)
        if self.dropout > 0:
            r[g.random(r.shape) < self.dropout] = np.inf
        r[(r < self.range_min) | (r >= self.max_range) | np.isnan(r)] = np.inf
        return r


# -- odometry -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class OdometryNoise:
    """Odometry error: the four noise parameters of the odometry motion model, plus drift.

    Between two odometry readings the true motion is split into ``rot1`` [rad] (turn towards
    the direction of travel), ``trans`` [m] and ``rot2`` [rad] (the rest of the heading
    change). The measured motion is::

        rot1' = rot_scale * rot1 + N(0, rot_from_rot * |rot1| + rot_from_trans * trans)
        trans' = trans_scale * trans + N(0, trans_from_trans * trans + trans_from_rot * (|rot1| + |rot2|))
        rot2' = rot_scale * rot2 + heading_drift * trans + N(0, rot_from_rot * |rot2| + rot_from_trans * trans)

    and the odometry pose integrates the measured motions. The *variances* grow linearly with
    the motion (a random walk), unlike the squared form of Probabilistic Robotics' Table 5.6,
    so that the drift over a route does not depend on the odometry rate (with the squared form
    it would vanish as the rate grows). So ``rot_from_trans = 1e-4`` means a heading error of
    0.01 rad std after 1 m and 0.1 rad after 100 m.

    Attributes:
        rot_from_rot: rotation variance per rotation [rad^2/rad] (alpha1).
        rot_from_trans: rotation variance per distance [rad^2/m] (alpha2).
        trans_from_trans: translation variance per distance [m^2/m] (alpha3).
        trans_from_rot: translation variance per rotation [m^2/rad] (alpha4).
        trans_scale: systematic factor on every translation (1.0: none; 1.01: odometry reads 1 %
            long, e.g. worn wheels).
        rot_scale: systematic factor on every rotation (1.0: none).
        heading_drift: systematic heading drift [rad/m] (e.g. unequal wheel diameters).
    """

    rot_from_rot: float = 2e-4
    rot_from_trans: float = 1e-4
    trans_from_trans: float = 1e-4
    trans_from_rot: float = 1e-5
    trans_scale: float = 1.0
    rot_scale: float = 1.0
    heading_drift: float = 0.0

    def __post_init__(self) -> None:
        for name in ("rot_from_rot", "rot_from_trans", "trans_from_trans", "trans_from_rot"):
            object.__setattr__(self, name, _positive(f"OdometryNoise.{name}", getattr(self, name), allow_zero=True))
        for name in ("trans_scale", "rot_scale"):
            object.__setattr__(self, name, _positive(f"OdometryNoise.{name}", getattr(self, name)))
        hd = float(self.heading_drift)
        if not math.isfinite(hd):
            raise InvalidInputError(f"OdometryNoise.heading_drift must be finite [rad/m], got {self.heading_drift!r}")
        object.__setattr__(self, "heading_drift", hd)

    @classmethod
    def zero(cls) -> OdometryNoise:
        """Perfect odometry: no noise, no drift (the odometry pose is the true pose)."""
        return cls(0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0)


def _odometry_steps(true_xyt: np.ndarray, odo0: np.ndarray, noise: OdometryNoise,
                    g: np.random.Generator) -> np.ndarray:
    """Odometry poses (m, 3) after the true poses ``true_xyt[1:]``, from odometry pose ``odo0``
    at ``true_xyt[0]``."""
    dx = np.diff(true_xyt[:, 0])
    dy = np.diff(true_xyt[:, 1])
    dth = np.diff(true_xyt[:, 2])
    trans = np.hypot(dx, dy)
    moving = trans > 1e-12
    rot1 = np.where(moving, np.arctan2(dy, dx) - true_xyt[:-1, 2], 0.0)
    rot1 = np.mod(rot1 + np.pi, 2 * np.pi) - np.pi
    rot2 = np.mod(dth - rot1 + np.pi, 2 * np.pi) - np.pi
    m = len(trans)
    n = noise
    var_r1 = n.rot_from_rot * np.abs(rot1) + n.rot_from_trans * trans
    var_t = n.trans_from_trans * trans + n.trans_from_rot * (np.abs(rot1) + np.abs(rot2))
    var_r2 = n.rot_from_rot * np.abs(rot2) + n.rot_from_trans * trans
    z = g.standard_normal((3, m))
    r1 = n.rot_scale * rot1 + np.sqrt(var_r1) * z[0]
    t = n.trans_scale * trans + np.sqrt(var_t) * z[1]
    r2 = n.rot_scale * rot2 + n.heading_drift * trans + np.sqrt(var_r2) * z[2]
    heading_before = odo0[2] + np.concatenate([[0.0], np.cumsum(r1 + r2)[:-1]])
    travel = heading_before + r1
    out = np.empty((m, 3))
    out[:, 0] = odo0[0] + np.cumsum(t * np.cos(travel))
    out[:, 1] = odo0[1] + np.cumsum(t * np.sin(travel))
    out[:, 2] = heading_before + r1 + r2
    return out


# -- paths --------------------------------------------------------------------------------------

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
    radius = _positive("robot_radius", robot_radius, allow_zero=True)
    res_req = _positive("resolution", resolution)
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
    pass_radius = _positive("pass_radius", pass_radius, allow_zero=True)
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


# -- driving ------------------------------------------------------------------------------------

class _Trajectory:
    """Constant-speed motion along a polyline, turning in place at each corner."""

    def __init__(self, waypoints: np.ndarray, speed: float, turn_rate: float):
        pts = [waypoints[0]]
        for p in waypoints[1:]:
            if np.hypot(*(p - pts[-1])) > 1e-9:
                pts.append(p)
        pts = np.array(pts)
        self.points = pts
        starts, durs, x0, y0, th0, vx, vy, vth = [], [], [], [], [], [], [], []
        t = 0.0
        if len(pts) == 1:
            heading = 0.0
            self.length = 0.0
        else:
            seg = np.diff(pts, axis=0)
            lengths = np.hypot(seg[:, 0], seg[:, 1])
            heads = np.arctan2(seg[:, 1], seg[:, 0])
            self.length = float(lengths.sum())
            heading = float(heads[0])
            for i in range(len(seg)):
                turn = float(np.mod(heads[i] - heading + np.pi, 2 * np.pi) - np.pi)
                if abs(turn) > 1e-12:
                    dt = abs(turn) / turn_rate
                    starts.append(t); durs.append(dt)
                    x0.append(pts[i, 0]); y0.append(pts[i, 1]); th0.append(heading)
                    vx.append(0.0); vy.append(0.0); vth.append(turn / dt)
                    t += dt
                    heading += turn
                dt = lengths[i] / speed
                starts.append(t); durs.append(dt)
                x0.append(pts[i, 0]); y0.append(pts[i, 1]); th0.append(heading)
                vx.append(seg[i, 0] / dt); vy.append(seg[i, 1] / dt); vth.append(0.0)
                t += dt
        self.final = np.array([pts[-1, 0], pts[-1, 1], heading])
        self.duration = t
        self._s = np.array(starts)
        self._d = np.array(durs)
        self._p0 = np.array([x0, y0, th0]).T.reshape(-1, 3)
        self._v = np.array([vx, vy, vth]).T.reshape(-1, 3)

    def poses(self, times: np.ndarray) -> np.ndarray:
        """True poses (n, 3) at times [s] from the start (clamped to [0, duration])."""
        t = np.clip(np.asarray(times, dtype=float), 0.0, self.duration)
        if len(self._s) == 0:
            return np.tile(self.final, (len(t), 1))
        i = np.clip(np.searchsorted(self._s, t, side="right") - 1, 0, len(self._s) - 1)
        dt = np.minimum(t - self._s[i], self._d[i])
        out = self._p0[i] + self._v[i] * dt[:, None]
        done = t >= self.duration
        out[done] = self.final
        out[:, 2] = np.mod(out[:, 2] + np.pi, 2 * np.pi) - np.pi
        return out


def _pose(p) -> Pose2D:
    return Pose2D(float(p[0]), float(p[1]), float(p[2]))


def simulate_drive(
    grid_or_world,
    waypoints,
    *,
    laser: LaserConfig = LaserConfig(),
    odometry_noise: OdometryNoise = OdometryNoise(),
    speed: float = 0.5,
    scan_rate: float = 10.0,
    odom_rate: float = 20.0,
    turn_rate: float = 1.0,
    rng: np.random.Generator | int | None = None,
    max_scans: int | None = None,
    unknown: str = "obstacle",
    field: DistanceField | None = None,
    start_time: float = 0.0,
    chunk: int = 256,
) -> SensorStream:
    """Drive a robot along waypoints through a map and stream what its sensors read.

    The robot starts at ``waypoints[0]`` facing the first segment, drives each segment at
    ``speed`` and turns in place at each corner at ``turn_rate`` (shortest way round), then
    stops at the last waypoint. Odometry readings come every ``1/odom_rate`` s and scans every
    ``1/scan_rate`` s from ``start_time`` until the robot arrives (both include the start; the
    last of each comes less than one period before the arrival); at equal times the odometry
    comes first. The odometry frame coincides with the world frame
    at the start; later the odometry pose drifts by ``odometry_noise``. Scan ranges are cast in
    the map (:func:`~dashkb.perception.raycast.cast_rays_batch`, UNKNOWN cells treated as
    ``unknown``) from the true pose, then given the laser's noise and dropouts. Every message
    carries the true pose as ``reference_pose``.

    The stream is lazy (computed ``chunk`` messages at a time), so long routes cost little
    memory; the distance field is built when this is called (pass ``field`` to reuse one).

    Args:
        grid_or_world: an :class:`OccupancyMap` or a :class:`~dashkb.perception.world.World`.
        waypoints: (K, 2) route [m] (for example from :func:`route_through_rooms`).
        laser: the laser.
        odometry_noise: the odometry error (``OdometryNoise.zero()`` for perfect odometry).
        speed: driving speed [m/s].
        scan_rate: scans per second [Hz].
        odom_rate: odometry readings per second [Hz].
        turn_rate: turning speed in place [rad/s].
        rng: randomness (noise and dropouts).
        max_scans: stop after this many scans (odometry up to the last scan's time).
        unknown: how the ray caster treats UNKNOWN cells (``"obstacle"``, ``"no_return"``,
            ``"free"``; ignored with ``field``).
        field: the map's :class:`DistanceField`, if already built.
        start_time: timestamp [s] of the first messages.
        chunk: messages computed per batch.

    Returns:
        A :class:`SensorStream` whose ``meta`` holds the configs (``laser``,
        ``odometry_noise`` as dicts), ``speed``, ``scan_rate``, ``odom_rate``, ``turn_rate``,
        ``unknown``, ``route_length_m``, ``duration_s``, ``scans`` and ``odometry`` (the
        message counts it will yield).
    """
    from dashkb.perception.world import World

    name = ""
    if isinstance(grid_or_world, World):
        name = grid_or_world.name
        grid = grid_or_world.map
    elif isinstance(grid_or_world, OccupancyMap):
        grid = grid_or_world
        name = grid.name
    else:
        raise InvalidInputError(f"expected an OccupancyMap or a World, got {type(grid_or_world).__name__}")
    if not isinstance(laser, LaserConfig):
        raise InvalidInputError(f"laser must be a LaserConfig, got {type(laser).__name__}")
    if not isinstance(odometry_noise, OdometryNoise):
        raise InvalidInputError(f"odometry_noise must be an OdometryNoise, got {type(odometry_noise).__name__}")
    wp = np.asarray(waypoints, dtype=float)
    if wp.ndim != 2 or wp.shape[1] != 2 or wp.shape[0] < 1:
        raise InvalidInputError(f"waypoints must have shape (K>=1, 2), got {wp.shape}")
    if not np.isfinite(wp).all():
        raise InvalidInputError("waypoints must be finite")
    speed = _positive("speed", speed)
    scan_rate = _positive("scan_rate", scan_rate)
    odom_rate = _positive("odom_rate", odom_rate)
    turn_rate = _positive("turn_rate", turn_rate)
    if max_scans is not None and (int(max_scans) != max_scans or max_scans < 0):
        raise InvalidInputError(f"max_scans must be an integer >= 0 or None, got {max_scans!r}")
    if not math.isfinite(float(start_time)):
        raise InvalidInputError(f"start_time must be finite [s], got {start_time!r}")
    if unknown not in UNKNOWN_MODES:
        raise InvalidInputError(f"unknown must be one of {UNKNOWN_MODES}, got {unknown!r}")
    if field is None:
        field = distance_field_from_map(grid, unknown)
    elif not isinstance(field, DistanceField):
        raise InvalidInputError(f"field must be a DistanceField, got {type(field).__name__}")
    elif (field.map_shape != grid.shape or field.resolution != grid.resolution
          or tuple(field.origin) != tuple(grid.origin)):
        raise InvalidInputError(
            f"field was built for another map: shape {field.map_shape}, resolution {field.resolution}, "
            f"origin {field.origin}; the map has {grid.shape}, {grid.resolution}, {grid.origin}"
        )
    traj = _Trajectory(wp, speed, turn_rate)
    eps = 1e-9
    scan_t = np.arange(int(math.floor(traj.duration * scan_rate + eps)) + 1) / scan_rate
    odom_t = np.arange(int(math.floor(traj.duration * odom_rate + eps)) + 1) / odom_rate
    if max_scans is not None:
        scan_t = scan_t[: int(max_scans)]
        odom_t = odom_t[odom_t <= (scan_t[-1] + eps if len(scan_t) else -1.0)]
    times = np.concatenate([odom_t, scan_t])
    kinds = np.concatenate([np.zeros(len(odom_t), np.int8), np.ones(len(scan_t), np.int8)])
    order = np.lexsort((kinds, times))
    times, kinds = times[order], kinds[order]
    meta = {
        "simulator": True,
        "world": name,
        "laser": asdict(laser),
        "odometry_noise": asdict(odometry_noise),
        "speed": speed,
        "scan_rate": scan_rate,
        "odom_rate": odom_rate,
        "turn_rate": turn_rate,
        "unknown": field.unknown,
        "route_length_m": traj.length,
        "duration_s": float(traj.duration),
        "scans": int(len(scan_t)),
        "odometry": int(len(odom_t)),
        "beams": laser.n_beams,
    }
    g = np.random.default_rng(rng)
    t0 = float(start_time)
    angles = laser.angles
    step = max(1, int(chunk))

    def messages() -> Iterator[Message]:
        prev_true = None
        prev_odo = None
        for a in range(0, len(times), step):
            tt, kk = times[a: a + step], kinds[a: a + step]
            true = traj.poses(tt)
            is_scan = kk == 1
            ranges = None
            if is_scan.any():
                ranges = laser.noisy_ranges(
                    cast_rays_batch(field, true[is_scan], angles, laser.max_range), g)
            is_odo = ~is_scan
            odo = None
            if is_odo.any():
                t_odo = true[is_odo]
                if prev_true is None:  # the first reading: odometry frame = world frame
                    prev_true, prev_odo = t_odo[0], t_odo[0].copy()
                    steps = _odometry_steps(t_odo, prev_odo, odometry_noise, g)
                    odo = np.vstack([prev_odo[None], steps])
                else:
                    odo = _odometry_steps(np.vstack([prev_true[None], t_odo]), prev_odo, odometry_noise, g)
                prev_true, prev_odo = t_odo[-1], odo[-1]
            i_scan = i_odo = 0
            for t, kind, pose in zip(tt, kk, true):
                ref = _pose(pose)
                if kind == 1:
                    yield LaserScan(t0 + t, ranges[i_scan], angles, laser.range_min, laser.max_range,
                                    reference_pose=ref)
                    i_scan += 1
                else:
                    yield Odometry(t0 + t, _pose(odo[i_odo]), reference_pose=ref)
                    i_odo += 1

    return SensorStream(messages(), source=f"simulator:{name}" if name else "simulator", meta=meta)
