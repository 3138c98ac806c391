"""The maps of all particles of a particle filter, sharing tiles copy-on-write.

A Rao-Blackwellized particle filter keeps one occupancy grid per particle; 30 full copies per
step would cost far more than the scan matching. Here every particle's grid is a table of
tile ids into one shared pool of square tiles (``tile`` x ``tile`` cells, 16 by default,
i.e. 0.8 m at 0.05 m/cell):

* ``tables[i, ty, tx]`` is the id of the tile of particle ``i`` at tile row ``ty``, tile
  column ``tx``, or -1 where the particle never observed anything (all cells unknown);
* ``pool[id]`` holds the tile's log-odds (float32); a never-observed cell is NaN there (so
  "unknown" stays explicit without a second array; comparisons with NaN are false, so an
  unknown cell is neither occupied nor free);
* ``bits[id, row]`` has bit ``col`` set where the tile's cell is occupied for scan matching
  (log-odds above ``occupied_log_odds``), so the matcher tests a row of cells at once;
* ``refcount[id]`` counts the tables that point at the tile.

Resampling copies tables only (a few kilobytes) and recounts references; the children of a
particle then share all its tiles. Writing into a tile whose reference count is above one
first copies it (copy-on-write), so a step costs each particle only the tiles its scan
touches, and a particle that owns its tiles updates them in place. Tiles nobody references
return to a free list. All particles' tables have the same shape and origin; the grid grows
(in steps of whole tiles) when a scan reaches beyond it.

Within one scan each cell is updated at most once (a per-cell stamp array shared by all
particles, with a new stamp value per integration) and hits are applied before misses, as in
:func:`dashkb.perception.occupancy.integrate_scan`; the traversal is the same.
"""

from __future__ import annotations

import math

import numpy as np

from dashkb.errors import InvalidInputError
from dashkb.perception.occupancy import (
    InverseSensorModel, LogOddsGrid, crop_cell_range, njit, trace_buffers, trace_cells,
)

__all__ = ["ParticleMaps"]


@njit(cache=True, nogil=True)
def _writable_tile(table, pool, bits, refcount, free, nfree, ty, tx):
    t = table[ty, tx]
    if t < 0:
        nfree[0] -= 1
        t = free[nfree[0]]
        pool[t, :, :] = np.nan
        bits[t, :] = 0
        refcount[t] = 1
        table[ty, tx] = t
    elif refcount[t] > 1:
        nfree[0] -= 1
        n = free[nfree[0]]
        pool[n, :, :] = pool[t, :, :]
        bits[n, :] = bits[t, :]
        refcount[t] -= 1
        refcount[n] = 1
        table[ty, tx] = n
        t = n
    return t


@njit(cache=True, nogil=True)
def _integrate_tiled(table, pool, bits, refcount, free, nfree, stamp, stamp_val, shift,
                     sx, sy, ex, ey, is_hit, start, l_hit, l_miss, l_min, l_max, l_occ):
    """Integrate beams (local cell units, inside the table) into one particle's tiles.

    Work is numbered 0..n-1 (hits) then n..2n-1 (rays); ``start`` resumes there. Returns the
    work index where it stopped for lack of free tiles, or 2n when done."""
    mask = (1 << shift) - 1
    n = ex.shape[0]
    k = start
    while k < n:
        if is_hit[k]:
            if nfree[0] < 1:
                return k
            c = int(math.floor(ex[k]))
            r = int(math.floor(ey[k]))
            ty = r >> shift
            tx = c >> shift
            lr = r & mask
            lc = c & mask
            if stamp[ty, tx, lr, lc] != stamp_val:
                stamp[ty, tx, lr, lc] = stamp_val
                t = _writable_tile(table, pool, bits, refcount, free, nfree, ty, tx)
                v = pool[t, lr, lc]
                if v != v:
                    v = 0.0
                v += l_hit
                v = l_max if v > l_max else v
                pool[t, lr, lc] = v
                if v > l_occ:
                    bits[t, lr] |= np.uint32(1) << np.uint32(lc)
                else:
                    bits[t, lr] &= ~(np.uint32(1) << np.uint32(lc))
        k += 1
    rows, cols = trace_buffers(sx, sy, ex, ey)
    while k < 2 * n:
        j = k - n
        # a ray can need at most one new tile per tile it crosses
        need = (abs(int(ex[j]) - int(sx)) >> shift) + (abs(int(ey[j]) - int(sy)) >> shift) + 3
        if nfree[0] < need:
            return k
        cnt = trace_cells(sx, sy, ex[j], ey[j], rows, cols)
        last = cnt - 1 if is_hit[j] else cnt
        cur_t = -1
        cur_ty = -1
        cur_tx = -1
        for i in range(last):
            r = rows[i]
            c = cols[i]
            ty = r >> shift
            tx = c >> shift
            lr = r & mask
            lc = c & mask
            if stamp[ty, tx, lr, lc] == stamp_val:
                continue
            stamp[ty, tx, lr, lc] = stamp_val
            if ty != cur_ty or tx != cur_tx:
                cur_t = _writable_tile(table, pool, bits, refcount, free, nfree, ty, tx)
                cur_ty = ty
                cur_tx = tx
            v = pool[cur_t, lr, lc]
            if v != v:
                v = 0.0
            v += l_miss
            v = l_min if v < l_min else v
            pool[cur_t, lr, lc] = v
            if not (v > l_occ):
                bits[cur_t, lr] &= ~(np.uint32(1) << np.uint32(lc))
        k += 1
    return 2 * n


@njit(cache=True, nogil=True)
def _assemble(table, pool, shift, r0, c0, h, w, out_lo, out_obs):
    """Copy the cells [r0, r0+h) x [c0, c0+w) (local cell units) of one table into dense
    arrays (log-odds 0 and observed False where unknown or outside)."""
    mask = (1 << shift) - 1
    th, tw = table.shape
    for i in range(h):
        r = r0 + i
        if r < 0:
            continue
        ty = r >> shift
        if ty >= th:
            break
        for j in range(w):
            c = c0 + j
            if c < 0:
                continue
            tx = c >> shift
            if tx >= tw:
                break
            t = table[ty, tx]
            if t < 0:
                continue
            v = pool[t, r & mask, c & mask]
            if v == v:
                out_lo[i, j] = v
                out_obs[i, j] = True


class ParticleMaps:
    """Occupancy grids of ``n`` particles with tiles shared copy-on-write (see the module
    docstring).

    Args:
        n: number of particles.
        resolution: cell size [m/cell].
        tile: tile side in cells (a power of two).
        capacity: initial number of tiles in the pool (it grows by doubling).

    Examples:
        >>> from dashkb.perception.sensors import LaserScan, Pose2D
        >>> pm = ParticleMaps(3, 0.1)
        >>> pm.integrate_all(Pose2D(0.0, 0.0, 0.0), LaserScan(0.0, [1.0], [0.0], 0.0, 5.0))
        >>> pm.tiles_in_use() == pm.tiles_referenced(0)   # one set of tiles, shared by all 3
        True
    """

    def __init__(self, n: int, resolution: float, *, tile: int = 16, capacity: int = 1024,
                 model: InverseSensorModel | None = None, occupied_log_odds: float = 0.0) -> None:
        if int(n) < 1:
            raise InvalidInputError(f"need at least one particle, got n={n}")
        if not (math.isfinite(resolution) and resolution > 0):
            raise InvalidInputError(f"resolution must be > 0, got {resolution!r}")
        if tile < 2 or tile > 32 or tile & (tile - 1):
            raise InvalidInputError(f"tile must be a power of two in [2, 32], got {tile}")
        self.n = int(n)
        self.resolution = float(resolution)
        self.tile = int(tile)
        self.shift = int(tile).bit_length() - 1
        self.model = model or InverseSensorModel()
        self.origin = (0.0, 0.0)  # world xy of the lower-left corner of local cell (0, 0)
        self.tables = np.full((self.n, 0, 0), -1, np.int32)
        cap = max(int(capacity), 16)
        self.pool = np.full((cap, tile, tile), np.nan, np.float32)
        self.bits = np.zeros((cap, tile), np.uint32)
        self.occupied_log_odds = np.float32(occupied_log_odds)
        self.refcount = np.zeros(cap, np.int32)
        self.free = np.arange(cap - 1, -1, -1, dtype=np.int32)
        self.nfree = np.array([cap], np.int64)
        self.stamp = np.zeros((0, 0, tile, tile), np.int32)
        self.stamp_val = 0
        self.copies = 0  # tiles copied on write, over the life of the maps (statistics)

    # -- geometry ------------------------------------------------------------------------------
    @property
    def shape_cells(self) -> tuple[int, int]:
        """(rows, cols) of the shared cell lattice."""
        return (self.tables.shape[1] * self.tile, self.tables.shape[2] * self.tile)

    def local_from_world(self, xy: np.ndarray) -> np.ndarray:
        """Points (N, 2) [m] in local cell units (x along columns, y along rows)."""
        pts = np.asarray(xy, dtype=float)
        return (pts - np.asarray(self.origin)) / self.resolution

    def ensure_cover(self, x_min: float, y_min: float, x_max: float, y_max: float,
                     margin_tiles: int = 4) -> None:
        """Grow every table (by whole tiles, plus a margin) to cover a world rectangle [m]."""
        res, t = self.resolution, self.tile
        th, tw = self.tables.shape[1:]
        if th == 0:
            ty0 = math.floor(y_min / (res * t)) - margin_tiles
            tx0 = math.floor(x_min / (res * t)) - margin_tiles
            ty1 = math.floor(y_max / (res * t)) + 1 + margin_tiles
            tx1 = math.floor(x_max / (res * t)) + 1 + margin_tiles
            self.origin = (tx0 * t * res, ty0 * t * res)
            self.tables = np.full((self.n, ty1 - ty0, tx1 - tx0), -1, np.int32)
            self._new_stamp()
            return
        ox, oy = self.origin
        ty0 = math.floor((y_min - oy) / (res * t))
        tx0 = math.floor((x_min - ox) / (res * t))
        ty1 = math.floor((y_max - oy) / (res * t)) + 1
        tx1 = math.floor((x_max - ox) / (res * t)) + 1
        if ty0 >= 0 and tx0 >= 0 and ty1 <= th and tx1 <= tw:
            return
        pb = margin_tiles + max(0, -ty0) if ty0 < 0 else 0
        pl = margin_tiles + max(0, -tx0) if tx0 < 0 else 0
        pt = margin_tiles + (ty1 - th) if ty1 > th else 0
        pr = margin_tiles + (tx1 - tw) if tx1 > tw else 0
        self.tables = np.pad(self.tables, ((0, 0), (pb, pt), (pl, pr)), constant_values=-1)
        self.origin = (ox - pl * t * res, oy - pb * t * res)
        self._new_stamp()

    def _new_stamp(self) -> None:
        th, tw = self.tables.shape[1:]
        self.stamp = np.zeros((th, tw, self.tile, self.tile), np.int32)
        self.stamp_val = 0

    # -- pool ------------------------------------------------------------------------------------
    def _grow_pool(self) -> None:
        cap = self.pool.shape[0]
        new = np.full((cap, self.tile, self.tile), np.nan, np.float32)
        self.pool = np.concatenate([self.pool, new], axis=0)
        self.bits = np.concatenate([self.bits, np.zeros((cap, self.tile), np.uint32)], axis=0)
        self.refcount = np.concatenate([self.refcount, np.zeros(cap, np.int32)])
        nf = int(self.nfree[0])
        self.free = np.concatenate([np.arange(2 * cap - 1, cap - 1, -1, dtype=np.int32),
                                    self.free[:nf]]).astype(np.int32)
        self.nfree = np.array([nf + cap], np.int64)

    def tiles_in_use(self) -> int:
        """Tiles referenced by at least one particle."""
        return int((self.refcount > 0).sum())

    def tiles_referenced(self, i: int) -> int:
        """Tiles particle ``i`` references."""
        return int((self.tables[i] >= 0).sum())

    def memory_bytes(self) -> int:
        """Bytes held by the pool and the tables."""
        return int(self.pool.nbytes + self.bits.nbytes + self.tables.nbytes + self.refcount.nbytes
                   + self.stamp.nbytes)

    # -- updates -------------------------------------------------------------------------------
    def _beams_local(self, sensor_xy: np.ndarray, ends: np.ndarray):
        pts = np.vstack([sensor_xy[None, :], ends]) if len(ends) else sensor_xy[None, :]
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        self.ensure_cover(lo[0], lo[1], hi[0], hi[1])
        s = self.local_from_world(sensor_xy)
        e = self.local_from_world(ends) if len(ends) else np.zeros((0, 2))
        return s, np.ascontiguousarray(e[:, 0]), np.ascontiguousarray(e[:, 1])

    def integrate(self, i: int, sensor_xy: np.ndarray, ends: np.ndarray, is_hit: np.ndarray) -> None:
        """Integrate beam segments (world [m]; from :func:`~dashkb.perception.occupancy.beam_segments`)
        into particle ``i``'s map."""
        s, ex, ey = self._beams_local(np.asarray(sensor_xy, float), np.asarray(ends, float).reshape(-1, 2))
        if len(ex) == 0:
            return
        self._integrate_local(i, float(s[0]), float(s[1]), ex, ey, np.ascontiguousarray(is_hit, dtype=np.bool_))

    def integrate_many(self, sensors: np.ndarray, ends: np.ndarray, is_hit: np.ndarray) -> None:
        """Integrate one scan into every particle's map, each at its own pose: ``sensors``
        (n, 2) and ``ends`` (n, k, 2) [m] are the particles' beam segments in the world frame
        (particle ``i`` gets ``sensors[i]``, ``ends[i]``), ``is_hit`` (k,) as for
        :meth:`integrate`."""
        sensors = np.asarray(sensors, float).reshape(self.n, 2)
        ends = np.asarray(ends, float).reshape(self.n, -1, 2)
        k = ends.shape[1]
        if k == 0:
            return
        lo = np.minimum(ends.min(axis=(0, 1)), sensors.min(axis=0))
        hi = np.maximum(ends.max(axis=(0, 1)), sensors.max(axis=0))
        self.ensure_cover(lo[0], lo[1], hi[0], hi[1])
        org = np.asarray(self.origin)
        s_loc = (sensors - org) / self.resolution
        e_loc = (ends - org) / self.resolution
        ex = np.ascontiguousarray(e_loc[:, :, 0])
        ey = np.ascontiguousarray(e_loc[:, :, 1])
        hits = np.ascontiguousarray(is_hit, dtype=np.bool_)
        for i in range(self.n):
            self._integrate_local(i, float(s_loc[i, 0]), float(s_loc[i, 1]), ex[i], ey[i], hits)

    def _integrate_local(self, i: int, sx: float, sy: float, ex: np.ndarray, ey: np.ndarray,
                         hits: np.ndarray) -> None:
        n = len(ex)
        if self.stamp_val >= 2**31 - 2:
            self.stamp[:] = 0
            self.stamp_val = 0
        self.stamp_val += 1
        m = self.model
        before = int(self.nfree[0])
        start = 0
        while True:
            start = _integrate_tiled(self.tables[i], self.pool, self.bits, self.refcount, self.free, self.nfree,
                                     self.stamp, self.stamp_val, self.shift, sx, sy,
                                     ex, ey, hits, start, np.float32(m.log_odds_hit),
                                     np.float32(m.log_odds_miss), np.float32(m.log_odds_min),
                                     np.float32(m.log_odds_max), self.occupied_log_odds)
            if start >= 2 * n:
                break
            before += self.pool.shape[0]
            self._grow_pool()
        self.copies += before - int(self.nfree[0])

    def integrate_all(self, pose, scan) -> None:
        """Integrate one scan at one robot pose into every particle's map at the cost of one
        (the first particle integrates; all tables then point at its tiles)."""
        from dashkb.perception.occupancy import beam_segments

        sensor, ends, is_hit, _ = beam_segments(pose, scan, self.model)
        self.integrate(0, sensor, ends, is_hit)
        self.tables[1:] = self.tables[0]
        self._recount()

    def resample(self, indices: np.ndarray) -> None:
        """Particle ``k`` becomes a copy of particle ``indices[k]`` (tables copied, tiles shared)."""
        idx = np.asarray(indices, dtype=np.int64)
        if idx.shape != (self.n,) or (idx < 0).any() or (idx >= self.n).any():
            raise InvalidInputError(f"resample indices must have shape ({self.n},) with values in [0, {self.n}), "
                                    f"got shape {idx.shape}")
        self.tables = np.ascontiguousarray(self.tables[idx])
        self._recount()

    def load_grid(self, grid: LogOddsGrid) -> None:
        """Copy a dense grid into particle 0 of (fresh) maps: its tables are replaced."""
        h, w = grid.shape
        if h == 0 or w == 0:
            return
        ox, oy = grid.origin
        res = grid.resolution
        t = self.tile
        r0 = c0 = t  # one tile of margin, the grid's cells on the lattice of the maps
        th, tw = -(-(h + 2 * t) // t), -(-(w + 2 * t) // t)
        self.origin = (ox - c0 * res, oy - r0 * res)
        self.tables = np.full((self.n, th, tw), -1, np.int32)
        self._new_stamp()
        big = np.full((th * t, tw * t), np.nan, np.float32)
        vals = np.where(grid.observed, grid.log_odds, np.nan).astype(np.float32)
        big[r0:r0 + h, c0:c0 + w] = vals
        tiles = big.reshape(th, t, tw, t).transpose(0, 2, 1, 3)
        need = th * tw
        while self.pool.shape[0] < need:
            self._grow_pool()
        self.pool[:need] = tiles.reshape(need, t, t)
        occ = (self.pool[:need] > self.occupied_log_odds).astype(np.uint32)
        self.bits[:need] = (occ << np.arange(t, dtype=np.uint32)).sum(axis=2).astype(np.uint32)
        self.tables[0] = np.arange(need, dtype=np.int32).reshape(th, tw)
        self._recount()

    def _recount(self) -> None:
        t = self.tables.ravel()
        self.refcount = np.bincount(t[t >= 0], minlength=self.pool.shape[0]).astype(np.int32)
        free = np.flatnonzero(self.refcount == 0).astype(np.int32)[::-1]
        self.free = np.ascontiguousarray(free)
        self.nfree = np.array([len(free)], np.int64)

    # -- reading -------------------------------------------------------------------------------
    def grid(self, i: int) -> LogOddsGrid:
        """Particle ``i``'s whole map as a dense :class:`LogOddsGrid` (trimmed to the tiles
        it observed)."""
        used = np.argwhere(self.tables[i] >= 0)
        if len(used) == 0:
            return LogOddsGrid(np.zeros((0, 0), np.float32), np.zeros((0, 0), bool), self.resolution, self.origin)
        (ty0, tx0), (ty1, tx1) = used.min(axis=0), used.max(axis=0) + 1
        t = self.tile
        return self.crop_cells(i, ty0 * t, tx0 * t, (ty1 - ty0) * t, (tx1 - tx0) * t)

    def crop_cells(self, i: int, r0: int, c0: int, h: int, w: int) -> LogOddsGrid:
        """Cells [r0, r0+h) x [c0, c0+w) (local lattice) of particle ``i`` as a dense grid."""
        lo = np.zeros((h, w), np.float32)
        ob = np.zeros((h, w), bool)
        if self.tables.shape[1]:
            _assemble(self.tables[i], self.pool, self.shift, int(r0), int(c0), int(h), int(w), lo, ob)
        res = self.resolution
        return LogOddsGrid(lo, ob, res, (self.origin[0] + c0 * res, self.origin[1] + r0 * res))

    def crop(self, i: int, x_min: float, y_min: float, x_max: float, y_max: float) -> LogOddsGrid:
        """Particle ``i``'s map inside a world rectangle [m], aligned to the cells (as
        :func:`~dashkb.perception.occupancy.crop_log_odds_grid`)."""
        r0, c0, r1, c1 = crop_cell_range(self.resolution, self.origin, x_min, y_min, x_max, y_max)
        return self.crop_cells(i, r0, c0, r1 - r0, c1 - c0)
