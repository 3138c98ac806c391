"""The RBPF's scan-matching kernels (numba): the match score and log-likelihood of a scan's
beams against one particle's map, and GMapping's hill climber over it.

A particle's map is read through its copy-on-write tiles' occupancy bits
(:class:`~dashkb.perception.particle_maps.ParticleMaps`: ``tables[i]``, ``bits``, ``shift``);
poses are in cell units of the maps' origin. :class:`ScanBeams` holds a scan's beams in the
robot frame, for matching (cell units) and for integration (metres).
:class:`~dashkb.perception.slam.RbpfSlam` and :func:`~dashkb.perception.slam.match_scan`
use them; the move of the hill climber is the one of the correlative matcher's refinement
(:func:`~dashkb.perception.scan_matching.climb_move`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from dashkb.perception.occupancy import InverseSensorModel, beam_segments, njit
from dashkb.perception.scan_matching import climb_move
from dashkb.perception.sensors import LaserScan, Pose2D

if TYPE_CHECKING:  # pragma: no cover - annotations only
    from dashkb.perception.rbpf import SlamConfig

__all__ = ["ScanBeams", "beams_score", "climb_beams"]


@njit(cache=True, nogil=True)
def _row_bits_slow(table, bits, shift, mask, r, c0, w):
    """:func:`_row_bits` cell by cell (for windows at the border of the map)."""
    out = np.int64(0)
    if r < 0 or (r >> shift) >= table.shape[0]:
        return out
    ty = r >> shift
    lr = r & mask
    for i in range(w):
        c = c0 + i
        if c < 0 or (c >> shift) >= table.shape[1]:
            continue
        t = table[ty, c >> shift]
        if t >= 0 and (np.int64(bits[t, lr]) >> (c & mask)) & 1:
            out |= np.int64(1) << i
    return out


@njit(cache=True, nogil=True, inline="always")
def _row_bits(table, bits, shift, mask, r, c0, w):
    """Occupancy bits of the cells (r, c0 .. c0 + w - 1) of one particle's map: bit i for
    cell (r, c0 + i); cells outside the map or never observed are 0. ``w <= tile + 1``: the
    window spans at most two tiles, whose bit rows are joined without branches."""
    if r < 0:
        return np.int64(0)
    ty = r >> shift
    if ty >= table.shape[0]:
        return np.int64(0)
    tx = c0 >> shift
    if c0 < 0 or tx + 1 >= table.shape[1]:
        return _row_bits_slow(table, bits, shift, mask, r, c0, w)
    lr = r & mask
    t = table[ty, tx]
    lo = np.int64(bits[t, lr]) if t >= 0 else np.int64(0)
    t2 = table[ty, tx + 1]
    hi = np.int64(bits[t2, lr]) if t2 >= 0 else np.int64(0)
    both = lo | (hi << (mask + 1))
    return (both >> (c0 & mask)) & ((np.int64(1) << w) - 1)


@njit(cache=True, nogil=True, inline="always")
def _block_d2(table, bits, shift, mask, ir, ic, px, py, dfr, dfc, check, k):
    """Smallest squared distance [cells^2] from (px, py) to the centre of a matching cell in
    the (2k+1) x (2k+1) block around cell (ir, ic) (1e30 if none). A cell matches when it is
    occupied and, with ``check``, the cell (dfr, dfc) from it is not."""
    best = 1e30
    w = 2 * k + 1
    for dr in range(-k, k + 1):
        r = ir + dr
        row = _row_bits(table, bits, shift, mask, r, ic - k, w)
        if row == 0:
            continue
        ddy = r + 0.5 - py
        for i in range(w):
            if (row >> i) & 1:
                c = ic - k + i
                if check and _row_bits(table, bits, shift, mask, r + dfr, c + dfc, 1) != 0:
                    continue
                ddx = c + 0.5 - px
                d2 = ddx * ddx + ddy * ddy
                if d2 < best:
                    best = d2
    return best


@njit(cache=True, nogil=True)
def beams_score(table, bits, shift, bx, by, fx, fy, x, y, th, kernel, free_check,
           inv2s2, inv2l2, null_ll):
    """(score, log-likelihood) of beams (robot frame, cell units) at pose (cell units, rad).

    For each end point the nearest matching cell (occupied, and with ``free_check`` the cell
    one step before it along the beam not occupied) is searched in the 3 x 3 cells around
    the end point's cell, then in the 5 x 5 block, ... up to (2 kernel + 1)^2 cells, a wider
    block only when the best so far is farther than any cell outside the previous one can
    be (k - 0.5 cells for block k), so the search is exact. The occupancy comes from the
    maps' bit rows, a row of the block at a time."""
    mask = (1 << shift) - 1
    co = math.cos(th)
    si = math.sin(th)
    score = 0.0
    ll = 0.0
    n = bx.shape[0]
    for j in range(n):
        px = x + co * bx[j] - si * by[j]
        py = y + si * bx[j] + co * by[j]
        ic = int(math.floor(px))
        ir = int(math.floor(py))
        dfc = 0
        dfr = 0
        if free_check:
            qx = x + co * fx[j] - si * fy[j]
            qy = y + si * fx[j] + co * fy[j]
            dfc = int(math.floor(qx)) - ic
            dfr = int(math.floor(qy)) - ir
        check = free_check and (dfc != 0 or dfr != 0)
        best = _block_d2(table, bits, shift, mask, ir, ic, px, py, dfr, dfc, check, 1 if kernel >= 1 else 0)
        for k in range(2, kernel + 1):
            lim = k - 0.5
            if best <= lim * lim:
                break
            d2 = _block_d2(table, bits, shift, mask, ir, ic, px, py, dfr, dfc, check, k)
            if d2 < best:
                best = d2
        if best < 1e29:
            score += math.exp(-best * inv2s2)
            ll += -best * inv2l2
        else:
            ll += null_ll
    return score, ll


@njit(cache=True, nogil=True)
def climb_beams(table, bits, shift, bx, by, fx, fy, x, y, th, lstep, astep, refinements,
              kernel, free_check, inv2s2, inv2l2, null_ll, lin_rel, ang_rel):
    """Hill climbing from (x, y, th) (cell units, rad). Returns (x, y, th, score, evals).

    Each score is multiplied by GMapping's odometry gain
    ``exp(-ang_rel dth^2 - lin_rel dxy^2)`` of the deviation from the start (``lin_rel`` per
    cell^2 here)."""
    x0, y0, th0 = x, y, th
    cur_s, _ = beams_score(table, bits, shift, bx, by, fx, fy, x, y, th, kernel, free_check,
                      inv2s2, inv2l2, null_ll)
    evals = 1
    best_s = -1.0
    ref = 0
    skip = -1
    it = 0
    while True:
        if best_s >= cur_s:
            ref += 1
            lstep *= 0.5
            astep *= 0.5
        best_s = cur_s
        moved = -1
        bxp, byp, btp = x, y, th
        for m in range(6):
            if m == skip:
                continue  # the move back to where the last accepted move came from
            cx, cy, ct = climb_move(x, y, th, lstep, astep, m)
            s, _ = beams_score(table, bits, shift, bx, by, fx, fy, cx, cy, ct, kernel, free_check,
                          inv2s2, inv2l2, null_ll)
            if lin_rel > 0 or ang_rel > 0:
                s *= math.exp(-ang_rel * (ct - th0) ** 2 - lin_rel * ((cx - x0) ** 2 + (cy - y0) ** 2))
            evals += 1
            if s > cur_s:
                cur_s = s
                bxp, byp, btp = cx, cy, ct
                moved = m
        skip = -1 if moved < 0 else moved ^ 1
        x, y, th = bxp, byp, btp
        it += 1
        if not (cur_s > best_s or ref < refinements) or it > 500:
            break
    return x, y, th, cur_s, evals


class ScanBeams:
    """The beams of one scan in the robot frame: for matching (cell units) and integration."""

    def __init__(self, scan: LaserScan, config: SlamConfig, model: InverseSensorModel) -> None:
        origin = Pose2D(0.0, 0.0, 0.0)
        sensor, ends, is_hit, idx = beam_segments(origin, scan, model)
        self.sensor = sensor  # sensor position in the robot frame
        self.ends = ends
        self.is_hit = is_hit
        self.sensor_theta = scan.sensor_offset.theta
        # matching beams: the returned, uncut ones, every (beam_skip + 1)-th
        hit_idx = np.flatnonzero(is_hit)
        step = int(config.beam_skip) + 1
        if config.max_match_beams is not None:
            step = max(step, -(-len(hit_idx) // int(config.max_match_beams)))
        sel = hit_idx[::step]
        res = config.resolution
        e = ends[sel]
        d = e - sensor[None, :]
        norm = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
        f = e - d / norm[:, None] * res
        self.bx = np.ascontiguousarray(e[:, 0] / res)
        self.by = np.ascontiguousarray(e[:, 1] / res)
        self.fx = np.ascontiguousarray(f[:, 0] / res)
        self.fy = np.ascontiguousarray(f[:, 1] / res)

    def world_many(self, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Sensor positions (n, 2) and beam ends (n, k, 2) [m] for robot poses (n, 3)."""
        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        sx, sy = self.sensor
        sensors = np.stack([poses[:, 0] + c * sx - s * sy, poses[:, 1] + s * sx + c * sy], axis=1)
        ex, ey = self.ends[:, 0][None, :], self.ends[:, 1][None, :]
        ends = np.stack([poses[:, 0:1] + c[:, None] * ex - s[:, None] * ey,
                         poses[:, 1:2] + s[:, None] * ex + c[:, None] * ey], axis=2)
        return sensors, ends

    def world(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c, s = math.cos(pose[2]), math.sin(pose[2])
        rot = np.array([[c, -s], [s, c]])
        sensor = rot @ self.sensor + pose[:2]
        ends = self.ends @ rot.T + pose[:2]
        return sensor, ends
