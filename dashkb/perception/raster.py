"""Axis-aligned rectangles drawn into occupancy cells: the rasteriser of the generated worlds
(:mod:`dashkb.perception.generated`, :mod:`dashkb.perception.tiny_worlds`).

A cell belongs to a shape when its centre lies inside it.

Examples:
    >>> from dashkb.perception.maps import FREE
    >>> r = Raster((0.0, 0.0, 1.0, 0.5), 0.25, margin=0.0)
    >>> r.rect((0.0, 0.0, 0.5, 0.5), FREE)
    >>> r.cells.tolist()
    [[0, 0, 2, 2], [0, 0, 2, 2]]
    >>> union_area([(0, 0, 2, 1), (1, 0, 3, 1)])
    3.0
"""

from __future__ import annotations

import math

import numpy as np

from dashkb.perception.maps import OCCUPIED, UNKNOWN

__all__ = ["Rect", "Raster", "rect_polygon", "union_area", "rects_overlap"]

#: Tolerance of the cell-boundary arithmetic [cells].
_EPS = 1e-9

Rect = tuple[float, float, float, float]  # (x0, y0, x1, y1) [m], x0 < x1, y0 < y1


def rect_polygon(r: Rect) -> np.ndarray:
    """(4, 2) corners [m] of a rectangle, counter-clockwise from (x0, y0)."""
    x0, y0, x1, y1 = r
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def union_area(rects: list[Rect]) -> float:
    """Exact area [m^2] of a union of axis-aligned rectangles (coordinate compression)."""
    xs = np.unique([c for r in rects for c in (r[0], r[2])])
    ys = np.unique([c for r in rects for c in (r[1], r[3])])
    cover = np.zeros((len(ys) - 1, len(xs) - 1), dtype=bool)
    for x0, y0, x1, y1 in rects:
        i0, i1 = np.searchsorted(ys, [y0, y1])
        j0, j1 = np.searchsorted(xs, [x0, x1])
        cover[i0:i1, j0:j1] = True
    cell = np.outer(np.diff(ys), np.diff(xs))
    return float(cell[cover].sum())


class Raster:
    """Cells of a map under construction; shapes are drawn by cell centre (a cell belongs to a
    shape when its centre lies inside it)."""

    def __init__(self, bounds: Rect, resolution: float, margin: float):
        res = resolution
        self.res = res
        ox = math.floor((bounds[0] - margin) / res + _EPS) * res
        oy = math.floor((bounds[1] - margin) / res + _EPS) * res
        w = int(math.ceil((bounds[2] + margin - ox) / res - _EPS))
        h = int(math.ceil((bounds[3] + margin - oy) / res - _EPS))
        self.origin = (round(ox, 9), round(oy, 9))
        self.cells = np.full((h, w), UNKNOWN, dtype=np.uint8)

    def slices(self, r: Rect) -> tuple[slice, slice]:
        ox, oy = self.origin
        res = self.res
        h, w = self.cells.shape
        c0 = max(0, int(math.ceil((r[0] - ox) / res - 0.5 - _EPS)))
        c1 = min(w, int(math.ceil((r[2] - ox) / res - 0.5 - _EPS)))
        r0 = max(0, int(math.ceil((r[1] - oy) / res - 0.5 - _EPS)))
        r1 = min(h, int(math.ceil((r[3] - oy) / res - 0.5 - _EPS)))
        return slice(r0, max(r0, r1)), slice(c0, max(c0, c1))

    def rect(self, r: Rect, state: int) -> None:
        self.cells[self.slices(r)] = state

    def disc(self, cx: float, cy: float, radius: float, state: int) -> None:
        rs, cs = self.slices((cx - radius, cy - radius, cx + radius, cy + radius))
        if rs.stop <= rs.start or cs.stop <= cs.start:
            return
        ox, oy = self.origin
        yc = oy + (np.arange(rs.start, rs.stop) + 0.5) * self.res
        xc = ox + (np.arange(cs.start, cs.stop) + 0.5) * self.res
        inside = (yc[:, None] - cy) ** 2 + (xc[None, :] - cx) ** 2 <= radius * radius
        block = self.cells[rs, cs]
        block[inside] = state

    def item(self, it: tuple, state: int = OCCUPIED) -> None:
        if it[0] == "rect":
            self.rect(it[1], state)
        else:
            self.disc(it[1], it[2], it[3], state)


def rects_overlap(a: Rect, b: Rect, gap: float = 0.0) -> bool:
    """Whether rectangles ``a`` and ``b`` overlap, or come closer than ``gap`` [m]."""
    return a[0] < b[2] + gap and b[0] < a[2] + gap and a[1] < b[3] + gap and b[1] < a[3] + gap

