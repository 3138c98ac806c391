"""Generated worlds: seeded office floors shaped like the COLD-Stockholm floors.

:func:`generated_office_floor` builds one office floor per seed: a corridor spine (straight, or
with an L or T branch), rooms on both sides of it (small offices ``1PO``, large offices ``2PO`` /
``MPO`` / ``LO``, at least one meeting room ``MR``, a kitchen ``KT``, an elevator ``EV``,
sometimes a living room ``LR``), each joined to the corridor by one doorway that is annotated
as its own small ``DW`` polygon straddling the wall, as COLD does. Rooms hold furniture as
occupied cells (desks and chairs in offices, a big table and chairs in meeting rooms, counters
and a table in kitchens, sofas in living rooms, cabinets in the corridor, nothing in the
elevator). Proportions follow COLD-Stockholm floor 5 (rooms about 5 m deep, a corridor about
2 m wide, 1PO about 12 m^2, 2PO/MPO about 16-24 m^2, doorways 0.8-1.0 m wide in polygons about
1.1 m deep); the floor (everything inside the outer walls) covers 300-450 m^2, cells outside
the building are UNKNOWN.

The rooms are furnished by :mod:`dashkb.perception.furniture`; the tiny named worlds with known
answers are in :mod:`dashkb.perception.tiny_worlds`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from dashkb.errors import InvalidInputError
from dashkb.perception.furniture import furnish
from dashkb.perception.maps import FREE, OCCUPIED, UNKNOWN, OccupancyMap
from dashkb.perception.raster import Raster, Rect, rect_polygon, rects_overlap, union_area
from dashkb.perception.sensors import ROBOT_RADIUS_M, Pose2D
from dashkb.perception.world import Room, World

__all__ = [
    "LARGE_OFFICE_CODES",
    "FLOOR_AREA_RANGE",
    "generated_office_floor",
]

#: Codes of the large offices a generated floor uses (by area: 2PO < 20 m^2 <= MPO < 25 m^2 <= LO).
LARGE_OFFICE_CODES: tuple[str, ...] = ("2PO", "MPO", "LO")

#: Range [m^2] of the floor area (everything inside the outer walls) of a generated floor.
FLOOR_AREA_RANGE: tuple[float, float] = (300.0, 450.0)

# Layout is drawn on a 2 cm grid: with any resolution that divides into 1 cm steps the
# boundaries never pass through cell centres (see _snap).
_GRID = 0.02
_EPS = 1e-9

# Room categories placed in rows: (area_min, area_max) [m^2], (width_min, width_max) [m] along
# the corridor, nominal area range used for sampling [m^2]. "LARGE" becomes 2PO/MPO/LO by area.
_ROW_CODES: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float]]] = {
    "1PO": ((8.0, 14.0), (2.1, 3.2), (9.5, 13.0)),
    "LARGE": ((15.0, 30.0), (3.0, 6.2), (17.0, 27.0)),
    "MR": ((14.0, 30.0), (3.2, 6.0), (16.0, 25.0)),
    "KT": ((12.0, 30.0), (3.0, 6.0), (15.0, 25.0)),
    "LR": ((15.0, 32.0), (3.5, 6.5), (18.0, 28.0)),
}


def _snap(v: float) -> float:
    return round(round(v / _GRID) * _GRID, 6)


# --------------------------------------------------------------------------------------------
# layout types (internal)
# --------------------------------------------------------------------------------------------


@dataclass
class _Row:
    """A row of rooms along one side of a corridor segment.

    ``axis`` is the direction the row runs in ('x' or 'y'); the rooms span ``[s0, s1]`` along
    it; ``face`` is the coordinate (y for axis 'x', x for axis 'y') of the rooms' door-side wall
    face, and ``sign`` (+1/-1) the direction in which the rooms extend from it by ``depth``.
    ``wall`` is the thickness of the wall between the corridor and the rooms.
    """

    name: str
    axis: str
    s0: float
    s1: float
    face: float
    sign: int
    depth: float
    wall: float
    must: list[str] = field(default_factory=list)
    ev_end: str | None = None  # 'start' / 'end': the elevator goes into this row's end slot

    @property
    def length(self) -> float:
        return self.s1 - self.s0


@dataclass
class _Space:
    """A room of the layout: interior rectangle and its door (in the row's frame)."""

    code: str
    axis: str
    a: float  # along-axis start of the interior
    b: float  # along-axis end
    face: float
    sign: int
    depth: float
    wall: float
    door: tuple[float, float] = (0.0, 0.0)  # along-axis interval of the opening
    dw_ext: float = 0.4  # how far the DW polygon reaches into room and corridor [m]
    end: bool = False  # the room across the corridor's end (its door in the end wall)
    id: str = ""
    items: list[tuple] = field(default_factory=list)

    # local frame: u along the door wall from a, v from the door wall into the room
    def world_xy(self, u: float, v: float) -> tuple[float, float]:
        along = self.a + u
        perp = self.face + self.sign * v
        return (along, perp) if self.axis == "x" else (perp, along)

    def world_rect(self, u0: float, v0: float, u1: float, v1: float) -> Rect:
        p = self.world_xy(u0, v0)
        q = self.world_xy(u1, v1)
        return (min(p[0], q[0]), min(p[1], q[1]), max(p[0], q[0]), max(p[1], q[1]))

    @property
    def U(self) -> float:
        return self.b - self.a

    @property
    def interior(self) -> Rect:
        return self.world_rect(0.0, 0.0, self.U, self.depth)

    @property
    def opening(self) -> Rect:
        return self.world_rect(self.door[0] - self.a, -self.wall, self.door[1] - self.a, 0.0)

    @property
    def dw_rect(self) -> Rect:
        return self.world_rect(self.door[0] - self.a, -self.wall - self.dw_ext, self.door[1] - self.a, self.dw_ext)

    @property
    def door_centre(self) -> tuple[float, float]:
        return self.world_xy(0.5 * (self.door[0] + self.door[1]) - self.a, -0.5 * self.wall)

    @property
    def normal(self) -> tuple[float, float]:
        """Unit vector from the corridor into the room."""
        return (0.0, float(self.sign)) if self.axis == "x" else (float(self.sign), 0.0)


# --------------------------------------------------------------------------------------------
# reachability (robot of radius r on the cell grid)
# --------------------------------------------------------------------------------------------
def _fits(free: np.ndarray, radius_cells: float) -> np.ndarray:
    """Cells where a disc robot fits: free, and every non-free cell centre farther than the
    radius. The array border does not count as an obstacle."""
    from scipy import ndimage

    if not free.any():
        return free.copy()
    return ndimage.distance_transform_edt(free) > radius_cells


def _room_reachable(raster: Raster, sp: _Space, radius: float, min_fraction: float) -> bool:
    """Whether, in a window around the room, a robot entering through its door reaches the
    room side of the door and at least ``min_fraction`` of the room's cells where it fits."""
    from scipy import ndimage

    x0, y0, x1, y1 = sp.interior
    pad = sp.wall + 0.7
    win = (x0 - pad, y0 - pad, x1 + pad, y1 + pad)
    rs, cs = raster.slices(win)
    sub = raster.cells[rs, cs]
    fits = _fits(sub == FREE, radius / raster.res)
    labels, _ = ndimage.label(fits)
    ox, oy = raster.origin
    res = raster.res

    def cell(xy):
        r = int(math.floor((xy[1] - oy) / res)) - rs.start
        c = int(math.floor((xy[0] - ox) / res)) - cs.start
        return r, c

    mid = 0.5 * (sp.door[0] + sp.door[1]) - sp.a
    outside = cell(sp.world_xy(mid, -sp.wall - 0.45))
    inside = cell(sp.world_xy(mid, 0.6))
    lab = labels[outside]
    if lab == 0 or labels[inside] != lab:
        return False
    irs, ics = raster.slices(sp.interior)
    room_fits = fits[irs.start - rs.start : irs.stop - rs.start, ics.start - cs.start : ics.stop - cs.start]
    room_lab = labels[irs.start - rs.start : irs.stop - rs.start, ics.start - cs.start : ics.stop - cs.start]
    total = int(room_fits.sum())
    return total > 0 and (room_lab == lab).sum() >= min_fraction * total


# --------------------------------------------------------------------------------------------
# the layout
# --------------------------------------------------------------------------------------------
def _fill_row(row: _Row, t_in: float, rng: np.random.Generator, ev_width: float) -> list[tuple[str, float]]:
    """Room codes and widths [m] along a row, summing (with the walls between them) exactly to
    the row's length; each width within its category's limits for the row's depth."""
    D = row.depth
    L = row.length - (ev_width + t_in if row.ev_end else 0.0)

    def limits(code):
        (amin, amax), (wmin, wmax), _ = _ROW_CODES[code]
        return max(wmin, amin / D), min(wmax, amax / D)

    def sample(code):
        lo, hi = limits(code)
        (_, _, (nlo, nhi)) = _ROW_CODES[code]
        w = float(rng.uniform(nlo, nhi)) / D
        return min(max(w, lo), hi)

    for _attempt in range(200):
        codes = list(row.must)
        rng.shuffle(codes)
        widths = [sample(c) for c in codes]
        candidates = []
        while True:
            total = sum(widths) + t_in * (len(widths) - 1)
            if total >= L:
                candidates.append((list(codes), list(widths)))
                if len(codes) > len(row.must):
                    candidates.append((codes[:-1], widths[:-1]))
                break
            code = "1PO" if rng.random() < 0.55 else "LARGE"
            codes.append(code)
            widths.append(sample(code))
        best = None
        for cc, ww in candidates:
            if not cc:
                continue
            resid = L - (sum(ww) + t_in * (len(ww) - 1))
            lims = [limits(c) for c in cc]
            room = sum((hi - w) if resid > 0 else (w - lo) for w, (lo, hi) in zip(ww, lims))
            if room <= 0 or abs(resid) > room:
                continue
            new = [
                w + resid * ((hi - w) if resid > 0 else (w - lo)) / room for w, (lo, hi) in zip(ww, lims)
            ]
            score = abs(resid) / room
            if best is None or score < best[0]:
                best = (score, cc, new)
        if best is not None:
            _, cc, ww = best
            order = rng.permutation(len(cc))
            out = [(cc[i], ww[i]) for i in order]
            if row.ev_end == "start":
                out.insert(0, ("EV", ev_width))
            elif row.ev_end == "end":
                out.append(("EV", ev_width))
            return out
    raise RuntimeError(f"could not fill row {row.name} of length {row.length:.2f} m")  # pragma: no cover


def _large_code(area: float) -> str:
    return "2PO" if area < 20.0 else ("MPO" if area < 25.0 else "LO")


@dataclass
class _Layout:
    kind: str
    corridors: list[Rect]
    corridor_poly: np.ndarray
    spaces: list[_Space]
    footprint: list[Rect]
    start: tuple[float, float, float]
    wc: float
    area: float


def _layout(rng: np.random.Generator) -> _Layout:
    """One attempt at a floor layout (geometry only, no furniture)."""
    wc = _snap(rng.uniform(1.6, 2.2))
    t_c = _snap(rng.uniform(0.12, 0.2))
    t_in = _snap(rng.uniform(0.1, 0.15))
    t_out = _snap(rng.uniform(0.2, 0.26))
    d_s = _snap(rng.uniform(4.0, 5.6))
    d_n = _snap(rng.uniform(4.0, 5.6))
    kind = str(rng.choice(["straight", "L", "T"], p=[0.4, 0.3, 0.3]))
    target = float(rng.uniform(330.0, 420.0))
    has_end = rng.random() < 0.5
    ev_w = _snap(rng.uniform(1.8, 2.4))
    ev_d = _snap(rng.uniform(1.2, 1.6))

    w_a = d_s + d_n + wc + 2 * t_c + 2 * t_out
    end_d = _snap(rng.uniform(3.6, 5.0))
    end_lo = _snap(rng.uniform(0.5, 1.5))
    end_hi = _snap(rng.uniform(0.5, 1.5))
    end_area = (end_d + t_c) * (wc + 2 * t_c + end_lo + end_hi + 2 * t_out) if has_end else 0.0

    rows: list[_Row] = []
    corridors: list[Rect] = []
    if kind == "straight":
        la = _snap((target - end_area) / w_a - 2 * t_out)
        corridors.append((0.0, 0.0, la, wc))
        rows.append(_Row("N", "x", 0.0, la, wc + t_c, +1, d_n, t_c))
        poly = rect_polygon(corridors[0])
    else:
        d_w = _snap(rng.uniform(4.0, 5.6))
        d_e = _snap(rng.uniform(4.0, 5.6))
        w_b = d_w + d_e + wc + 2 * t_c + 2 * t_out
        lb = _snap(rng.uniform(5.0, 10.0))
        y_b0 = _snap(wc + t_c + d_n + t_in)
        y_b1 = _snap(y_b0 + lb)
        if kind == "L":
            # branch area: the west row above the north row, the east row from y = 0, the corridor
            extra = lb * (d_w + t_c + t_out) + (y_b1 + t_out) * (d_e + t_c + t_out) + (y_b0 - wc) * (wc + t_c)
            la = _snap((target - end_area - extra) / w_a - 2 * t_out + wc)
            la = max(la, _snap(wc + t_c + d_w + 4.0))
            xb = _snap(la - wc)
            corridors += [(0.0, 0.0, la, wc), (xb, 0.0, la, y_b1)]
            rows.append(_Row("N", "x", 0.0, xb - t_c, wc + t_c, +1, d_n, t_c))
            rows.append(_Row("W", "y", y_b0, y_b1, xb - t_c, -1, d_w, t_c))
            rows.append(_Row("E", "y", 0.0, y_b1, la + t_c, +1, d_e, t_c))
            poly = np.array([[0, 0], [la, 0], [la, y_b1], [xb, y_b1], [xb, wc], [0, wc]], dtype=float)
        else:
            extra = lb * w_b + (y_b0 - wc) * wc
            la = _snap((target - end_area - extra) / w_a - 2 * t_out)
            la = max(la, _snap(d_w + d_e + wc + 2 * t_c + 5.0))
            lo_x = d_w + t_c + 0.5
            hi_x = la - wc - t_c - d_e - 0.5
            xb = _snap(rng.uniform(lo_x, max(lo_x, hi_x)))
            corridors += [(0.0, 0.0, la, wc), (xb, wc, xb + wc, y_b1)]
            rows.append(_Row("NW", "x", 0.0, xb - t_c, wc + t_c, +1, d_n, t_c))
            rows.append(_Row("NE", "x", xb + wc + t_c, la, wc + t_c, +1, d_n, t_c))
            rows.append(_Row("W", "y", y_b0, y_b1, xb - t_c, -1, d_w, t_c))
            rows.append(_Row("E", "y", y_b0, y_b1, xb + wc + t_c, +1, d_e, t_c))
            poly = np.array(
                [[0, 0], [la, 0], [la, wc], [xb + wc, wc], [xb + wc, y_b1], [xb, y_b1], [xb, wc], [0, wc]],
                dtype=float,
            )
    south = _Row("S", "x", 0.0, la, -t_c, -1, d_s, t_c, ev_end=str(rng.choice(["start", "end"])))
    rows.insert(0, south)

    # the rooms every floor has, spread over the rows (and the end room)
    pool = ["MR", "KT", "1PO", "LARGE"] + (["LR"] if rng.random() < 0.4 else [])
    end_code = None
    if has_end:
        end_code = str(rng.choice(["KT", "MR", "LR"], p=[0.4, 0.35, 0.25]))
        if end_code in pool:
            pool.remove(end_code)
    lengths = np.array([r.length - (ev_w if r.ev_end else 0.0) for r in rows])
    for code in pool:
        for _ in range(20):
            i = int(rng.choice(len(rows), p=lengths / lengths.sum()))
            need = sum(
                max(_ROW_CODES[c][1][0], _ROW_CODES[c][0][0] / rows[i].depth) + t_in for c in rows[i].must + [code]
            )
            if need <= lengths[i]:
                rows[i].must.append(code)
                break
        else:
            raise RuntimeError("could not place the required rooms")  # pragma: no cover

    spaces: list[_Space] = []
    for row in rows:
        s = row.s0
        for code, width in _fill_row(row, t_in, rng, ev_w):
            a, b = _snap(s), min(_snap(s + width), _snap(row.s1))
            depth = ev_d if code == "EV" else row.depth
            if code == "LARGE":
                code = _large_code((b - a) * depth)
            spaces.append(_Space(code, row.axis, a, b, row.face, row.sign, depth, row.wall))
            s = b + t_in
    if has_end:
        spaces.append(
            _Space(end_code, "y", _snap(-t_c - end_lo), _snap(wc + t_c + end_hi), -t_c, -1, end_d, t_c, end=True)
        )

    # doors: 0.8-1.0 m, near one end of the door wall (most offices) or centred
    for sp in spaces:
        w = _snap(rng.uniform(0.8, 1.0))
        lo, hi = sp.a + 0.12, sp.b - 0.12 - w
        if sp.code == "EV" or sp.end:
            if sp.end:  # the end room: its door in the corridor's end wall
                lo, hi = 0.1, wc - 0.1 - w
            c = 0.5 * (lo + hi)
            d0 = _snap(c + float(rng.uniform(-0.2, 0.2)) * (hi > lo + 0.4))
        elif rng.random() < 0.75:
            off = float(rng.uniform(0.15, 0.45))
            d0 = _snap(lo + off if rng.random() < 0.5 else hi - off)
        else:
            d0 = _snap(0.5 * (lo + hi))
        d0 = min(max(d0, _snap(lo)), _snap(hi))
        sp.door = (d0, _snap(d0 + w))
        sp.dw_ext = _snap(rng.uniform(0.32, 0.45))

    footprint = [(x0 - t_out, y0 - t_out, x1 + t_out, y1 + t_out) for x0, y0, x1, y1 in corridors]
    footprint += [
        (r[0] - t_out, r[1] - t_out, r[2] + t_out, r[3] + t_out) for r in (sp.interior for sp in spaces)
    ]
    area = union_area(footprint)
    x_start = _snap(rng.uniform(1.0, max(1.0, min(4.0, la / 3))))
    return _Layout(kind, corridors, poly, spaces, footprint, (x_start, _snap(wc / 2), 0.0), wc, area)


def _corridor_cabinets(lay: _Layout, rng: np.random.Generator) -> list[tuple]:
    """Cabinets against the corridor walls, clear of doorways, junctions and each other."""
    out: list[Rect] = []
    doors = [sp.dw_rect for sp in lay.spaces]
    (ax0, ay0, ax1, ay1) = lay.corridors[0]
    walls = [("x", ay0, +1, ax0, ax1), ("x", ay1, -1, ax0, ax1)]
    if len(lay.corridors) > 1:
        bx0, by0, bx1, by1 = lay.corridors[1]
        walls += [("y", bx0, +1, max(by0, ay1), by1), ("y", bx1, -1, max(by0, ay1), by1)]
    # keep the junction of the corridors clear
    blocked = [(r[0] - 0.8, ay0 - 0.1, r[2] + 0.8, ay1 + 0.8) for r in lay.corridors[1:]]
    for axis, face, sign, s0, s1 in walls:
        n = int(rng.poisson((s1 - s0) / 7.0))
        for _ in range(n):
            length = _snap(rng.uniform(0.8, 1.4))
            depth = _snap(rng.uniform(0.4, 0.5))
            s = _snap(rng.uniform(s0 + 0.3, max(s0 + 0.3, s1 - 0.3 - length)))
            p0, p1 = sorted((face, face + sign * depth))
            r = (s, p0, s + length, p1) if axis == "x" else (p0, s, p1, s + length)
            gap_r = (r[0] - 0.4, r[1] - 0.4, r[2] + 0.4, r[3] + 0.4)
            if any(rects_overlap(gap_r, d) for d in doors) or any(rects_overlap(r, b) for b in blocked):
                continue
            # at most one cabinet across the corridor at any place, with room to pass
            across = (r[0] - 1.0, r[1] - 3.0, r[2] + 1.0, r[3] + 3.0) if axis == "x" else (
                r[0] - 3.0, r[1] - 1.0, r[2] + 3.0, r[3] + 1.0)
            if any(rects_overlap(across, o) for o in out):
                continue
            out.append(r)
    return [("rect", r) for r in out]


def generated_office_floor(
    seed: int = 0,
    *,
    resolution: float = 0.02,
    floor: int | str = 1,
    robot_radius: float = ROBOT_RADIUS_M,
    furniture: bool = True,
    name: str | None = None,
) -> World:
    """A seeded office floor like the COLD-Stockholm floors.

    The floor has a corridor spine 1.6-2.2 m wide (straight, or with an L or a T branch) with
    rooms about 4-5.6 m deep on both sides; every room opens onto the corridor through one
    doorway 0.8-1.0 m wide in a wall 0.12-0.2 m thick. Room ids follow COLD,
    ``<floor>-<CODE>-<n>``: ``CR`` the corridor (one polygon), ``1PO`` small offices
    (8-14 m^2), ``2PO`` / ``MPO`` / ``LO`` large offices (15-30 m^2), at least one ``MR``, one
    ``KT``, exactly one ``EV`` (a shallow room at an end of a row), sometimes an ``LR``, and
    one ``DW`` polygon per doorway, straddling the wall (it overlaps the corridor and the room,
    like COLD's). Furniture is drawn as occupied cells; furniture that would cut a room off
    from its doorway for a robot of ``robot_radius`` is left out. Outside the building the map
    is UNKNOWN, inside it FREE or OCCUPIED.

    Args:
        seed: the layout's seed (``np.random.default_rng(seed)``); the same seed gives the
            same floor at the same resolution.
        resolution: cell size [m/cell], in (0, 0.2].
        floor: the floor number used in room ids (the elevator too, unlike COLD's shared
            ``0-EV-1``).
        robot_radius: radius [m] of the robot every room must be reachable for.
        furniture: whether to furnish the rooms and the corridor.
        name: the world's name (default ``generated:<seed>``).

    Returns:
        A :class:`World` whose ``meta`` holds ``seed``, ``floor``, ``layout`` ('straight',
        'L' or 'T'), ``corridor_width`` [m], ``floor_area_m2`` (cells inside the outer walls),
        ``doorways`` (list of dicts: ``id``, ``room``, ``centre`` (x, y) [m] in the middle of the
        opening, ``width`` [m], ``wall_thickness`` [m], ``normal`` (unit vector from the corridor
        into the room)), ``door_centres`` (N, 2) [m], ``start_pose`` (a :class:`Pose2D` on
        the corridor's centre line), ``route`` (M, 2) [m] (waypoints from the start through
        every doorway into every room and back, each where a robot of ``robot_radius`` fits)
        and ``robot_radius``.

    Raises:
        InvalidInputError: a negative or non-integer seed, or a resolution outside (0, 0.2].

    Examples:
        >>> w = generated_office_floor(0, resolution=0.05)
        >>> 300 <= w.meta["floor_area_m2"] <= 450
        True
        >>> {"CR", "DW", "1PO", "MR", "KT", "EV"} <= {r.code for r in w.rooms}
        True
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InvalidInputError(f"seed must be a non-negative integer, got {seed!r}")
    res = float(resolution)
    if not (math.isfinite(res) and 0 < res <= 0.2):
        raise InvalidInputError(f"resolution must be in (0, 0.2] m/cell, got {resolution!r}")
    if not (math.isfinite(float(robot_radius)) and 0 <= float(robot_radius) < 0.4):
        raise InvalidInputError(f"robot_radius must be in [0, 0.4) m, got {robot_radius!r}")
    seed = int(seed)
    rng = np.random.default_rng(seed)
    lo_a, hi_a = FLOOR_AREA_RANGE
    for _ in range(100):
        lay = _layout(rng)
        if lo_a + 10.0 <= lay.area <= hi_a - 10.0:
            break
    else:  # pragma: no cover - the area target is well inside the range
        raise RuntimeError(f"seed {seed}: no layout within {FLOOR_AREA_RANGE} m^2")

    # ids, COLD style, numbered per code in placement order
    counts: dict[str, int] = {}

    def new_id(code: str) -> str:
        counts[code] = counts.get(code, 0) + 1
        return f"{floor}-{code}-{counts[code]}"

    cr_id = new_id("CR")
    for sp in lay.spaces:
        sp.id = new_id(sp.code)

    xs = [r[0] for r in lay.footprint] + [r[2] for r in lay.footprint]
    ys = [r[1] for r in lay.footprint] + [r[3] for r in lay.footprint]
    raster = Raster((min(xs), min(ys), max(xs), max(ys)), res, margin=0.5)
    for r in lay.footprint:
        raster.rect(r, OCCUPIED)
    for r in lay.corridors:
        raster.rect(r, FREE)
    for sp in lay.spaces:
        raster.rect(sp.interior, FREE)
        raster.rect(sp.opening, FREE)

    if furniture:
        for it in _corridor_cabinets(lay, rng):
            raster.item(it)
        for sp in lay.spaces:
            items = furnish(sp, rng)
            for it in items:
                raster.item(it)
            # leave out the last pieces while they cut the room off from its doorway
            while items and not _room_reachable(raster, sp, robot_radius, 0.9):
                items.pop()
                raster.rect(sp.interior, FREE)
                for it in items:
                    raster.item(it)
            sp.items = items

    grid = OccupancyMap(raster.cells, res, raster.origin, name=name or f"generated:{seed}")
    rooms: list[Room] = [Room(cr_id, "CR", lay.corridor_poly)]
    rooms += [Room(sp.id, sp.code, rect_polygon(sp.interior)) for sp in lay.spaces]
    doorways = []
    for sp in lay.spaces:
        dw_id = new_id("DW")
        rooms.append(Room(dw_id, "DW", rect_polygon(sp.dw_rect)))
        doorways.append(
            {
                "id": dw_id,
                "room": sp.id,
                "centre": tuple(round(v, 6) for v in sp.door_centre),
                "width": round(sp.door[1] - sp.door[0], 6),
                "wall_thickness": sp.wall,
                "normal": sp.normal,
            }
        )

    # the route: from the start along the corridor, into each room and back
    wc = lay.wc
    ax1 = lay.corridors[0][2]

    def corridor_point(sp: _Space) -> tuple[float, float]:
        mid = 0.5 * (sp.door[0] + sp.door[1]) - sp.a
        back = 0.6 if sp.end else wc / 2
        return sp.world_xy(mid, -sp.wall - back)

    def order_key(sp: _Space) -> tuple[float, float]:
        cx, cy = sp.door_centre
        if sp.axis == "x" or sp.end:
            return (-1.0 if sp.end else cx, 0.0)
        xb = lay.corridors[1][0]
        return (xb + wc / 2 if xb + wc < ax1 - 1e-6 else ax1, cy)

    sx, sy, sth = lay.start
    route = [(sx, sy)]
    for sp in sorted(lay.spaces, key=order_key):
        mid = 0.5 * (sp.door[0] + sp.door[1]) - sp.a
        cp = corridor_point(sp)
        route += [cp, sp.world_xy(mid, 0.7), cp]
    meta = {
        "seed": seed,
        "floor": str(floor),
        "layout": lay.kind,
        "resolution": res,
        "corridor_width": wc,
        "floor_area_m2": float((raster.cells != UNKNOWN).sum() * res * res),
        "doorways": doorways,
        "door_centres": np.array([d["centre"] for d in doorways], dtype=float),
        "start_pose": Pose2D(sx, sy, sth),
        "route": np.round(np.array(route, dtype=float), 6),
        "robot_radius": float(robot_radius),
    }
    return World(name or f"generated:{seed}", grid, tuple(rooms), meta)
