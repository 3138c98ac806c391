"""Log-odds occupancy grids: ray-cast scan integration, trinary maps, likelihood fields.

A :class:`LogOddsGrid` holds the log-odds ``l = log(p / (1 - p))`` of each cell being
occupied (float32) and, kept apart, whether the cell was ever observed: an unobserved cell is
*unknown*, which is not the same as an observed cell whose evidence happens to cancel out
(``l == 0``). Grids follow the one cell-centre rule of :mod:`dashkb.perception.maps`
(``log_odds[row, col]``, row 0 at the smallest y, ``origin`` the lower-left corner of cell
(0, 0)).

:func:`integrate_scan` ray casts every beam of a scan from the sensor (compiled with numba, no
Python loop per cell), with the inverse sensor model of :class:`InverseSensorModel`:

* every cell the beam passes through before its end point gets the "miss" update (free);
* the cell of the end point of a returned beam gets the "hit" update (occupied);
* a beam longer than the usable range is cut there and marks free up to the cut only;
* a beam with no return (``inf``) marks free up to ``no_return_free_range`` only;
* within one scan each cell is updated at most once, and a hit wins over a miss (so grazing
  beams of the same scan do not erase the wall cells its other beams hit).

The traversal visits every cell the straight segment from the sensor to the end point enters
(Amanatides-Woo); when the segment passes exactly through a cell corner it steps along the
row (y) first. The grid grows (in whole chunks of ``GROW_CHUNK`` cells) to cover what a scan
observes.

:func:`occupancy_map_from_log_odds` thresholds a grid into the trinary
:class:`~dashkb.perception.maps.OccupancyMap`, and :func:`likelihood_field` computes the
distance from every cell to the nearest occupied cell (what scan matching scores against;
the particle filter of :mod:`dashkb.perception.slam` evaluates the same distance on demand,
truncated at its search kernel, in each particle's copy-on-write tiles).

Examples:
    >>> import numpy as np
    >>> from dashkb.perception.sensors import LaserScan, Pose2D
    >>> g = empty_log_odds_grid(0.1)
    >>> scan = LaserScan(0.0, [1.0], [0.0], 0.0, 10.0)
    >>> g = integrate_scan(g, Pose2D(0.05, 0.05, 0.0), scan)
    >>> m = occupancy_map_from_log_odds(g)
    >>> m.state_at(np.array([[0.55, 0.05], [1.05, 0.05], [1.55, 0.05]])).tolist()
    [0, 1, 2]
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dashkb.errors import InvalidInputError
from dashkb.perception._grid_steps import axis_step, njit
from dashkb.perception.maps import FREE, OCCUPIED, UNKNOWN, GridGeometry, OccupancyMap, crop_cell_range
from dashkb.perception.sensors import LaserScan, Pose2D

__all__ = [
    "InverseSensorModel",
    "GridMapConfig",
    "LogOddsGrid",
    "crop_cell_range",
    "LikelihoodField",
    "OCCUPIED_PROBABILITY",
    "FREE_PROBABILITY",
    "GROW_CHUNK",
    "empty_log_odds_grid",
    "log_odds_from_probability",
    "probability_from_log_odds",
    "grow_log_odds_grid",
    "crop_log_odds_grid",
    "beam_segments",
    "ray_cells",
    "integrate_scan",
    "occupancy_map_from_log_odds",
    "likelihood_field",
    "likelihood_field_score",
]

#: A cell is OCCUPIED in the trinary map when its occupancy probability is above this.
OCCUPIED_PROBABILITY: float = 0.65
#: A cell is FREE in the trinary map when its occupancy probability is below this.
FREE_PROBABILITY: float = 0.45
#: Grids grow by whole chunks of this many cells (per side), so growth is rare.
GROW_CHUNK: int = 64


def log_odds_from_probability(p: float | np.ndarray) -> float | np.ndarray:
    """``log(p / (1 - p))``.

    Examples:
        >>> round(log_odds_from_probability(0.5), 6)
        0.0
    """
    p = np.asarray(p, dtype=float)
    if ((p <= 0) | (p >= 1)).any():
        raise InvalidInputError(f"a probability for log-odds must lie in (0, 1), got {p}")
    out = np.log(p / (1 - p))
    return float(out) if out.ndim == 0 else out


def probability_from_log_odds(l: float | np.ndarray) -> float | np.ndarray:
    """``1 / (1 + exp(-l))``.

    Examples:
        >>> round(probability_from_log_odds(0.0), 6)
        0.5
    """
    out = 1.0 / (1.0 + np.exp(-np.asarray(l, dtype=float)))
    return float(out) if np.ndim(out) == 0 else out


@dataclass(frozen=True)
class InverseSensorModel:
    """How a beam changes the log-odds of the cells it crosses.

    Attributes:
        log_odds_hit: added at the end point of a returned beam (0.85 ~ p 0.70).
        log_odds_miss: added to each cell the beam passes through (-0.4 ~ p 0.40).
        log_odds_min: clamp from below (a free cell can become occupied again after a few
            hits: a dynamic obstacle).
        log_odds_max: clamp from above.
        max_usable_range: beams longer than this [m] are cut here: free up to the cut, no hit
            (GMapping's ``maxUrange``). ``None``: use every return.
        no_return_free_range: a beam with no return (``inf``) marks free only up to this
            distance [m]; 0 disables it.
    """

    log_odds_hit: float = 0.85
    log_odds_miss: float = -0.4
    log_odds_min: float = -2.0
    log_odds_max: float = 3.5
    max_usable_range: float | None = 30.0
    no_return_free_range: float = 5.0

    def __post_init__(self) -> None:
        if not self.log_odds_hit > 0:
            raise InvalidInputError(f"log_odds_hit must be > 0, got {self.log_odds_hit}")
        if not self.log_odds_miss < 0:
            raise InvalidInputError(f"log_odds_miss must be < 0, got {self.log_odds_miss}")
        if not self.log_odds_min < 0 < self.log_odds_max:
            raise InvalidInputError(
                f"need log_odds_min < 0 < log_odds_max, got {self.log_odds_min}, {self.log_odds_max}")
        if self.max_usable_range is not None and not self.max_usable_range > 0:
            raise InvalidInputError(f"max_usable_range must be > 0 or None, got {self.max_usable_range}")
        if not self.no_return_free_range >= 0:
            raise InvalidInputError(f"no_return_free_range must be >= 0, got {self.no_return_free_range}")


@dataclass(frozen=True)
class GridMapConfig:
    """What every mapper of a scan stream shares (the RBPF's
    :class:`~dashkb.perception.slam.SlamConfig`, the graph SLAM's
    :class:`~dashkb.perception.pose_graph.GraphSlamConfig`): the grid's cell size, when a scan
    is processed, and the inverse sensor model's log-odds. Lengths [m], angles [rad].

    Attributes:
        resolution: grid cell size [m/cell] (0.05).
        linear_update: process a scan after this much travel since the last processed one.
        angular_update: ... or this much turning.
        log_odds_hit, log_odds_miss, log_odds_min, log_odds_max, no_return_free_range: the
            inverse sensor model (:class:`InverseSensorModel`); its range cut is the
            subclass's :meth:`usable_range`.
    """

    resolution: float = 0.05
    linear_update: float = 0.0
    angular_update: float = 0.0
    log_odds_hit: float = 0.85
    log_odds_miss: float = -0.4
    log_odds_min: float = -2.0
    log_odds_max: float = 3.5
    no_return_free_range: float = 5.0

    def _need(self, cond: bool, what: str) -> None:
        if not cond:
            raise InvalidInputError(f"{type(self).__name__}: {what}")

    def __post_init__(self) -> None:
        self._need(isinstance(self.resolution, (int, float)) and math.isfinite(self.resolution)
                   and self.resolution > 0, f"resolution must be > 0 [m/cell], got {self.resolution}")
        for name in ("linear_update", "angular_update"):
            self._need(getattr(self, name) >= 0, f"{name} must be >= 0, got {getattr(self, name)}")
        try:
            self.sensor_model()
        except InvalidInputError as err:
            raise InvalidInputError(f"{type(self).__name__}: {err}") from None

    def usable_range(self) -> float | None:
        """Beams are cut at this range [m] (None: every return)."""
        return None

    def sensor_model(self) -> InverseSensorModel:
        """The inverse sensor model these parameters describe."""
        return InverseSensorModel(self.log_odds_hit, self.log_odds_miss, self.log_odds_min,
                                  self.log_odds_max, self.usable_range(), self.no_return_free_range)


@dataclass(frozen=True, eq=False)
class LogOddsGrid(GridGeometry):
    """A log-odds occupancy grid with unknown cells explicit.

    The dataclass is frozen but its arrays are ordinary numpy arrays: functions that change a
    grid (:func:`integrate_scan`) return a new grid and copy the arrays unless told to update
    them in place (``copy=False``). :meth:`copy` makes an independent grid.

    Attributes:
        log_odds: float32 (H, W), log-odds of occupancy; 0 where never observed.
        observed: bool (H, W), True where at least one beam touched the cell.
        resolution: cell size [m/cell].
        origin: world (x [m], y [m]) of the lower-left corner of cell (0, 0).
    """

    log_odds: np.ndarray
    observed: np.ndarray
    resolution: float
    origin: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        lo = np.asarray(self.log_odds)
        ob = np.asarray(self.observed)
        if lo.ndim != 2:
            raise InvalidInputError(f"LogOddsGrid.log_odds must be 2-D, got shape {lo.shape}")
        if ob.shape != lo.shape:
            raise InvalidInputError(
                f"LogOddsGrid.observed has shape {ob.shape} but log_odds has {lo.shape}")
        if lo.dtype != np.float32:
            lo = lo.astype(np.float32)
        if ob.dtype != np.bool_:
            ob = ob.astype(bool)
        if not (math.isfinite(self.resolution) and self.resolution > 0):
            raise InvalidInputError(f"LogOddsGrid.resolution must be > 0, got {self.resolution!r}")
        object.__setattr__(self, "log_odds", lo)
        object.__setattr__(self, "observed", ob)
        object.__setattr__(self, "resolution", float(self.resolution))
        object.__setattr__(self, "origin", (float(self.origin[0]), float(self.origin[1])))

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols)."""
        return self.log_odds.shape  # type: ignore[return-value]

    def copy(self) -> LogOddsGrid:
        """An independent copy (new arrays)."""
        return LogOddsGrid(self.log_odds.copy(), self.observed.copy(), self.resolution, self.origin)

    def probability(self) -> np.ndarray:
        """Occupancy probability (H, W); NaN where never observed."""
        p = 1.0 / (1.0 + np.exp(-self.log_odds.astype(np.float64)))
        p[~self.observed] = np.nan
        return p

    def counts(self) -> dict[str, int]:
        """Observed and unobserved cell counts."""
        n = int(self.observed.sum())
        return {"observed": n, "unobserved": int(self.observed.size - n)}


def empty_log_odds_grid(resolution: float, origin: tuple[float, float] = (0.0, 0.0),
                        shape: tuple[int, int] = (0, 0)) -> LogOddsGrid:
    """A grid of ``shape`` cells, all unobserved.

    Examples:
        >>> empty_log_odds_grid(0.05, shape=(2, 3)).counts()
        {'observed': 0, 'unobserved': 6}
    """
    h, w = (int(v) for v in shape)
    if h < 0 or w < 0:
        raise InvalidInputError(f"grid shape must be non-negative, got {shape}")
    return LogOddsGrid(np.zeros((h, w), np.float32), np.zeros((h, w), bool), resolution, origin)


def grow_log_odds_grid(grid: LogOddsGrid, x_min: float, y_min: float, x_max: float, y_max: float,
                       *, chunk: int = GROW_CHUNK) -> LogOddsGrid:
    """A grid that covers the world rectangle [m] as well as ``grid`` (same cells, same
    resolution; new cells unobserved). Returns ``grid`` itself when it already covers it.

    The grid grows by whole ``chunk``-cell steps on each side that needs it; its origin stays
    on the lattice of the original cell corners. An empty grid (0 cells) keeps its origin as
    the lattice anchor.
    """
    if not all(math.isfinite(v) for v in (x_min, y_min, x_max, y_max)):
        raise InvalidInputError(f"grow rectangle must be finite, got {(x_min, y_min, x_max, y_max)}")
    if x_max < x_min or y_max < y_min:
        raise InvalidInputError(f"grow rectangle is inverted: {(x_min, y_min, x_max, y_max)}")
    res = grid.resolution
    ox, oy = grid.origin
    h, w = grid.shape
    c0 = math.floor((x_min - ox) / res)
    r0 = math.floor((y_min - oy) / res)
    c1 = math.floor((x_max - ox) / res) + 1
    r1 = math.floor((y_max - oy) / res) + 1
    if h and w and c0 >= 0 and r0 >= 0 and c1 <= w and r1 <= h:
        return grid
    if h == 0 or w == 0:
        # start a fresh grid around the rectangle, on the lattice anchored at the origin
        nc0 = (c0 // chunk) * chunk
        nr0 = (r0 // chunk) * chunk
        nc1 = -((-c1) // chunk) * chunk
        nr1 = -((-r1) // chunk) * chunk
        return empty_log_odds_grid(res, (ox + nc0 * res, oy + nr0 * res), (nr1 - nr0, nc1 - nc0))
    pad_l = -((-max(0, -c0)) // chunk) * chunk
    pad_b = -((-max(0, -r0)) // chunk) * chunk
    pad_r = -((-max(0, c1 - w)) // chunk) * chunk
    pad_t = -((-max(0, r1 - h)) // chunk) * chunk
    lo = np.zeros((h + pad_b + pad_t, w + pad_l + pad_r), np.float32)
    ob = np.zeros(lo.shape, bool)
    lo[pad_b:pad_b + h, pad_l:pad_l + w] = grid.log_odds
    ob[pad_b:pad_b + h, pad_l:pad_l + w] = grid.observed
    return LogOddsGrid(lo, ob, res, (ox - pad_l * res, oy - pad_b * res))


def crop_log_odds_grid(grid: LogOddsGrid, x_min: float, y_min: float, x_max: float,
                       y_max: float) -> LogOddsGrid:
    """The part of a grid inside a world rectangle [m] (new arrays), padded with unobserved
    cells beyond the grid. The crop is aligned to the grid's cells: its origin is the corner
    of the grid cell holding ``(x_min, y_min)`` and it ends with the cell holding
    ``(x_max, y_max)`` (exclusive of a border that falls exactly on a cell edge).

    Examples:
        >>> g = empty_log_odds_grid(0.5, shape=(4, 4))
        >>> c = crop_log_odds_grid(g, -1.0, 0.0, 1.0, 1.0)
        >>> c.shape, c.origin
        ((2, 4), (-1.0, 0.0))
    """
    res = grid.resolution
    r0, c0, r1, c1 = crop_cell_range(res, grid.origin, x_min, y_min, x_max, y_max)
    lo = np.zeros((r1 - r0, c1 - c0), np.float32)
    ob = np.zeros(lo.shape, bool)
    h, w = grid.shape
    sr0, sr1 = max(r0, 0), min(r1, h)
    sc0, sc1 = max(c0, 0), min(c1, w)
    if sr1 > sr0 and sc1 > sc0:
        lo[sr0 - r0:sr1 - r0, sc0 - c0:sc1 - c0] = grid.log_odds[sr0:sr1, sc0:sc1]
        ob[sr0 - r0:sr1 - r0, sc0 - c0:sc1 - c0] = grid.observed[sr0:sr1, sc0:sc1]
    return LogOddsGrid(lo, ob, res, (grid.origin[0] + c0 * res, grid.origin[1] + r0 * res))


# -- beams ------------------------------------------------------------------------------------

def beam_segments(pose: Pose2D, scan: LaserScan, model: InverseSensorModel
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The segments a scan's beams cast under an inverse sensor model.

    Returns:
        ``(sensor_xy (2,), end_xy (k, 2), is_hit (k,) bool, beam_index (k,))`` in the world
        frame [m]: returned beams end at their end point (``is_hit`` True) unless longer than
        the usable range (cut there, ``is_hit`` False); no-return beams end at
        ``no_return_free_range`` (``is_hit`` False; dropped when that range is 0). Readings
        below ``range_min`` are dropped.
    """
    sensor = pose.compose(scan.sensor_offset)
    r = scan.ranges.astype(np.float64).copy()
    a = scan.angles
    hit = scan.hit_mask
    no_ret = ~np.isfinite(r) | (r >= scan.range_max)
    usable = model.max_usable_range
    cut = hit & (usable is not None) & (r > (usable if usable is not None else np.inf))
    if usable is not None:
        r[cut] = usable
    is_hit = hit & ~cut
    keep = hit.copy()
    if model.no_return_free_range > 0:
        r[no_ret] = model.no_return_free_range
        keep |= no_ret
    idx = np.flatnonzero(keep)
    rr, aa = r[idx], a[idx] + sensor.theta
    ends = np.stack([sensor.x + rr * np.cos(aa), sensor.y + rr * np.sin(aa)], axis=1)
    return np.array([sensor.x, sensor.y]), ends, is_hit[idx], idx


@njit(cache=True, nogil=True)
def trace_cells(x0, y0, x1, y1, rows, cols):
    """Cells (rows, cols) entered by the segment (x0, y0)-(x1, y1), given in cell units
    (cell (r, c) covers [c, c+1) x [r, r+1)), start and end cell included. Returns the count."""
    c = int(math.floor(x0))
    r = int(math.floor(y0))
    ce = int(math.floor(x1))
    re = int(math.floor(y1))
    sc, tdx, tmx = axis_step(x0, c, x1 - x0)
    sr, tdy, tmy = axis_step(y0, r, y1 - y0)
    n = 0
    rows[n] = r
    cols[n] = c
    n += 1
    steps = abs(ce - c) + abs(re - r)
    for _ in range(steps):
        if c == ce:
            r += sr
            tmy += tdy
        elif r == re:
            c += sc
            tmx += tdx
        elif tmx < tmy:
            c += sc
            tmx += tdx
        else:
            r += sr
            tmy += tdy
        rows[n] = r
        cols[n] = c
        n += 1
    return n


@njit(cache=True, nogil=True)
def trace_buffers(sx, sy, ex, ey):
    """Row and column buffers long enough for :func:`trace_cells` of every beam (sx, sy)-(ex[k], ey[k])."""
    maxlen = 4
    for k in range(ex.shape[0]):
        m = int(abs(ex[k] - sx) + abs(ey[k] - sy)) + 4
        if m > maxlen:
            maxlen = m
    return np.empty(maxlen, np.int64), np.empty(maxlen, np.int64)


@njit(cache=True, nogil=True)
def _integrate_dense(log_odds, observed, sx, sy, ex, ey, is_hit, l_hit, l_miss, l_min, l_max):
    """Integrate beams (cell units; grid already covers them) into dense arrays in place.
    Each cell is updated at most once; hits first, so a hit wins over a miss."""
    h, w = log_odds.shape
    mark = np.zeros((h, w), np.uint8)
    n = ex.shape[0]
    for k in range(n):
        if is_hit[k]:
            c = int(math.floor(ex[k]))
            r = int(math.floor(ey[k]))
            if 0 <= r < h and 0 <= c < w and mark[r, c] == 0:
                mark[r, c] = 1
                v = log_odds[r, c] + l_hit
                log_odds[r, c] = l_max if v > l_max else v
                observed[r, c] = True
    rows, cols = trace_buffers(sx, sy, ex, ey)
    for k in range(n):
        cnt = trace_cells(sx, sy, ex[k], ey[k], rows, cols)
        last = cnt - 1 if is_hit[k] else cnt
        for i in range(last):
            r = rows[i]
            c = cols[i]
            if 0 <= r < h and 0 <= c < w and mark[r, c] == 0:
                mark[r, c] = 1
                v = log_odds[r, c] + l_miss
                log_odds[r, c] = l_min if v < l_min else v
                observed[r, c] = True


def ray_cells(start: np.ndarray, end: np.ndarray, resolution: float,
              origin: tuple[float, float] = (0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of every cell the segment start-end [m] enters, in order, both end cells
    included (the traversal :func:`integrate_scan` uses).

    Examples:
        >>> rows, cols = ray_cells(np.array([0.5, 0.5]), np.array([3.5, 1.2]), 1.0)
        >>> list(zip(rows.tolist(), cols.tolist()))
        [(0, 0), (0, 1), (0, 2), (1, 2), (1, 3)]
    """
    s = np.asarray(start, dtype=float).reshape(2)
    e = np.asarray(end, dtype=float).reshape(2)
    if not (np.isfinite(s).all() and np.isfinite(e).all()):
        raise InvalidInputError(f"ray end points must be finite, got {s}, {e}")
    ox, oy = origin
    x0, y0 = (s[0] - ox) / resolution, (s[1] - oy) / resolution
    x1, y1 = (e[0] - ox) / resolution, (e[1] - oy) / resolution
    m = int(abs(x1 - x0) + abs(y1 - y0)) + 4
    rows = np.empty(m, np.int64)
    cols = np.empty(m, np.int64)
    n = trace_cells(x0, y0, x1, y1, rows, cols)
    return rows[:n].copy(), cols[:n].copy()


def integrate_scan(grid: LogOddsGrid, pose: Pose2D, scan: LaserScan, *,
                   model: InverseSensorModel | None = None, copy: bool = True) -> LogOddsGrid:
    """Integrate one scan taken at ``pose`` (the robot pose; the scan's ``sensor_offset`` is
    applied) into a grid, growing it to cover the scan.

    Args:
        grid: the grid to update.
        pose: robot pose [m, m, rad] in the grid's world frame.
        scan: the scan.
        model: the inverse sensor model (default :class:`InverseSensorModel()`).
        copy: when False and the grid needs no growth, its arrays are updated in place (and
            the same grid is returned); when True (default) ``grid`` is left untouched.

    Returns:
        The updated grid.
    """
    if not isinstance(grid, LogOddsGrid):
        raise InvalidInputError(f"grid must be a LogOddsGrid, got {type(grid).__name__}")
    if not isinstance(scan, LaserScan):
        raise InvalidInputError(f"scan must be a LaserScan, got {type(scan).__name__}")
    model = model or InverseSensorModel()
    sensor, ends, is_hit, _ = beam_segments(pose, scan, model)
    pts = np.vstack([sensor[None, :], ends]) if len(ends) else sensor[None, :]
    lo_x, lo_y = pts.min(axis=0)
    hi_x, hi_y = pts.max(axis=0)
    out = grow_log_odds_grid(grid, lo_x, lo_y, hi_x, hi_y)
    if out is grid and copy:
        out = grid.copy()
    if len(ends) == 0:
        return out
    res = out.resolution
    ox, oy = out.origin
    _integrate_dense(out.log_odds, out.observed, (sensor[0] - ox) / res, (sensor[1] - oy) / res,
                     (ends[:, 0] - ox) / res, (ends[:, 1] - oy) / res, is_hit.astype(np.bool_),
                     np.float32(model.log_odds_hit), np.float32(model.log_odds_miss),
                     np.float32(model.log_odds_min), np.float32(model.log_odds_max))
    return out


def occupancy_map_from_log_odds(grid: LogOddsGrid, *, occupied_threshold: float = OCCUPIED_PROBABILITY,
                                free_threshold: float = FREE_PROBABILITY, name: str = "") -> OccupancyMap:
    """The trinary map of a grid: OCCUPIED where observed with probability above
    ``occupied_threshold``, FREE where observed with probability below ``free_threshold``,
    UNKNOWN elsewhere (never observed, or evidence in between).

    Examples:
        >>> g = LogOddsGrid(np.array([[2.0, -1.0, 0.0]]), np.array([[True, True, False]]), 1.0)
        >>> occupancy_map_from_log_odds(g).cells.tolist()
        [[1, 0, 2]]
    """
    if not 0 < free_threshold <= occupied_threshold < 1:
        raise InvalidInputError(
            f"need 0 < free_threshold <= occupied_threshold < 1, got {free_threshold}, {occupied_threshold}")
    l_occ = log_odds_from_probability(occupied_threshold)
    l_free = log_odds_from_probability(free_threshold)
    cells = np.full(grid.shape, UNKNOWN, np.uint8)
    cells[grid.observed & (grid.log_odds > l_occ)] = OCCUPIED
    cells[grid.observed & (grid.log_odds < l_free)] = FREE
    return OccupancyMap(cells, grid.resolution, grid.origin, name=name)


# -- likelihood field -------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class LikelihoodField:
    """Distance from each cell centre to the nearest occupied cell centre.

    Attributes:
        distance: float32 (H, W) [m], capped at ``max_distance``.
        resolution: cell size [m/cell].
        origin: world (x, y) [m] of the lower-left corner of cell (0, 0).
        max_distance: the cap [m] (also the distance given to points outside the grid).
    """

    distance: np.ndarray
    resolution: float
    origin: tuple[float, float]
    max_distance: float

    def distance_at(self, xy: np.ndarray) -> np.ndarray:
        """Distance [m] at points (N, 2) [m] (the value of the cell they fall into)."""
        pts = np.asarray(xy, dtype=float).reshape(-1, 2)
        ox, oy = self.origin
        cols = np.floor((pts[:, 0] - ox) / self.resolution).astype(np.int64)
        rows = np.floor((pts[:, 1] - oy) / self.resolution).astype(np.int64)
        h, w = self.distance.shape
        inside = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
        out = np.full(len(pts), self.max_distance, dtype=np.float64)
        out[inside] = self.distance[rows[inside], cols[inside]]
        return out


def likelihood_field(grid: LogOddsGrid | OccupancyMap, *, max_distance: float = 1.0,
                     occupied_threshold: float = OCCUPIED_PROBABILITY) -> LikelihoodField:
    """The likelihood field of a grid or map: distance [m] to the nearest occupied cell
    (exact Euclidean distance transform), capped at ``max_distance``.

    Examples:
        >>> cells = np.full((1, 4), FREE, np.uint8); cells[0, 0] = OCCUPIED
        >>> f = likelihood_field(OccupancyMap(cells, 0.5))
        >>> f.distance.tolist()
        [[0.0, 0.5, 1.0, 1.0]]
    """
    from scipy.ndimage import distance_transform_edt

    if not max_distance > 0:
        raise InvalidInputError(f"max_distance must be > 0, got {max_distance}")
    if isinstance(grid, LogOddsGrid):
        occ = grid.observed & (grid.log_odds > log_odds_from_probability(occupied_threshold))
    elif isinstance(grid, OccupancyMap):
        occ = grid.cells == OCCUPIED
    else:
        raise InvalidInputError(f"grid must be a LogOddsGrid or an OccupancyMap, got {type(grid).__name__}")
    if occ.size == 0 or not occ.any():
        dist = np.full(occ.shape, max_distance, np.float32)
    else:
        dist = distance_transform_edt(~occ, sampling=grid.resolution).astype(np.float32)
        np.minimum(dist, max_distance, out=dist)
    return LikelihoodField(dist, grid.resolution, grid.origin, float(max_distance))


def likelihood_field_score(field: LikelihoodField, pose: Pose2D, scan: LaserScan, *,
                           sigma: float = 0.05) -> float:
    """Sum over the returned beams of ``exp(-d^2 / (2 sigma^2))``, ``d`` the field's distance
    at the beam's end point [m] with the scan taken at ``pose``.

    Examples:
        >>> cells = np.full((3, 3), FREE, np.uint8); cells[1, 2] = OCCUPIED
        >>> f = likelihood_field(OccupancyMap(cells, 1.0))
        >>> s = LaserScan(0.0, [1.0], [0.0], 0.0, 5.0)
        >>> round(likelihood_field_score(f, Pose2D(1.5, 1.5, 0.0), s), 6)
        1.0
    """
    if not sigma > 0:
        raise InvalidInputError(f"sigma must be > 0, got {sigma}")
    d = field.distance_at(scan.end_points(pose))
    return float(np.exp(-(d * d) / (2 * sigma * sigma)).sum())
