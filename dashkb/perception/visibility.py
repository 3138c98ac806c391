"""Visibility from a pose in a local occupancy grid (the peripersonal layer's first step).

The DASH paper's peripersonal layer keeps "only information about the parts of the
environment visible from the robot (grid cells that can be raytraced from the robot
location)", so that "walls occlude the view", and adds "observations behind small obstacles,
and a small vicinity around every occupied cell visible from the robot (e.g. corners of
furniture)". This module implements exactly those three rules, with their parameters in
:class:`VisibilityParams`:

1. **Rays.** From the robot position, rays go to the centre of every cell on the border of
   the square window of half-side ``ceil(max_range / resolution) + 1`` cells (so neighbouring
   rays are less than one cell apart wherever they are inside the range, and every cell of
   the disc is crossed by a ray unless something occludes it). Each ray walks through every
   cell it crosses (a 4-connected grid traversal: Amanatides and Woo, 1987; a ray cannot slip
   diagonally through a one-cell wall). A cell whose centre is within ``max_range`` of the
   robot and that a ray enters is *visible*. A ray stops after the first *blocking* cell
   (which is itself visible): an occupied cell that is not part of a small obstacle, and
   (with ``unknown_occludes``, the default) an unknown cell. The robot's own cell never
   blocks.
2. **Small obstacles.** A connected group of occupied cells (8-connected) whose bounding box
   fits into a square of side ``small_obstacle_size`` does not block rays: what lies behind
   table legs, chair legs and mapping specks stays visible (the group itself is visible).
3. **Vicinity.** Around every visible occupied cell, the cells whose centres lie within
   ``vicinity_radius`` are revealed too: by default only the occupied ones (the rest of a
   wall's thickness, the hidden corner of a piece of furniture), so that free space behind a
   thin wall never leaks into the local grid; with ``vicinity_occupied_only=False`` every
   cell of the vicinity is revealed.

Why unknown cells block by default: in the COLD-Stockholm SLAM maps walls are often broken
lines of 1-3 occupied pixels with unknown space right behind them; if unknown space let rays
through, the view would leak through every gap of a wall into the next room.

Everything not visible becomes UNKNOWN in :func:`visible_map`. The kernels are compiled with
numba (the first call compiles them, about a second; the compiled code is cached on disk).

Examples:
    >>> import numpy as np
    >>> from dashkb.perception.maps import OccupancyMap, OCCUPIED
    >>> cells = np.zeros((50, 100), np.uint8)           # 1 m x 2 m at 0.02 m, all free
    >>> cells[:, 50] = OCCUPIED                         # a wall at x = 1.0 m
    >>> m = OccupancyMap(cells, 0.02)
    >>> v = visible_map(m, (0.5, 0.5))
    >>> int(v.cells[25, 40]), int(v.cells[25, 50]), int(v.cells[25, 60])
    (0, 1, 2)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dashkb.errors import InvalidInputError
from dashkb.perception.maps import OCCUPIED, UNKNOWN, OccupancyMap

__all__ = [
    "VisibilityParams",
    "DEFAULT_VISIBILITY",
    "visibility_mask",
    "visible_map",
    "small_obstacle_mask",
    "robot_xy",
]


@dataclass(frozen=True)
class VisibilityParams:
    """Parameters of the visibility rules (see the module docstring).

    Attributes:
        max_range: the farthest a cell centre can be from the robot and be visible [m]. The
            default 5.1 m covers the polar grid's outer ring edge (about 5.052 m) plus a pixel.
        vicinity_radius: radius [m] around every visible occupied cell within which cells are
            revealed as well (0 disables the rule). Default 0.1 m (5 pixels at 0.02 m).
        vicinity_occupied_only: if True (default) the vicinity reveals occupied cells only;
            if False it reveals every cell (free, occupied, unknown) in it.
        small_obstacle_size: side [m] of the largest square that an 8-connected group of
            occupied cells must fit into (its bounding box) to count as a small obstacle that
            rays see through (0 disables the rule). Default 0.2 m.
        unknown_occludes: whether unknown cells stop rays (default True).
    """

    max_range: float = 5.1
    vicinity_radius: float = 0.1
    vicinity_occupied_only: bool = True
    small_obstacle_size: float = 0.2
    unknown_occludes: bool = True

    def __post_init__(self) -> None:
        for name in ("max_range", "vicinity_radius", "small_obstacle_size"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v < 0 or (name == "max_range" and v == 0):
                rule = "> 0" if name == "max_range" else ">= 0"
                raise InvalidInputError(f"VisibilityParams.{name} must be finite and {rule}, got {v!r}")
            object.__setattr__(self, name, v)
        object.__setattr__(self, "vicinity_occupied_only", bool(self.vicinity_occupied_only))
        object.__setattr__(self, "unknown_occludes", bool(self.unknown_occludes))


#: The defaults used by the peripersonal layer and the COLD place dataset.
DEFAULT_VISIBILITY = VisibilityParams()


def robot_xy(pose) -> tuple[float, float]:
    """The (x, y) [m] of a pose given as a Pose2D, an (x, y) or an (x, y, theta) sequence."""
    if hasattr(pose, "x") and hasattr(pose, "y"):
        x, y = float(pose.x), float(pose.y)
    else:
        arr = np.asarray(pose, dtype=float).ravel()
        if arr.shape not in ((2,), (3,)):
            raise InvalidInputError(f"pose must be a Pose2D, (x, y) or (x, y, theta); got shape {arr.shape}")
        x, y = float(arr[0]), float(arr[1])
    if not (math.isfinite(x) and math.isfinite(y)):
        raise InvalidInputError(f"pose must be finite, got ({x!r}, {y!r})")
    return x, y


# -- numba kernels -----------------------------------------------------------------------------

def _kernels():
    """Compile (once, lazily) and return the numba kernels."""
    global _KERNELS
    if _KERNELS is not None:
        return _KERNELS
    import numba

    from dashkb.perception._grid_steps import axis_step

    @numba.njit(cache=True, nogil=True)
    def trace_rays(blocking, ox, oy, half, max_range_cells, visible):
        """Rays from (ox, oy) [cell units, cell (r, c) spans [c, c+1) x [r, r+1)] to the centre
        of every cell on the border of the square of half-side ``half`` cells around the
        origin's cell. Marks ``visible``; ``blocking`` cells stop a ray after being marked."""
        h, w = blocking.shape
        r2max = max_range_cells * max_range_cells
        c0 = int(math.floor(ox))
        r0 = int(math.floor(oy))
        n_side = 2 * half
        for k in range(4 * n_side):
            side = k // n_side
            j = k % n_side
            if side == 0:
                tr, tc = r0 - half, c0 - half + j
            elif side == 1:
                tr, tc = r0 - half + j, c0 + half
            elif side == 2:
                tr, tc = r0 + half, c0 + half - j
            else:
                tr, tc = r0 + half - j, c0 - half
            dx = tc + 0.5 - ox
            dy = tr + 0.5 - oy
            length = math.sqrt(dx * dx + dy * dy)
            if length == 0.0:
                continue
            dx /= length
            dy /= length
            c = c0
            r = r0
            step_c, t_delta_c, t_max_c = axis_step(ox, c0, dx)
            step_r, t_delta_r, t_max_r = axis_step(oy, r0, dy)
            t = 0.0
            first = True
            limit = max_range_cells + 1.5
            while t <= limit:
                if r < 0 or r >= h or c < 0 or c >= w:
                    break
                ex = c + 0.5 - ox
                ey = r + 0.5 - oy
                if ex * ex + ey * ey <= r2max:
                    visible[r, c] = True
                    if blocking[r, c] and not first:
                        break
                elif blocking[r, c] and not first:
                    break
                first = False
                if t_max_c < t_max_r:
                    c += step_c
                    t = t_max_c
                    t_max_c += t_delta_c
                else:
                    r += step_r
                    t = t_max_r
                    t_max_r += t_delta_r

    @numba.njit(cache=True, nogil=True)
    def reveal_vicinity(cells, visible, radius_cells, occupied_only, out):
        """Copy ``visible`` into ``out`` and add, around every visible occupied cell, the cells
        (occupied ones only, or all) whose centres are within ``radius_cells``."""
        h, w = cells.shape
        rad = int(math.floor(radius_cells))
        r2 = radius_cells * radius_cells
        for r in range(h):
            for c in range(w):
                if visible[r, c]:
                    out[r, c] = True
        for r in range(h):
            for c in range(w):
                if not (visible[r, c] and cells[r, c] == 1):
                    continue
                for dr in range(-rad, rad + 1):
                    rr = r + dr
                    if rr < 0 or rr >= h:
                        continue
                    for dc in range(-rad, rad + 1):
                        cc = c + dc
                        if cc < 0 or cc >= w or dr * dr + dc * dc > r2:
                            continue
                        if occupied_only and cells[rr, cc] != 1:
                            continue
                        out[rr, cc] = True

    _KERNELS = (trace_rays, reveal_vicinity)
    return _KERNELS


_KERNELS = None


# -- public functions --------------------------------------------------------------------------

def small_obstacle_mask(cells: np.ndarray, resolution: float, size: float) -> np.ndarray:
    """Boolean mask (H, W) of the occupied cells that belong to small obstacles.

    A small obstacle is an 8-connected group of occupied cells whose bounding box is at most
    ``size`` [m] wide and high (``ceil``-free: a group of ``k`` cells per side measures
    ``k * resolution``).

    Examples:
        >>> c = np.zeros((10, 10), np.uint8); c[2, 2] = 1; c[5:9, 5] = 1
        >>> small_obstacle_mask(c, 0.02, 0.05).sum()     # the 1-cell speck, not the 4-cell bar
        np.int64(1)
    """
    from scipy import ndimage

    occ = np.asarray(cells) == OCCUPIED
    if size <= 0 or not occ.any():
        return np.zeros(occ.shape, dtype=bool)
    labels, n = ndimage.label(occ, structure=np.ones((3, 3), dtype=bool))
    if n == 0:
        return np.zeros(occ.shape, dtype=bool)
    slices = ndimage.find_objects(labels)
    ext = np.array([max(s[0].stop - s[0].start, s[1].stop - s[1].start) for s in slices], dtype=float)
    small = np.concatenate([[False], ext * resolution <= size + 1e-9])
    return small[labels]


def _check_grid(grid: OccupancyMap) -> None:
    if not isinstance(grid, OccupancyMap):
        raise InvalidInputError(f"grid must be an OccupancyMap, got {type(grid).__name__}")


def visibility_mask(grid: OccupancyMap, pose, params: VisibilityParams | None = None) -> np.ndarray:
    """Which cells of ``grid`` are visible from ``pose`` (Pose2D, (x, y) or (x, y, theta) [m]).

    Returns a boolean array of the grid's shape (see the module docstring for the rules).
    Space beyond the grid counts as unknown and ends every ray, so a robot standing outside
    the grid sees nothing (the mask is all False).

    Raises:
        InvalidInputError: ``grid`` is not an OccupancyMap, or the pose is not finite.
    """
    _check_grid(grid)
    params = DEFAULT_VISIBILITY if params is None else params
    x, y = robot_xy(pose)
    res = grid.resolution
    h, w = grid.shape
    ox = (x - grid.origin[0]) / res
    oy = (y - grid.origin[1]) / res
    rng = params.max_range / res + 1e-9  # a centre exactly at the range counts as inside
    half = int(math.ceil(rng)) + 1
    # work on the part of the grid that the range can reach (a view, no copy)
    r_lo = max(int(math.floor(oy)) - half, 0)
    r_hi = min(int(math.floor(oy)) + half + 1, h)
    c_lo = max(int(math.floor(ox)) - half, 0)
    c_hi = min(int(math.floor(ox)) + half + 1, w)
    out = np.zeros((h, w), dtype=bool)
    if r_hi <= r_lo or c_hi <= c_lo:
        return out
    sub = np.ascontiguousarray(grid.cells[r_lo:r_hi, c_lo:c_hi])
    blocking = sub == OCCUPIED
    if params.small_obstacle_size > 0:
        blocking &= ~small_obstacle_mask(sub, res, params.small_obstacle_size)
    if params.unknown_occludes:
        blocking |= sub == UNKNOWN
    trace_rays, reveal_vicinity = _kernels()
    vis = np.zeros(sub.shape, dtype=np.bool_)
    trace_rays(blocking, ox - c_lo, oy - r_lo, half, rng, vis)
    if params.vicinity_radius > 0:
        vis2 = np.zeros(sub.shape, dtype=np.bool_)
        reveal_vicinity(sub, vis, params.vicinity_radius / res + 1e-9, params.vicinity_occupied_only, vis2)
        vis = vis2
    out[r_lo:r_hi, c_lo:c_hi] = vis
    return out


def visible_map(grid: OccupancyMap, pose, params: VisibilityParams | None = None) -> OccupancyMap:
    """The part of ``grid`` visible from ``pose``: the same map with every invisible cell UNKNOWN.

    See :func:`visibility_mask` for the arguments.
    """
    mask = visibility_mask(grid, pose, params)
    cells = np.where(mask, grid.cells, np.uint8(UNKNOWN)).astype(np.uint8)
    return OccupancyMap(cells, grid.resolution, grid.origin, name=grid.name)

