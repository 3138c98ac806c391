"""Correlative scan matching (E. Olson, "Real-time correlative scan matching", ICRA 2009).

The map a scan is matched against is a *rasterised, smoothed likelihood look-up table*
(:class:`CorrelativeTable`): every cell holds ``max_p exp(-d^2 / (2 sigma^2))``, ``d`` the
distance from the cell centre to map point ``p`` (the points splatted with a Gaussian kernel
cut at 3 sigma; a cell far from every point holds 0). The score of a scan at a pose is the
mean table value at its end points' cells, in [0, 1] (1: every end point on a map point).

:func:`correlative_match` searches a window ``(x, y, theta)`` around a centre pose
exhaustively and exactly, with Olson's multi-resolution scheme:

1. the headings are stepped by ``angular_step`` (by default the angle over which the
   scan's far end points (90th percentile of their ranges) move by one cell);
2. for each heading the translations are grouped in blocks of ``block`` x ``block`` cells.
   A low-resolution table holds, for each block of cells, the maximum of the fine table
   over the block and its three neighbours (right, up, up-right): the maximum over any
   ``block``-cell translation of a point is read from one low-resolution cell, so the
   block's low-resolution score bounds every fine score in it from above;
3. the blocks of all headings are visited best bound first, each one's fine translations
   scored, until the next bound is no better than the best fine score found
   (branch and bound: the result is the exhaustive search's maximum).

Then :func:`refine_match` climbs the table smoothed by a cubic B-spline from the grid optimum
(steps of half a cell and half an angular step, halved ``refinements`` times, as the RBPF's
hill climber), for a sub-cell pose.

Everything is in numba (the project's compiled kernels); a search over a 0.5 m / 20 deg
window with 180 beams takes about a millisecond.

Examples:
    >>> import numpy as np
    >>> wall = np.array([[1.01, y] for y in np.linspace(-1, 1, 41)] + [[x, 1.01] for x in np.linspace(-1, 1, 41)])
    >>> table = correlative_table(wall, 0.05)
    >>> m = correlative_match(table, wall - [0.2, -0.1], (0.0, 0.0, 0.0), 0.5, 0.2)
    >>> round(m.x, 2), round(m.y, 2), round(m.theta, 2), m.score > 0.8
    (0.2, -0.1, 0.0, True)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dashkb.errors import InvalidInputError
from dashkb.perception.occupancy import LogOddsGrid, njit

__all__ = [
    "CorrelativeTable",
    "MatchResult",
    "correlative_table",
    "correlative_table_from_grid",
    "correlative_match",
    "refine_match",
    "match_score",
    "default_angular_step",
    "scan_points",
    "climb_move",
    "KARTO_PENALTY",
    "deviation_penalty",
]


@dataclass(frozen=True, eq=False)
class CorrelativeTable:
    """A smoothed likelihood look-up table and its low-resolution bound table.

    Attributes:
        values: (H, W) float32 in [0, 1]: the fine table, row = y, column = x.
        bound: (ceil(H / block), ceil(W / block)) float32: the maximum of ``values`` over
            block ``(I, J)`` and its neighbours ``(I, J+1)``, ``(I+1, J)``, ``(I+1, J+1)``.
        block: side of a low-resolution block [cells].
        resolution: cell size [m/cell].
        origin: world (x, y) [m] of the lower-left corner of cell (0, 0).
        sigma: the smoothing kernel's standard deviation [m].
    """

    values: np.ndarray
    bound: np.ndarray
    block: int
    resolution: float
    origin: tuple[float, float]
    sigma: float


@dataclass(frozen=True)
class MatchResult:
    """The best pose of a scan: x [m], y [m], theta [rad], its score (mean table value at
    the end points, in [0, 1]), and the number of scored poses (``evaluations``)."""

    x: float
    y: float
    theta: float
    score: float
    evaluations: int = 0

    def as_array(self) -> np.ndarray:
        """``[x, y, theta]``."""
        return np.array([self.x, self.y, self.theta])


@njit(cache=True, nogil=True)
def _splat(values, px, py, ox, oy, res, sigma, radius):
    h, w = values.shape
    inv = 1.0 / (2.0 * sigma * sigma)
    for k in range(px.shape[0]):
        fx = (px[k] - ox) / res
        fy = (py[k] - oy) / res
        c0 = int(math.floor(fx))
        r0 = int(math.floor(fy))
        for r in range(max(r0 - radius, 0), min(r0 + radius + 1, h)):
            dy = (r + 0.5 - fy) * res
            for c in range(max(c0 - radius, 0), min(c0 + radius + 1, w)):
                dx = (c + 0.5 - fx) * res
                v = math.exp(-(dx * dx + dy * dy) * inv)
                if v > values[r, c]:
                    values[r, c] = v


@njit(cache=True, nogil=True)
def _bound_table(values, block):
    h, w = values.shape
    hb = (h + block - 1) // block
    wb = (w + block - 1) // block
    coarse = np.zeros((hb + 1, wb + 1), np.float32)
    for r in range(h):
        rb = r // block
        for c in range(w):
            v = values[r, c]
            cb = c // block
            if v > coarse[rb, cb]:
                coarse[rb, cb] = v
    out = np.zeros((hb, wb), np.float32)
    for i in range(hb):
        for j in range(wb):
            m = coarse[i, j]
            if coarse[i, j + 1] > m:
                m = coarse[i, j + 1]
            if coarse[i + 1, j] > m:
                m = coarse[i + 1, j]
            if coarse[i + 1, j + 1] > m:
                m = coarse[i + 1, j + 1]
            out[i, j] = m
    return out


def correlative_table(points: np.ndarray, resolution: float, *, sigma: float | None = None,
                      block: int = 8, bounds: tuple[float, float, float, float] | None = None,
                      margin: float = 1.0) -> CorrelativeTable:
    """The look-up table of map points (N, 2) [m] (see the module docstring).

    Args:
        points: the map's points (end points of earlier scans, or occupied cell centres).
        resolution: cell size [m/cell].
        sigma: smoothing [m] (default: 1.5 cells, Olson's sensor noise at laser accuracy).
        block: low-resolution block side [cells] (8).
        bounds: ``(x_min, y_min, x_max, y_max)`` [m] of the table; default the points'
            bounding box plus ``margin``.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if not (math.isfinite(resolution) and resolution > 0):
        raise InvalidInputError(f"resolution must be > 0 [m/cell], got {resolution!r}")
    if int(block) < 1:
        raise InvalidInputError(f"block must be >= 1 cell, got {block}")
    sigma = 1.5 * resolution if sigma is None else float(sigma)
    if not sigma > 0:
        raise InvalidInputError(f"sigma must be > 0 [m], got {sigma!r}")
    if not np.isfinite(pts).all():
        raise InvalidInputError("points must be finite")
    if bounds is None:
        if len(pts) == 0:
            bounds = (-margin, -margin, margin, margin)
        else:
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            bounds = (lo[0] - margin, lo[1] - margin, hi[0] + margin, hi[1] + margin)
    x0, y0, x1, y1 = (float(b) for b in bounds)
    ox = math.floor(x0 / resolution) * resolution
    oy = math.floor(y0 / resolution) * resolution
    w = max(1, int(math.ceil((x1 - ox) / resolution)))
    h = max(1, int(math.ceil((y1 - oy) / resolution)))
    values = np.zeros((h, w), np.float32)
    if len(pts):
        radius = int(math.ceil(3.0 * sigma / resolution))
        _splat(values, np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1]), ox, oy,
               float(resolution), sigma, radius)
    return CorrelativeTable(values, _bound_table(values, int(block)), int(block), float(resolution),
                            (ox, oy), sigma)


def correlative_table_from_grid(grid: LogOddsGrid, *, sigma: float | None = None, block: int = 8,
                                occupied_log_odds: float = 0.0) -> CorrelativeTable:
    """The look-up table of an occupancy grid: its occupied cells' centres as map points, at
    the grid's resolution."""
    rows, cols = np.nonzero(grid.observed & (grid.log_odds > occupied_log_odds))
    res = grid.resolution
    pts = np.stack([grid.origin[0] + (cols + 0.5) * res, grid.origin[1] + (rows + 0.5) * res], axis=1)
    h, w = grid.shape
    bounds = (grid.origin[0], grid.origin[1], grid.origin[0] + w * res, grid.origin[1] + h * res)
    return correlative_table(pts, res, sigma=sigma, block=block, bounds=bounds)


def scan_points(scan, *, max_range: float | None = None, min_spacing: float = 0.0) -> np.ndarray:
    """End points (k, 2) [m] of a scan's returns in the robot frame (the sensor offset
    applied), cut at ``max_range`` and thinned so that consecutive points are at least
    ``min_spacing`` [m] apart (a 0.5 deg laser is not worth twice a 1 deg one)."""
    m = scan.hit_mask
    if max_range is not None:
        m = m & (scan.ranges <= max_range)
    r, a = scan.ranges[m], scan.angles[m]
    pts = np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
    off = scan.sensor_offset
    if off.x or off.y or off.theta:
        pts = off.transform_points(pts)
    if min_spacing > 0 and len(pts) > 1:
        keep = [0]
        last = pts[0]
        for i in range(1, len(pts)):
            if (pts[i, 0] - last[0]) ** 2 + (pts[i, 1] - last[1]) ** 2 >= min_spacing * min_spacing:
                keep.append(i)
                last = pts[i]
        pts = pts[keep]
    return pts


def default_angular_step(points: np.ndarray, resolution: float, *, lo: float = math.radians(0.25),
                         hi: float = math.radians(1.0)) -> float:
    """The heading step [rad] over which the scan's far points (90th percentile of the
    ranges) move by one cell, clipped to [0.25, 1] deg (the refinement then finds the
    heading between the steps)."""
    pts = np.asarray(points, float).reshape(-1, 2)
    if len(pts) == 0:
        return hi
    d = float(np.percentile(np.hypot(pts[:, 0], pts[:, 1]), 90))
    if d <= resolution:
        return hi
    return float(min(max(math.acos(1.0 - resolution * resolution / (2.0 * d * d)), lo), hi))


@njit(cache=True, nogil=True)
def _fine_score(values, qx, qy, dx, dy):
    h, w = values.shape
    s = 0.0
    for k in range(qx.shape[0]):
        c = qx[k] + dx
        r = qy[k] + dy
        if 0 <= r < h and 0 <= c < w:
            s += values[r, c]
    return s


@njit(cache=True, nogil=True, inline="always")
def _penalty(d2, a2, gd, ga, md, ma):
    """Karto's deviation penalty: ``max(md, 1 - gd d^2) * max(ma, 1 - ga a^2)``."""
    p = 1.0 - gd * d2
    if p < md:
        p = md
    q = 1.0 - ga * a2
    if q < ma:
        q = ma
    return p * q


@njit(cache=True, nogil=True)
def _search(values, bound, block, res, ox, oy, px, py, cx, cy, cth, nt, na, dth, gd, ga, md, ma):
    """Exhaustive branch-and-bound search; returns (x, y, theta, sum score, evaluations).
    Scores are multiplied by :func:`_penalty` of the deviation from the centre (gd = ga = 0:
    none); a block's bound by the penalty's maximum over the block."""
    n = px.shape[0]
    hb, wb = bound.shape
    nang = 2 * na + 1
    nblk = (2 * nt + 1 + block - 1) // block
    qx = np.empty((nang, n), np.int64)
    qy = np.empty((nang, n), np.int64)
    for a in range(nang):
        th = cth + (a - na) * dth
        co = math.cos(th)
        si = math.sin(th)
        for k in range(n):
            wx = cx + co * px[k] - si * py[k]
            wy = cy + si * px[k] + co * py[k]
            qx[a, k] = int(math.floor((wx - ox) / res))
            qy[a, k] = int(math.floor((wy - oy) / res))
    ncand = nang * nblk * nblk
    ub = np.empty(ncand, np.float64)
    evals = 0
    for a in range(nang):
        for bi in range(nblk):
            dy0 = -nt + bi * block
            for bj in range(nblk):
                dx0 = -nt + bj * block
                s = 0.0
                for k in range(n):
                    c = qx[a, k] + dx0
                    r = qy[a, k] + dy0
                    # cells c .. c + block - 1 lie in low-res columns c // block and the next
                    if r < -block + 1 or c < -block + 1:
                        continue
                    rb = r // block if r >= 0 else -1
                    cb = c // block if c >= 0 else -1
                    if rb < 0 or cb < 0:
                        # the block straddles the table's lower/left edge: bound by the
                        # low-res cell it reaches into
                        rb = 0 if rb < 0 else rb
                        cb = 0 if cb < 0 else cb
                    if rb < hb and cb < wb:
                        s += bound[rb, cb]
                # the penalty's maximum over the block: at its cells nearest the centre
                ex = 0 if dx0 <= 0 <= dx0 + block - 1 else min(abs(dx0), abs(dx0 + block - 1))
                ey = 0 if dy0 <= 0 <= dy0 + block - 1 else min(abs(dy0), abs(dy0 + block - 1))
                da = (a - na) * dth
                s *= _penalty((ex * ex + ey * ey) * res * res, da * da, gd, ga, md, ma)
                ub[(a * nblk + bi) * nblk + bj] = s
                evals += 1
    order = np.argsort(-ub)
    best = -1.0
    bx = 0
    by = 0
    ba = na
    for o in range(ncand):
        idx = order[o]
        if ub[idx] <= best:
            break
        a = idx // (nblk * nblk)
        rem = idx - a * nblk * nblk
        bi = rem // nblk
        bj = rem - bi * nblk
        dy0 = -nt + bi * block
        dx0 = -nt + bj * block
        da = (a - na) * dth
        for dy in range(dy0, min(dy0 + block, nt + 1)):
            for dx in range(dx0, min(dx0 + block, nt + 1)):
                s = _fine_score(values, qx[a], qy[a], dx, dy)
                if gd > 0 or ga > 0:
                    s *= _penalty((dx * dx + dy * dy) * res * res, da * da, gd, ga, md, ma)
                evals += 1
                # ties: the pose nearest the centre wins
                if s > best or (s == best and abs(dx) + abs(dy) + abs(a - na) < abs(bx) + abs(by) + abs(ba - na)):
                    best = s
                    bx = dx
                    by = dy
                    ba = a
    return cx + bx * res, cy + by * res, cth + (ba - na) * dth, best, evals


def _cells(table: CorrelativeTable, pts: np.ndarray, x: float, y: float, th: float):
    c, s = math.cos(th), math.sin(th)
    wx = x + c * pts[:, 0] - s * pts[:, 1]
    wy = y + s * pts[:, 0] + c * pts[:, 1]
    res = table.resolution
    return (np.floor((wx - table.origin[0]) / res).astype(np.int64),
            np.floor((wy - table.origin[1]) / res).astype(np.int64), 0, 0)


def _check_points(points) -> np.ndarray:
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if not np.isfinite(pts).all():
        raise InvalidInputError("scan points must be finite")
    return pts


#: Karto's deviation penalty (its defaults): a pose ``d`` [m] and ``a`` [rad] from the centre
#: scores ``max(0.5, 1 - 0.2 d^2 / 0.3) * max(0.9, 1 - 0.2 a^2 / 0.349)`` of its match.
KARTO_PENALTY = (0.2 / 0.3, 0.2 / 0.349, 0.5, 0.9)


def deviation_penalty(pose, centre, penalty: tuple[float, float, float, float] = KARTO_PENALTY) -> float:
    """The factor ``max(md, 1 - gd d^2) * max(ma, 1 - ga a^2)`` of a pose ``d`` [m] and ``a``
    [rad] from ``centre`` (both ``(x, y, theta)``): what a penalised search
    (:func:`correlative_match` with ``penalty``) multiplies the pose's score by."""
    p = np.asarray(pose.as_array() if hasattr(pose, "as_array") else pose, float)
    q = np.asarray(centre.as_array() if hasattr(centre, "as_array") else centre, float)
    gd, ga, md, ma = (float(v) for v in penalty)
    a = math.remainder(p[2] - q[2], 2 * math.pi)
    return max(md, 1.0 - gd * float((p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2)) * max(ma, 1.0 - ga * a * a)


def correlative_match(table: CorrelativeTable, points: np.ndarray, centre, linear_window: float,
                      angular_window: float, *, angular_step: float | None = None,
                      refine: bool = True, penalty: tuple[float, float, float, float] | None = None
                      ) -> MatchResult:
    """The best pose of scan points (k, 2) [m, robot frame] against a table, searched
    exhaustively over ``centre +- (linear_window, linear_window, angular_window)`` ([m],
    [rad]) on the table's cells and ``angular_step`` (module docstring), then refined
    (:func:`refine_match`) unless ``refine`` is False. The score is the refined pose's
    smoothed score (:func:`match_score`), or the grid score without refinement.

    ``penalty`` ``(gd [1/m^2], ga [1/rad^2], md, ma)``: the grid search maximises the score
    times ``max(md, 1 - gd d^2) * max(ma, 1 - ga a^2)`` of the deviation from the centre (as
    Karto does around the odometry; :data:`KARTO_PENALTY`); the returned score is the match's
    own.

    Raises:
        InvalidInputError: a negative window or a non-positive step.
    """
    pts = _check_points(points)
    cx, cy, cth = (float(v) for v in (centre.as_array() if hasattr(centre, "as_array") else centre))
    if not (linear_window >= 0 and angular_window >= 0):
        raise InvalidInputError(f"search windows must be >= 0, got {linear_window} m, {angular_window} rad")
    res = table.resolution
    dth = default_angular_step(pts, res) if angular_step is None else float(angular_step)
    if not dth > 0:
        raise InvalidInputError(f"angular_step must be > 0 [rad], got {angular_step}")
    if len(pts) == 0:
        return MatchResult(cx, cy, cth, 0.0, 0)
    nt = int(math.ceil(linear_window / res - 1e-9))
    na = int(math.ceil(angular_window / dth - 1e-9))
    gd, ga, md, ma = (0.0, 0.0, 1.0, 1.0) if penalty is None else (float(v) for v in penalty)
    x, y, th, s, ev = _search(table.values, table.bound, table.block, res, table.origin[0], table.origin[1],
                              np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1]),
                              cx, cy, cth, nt, na, dth, gd, ga, md, ma)
    if penalty is not None:
        s = _fine_score(table.values, *_cells(table, pts, x, y, th))
    result = MatchResult(float(x), float(y), float(th), float(s) / len(pts), int(ev))
    if refine:
        # the refined score is the smoothed one (never below the smoothed score at the
        # grid optimum, where the climb starts)
        r = refine_match(table, pts, (x, y, th), linear_step=0.5 * res, angular_step=0.5 * dth)
        result = MatchResult(r.x, r.y, r.theta, r.score, result.evaluations + r.evaluations)
    return result


@njit(cache=True, nogil=True, inline="always")
def _bspline_weights(t):
    t2 = t * t
    t3 = t2 * t
    return ((1.0 - t) ** 3 / 6.0, (3.0 * t3 - 6.0 * t2 + 4.0) / 6.0,
            (-3.0 * t3 + 3.0 * t2 + 3.0 * t + 1.0) / 6.0, t3 / 6.0)


@njit(cache=True, nogil=True)
def _interp_score(values, ox, oy, res, px, py, x, y, th):
    """Sum over the points of the table smoothed by a cubic B-spline (the cell values its
    coefficients): continuous in the pose, with no dip between cell centres as bilinear
    interpolation has."""
    h, w = values.shape
    co = math.cos(th)
    si = math.sin(th)
    s = 0.0
    for k in range(px.shape[0]):
        gx = (x + co * px[k] - si * py[k] - ox) / res - 0.5
        gy = (y + si * px[k] + co * py[k] - oy) / res - 0.5
        c = int(math.floor(gx))
        r = int(math.floor(gy))
        if r < 1 or c < 1 or r + 2 >= h or c + 2 >= w:
            continue
        wx0, wx1, wx2, wx3 = _bspline_weights(gx - c)
        wy0, wy1, wy2, wy3 = _bspline_weights(gy - r)
        for i in range(4):
            wy = wy0 if i == 0 else (wy1 if i == 1 else (wy2 if i == 2 else wy3))
            row = r - 1 + i
            s += wy * (wx0 * values[row, c - 1] + wx1 * values[row, c] + wx2 * values[row, c + 1]
                       + wx3 * values[row, c + 2])
    return s


@njit(cache=True, nogil=True, inline="always")
def climb_move(x, y, th, lstep, astep, m):
    """The pose one of the six moves of a hill climber leads to from (x, y, th): move ``m``
    0/1 is +-``lstep`` in x, 2/3 +-``lstep`` in y, 4/5 +-``astep`` in heading (``m ^ 1`` undoes
    move ``m``). The climbers of :func:`refine_match` and of the RBPF's matcher
    (:func:`~dashkb.perception.rbpf_kernels.optimize`) step with it."""
    if m == 0:
        return x + lstep, y, th
    if m == 1:
        return x - lstep, y, th
    if m == 2:
        return x, y + lstep, th
    if m == 3:
        return x, y - lstep, th
    if m == 4:
        return x, y, th + astep
    return x, y, th - astep


@njit(cache=True, nogil=True)
def _climb(values, ox, oy, res, px, py, x, y, th, lstep, astep, refinements):
    cur = _interp_score(values, ox, oy, res, px, py, x, y, th)
    evals = 1
    for _ in range(refinements + 1):
        for _it in range(100):
            best = cur
            bx, by, bt = x, y, th
            for m in range(6):
                cx, cy, ct = climb_move(x, y, th, lstep, astep, m)
                s = _interp_score(values, ox, oy, res, px, py, cx, cy, ct)
                evals += 1
                if s > best:
                    best = s
                    bx, by, bt = cx, cy, ct
            if best <= cur:
                break
            cur = best
            x, y, th = bx, by, bt
        lstep *= 0.5
        astep *= 0.5
    return x, y, th, cur, evals


def refine_match(table: CorrelativeTable, points: np.ndarray, start, *, linear_step: float | None = None,
                 angular_step: float = math.radians(0.25), refinements: int = 4) -> MatchResult:
    """Hill-climb the B-spline-smoothed table from ``start`` (x, y, theta): moves of
    +-``linear_step`` in x and y (default half a cell) and +-``angular_step`` in heading,
    the best while it improves, the steps halved ``refinements`` times. The score is the
    smoothed mean table value at the points."""
    pts = _check_points(points)
    sx, sy, sth = (float(v) for v in (start.as_array() if hasattr(start, "as_array") else start))
    if len(pts) == 0:
        return MatchResult(sx, sy, sth, 0.0, 0)
    ls = 0.5 * table.resolution if linear_step is None else float(linear_step)
    x, y, th, s, ev = _climb(table.values, table.origin[0], table.origin[1], table.resolution,
                             np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1]),
                             sx, sy, sth, ls, float(angular_step), int(refinements))
    return MatchResult(float(x), float(y), float(th), float(s) / len(pts), int(ev))


def match_score(table: CorrelativeTable, points: np.ndarray, pose) -> float:
    """The (B-spline-smoothed) mean table value of scan points at a pose, in [0, 1]."""
    pts = _check_points(points)
    if len(pts) == 0:
        return 0.0
    x, y, th = (float(v) for v in (pose.as_array() if hasattr(pose, "as_array") else pose))
    return float(_interp_score(table.values, table.origin[0], table.origin[1], table.resolution,
                               np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1]), x, y, th)) / len(pts)
