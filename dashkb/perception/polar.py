"""Egocentric polar occupancy grids: the peripersonal representation of one place.

The recipe is the DASH / DGSM authors' (``../shared/paper/NOTES.md``):

* **Rings.** 21 rings between 0.3 m and about 5.05 m: the first ring edge at 0.3 m, the first
  ring 0.04 m wide, each ring 1.15 times wider than the one before (:func:`ring_edges`). Space
  nearer than 0.3 m is not represented.
* **Angles.** 56 angular columns over 360 degrees (6.43 degrees each). Column ``j`` is centred
  at ``heading + j * 360/56`` degrees (counter-clockwise, as map angles are) and covers
  ``[centre - 360/112, centre + 360/112)`` degrees; so column 0 looks straight ahead along
  the heading, and column 14 to the left.
* **Cells.** ``cells[j, i]`` (angle ``j``, ring ``i``) is one of the map codes FREE (0),
  OCCUPIED (1), UNKNOWN (2) of :mod:`dashkb.perception.maps`.
* **The 1 % rule.** A source pixel belongs to the polar cell that contains its *centre*
  (ring ``i`` holds radii in ``[edges[i], edges[i+1])``). A cell is OCCUPIED if more than
  1 % of its pixels are occupied; else FREE if more than 1 % of its pixels are free; else
  UNKNOWN (:func:`polar_state_from_counts`, integer arithmetic, so "exactly 1 %" is not
  "more than").
* **Source.** A local occupancy image at 0.02 m per pixel, restricted to what is visible from
  the robot (:mod:`dashkb.perception.visibility`).
* **Views.** 8 views of 45 degrees, each 7 columns x 21 rings (:func:`views`): view ``k`` is
  centred at ``k * 45`` degrees from the heading (the topological map's view convention) and
  holds columns ``7k-3 .. 7k+3`` (mod 56), in that (counter-clockwise) order.

The polar centre is the centre of the map pixel that contains the pose (the authors' local
images had the robot at a pixel centre too; the shift is at most 0.014 m at 0.02 m pixels,
a third of the first ring's width). With the centre on the pixel lattice, the assignment of
pixels to cells depends only on the resolution, the rings, the columns and the heading, so it
is computed once and cached (:func:`polar_assignment`): a whole data set then costs a
``bincount`` per place.

Examples:
    >>> edges = ring_edges()
    >>> len(edges), round(float(edges[0]), 3), round(float(edges[1]), 3), round(float(edges[-1]), 3)
    (22, 0.3, 0.34, 5.052)
    >>> import numpy as np
    >>> from dashkb.perception.maps import OccupancyMap, FREE
    >>> m = OccupancyMap(np.zeros((600, 600), np.uint8), 0.02)          # 12 m x 12 m, all free
    >>> p = polar_grid_from_occupancy_map(m, (6.0, 6.0))
    >>> p.cells.shape, bool((p.cells == FREE).all()), views(p).shape
    ((56, 21), True, (8, 7, 21))
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from dashkb.errors import InvalidInputError
from dashkb.perception.maps import FREE, OCCUPIED, UNKNOWN, OccupancyMap
from dashkb.perception.sensors import readonly_array
from dashkb.perception.visibility import VisibilityParams, robot_xy, visibility_mask

__all__ = [
    "N_ANGLES",
    "N_RINGS",
    "N_VIEWS",
    "FIRST_RING_EDGE",
    "FIRST_RING_WIDTH",
    "RING_GROWTH",
    "SOURCE_RESOLUTION",
    "THRESHOLD_PERCENT",
    "PolarGrid",
    "PolarAssignment",
    "ring_edges",
    "check_ring_edges",
    "polar_assignment",
    "polar_state_from_counts",
    "polar_grid_from_occupancy_map",
    "polar_grid_from_window",
    "local_grid_at",
    "views",
    "view_columns",
    "rotate",
    "occupancy_map_from_polar_grid",
]

#: Angular columns over 360 degrees.
N_ANGLES: int = 56
#: Rings.
N_RINGS: int = 21
#: Views (45 degree sectors of 7 columns).
N_VIEWS: int = 8
#: Inner edge of the first ring [m].
FIRST_RING_EDGE: float = 0.3
#: Width of the first ring [m].
FIRST_RING_WIDTH: float = 0.04
#: Each ring is this many times wider than the one before.
RING_GROWTH: float = 1.15
#: Pixel size of the source local grid [m/pixel].
SOURCE_RESOLUTION: float = 0.02
#: A cell is occupied (free) if *more than* this percentage of its pixels are occupied (free).
THRESHOLD_PERCENT: int = 1


def ring_edges(n_rings: int = N_RINGS, first_edge: float = FIRST_RING_EDGE,
               first_width: float = FIRST_RING_WIDTH, growth: float = RING_GROWTH) -> np.ndarray:
    """The ``n_rings + 1`` ring edges [m]: ``first_edge``, then ring ``i`` is
    ``first_width * growth**i`` wide.

    Examples:
        >>> ring_edges()[:4].round(4).tolist()
        [0.3, 0.34, 0.386, 0.4389]
    """
    if int(n_rings) != n_rings or n_rings < 1:
        raise InvalidInputError(f"n_rings must be a positive integer, got {n_rings!r}")
    for name, v in (("first_edge", first_edge), ("first_width", first_width), ("growth", growth)):
        if not (math.isfinite(v) and v > 0) and not (name == "first_edge" and v == 0):
            raise InvalidInputError(f"{name} must be a finite number > 0, got {v!r}")
    widths = first_width * growth ** np.arange(int(n_rings), dtype=float)
    edges = np.concatenate([[float(first_edge)], float(first_edge) + np.cumsum(widths)])
    edges.setflags(write=False)
    return edges


def check_ring_edges(ring_edges, cells_shape: tuple, owner: str, axis: int) -> np.ndarray:
    """``ring_edges`` as a float array, checked against cells of shape ``cells_shape`` whose
    axis ``axis`` holds the rings: one edge more than rings, finite, >= 0, strictly increasing.

    Raises:
        InvalidInputError: naming ``owner`` (the record whose field it is) and the rule broken.
    """
    edges = np.asarray(ring_edges, dtype=float)
    n_rings = cells_shape[axis]
    if edges.shape != (n_rings + 1,):
        raise InvalidInputError(
            f"{owner}.ring_edges must have shape ({n_rings + 1},) for cells of shape "
            f"{tuple(cells_shape)}, got {edges.shape}")
    if not (np.isfinite(edges).all() and edges[0] >= 0 and (np.diff(edges) > 0).all()):
        raise InvalidInputError(f"{owner}.ring_edges must be finite, >= 0 and strictly increasing")
    return edges


@dataclass(frozen=True, eq=False)
class PolarGrid:
    """An egocentric polar occupancy grid.

    Attributes:
        cells: uint8 (n_angles, n_rings) [angle, ring] of FREE (0) / OCCUPIED (1) / UNKNOWN (2).
        ring_edges: (n_rings + 1,) increasing ring edges [m].
        heading: the direction [rad] (map frame, counter-clockwise from the map's x axis) that
            the grid is expressed in: column 0 is centred on it.
        origin: world position (x, y) [m] of the grid's centre (the pixel centre nearest the
            robot, see the module docstring), or (0, 0) when unknown.

    Column ``j`` is centred at ``heading + j * angle_step`` and covers
    ``[centre - angle_step / 2, centre + angle_step / 2)``; ``angle_step = 2 pi / n_angles``.
    """

    cells: np.ndarray
    ring_edges: np.ndarray
    heading: float = 0.0
    origin: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        cells = np.asarray(self.cells)
        if cells.ndim != 2:
            raise InvalidInputError(f"PolarGrid.cells must be 2-D (n_angles, n_rings), got shape {cells.shape}")
        if cells.dtype != np.uint8:
            if not np.isin(cells, (FREE, OCCUPIED, UNKNOWN)).all():
                raise InvalidInputError("PolarGrid.cells must hold only FREE (0), OCCUPIED (1), UNKNOWN (2)")
            cells = cells.astype(np.uint8)
        elif cells.size and cells.max() > UNKNOWN:
            raise InvalidInputError(f"PolarGrid.cells must hold only 0, 1, 2; found {int(cells.max())}")
        edges = check_ring_edges(self.ring_edges, cells.shape, "PolarGrid", axis=1)
        heading = float(self.heading)
        if not math.isfinite(heading):
            raise InvalidInputError(f"PolarGrid.heading must be finite, got {heading!r}")
        ox, oy = (float(v) for v in self.origin)
        object.__setattr__(self, "cells", readonly_array(cells))
        object.__setattr__(self, "ring_edges", readonly_array(edges))
        object.__setattr__(self, "heading", heading)
        object.__setattr__(self, "origin", (ox, oy))

    @property
    def n_angles(self) -> int:
        """Number of angular columns."""
        return int(self.cells.shape[0])

    @property
    def n_rings(self) -> int:
        """Number of rings."""
        return int(self.cells.shape[1])

    @property
    def angle_step(self) -> float:
        """Angular width of a column [rad]."""
        return 2.0 * math.pi / self.n_angles

    def column_centres(self) -> np.ndarray:
        """Map-frame direction [rad] of each column's centre, (n_angles,)."""
        return self.heading + self.angle_step * np.arange(self.n_angles)

    def column_edges(self) -> np.ndarray:
        """Map-frame directions [rad] of the column borders, (n_angles + 1,): column ``j``
        spans ``[edges[j], edges[j + 1])``; ``edges[0] = heading - angle_step / 2``."""
        return self.heading + self.angle_step * (np.arange(self.n_angles + 1) - 0.5)

    def counts(self) -> dict[str, int]:
        """Number of free, occupied and unknown cells."""
        b = np.bincount(self.cells.ravel(), minlength=3)
        return {"free": int(b[FREE]), "occupied": int(b[OCCUPIED]), "unknown": int(b[UNKNOWN])}


# -- the pixel -> cell assignment ---------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class PolarAssignment:
    """Which pixel of a square window goes to which polar cell (by the pixel's centre).

    The window is ``(2 * half + 1)`` pixels square with the polar centre at the centre of its
    middle pixel ``(half, half)``; pixel ``(r, c)`` has its centre at
    ``((c - half) * resolution, (r - half) * resolution)`` from the polar centre (row up = +y).

    Attributes:
        half: half-side of the window [pixels].
        resolution: pixel size [m/pixel].
        pixels: (M,) int64 flat indices (row-major) of the pixels that fall into a cell.
        cell: (M,) int64 flat cell index ``angle * n_rings + ring`` of each of those pixels.
        n_pixels: (n_angles * n_rings,) int64 number of pixels of each cell.
        n_angles, n_rings: the grid's layout.
    """

    half: int
    resolution: float
    pixels: np.ndarray
    cell: np.ndarray
    n_pixels: np.ndarray
    n_angles: int
    n_rings: int

    @property
    def side(self) -> int:
        """Side of the window [pixels]."""
        return 2 * self.half + 1


@functools.lru_cache(maxsize=32)
def _assignment_cached(resolution: float, edges: tuple[float, ...], n_angles: int, heading: float) -> PolarAssignment:
    n_rings = len(edges) - 1
    e = np.asarray(edges, dtype=float)
    half = int(math.ceil(e[-1] / resolution)) + 1
    k = np.arange(-half, half + 1, dtype=float)
    dy, dx = np.meshgrid(k * resolution, k * resolution, indexing="ij")
    r = np.hypot(dx, dy).ravel()
    inside = (r >= e[0]) & (r < e[-1])
    pix = np.flatnonzero(inside)
    ring = np.searchsorted(e, r[pix], side="right") - 1
    step = 2.0 * math.pi / n_angles
    ang = np.arctan2(dy.ravel()[pix], dx.ravel()[pix]) - heading + step / 2.0
    col = np.floor(np.mod(ang, 2.0 * math.pi) / step).astype(np.int64)
    col[col >= n_angles] = 0  # mod can round up to exactly 2 pi
    cell = col * n_rings + ring
    n_pix = np.bincount(cell, minlength=n_angles * n_rings).astype(np.int64)
    order = np.argsort(pix, kind="stable")
    return PolarAssignment(half, resolution, readonly_array(pix[order].astype(np.int64)),
                           readonly_array(cell[order].astype(np.int64)), readonly_array(n_pix), n_angles, n_rings)


def polar_assignment(resolution: float = SOURCE_RESOLUTION, edges: np.ndarray | None = None,
                     n_angles: int = N_ANGLES, heading: float = 0.0) -> PolarAssignment:
    """The cached pixel -> cell assignment for a pixel size, rings, columns and heading [rad].

    Examples:
        >>> a = polar_assignment()
        >>> a.side, int(a.n_pixels.min()) > 0, int(a.n_pixels.sum()) == len(a.pixels)
        (509, True, True)
    """
    if not (math.isfinite(resolution) and resolution > 0):
        raise InvalidInputError(f"resolution must be > 0 [m/pixel], got {resolution!r}")
    e = ring_edges() if edges is None else np.asarray(edges, dtype=float)
    if e.ndim != 1 or len(e) < 2 or not (np.diff(e) > 0).all() or e[0] < 0:
        raise InvalidInputError(f"edges must be >= 2 increasing radii >= 0 [m], got shape {e.shape}")
    if int(n_angles) != n_angles or n_angles < 1:
        raise InvalidInputError(f"n_angles must be a positive integer, got {n_angles!r}")
    if not math.isfinite(heading):
        raise InvalidInputError(f"heading must be finite, got {heading!r}")
    h = math.remainder(float(heading), 2.0 * math.pi)
    return _assignment_cached(float(resolution), tuple(float(v) for v in e), int(n_angles), round(h, 12))


def polar_state_from_counts(n_occupied, n_free, n_total) -> np.ndarray:
    """The 1 % rule: OCCUPIED if more than 1 % of a cell's pixels are occupied, else FREE if
    more than 1 % are free, else UNKNOWN. Integer counts, any (broadcastable) shapes.

    A cell without pixels is UNKNOWN.

    Examples:
        >>> polar_state_from_counts([2, 3, 0, 0, 2], [0, 0, 2, 3, 3], 200).tolist()
        [2, 1, 2, 0, 0]
    """
    try:
        occ, free, total = np.broadcast_arrays(*(np.asarray(v, dtype=np.int64) for v in (n_occupied, n_free, n_total)))
    except ValueError:
        raise InvalidInputError(
            f"counts must broadcast together, got shapes {np.shape(n_occupied)}, {np.shape(n_free)}, "
            f"{np.shape(n_total)}") from None
    if (occ < 0).any() or (free < 0).any() or (occ + free > total).any():
        raise InvalidInputError("counts must be >= 0 with n_occupied + n_free <= n_total")
    out = np.full(occ.shape, UNKNOWN, dtype=np.uint8)
    out[100 * free > THRESHOLD_PERCENT * total] = FREE
    out[100 * occ > THRESHOLD_PERCENT * total] = OCCUPIED
    return out


# -- conversions ----------------------------------------------------------------------------------

def _window(cells: np.ndarray, row: int, col: int, half: int) -> np.ndarray:
    """The (2*half+1)^2 block of ``cells`` centred on (row, col), UNKNOWN outside the array."""
    h, w = cells.shape
    side = 2 * half + 1
    r0, c0 = row - half, col - half
    if r0 >= 0 and c0 >= 0 and r0 + side <= h and c0 + side <= w:
        return cells[r0:r0 + side, c0:c0 + side]
    out = np.full((side, side), UNKNOWN, dtype=np.uint8)
    sr0, sr1 = max(r0, 0), min(r0 + side, h)
    sc0, sc1 = max(c0, 0), min(c0 + side, w)
    if sr1 > sr0 and sc1 > sc0:
        out[sr0 - r0:sr1 - r0, sc0 - c0:sc1 - c0] = cells[sr0:sr1, sc0:sc1]
    return out


def polar_grid_from_window(window: np.ndarray, assignment: PolarAssignment, *, heading: float = 0.0,
                           origin: tuple[float, float] = (0.0, 0.0), edges: np.ndarray | None = None) -> PolarGrid:
    """Apply the 1 % rule to a square pixel window centred on the robot (the fast inner step).

    Args:
        window: uint8 (side, side) of FREE / OCCUPIED / UNKNOWN, ``side = assignment.side``,
            row 0 at the smallest y, the polar centre at the centre of the middle pixel.
        assignment: from :func:`polar_assignment` (its heading must be ``heading``).
        heading: recorded in the result [rad].
        origin: recorded in the result [m].
        edges: the ring edges the assignment was made with (default :func:`ring_edges`).
    """
    win = np.asarray(window)
    if win.shape != (assignment.side, assignment.side):
        raise InvalidInputError(
            f"window must have shape ({assignment.side}, {assignment.side}) for this assignment, got {win.shape}")
    states = win.reshape(-1)[assignment.pixels].astype(np.int64)
    n_cells = assignment.n_angles * assignment.n_rings
    counts = np.bincount(assignment.cell * 3 + states, minlength=3 * n_cells)[: 3 * n_cells].reshape(n_cells, 3)
    cells = polar_state_from_counts(counts[:, OCCUPIED], counts[:, FREE], assignment.n_pixels)
    e = ring_edges() if edges is None else edges
    return PolarGrid(cells.reshape(assignment.n_angles, assignment.n_rings), e, heading, origin)


def _pose_theta(pose) -> float:
    """The heading [rad] of a Pose2D or (x, y, theta); 0 for an (x, y)."""
    if hasattr(pose, "theta"):
        return float(pose.theta)
    arr = np.asarray(pose, dtype=float).ravel()
    return float(arr[2]) if arr.size == 3 else 0.0


def polar_grid_from_occupancy_map(
    grid: OccupancyMap,
    pose,
    *,
    heading: float | None = None,
    visible: bool = True,
    visibility: VisibilityParams | None = None,
    edges: np.ndarray | None = None,
    n_angles: int = N_ANGLES,
) -> PolarGrid:
    """The polar grid of a place: visibility from the pose, then the polar transform.

    Args:
        grid: the local (or whole-floor) occupancy grid; any resolution works, the recipe's
            is 0.02 m/pixel.
        pose: a Pose2D, (x, y) or (x, y, theta) [m, rad] in the grid's frame.
        heading: direction [rad] of column 0; default the pose's theta (0 for an (x, y)).
        visible: restrict the grid to what is visible from the pose first (the recipe); with
            False every pixel of the grid counts.
        visibility: the visibility parameters (default :data:`~dashkb.perception.visibility.DEFAULT_VISIBILITY`).
        edges: ring edges [m] (default :func:`ring_edges`).
        n_angles: angular columns (default 56).

    Raises:
        InvalidInputError: ``grid`` is not an OccupancyMap, or a value breaks its rule.
    """
    if not isinstance(grid, OccupancyMap):
        raise InvalidInputError(f"grid must be an OccupancyMap, got {type(grid).__name__}")
    x, y = robot_xy(pose)
    if heading is None:
        heading = _pose_theta(pose)
    if not math.isfinite(float(heading)):
        raise InvalidInputError(f"heading must be finite [rad], got {heading!r}")
    e = ring_edges() if edges is None else np.asarray(edges, dtype=float)
    assign = polar_assignment(grid.resolution, e, n_angles, heading)
    local = local_grid_at(grid, (x, y), half=assign.half, visible=visible, visibility=visibility)
    cx = local.origin[0] + (assign.half + 0.5) * local.resolution
    cy = local.origin[1] + (assign.half + 0.5) * local.resolution
    return polar_grid_from_window(local.cells, assign, heading=float(heading), origin=(cx, cy), edges=e)


def local_grid_at(grid: OccupancyMap, pose, *, half: int | None = None, visible: bool = True,
                  visibility: VisibilityParams | None = None) -> OccupancyMap:
    """The square local grid around a pose, centred on the pixel that contains it.

    Its side is ``2 * half + 1`` pixels (default: enough for the recipe's outer ring edge),
    its middle pixel ``(half, half)`` holds the pose, cells beyond the map are UNKNOWN, and
    with ``visible`` (default) every cell not visible from the centre of that pixel is
    UNKNOWN (:func:`~dashkb.perception.visibility.visibility_mask`, computed over a window
    that covers the visibility range even when ``half`` is smaller).

    Examples:
        >>> import numpy as np
        >>> from dashkb.perception.maps import OccupancyMap
        >>> g = local_grid_at(OccupancyMap(np.zeros((10, 10), np.uint8), 0.1), (0.55, 0.55), half=2)
        >>> g.shape, [round(v, 2) for v in g.origin]
        ((5, 5), [0.3, 0.3])
    """
    if not isinstance(grid, OccupancyMap):
        raise InvalidInputError(f"grid must be an OccupancyMap, got {type(grid).__name__}")
    x, y = robot_xy(pose)
    res = grid.resolution
    if half is None:
        half = int(math.ceil(float(ring_edges()[-1]) / res)) + 1
    if int(half) != half or half < 0:
        raise InvalidInputError(f"half must be an integer >= 0 [pixels], got {half!r}")
    half = int(half)
    row = int(math.floor((y - grid.origin[1]) / res))
    col = int(math.floor((x - grid.origin[0]) / res))
    cx, cy = grid.origin[0] + (col + 0.5) * res, grid.origin[1] + (row + 0.5) * res
    if visible:
        vis_params = visibility if visibility is not None else VisibilityParams()
        vhalf = max(half, int(math.ceil(vis_params.max_range / res)) + 1)
        win = np.ascontiguousarray(_window(grid.cells, row, col, vhalf))
        big = OccupancyMap(win, res, (cx - (vhalf + 0.5) * res, cy - (vhalf + 0.5) * res))
        mask = visibility_mask(big, (cx, cy), vis_params)
        win = np.where(mask, win, np.uint8(UNKNOWN))
        off = vhalf - half
        win = win[off:off + 2 * half + 1, off:off + 2 * half + 1]
    else:
        win = _window(grid.cells, row, col, half)
    return OccupancyMap(np.ascontiguousarray(win), res, (cx - (half + 0.5) * res, cy - (half + 0.5) * res),
                        name=grid.name)


# -- views and rotation ---------------------------------------------------------------------------

def view_columns(n_angles: int = N_ANGLES, n_views: int = N_VIEWS) -> np.ndarray:
    """(n_views, n_angles // n_views) column indices of each view: view ``k`` is centred on
    column ``k * n_angles / n_views`` (so at ``k * 360 / n_views`` degrees from the heading).

    The number of columns per view must be odd, so that a view can be centred on a column.

    Examples:
        >>> view_columns()[0].tolist(), view_columns()[2].tolist()
        ([53, 54, 55, 0, 1, 2, 3], [11, 12, 13, 14, 15, 16, 17])
    """
    if n_angles % n_views:
        raise InvalidInputError(f"n_angles {n_angles} must be a multiple of n_views {n_views}")
    per = n_angles // n_views
    if per % 2 == 0:
        raise InvalidInputError(f"each view must have an odd number of columns, got {per}")
    centre = per * np.arange(n_views)[:, None]
    return (centre + np.arange(-(per // 2), per // 2 + 1)[None, :]) % n_angles


def views(polar: PolarGrid | np.ndarray, n_views: int = N_VIEWS) -> np.ndarray:
    """The grid as ``n_views`` views: uint8 (8, 7, 21) [view, column within the view, ring].

    View ``k`` is centred at ``k * 45`` degrees from the heading; its columns are
    ``7k-3, ..., 7k+3`` (mod 56), counter-clockwise, so ``views(p)[k, 3]`` is the column that
    looks along ``heading + k * 45 deg``. Accepts a PolarGrid or a cells array (56, 21), or a
    stack of them (..., 56, 21) (giving (..., 8, 7, 21)).
    """
    cells = polar.cells if isinstance(polar, PolarGrid) else np.asarray(polar)
    if cells.ndim < 2:
        raise InvalidInputError(f"views need cells of shape (..., n_angles, n_rings), got {cells.shape}")
    cols = view_columns(cells.shape[-2], n_views)
    return cells[..., cols, :]


def rotate(polar: PolarGrid, k: int) -> PolarGrid:
    """The same grid expressed in the heading turned by ``k`` whole columns (counter-clockwise).

    Exact: ``rotate(p, k).cells[j] == p.cells[(j + k) % 56]`` and the heading grows by
    ``k * 2 pi / 56``; so ``views(rotate(p, 7 * m)) == np.roll(views(p), -m, axis=0)``.

    Examples:
        >>> import numpy as np
        >>> p = PolarGrid(np.eye(56, 21, dtype=np.uint8), ring_edges())
        >>> int(rotate(p, 3).cells[0, 3]), int(rotate(p, 56).cells[0, 0])
        (1, 1)
    """
    if not isinstance(polar, PolarGrid):
        raise InvalidInputError(f"rotate needs a PolarGrid, got {type(polar).__name__}")
    if int(k) != k:
        raise InvalidInputError(f"k must be a whole number of columns, got {k!r}")
    k = int(k)
    cells = np.roll(polar.cells, -k, axis=0)
    heading = math.remainder(polar.heading + k * polar.angle_step, 2.0 * math.pi)
    return PolarGrid(cells, polar.ring_edges, heading, polar.origin)


def occupancy_map_from_polar_grid(polar: PolarGrid, resolution: float = SOURCE_RESOLUTION, *,
                                  world_frame: bool = True) -> OccupancyMap:
    """Paint a polar grid back onto a Cartesian grid (for figures): each pixel takes the state
    of the polar cell its centre falls into; pixels outside the rings are UNKNOWN.

    Args:
        polar: the grid.
        resolution: pixel size [m/pixel].
        world_frame: if True (default) the map is in the world frame around ``polar.origin``
            (the heading turns the columns); if False it is in the robot frame (x along the
            heading, the centre at (0, 0)).
    """
    if not isinstance(polar, PolarGrid):
        raise InvalidInputError(f"polar must be a PolarGrid, got {type(polar).__name__}")
    heading = polar.heading if world_frame else 0.0
    a = polar_assignment(resolution, polar.ring_edges, polar.n_angles, heading)
    flat = np.full(a.side * a.side, UNKNOWN, dtype=np.uint8)
    flat[a.pixels] = polar.cells.reshape(-1)[a.cell]
    cx, cy = polar.origin if world_frame else (0.0, 0.0)
    origin = (cx - (a.half + 0.5) * resolution, cy - (a.half + 0.5) * resolution)
    return OccupancyMap(flat.reshape(a.side, a.side), resolution, origin, name="polar")
