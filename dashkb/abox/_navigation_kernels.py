"""numba kernel of :func:`dashkb.abox.placement.navigability` (imported on first use only).

A shortest-path search over the 8-connected grid of a window, with the edge weights of
:func:`dashkb.abox.placement.navigation_graph` (step length [m] times the mean ``-log phi`` of
the two cells, at least 1e-9), computed on the fly from the cost grid. It is Dijkstra's
algorithm (A* with a zero heuristic: the cost per metre may be 0, so no admissible heuristic
helps) from one start cell, stopped as soon as every goal cell is settled: the goals are
lattice neighbours a metre or two away, so the search visits a small part of the window
instead of all of it.
"""

from __future__ import annotations

import math

import numba
import numpy as np

_DR = np.array([-1, -1, -1, 0, 0, 1, 1, 1], dtype=np.int64)
_DC = np.array([-1, 0, 1, -1, 1, -1, 0, 1], dtype=np.int64)


@numba.njit(cache=True, nogil=True)
def _push(heap_k, heap_v, n, key, val):
    i = n
    heap_k[i] = key
    heap_v[i] = val
    while i > 0:
        parent = (i - 1) >> 1
        if heap_k[parent] <= heap_k[i]:
            break
        heap_k[parent], heap_k[i] = heap_k[i], heap_k[parent]
        heap_v[parent], heap_v[i] = heap_v[i], heap_v[parent]
        i = parent
    return n + 1


@numba.njit(cache=True, nogil=True)
def _pop(heap_k, heap_v, n):
    key = heap_k[0]
    val = heap_v[0]
    n -= 1
    heap_k[0] = heap_k[n]
    heap_v[0] = heap_v[n]
    i = 0
    while True:
        a = 2 * i + 1
        if a >= n:
            break
        b = a + 1
        m = a if (b >= n or heap_k[a] <= heap_k[b]) else b
        if heap_k[i] <= heap_k[m]:
            break
        heap_k[m], heap_k[i] = heap_k[i], heap_k[m]
        heap_v[m], heap_v[i] = heap_v[i], heap_v[m]
        i = m
    return key, val, n


@numba.njit(cache=True, nogil=True)
def grid_dijkstra(cost, res, start, goals, dist, pred):
    """Shortest paths from cell ``start`` (flat index) until every cell of ``goals`` is settled.

    ``cost`` (h, w) is ``-log phi`` per cell, inf where not traversable. ``dist`` and ``pred``
    (h * w) are filled in: the settled cells' distances (inf elsewhere) and predecessors (-1
    for the start and for unreached cells). Returns the number of cells settled.
    """
    h, w = cost.shape
    n_cells = h * w
    for i in range(n_cells):
        dist[i] = np.inf
        pred[i] = -1
    done = np.zeros(n_cells, dtype=np.bool_)
    is_goal = np.zeros(n_cells, dtype=np.bool_)
    left = 0
    for g in goals:
        if 0 <= g < n_cells and not is_goal[g] and math.isfinite(cost[g // w, g % w]):
            is_goal[g] = True
            left += 1
    cap = 8 * n_cells + 1
    heap_k = np.empty(cap, dtype=np.float64)
    heap_v = np.empty(cap, dtype=np.int64)
    dist[start] = 0.0
    n = _push(heap_k, heap_v, 0, 0.0, start)
    settled = 0
    diag = res * math.sqrt(2.0)
    while n > 0 and left > 0:
        d, u, n = _pop(heap_k, heap_v, n)
        if done[u] or d > dist[u]:
            continue
        done[u] = True
        settled += 1
        if is_goal[u]:
            left -= 1
        r = u // w
        c = u % w
        cu = cost[r, c]
        for k in range(8):
            rr = r + _DR[k]
            cc = c + _DC[k]
            if rr < 0 or rr >= h or cc < 0 or cc >= w:
                continue
            cv = cost[rr, cc]
            if not math.isfinite(cv):
                continue
            v = rr * w + cc
            if done[v]:
                continue
            step = diag if (_DR[k] != 0 and _DC[k] != 0) else res
            wt = step * 0.5 * (cu + cv)
            if wt < 1e-9:
                wt = 1e-9
            nd = d + wt
            if nd < dist[v]:
                dist[v] = nd
                pred[v] = u
                n = _push(heap_k, heap_v, n, nd, v)
    return settled
