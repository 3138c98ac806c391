"""Placement of placeholders: the global lattice, MPE of P(E | G), and navigability by A*.

The paper's topological mapping (section 4, "Topological Layer"):

* A global low-resolution **lattice** (0.8 m between points) anchors places. It is extended as
  the robot moves while keeping existing points: points are ``origin + spacing * (i, j)`` for
  integer ``(i, j)``, so every extension is consistent by construction. The Voronoi cell of a
  point of a square lattice is the square of side ``spacing`` centred on it; at most one place
  (or placeholder) lies in each.
* **MPE of P(E | G) = 1/Z prod_i phi_I(E_i) phi_N(E)** within the perceptual window, under the
  one-place-per-lattice-cell constraint. In each free lattice cell the candidate location is the
  best cell of ``phi_I * phi_N``; cells are decided greedily, best first, and ``phi_N`` is
  updated after each new placeholder (iterated conditional modes: a local maximum of the
  joint, which the coupling through ``phi_N`` makes the practical choice; the exact MPE of a
  model with a pairwise sum potential is intractable). A lattice cell gets no placeholder when
  its best score is below ``min_score``.
* **Navigability**: a shortest path over the grid where a cell costs ``-log phi`` per metre
  (``phi`` the suitability potential, floored at ``phi_floor``); the path probability is
  ``exp(-accumulated cost / length_scale)``, so a path through ideal space (phi = 1) has
  probability 1, and a path that must pass a cell of potential 0 (an obstacle, unknown space,
  closer to a wall than the robot radius) does not exist.

Distances are [m]; grids are :class:`~dashkb.perception.maps.OccupancyMap`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from dashkb.abox.potentials import PotentialParams, phi_suitability
from dashkb.errors import InvalidInputError
from dashkb.perception.maps import OccupancyMap

__all__ = [
    "Lattice",
    "PlacementParams",
    "Candidate",
    "NavigationResult",
    "NavigationGraph",
    "navigation_graph",
    "mpe_placeholders",
    "navigability",
]


@dataclass(frozen=True)
class Lattice:
    """The global square lattice of places.

    Attributes:
        origin: world position (x [m], y [m]) of lattice point (0, 0) (the first robot pose).
        spacing: distance between neighbouring points [m] (0.8 m in the paper).

    Examples:
        >>> lat = Lattice((0.0, 0.0), 0.8)
        >>> lat.index_of([[0.39, -0.41]]).tolist()
        [[0, -1]]
        >>> lat.point_of([[1, -1]]).tolist()
        [[0.8, -0.8]]
    """

    origin: tuple[float, float] = (0.0, 0.0)
    spacing: float = 0.8

    def __post_init__(self) -> None:
        if not (math.isfinite(self.spacing) and self.spacing > 0):
            raise InvalidInputError(f"Lattice.spacing must be > 0, got {self.spacing!r}")
        object.__setattr__(self, "origin", (float(self.origin[0]), float(self.origin[1])))

    def index_of(self, xy) -> np.ndarray:
        """Integer lattice indices (N, 2) of the Voronoi cells points (N, 2) [m] fall into."""
        pts = np.asarray(xy, dtype=float).reshape(-1, 2)
        return np.floor((pts - np.array(self.origin)) / self.spacing + 0.5).astype(np.int64)

    def point_of(self, ij) -> np.ndarray:
        """World positions (N, 2) [m] of lattice points (N, 2)."""
        idx = np.asarray(ij, dtype=float).reshape(-1, 2)
        return np.array(self.origin) + idx * self.spacing

    def view_index(self, from_ij, to_ij) -> int:
        """The view (0..7, view k centred at k * 45 degrees) from one lattice point to a
        neighbouring one (of its 8 neighbours).

        Examples:
            >>> Lattice().view_index((0, 0), (1, 0)), Lattice().view_index((0, 0), (-1, -1))
            (0, 5)
        """
        d = np.asarray(to_ij) - np.asarray(from_ij)
        if np.abs(d).max() != 1:
            raise InvalidInputError(f"lattice points {tuple(from_ij)} and {tuple(to_ij)} are not neighbours")
        return int(round(math.degrees(math.atan2(d[1], d[0])) / 45.0)) % 8


@dataclass(frozen=True)
class PlacementParams:
    """Parameters of placement beyond the potentials.

    Attributes:
        potentials: the parameters of phi_O, phi_V, phi_P and phi_N.
        min_score: a lattice cell gets a placeholder only if its best ``phi_I * phi_N`` reaches
            this value.
        phi_floor: the potential below which a grid cell is not traversable by a path.
        length_scale: [m] divides the accumulated cost (``-log phi`` integrated over the
            path in metres) before the exponential: larger values make paths more probable.
        max_path_factor: a path longer than this factor times the straight-line distance is
            not a path between neighbouring places (it would be a detour through other rooms).
        min_separation: [m] no new placeholder closer than this to an existing place or
            placeholder. phi_N is a *sum* over places, so a location right next to one place
            but at d_n from two others still scores well; this hard floor (an addition to the
            paper's model) keeps places from piling up at lattice-cell borders.
        snap_m: [m] a path's start or goal point that falls in a cell below ``phi_floor`` is
            moved to the nearest traversable cell at most this far away (None: the robot
            radius; 0: never). A place stands for where the robot stood; a map refined after
            the place was made can put its point a few centimetres into the clearance of a
            wall or a door frame, which would cut the place off from every path (a doorway
            place then links to no placeholder in the room beyond). No snap crosses a wall:
            a traversable cell is at least the robot radius from every obstacle, so one on
            the wall's other side is farther than the radius from the point.
    """

    potentials: PotentialParams = PotentialParams()
    min_score: float = 0.2
    phi_floor: float = 0.05
    length_scale: float = 1.0
    max_path_factor: float = 2.5
    min_separation: float = 0.5
    snap_m: float | None = None

    def __post_init__(self) -> None:
        if not (0 <= self.min_score <= 1):
            raise InvalidInputError(f"PlacementParams.min_score must be in [0, 1], got {self.min_score!r}")
        if not (0 < self.phi_floor < 1):
            raise InvalidInputError(f"PlacementParams.phi_floor must be in (0, 1), got {self.phi_floor!r}")
        if not self.length_scale > 0:
            raise InvalidInputError(f"PlacementParams.length_scale must be > 0, got {self.length_scale!r}")
        if not self.max_path_factor >= 1:
            raise InvalidInputError(f"PlacementParams.max_path_factor must be >= 1, got {self.max_path_factor!r}")
        if self.snap_m is not None and not (math.isfinite(self.snap_m) and self.snap_m >= 0):
            raise InvalidInputError(f"PlacementParams.snap_m must be None or a finite number >= 0 [m], "
                                    f"got {self.snap_m!r}")

    @property
    def snap_radius_m(self) -> float:
        """The snap distance [m] in effect (``snap_m``, or the robot radius when None)."""
        return float(self.potentials.robot_radius if self.snap_m is None else self.snap_m)


@dataclass(frozen=True)
class Candidate:
    """A placeholder chosen by MPE: its position [m], lattice index and score."""

    xy: tuple[float, float]
    lattice_index: tuple[int, int]
    score: float


def mpe_placeholders(
    grid: OccupancyMap,
    lattice: Lattice,
    occupied_cells: set[tuple[int, int]],
    existing_xy: np.ndarray,
    params: PlacementParams = PlacementParams(),
    *,
    phi: np.ndarray | None = None,
) -> list[Candidate]:
    """New placeholders in a (perceptual-window) grid by greedy MPE of P(E | G).

    Args:
        grid: the local occupancy grid.
        lattice: the global lattice.
        occupied_cells: lattice indices that already hold a place or placeholder.
        existing_xy: positions (M, 2) [m] of the existing places and placeholders (for phi_N).
        params: placement parameters.
        phi: the suitability potential of ``grid`` if already computed.

    Returns:
        The new placeholders, best first.
    """
    phi_i = phi_suitability(grid, params.potentials) if phi is None else phi
    if phi_i.shape != grid.shape:
        raise InvalidInputError(f"phi has shape {phi_i.shape}, the grid {grid.shape}")
    rows, cols = np.nonzero(phi_i >= params.min_score)
    if len(rows) == 0:
        return []
    xy = grid.world_from_cell(rows, cols).reshape(-1, 2)
    ij = lattice.index_of(xy)
    base = phi_i[rows, cols]
    # drop the cells whose lattice cell already holds a place or placeholder
    free = ~_in_cells(ij, occupied_cells)
    if not free.any():
        return []
    xy, ij, base = xy[free], ij[free], base[free]
    group = np.unique(ij, axis=0, return_inverse=True)[1].reshape(-1)
    pp = params.potentials
    # running phi_N (sum over placed nodes) and distance to the nearest placed node, per cell;
    # each new placeholder updates them in O(cells), so the greedy MPE is exact and linear per step
    existing = np.asarray(existing_xy, dtype=float).reshape(-1, 2)
    phi_n = np.zeros(len(xy))
    nearest = np.full(len(xy), np.inf)

    def add_place(p_xy: np.ndarray) -> None:
        d = np.sqrt(((xy - p_xy) ** 2).sum(axis=1))
        phi_n[:] += np.exp(-((d - pp.neighbour_distance) ** 2) / (2 * pp.neighbour_sigma**2))
        np.minimum(nearest, d, out=nearest)

    # the existing nodes at once, in blocks (the same sums as add_place, one node at a time)
    for k in range(0, len(existing), 64):
        d = np.sqrt(((xy[:, None, :] - existing[None, k:k + 64, :]) ** 2).sum(axis=2))
        phi_n += np.exp(-((d - pp.neighbour_distance) ** 2) / (2 * pp.neighbour_sigma**2)).sum(axis=1)
        np.minimum(nearest, d.min(axis=1), out=nearest)
    n_placed = len(existing)
    alive = np.ones(len(xy), bool)
    chosen: list[Candidate] = []
    while alive.any():
        neigh = np.minimum(phi_n, 1.0) if n_placed else np.ones(len(xy))
        score = np.where(alive & (nearest >= params.min_separation), base * neigh, -1.0)
        best = int(np.argmax(score))
        if score[best] < params.min_score:
            break
        key = (int(ij[best, 0]), int(ij[best, 1]))
        chosen.append(Candidate((float(xy[best, 0]), float(xy[best, 1])), key, float(score[best])))
        alive &= group != group[best]
        add_place(xy[best])
        n_placed += 1
    return chosen


def _in_cells(ij: np.ndarray, cells: set[tuple[int, int]]) -> np.ndarray:
    """(N,) bool: whether each lattice index of ``ij`` (N, 2) is in the set ``cells``."""
    if not cells or len(ij) == 0:
        return np.zeros(len(ij), bool)
    occ = np.array(sorted(cells), dtype=np.int64).reshape(-1, 2)
    lo = np.minimum(occ.min(axis=0), ij.min(axis=0))
    span = int(max(occ[:, 1].max(), ij[:, 1].max()) - lo[1] + 1)
    code = lambda a: (a[:, 0].astype(np.int64) - lo[0]) * span + (a[:, 1].astype(np.int64) - lo[1])  # noqa: E731
    return np.isin(code(ij), code(occ))


@dataclass(frozen=True)
class NavigationResult:
    """The outcome of a navigability check between two points.

    Attributes:
        reachable: whether a path exists through cells of potential >= phi_floor.
        probability: the path probability in [0, 1] (0 when not reachable).
        length_m: the path length [m] (inf when not reachable).
        path_xy: the path's cell centres (K, 2) [m] (empty when not reachable).
    """

    reachable: bool
    probability: float
    length_m: float
    path_xy: np.ndarray


@dataclass(frozen=True, eq=False)
class NavigationGraph:
    """The grid graph of one window for :func:`navigability`: built once, searched many times.

    The graph is 8-connected over the traversable cells; an edge weighs its step length [m]
    times the mean ``-log phi`` of its two cells (at least 1e-9). It is held as its cost grid;
    the search computes the edges on the fly.

    Attributes:
        cost: per-cell cost ``-log phi`` (inf where not traversable), float64 (h, w).
        resolution: [m/cell] of the window.
    """

    cost: np.ndarray
    resolution: float


def navigation_graph(grid: OccupancyMap, params: PlacementParams = PlacementParams(), *,
                     phi: np.ndarray | None = None) -> NavigationGraph:
    """Build the grid graph of a window (see :class:`NavigationGraph`)."""
    phi_i = phi_suitability(grid, params.potentials) if phi is None else phi
    cost = np.where(phi_i >= params.phi_floor, -np.log(np.maximum(phi_i, 1e-12)), np.inf)
    return NavigationGraph(np.ascontiguousarray(cost, dtype=np.float64), float(grid.resolution))


@functools.lru_cache(maxsize=16)
def _snap_offsets(radius_m: float, resolution: float) -> np.ndarray:
    """Cell offsets (K, 2) within ``radius_m`` [m], nearest first (ties in row-major order);
    cached (navigability runs for every place at every scan), read-only."""
    k = int(math.floor(radius_m / resolution + 1e-9))
    if k <= 0:
        off = np.zeros((1, 2), dtype=np.int64)
    else:
        d = np.arange(-k, k + 1)
        off = np.stack(np.meshgrid(d, d, indexing="ij"), axis=-1).reshape(-1, 2)
        r2 = (off ** 2).sum(axis=1)
        keep = r2 * resolution ** 2 <= radius_m ** 2 + 1e-12
        off = off[keep][np.argsort(r2[keep], kind="stable")]
    off.setflags(write=False)
    return off


def _snap_cell(cost: np.ndarray, r: int, c: int, offsets: np.ndarray) -> tuple[int, int]:
    """The nearest traversable cell (finite cost) to (r, c) among ``offsets``; (r, c) itself
    when it is traversable or none is."""
    if np.isfinite(cost[r, c]) or len(offsets) <= 1:
        return r, c
    rr, cc = r + offsets[:, 0], c + offsets[:, 1]
    ok = (rr >= 0) & (rr < cost.shape[0]) & (cc >= 0) & (cc < cost.shape[1])
    rr, cc = rr[ok], cc[ok]
    hit = np.flatnonzero(np.isfinite(cost[rr, cc]))
    return (int(rr[hit[0]]), int(cc[hit[0]])) if len(hit) else (r, c)


def navigability(
    grid: OccupancyMap,
    start_xy,
    goals_xy,
    params: PlacementParams = PlacementParams(),
    *,
    phi: np.ndarray | None = None,
    graph: NavigationGraph | None = None,
) -> list[NavigationResult]:
    """Navigability from a start to each goal through the grid, by a shortest-path search over
    the potential (Dijkstra from the start: A* with a zero heuristic, done once for all goals and
    stopped when every goal is settled; :mod:`dashkb.abox._navigation_kernels`).

    Args:
        grid: the local grid.
        start_xy: (2,) [m] the start (a place); in a cell that is not traversable, the nearest
            traversable one within ``params.snap_radius_m`` is the search's start.
        goals_xy: (N, 2) [m] the goals (placeholders or places), snapped the same way.
        params: placement parameters (``phi_floor``, ``length_scale``, ``max_path_factor``).
        phi: the suitability potential of ``grid`` if already computed.
        graph: the window's :func:`navigation_graph` if already built (it must be of this grid
            and these parameters).
    """
    from dashkb.abox._navigation_kernels import grid_dijkstra

    if graph is None:
        graph = navigation_graph(grid, params, phi=phi)
    cost = graph.cost
    if cost.shape != grid.shape:
        raise InvalidInputError(f"the navigation graph is of a {cost.shape} grid, the grid is {grid.shape}")
    goals = np.asarray(goals_xy, dtype=float).reshape(-1, 2)
    start = np.asarray(start_xy, dtype=float).reshape(2)
    h, w = grid.shape
    snap = _snap_offsets(params.snap_radius_m, float(grid.resolution))
    sr, sc = (int(v[0]) for v in grid.cell_from_world(start[None]))
    if grid.contains(sr, sc):
        sr, sc = _snap_cell(cost, sr, sc, snap)
    if not grid.contains(sr, sc) or not np.isfinite(cost[sr, sc]):
        return [NavigationResult(False, 0.0, math.inf, np.zeros((0, 2))) for _ in goals]
    gr, gc = grid.cell_from_world(goals)
    inside = grid.contains(gr, gc)
    for k in np.flatnonzero(inside):
        gr[k], gc[k] = _snap_cell(cost, int(gr[k]), int(gc[k]), snap)
    targets = np.where(inside, gr * w + gc, -1).astype(np.int64)
    dist = np.empty(h * w)
    pred = np.empty(h * w, dtype=np.int64)
    grid_dijkstra(cost, float(graph.resolution), sr * w + sc, targets, dist, pred)
    out = []
    for ok, node, g in zip(inside, targets, goals):
        if not ok or not np.isfinite(dist[node]):
            out.append(NavigationResult(False, 0.0, math.inf, np.zeros((0, 2))))
            continue
        node = int(node)
        chain = [node]
        while chain[-1] != sr * w + sc:
            chain.append(int(pred[chain[-1]]))
        cells = np.array(chain[::-1])
        path = grid.world_from_cell(cells // w, cells % w).reshape(-1, 2)
        length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
        straight = float(np.linalg.norm(g - start))
        if straight > 0 and length > params.max_path_factor * straight + 2 * grid.resolution:
            out.append(NavigationResult(False, 0.0, length, path))
            continue
        prob = math.exp(-float(dist[node]) / params.length_scale)
        out.append(NavigationResult(True, prob, length, path))
    return out
