"""Synthetic planning views: office-like floors of lattice places, for tests and benchmarks.

:func:`office_view` lays out a floor on the 0.8 m lattice: blocks of two rows of rooms on
either side of a corridor (2 places wide), rooms of ``side x side`` places separated by walls
(one lattice column without places), each joined to the corridor by one doorway place, and a
spine corridor joining the blocks. Paths join 8-neighbouring places, except across walls.
The semantics mimic the DGSM's: known rooms (small / large offices) have place distributions
peaked at their category, novel rooms (meeting rooms, kitchens) have flat distributions and
mostly novel places, the corridor is ``corridor``, doorways ``doorway``. A share of the rooms is
still unexplored: their doorway is known and the three places behind it are placeholders whose
expected categories lean to the room's true category. The far end of each block's corridor is
unexplored too.

:func:`two_room_view` is the tiny named world of the tests: two 3 x 3 rooms joined by a doorway.

Examples:
    >>> v = office_view(100, rng=0)
    >>> 80 <= v.n_nodes <= 160, v.is_placeholder(v.robot)
    (True, False)
"""

from __future__ import annotations

import math

import numpy as np

from dashkb.errors import InvalidInputError
from dashkb.planning.view import PlanningView, RoomFacts, planning_view

__all__ = ["office_view", "two_room_view", "KNOWN", "SPACING"]

#: The DGSM's known classes.
KNOWN = ("corridor", "doorway", "small_office", "large_office")
#: Lattice spacing [m].
SPACING = 0.8

_NEIGHBOURS = [(1, 0), (1, 1), (0, 1), (-1, 1)]


def _peaked(rng, k: int, top: int, p_top: float) -> np.ndarray:
    rest = rng.dirichlet(np.ones(k - 1)) * (1.0 - p_top)
    out = np.insert(rest, top, p_top)
    return out / out.sum()


def office_view(n_places: int, *, side: int | None = None, unexplored: float = 0.2,
                novel_share: float = 0.25, rng: np.random.Generator | int | None = None) -> PlanningView:
    """A synthetic office floor of about ``n_places`` nodes (see the module docstring).

    Args:
        n_places: the approximate number of nodes (places and placeholders), >= 30.
        side: places per room side (default 3 below 300 nodes, else 5).
        unexplored: the share of rooms still behind placeholders.
        novel_share: the share of rooms of a novel category (meeting room or kitchen).
        rng: randomness (``np.random.Generator``, a seed, or None).
    """
    if int(n_places) < 30:
        raise InvalidInputError(f"n_places must be >= 30, got {n_places!r}")
    rng = np.random.default_rng(rng)
    side = side or (3 if n_places < 300 else 5)
    ch = 2  # corridor height
    per_column = 2 * (side * side + 1) + ch * (side + 1) - 2 * unexplored * (side * side - 3)
    columns = max(1, round(n_places / per_column))
    blocks = max(1, round(math.sqrt(columns / 4)))
    per_block = max(1, math.ceil(columns / blocks))
    block_h = 2 * side + 2 + ch + 1
    width = per_block * (side + 1)

    cells: dict[tuple[int, int], tuple[str, int]] = {}  # (i, j) -> (kind, room index or -1)
    room_kind: list[str] = []
    room_cells: list[list[tuple[int, int]]] = []
    doors: list[tuple[int, int]] = []
    corridor_rows = []
    for b in range(blocks):
        y0 = b * block_h
        crow = [y0 + side + 1 + r for r in range(ch)]
        corridor_rows.append(crow)
        for i in range(-2, width):
            for j in crow:
                cells[(i, j)] = ("corridor", -1)
        for k in range(per_block):
            x0 = 1 + k * (side + 1)
            for lower in (True, False):
                ys = range(y0, y0 + side) if lower else range(crow[-1] + 2, crow[-1] + 2 + side)
                dj = y0 + side if lower else crow[-1] + 1
                idx = len(room_kind)
                room_kind.append("")
                room_cells.append([(x0 + di, y) for y in ys for di in range(side)])
                doors.append((x0 + side // 2, dj))
                for c in room_cells[-1]:
                    cells[c] = ("room", idx)
                cells[doors[-1]] = ("doorway", idx)
    top = corridor_rows[-1][-1]
    for i in (-2, -1):
        for j in range(corridor_rows[0][0], top + 1):
            cells.setdefault((i, j), ("corridor", -1))

    n_rooms = len(room_kind)
    kinds = rng.choice(["small_office", "large_office", "meeting_room", "kitchen"], size=n_rooms,
                       p=[(1 - novel_share) * 0.6, (1 - novel_share) * 0.4, novel_share / 2, novel_share / 2])
    hidden = set(rng.choice(n_rooms, size=int(round(unexplored * n_rooms)), replace=False).tolist())
    # placeholders: the 3 cells behind a hidden room's door; the rest of a hidden room is unknown
    holder_cells: dict[tuple[int, int], int] = {}
    for r in hidden:
        di, dj = doors[r]
        inner = dj - 1 if cells.get((di, dj - 1), ("", -2))[1] == r else dj + 1
        for c in ((di - 1, inner), (di, inner), (di + 1, inner)):
            if cells.get(c, ("", -1))[1] == r:
                holder_cells[c] = r
    for crow in corridor_rows:
        for j in crow:
            holder_cells[(width - 1, j)] = -1
    keep = {c: v for c, v in cells.items()
            if not (v[0] == "room" and v[1] in hidden and c not in holder_cells)}

    order = sorted(keep, key=lambda c: (c[1], c[0]))
    ids = {c: i for i, c in enumerate(order)}
    places, holders = {}, {}
    for c in order:
        xy = (c[0] * SPACING, c[1] * SPACING)
        (holders if c in holder_cells else places)[ids[c]] = xy
    paths = []
    for c in order:
        for di, dj in _NEIGHBOURS:
            d = (c[0] + di, c[1] + dj)
            if d not in keep:
                continue
            (ka, ra), (kb, rb) = keep[c], keep[d]
            if ka != "doorway" and kb != "doorway" and (ka != kb or ra != rb):
                continue
            if ka == "doorway" and kb == "doorway":
                continue
            diag = di != 0 and dj != 0
            if "doorway" in (ka, kb):
                p = rng.uniform(0.5, 0.9)
            else:
                p = rng.uniform(0.8, 1.0) if not diag else rng.uniform(0.7, 0.95)
            length = SPACING * math.hypot(di, dj) * rng.uniform(1.0, 1.1)
            paths.append((ids[c], ids[d], float(p), float(length)))

    cats, novel, rooms, exp = {}, set(), [], {}
    corridor_places = []
    for c in order:
        n = ids[c]
        kind, r = keep[c]
        if n in holders:
            truth = "corridor" if r < 0 else kinds[r]
            t = KNOWN.index(truth) if truth in KNOWN else int(rng.integers(2, 4))
            p_top = rng.uniform(0.4, 0.8) if truth in KNOWN else rng.uniform(0.3, 0.5)
            exp[n] = dict(zip(KNOWN, _peaked(rng, 4, t, p_top).tolist()))
            continue
        if kind == "corridor":
            cats[n] = dict(zip(KNOWN, _peaked(rng, 4, 0, rng.uniform(0.7, 0.95)).tolist()))
            corridor_places.append(n)
        elif kind == "doorway":
            cats[n] = dict(zip(KNOWN, _peaked(rng, 4, 1, rng.uniform(0.6, 0.9)).tolist()))
        else:
            truth = kinds[r]
            if truth in KNOWN:
                cats[n] = dict(zip(KNOWN, _peaked(rng, 4, KNOWN.index(truth), rng.uniform(0.6, 0.95)).tolist()))
            else:
                cats[n] = dict(zip(KNOWN, rng.dirichlet(np.ones(4)).tolist()))
                if rng.random() < 0.8:
                    novel.add(n)
    for r in range(n_rooms):
        if r in hidden:
            continue
        members = tuple(ids[c] for c in room_cells[r])
        mean = np.mean([[cats[m][k] for k in KNOWN] for m in members], axis=0)
        is_novel = sum(m in novel for m in members) > len(members) / 2
        rooms.append(RoomFacts(min(members), members, dict(zip(KNOWN, mean.tolist())), is_novel))
    mean = np.mean([[cats[m][k] for k in KNOWN] for m in corridor_places], axis=0)
    rooms.append(RoomFacts(min(corridor_places), tuple(corridor_places), dict(zip(KNOWN, mean.tolist()))))
    robot = ids[(-2, corridor_rows[0][0])]
    answers = {"meeting_room": 0.4, "kitchen": 0.3, "bathroom": 0.15, "elevator": 0.15}
    return planning_view(places=places, placeholders=holders, paths=paths, robot=robot, categories=cats,
                         novel=novel, rooms=rooms, expectations=exp, novel_answers=answers)


def two_room_view(*, placeholder: bool = True) -> PlanningView:
    """Two 3 x 3 rooms (a small office, ids 0-8, and a large office, ids 10-18) joined through
    doorway place 9; the robot is at place 0 (the small office's lower-left corner); with
    ``placeholder``, placeholder 19 beyond the large office expects a kitchen (P = 0.6).

    Lattice (x right, y up; spacing 0.8 m)::

        6 7 8   16 17 18
        3 4 5 9 13 14 15 19
        0 1 2   10 11 12
    """
    places, paths = {}, []
    for r, x0, base in ((0, 0, 0), (1, 4, 10)):
        for j in range(3):
            for i in range(3):
                places[base + 3 * j + i] = ((x0 + i) * SPACING, j * SPACING)
        for j in range(3):
            for i in range(3):
                a = base + 3 * j + i
                for di, dj in _NEIGHBOURS:
                    ii, jj = i + di, j + dj
                    if 0 <= ii < 3 and 0 <= jj < 3:
                        b = base + 3 * jj + ii
                        diag = di != 0 and dj != 0
                        paths.append((a, b, 0.9 if not diag else 0.8, SPACING * math.hypot(di, dj)))
    places[9] = (3 * SPACING, SPACING)
    paths += [(5, 9, 0.7, SPACING), (9, 13, 0.7, SPACING)]
    holders = {}
    exp = {}
    if placeholder:
        holders[19] = (7 * SPACING, SPACING)
        paths.append((15, 19, 0.8, SPACING))
        exp[19] = {"kitchen": 0.6, "small_office": 0.3}
    so = {"small_office": 0.8, "large_office": 0.1, "corridor": 0.05, "doorway": 0.05}
    lo = {"large_office": 0.7, "small_office": 0.2, "corridor": 0.05, "doorway": 0.05}
    cats = {p: (so if p < 9 else lo) for p in places if p != 9}
    cats[9] = {"doorway": 0.9, "corridor": 0.1}
    rooms = [RoomFacts(0, tuple(range(9)), so), RoomFacts(10, tuple(range(10, 19)), lo)]
    return planning_view(places=places, placeholders=holders, paths=paths, robot=0, categories=cats,
                         rooms=rooms, expectations=exp, novel_answers={})
