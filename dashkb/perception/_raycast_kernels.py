"""numba kernels of :mod:`dashkb.perception.raycast` (imported on first use only).

All coordinates here are in map cell units: ``px = (x - origin_x) / resolution``, so that map
cell ``(row, col)`` is the square ``[col, col+1) x [row, row+1)``. The distance window covers
map rows ``r0 .. r0+h-1`` and cols ``c0 .. c0+w-1``.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from dashkb.perception._grid_steps import axis_step

_SQRT2 = math.sqrt(2.0)
_SPHERE_MIN = 4.0  # [cells]: sphere trace at or above, traverse cell by cell below
_OCC = 1
_UNK = 2
_MODE_OBSTACLE = 0
_MODE_NO_RETURN = 1
_MODE_FREE = 2


@numba.njit(cache=True, nogil=True)
def _cast_one(dist, cells, r0, c0, mode, px, py, dx, dy, tmax):
    """Ray parameter [cells] of the first obstacle-cell entry, or inf."""
    inf = np.inf
    h_map, w_map = cells.shape
    ix = int(math.floor(px))
    iy = int(math.floor(py))
    if ix < 0 or iy < 0 or ix >= w_map or iy >= h_map:
        return inf  # an origin outside the map sees nothing
    s = cells[iy, ix]
    if s == _OCC:
        return 0.0
    if s == _UNK and mode != _MODE_FREE:
        return 0.0 if mode == _MODE_OBSTACLE else inf
    h, w = dist.shape
    lx = px - c0
    ly = py - r0
    t = 0.0
    clamp = False
    if not (lx >= 0.0 and ly >= 0.0 and lx < w and ly < h):
        # Only in "free" mode (elsewhere every non-obstacle cell is inside the window): no
        # obstacle lies outside the window, so jump to where the ray enters it (slab method).
        if h == 0 or w == 0:
            return inf
        t_in = 0.0
        t_out = tmax
        if dx != 0.0:
            ta = (0.0 - lx) / dx
            tb = (w - lx) / dx
            if ta > tb:
                ta, tb = tb, ta
            t_in = max(t_in, ta)
            t_out = min(t_out, tb)
        elif not (0.0 <= lx < w):
            return inf
        if dy != 0.0:
            ta = (0.0 - ly) / dy
            tb = (h - ly) / dy
            if ta > tb:
                ta, tb = tb, ta
            t_in = max(t_in, ta)
            t_out = min(t_out, tb)
        elif not (0.0 <= ly < h):
            return inf
        if t_in >= t_out:
            return inf
        t = t_in
        clamp = True  # the entry point lies on the window's border: clamp its cell inside
    while True:
        x = lx + t * dx
        y = ly + t * dy
        cx = int(math.floor(x))
        cy = int(math.floor(y))
        if clamp:
            cx = min(max(cx, 0), w - 1)
            cy = min(max(cy, 0), h - 1)
            clamp = False
        if cx < 0 or cy < 0 or cx >= w or cy >= h:
            return inf  # left the window: beyond it nothing can be hit (see raycast.py)
        d = dist[cy, cx]
        if d >= _SPHERE_MIN:
            # every point of this cell is at least d - sqrt(2) from every obstacle cell
            t += d - _SQRT2
            if t >= tmax:
                return inf
            continue
        # Exact traversal (Amanatides & Woo) from parameter t, starting in cell (cx, cy).
        step_x, tdx, tnx = axis_step(x, cx, dx)
        step_y, tdy, tny = axis_step(y, cy, dy)
        tnx += t
        tny += t
        t_cell = t
        while True:
            d = dist[cy, cx]
            if d == 0.0:
                if mode == _MODE_NO_RETURN and cells[cy + r0, cx + c0] == _UNK:
                    return inf
                return t_cell
            if d >= _SPHERE_MIN + 1.0:
                break  # far from obstacles again: jump from here, then sphere trace on
            if tnx < tny:
                cx += step_x
                t_cell = tnx
                tnx += tdx
            else:
                cy += step_y
                t_cell = tny
                tny += tdy
            if t_cell >= tmax:
                return inf
            if cx < 0 or cy < 0 or cx >= w or cy >= h:
                return inf
        # The bound holds on the closure of cell (cx, cy), which holds the point at t_cell;
        # jumping here (rather than re-locating the boundary point) always makes progress.
        t = t_cell + (d - _SQRT2)
        if t >= tmax:
            return inf


@numba.njit(cache=True, nogil=True)
def cast_batch(dist, cells, r0, c0, mode, px, py, theta, cos_a, sin_a, tmax, res, out):
    """Fill ``out[p, b]`` with the range [m] of beam ``b`` from pose ``p`` (inf: no return)."""
    n_p = px.shape[0]
    n_b = cos_a.shape[0]
    for p in range(n_p):
        ct = math.cos(theta[p])
        st = math.sin(theta[p])
        for b in range(n_b):
            dx = ct * cos_a[b] - st * sin_a[b]
            dy = st * cos_a[b] + ct * sin_a[b]
            t = _cast_one(dist, cells, r0, c0, mode, px[p], py[p], dx, dy, tmax)
            out[p, b] = t * res if t < np.inf else np.inf
