"""A catalogue of tiny named worlds with known answers, for tests of every layer.

The tiny worlds (:data:`TINY_WORLDS`, :func:`tiny_world`) are a few metres across, with walls on
cell boundaries, and carry their known answers in ``World.meta["known"]`` (wall distances along
headings from the start, points visible or hidden from the start, door centre and width,
whether a path exists).

Examples:
    >>> w = tiny_world("empty_room")
    >>> w.meta["known"]["ranges_from_start"][0]
    (0.0, 2.0)
    >>> w.map.state_at(np.array([[2.2, 1.7], [4.25, 1.7]])).tolist()  # free centre, east wall
    [0, 1]
"""

from __future__ import annotations

import math

import numpy as np

from dashkb.errors import WorldNotFoundError
from dashkb.perception.maps import FREE, OCCUPIED, OccupancyMap
from dashkb.perception.raster import Raster, Rect, rect_polygon
from dashkb.perception.sensors import Pose2D
from dashkb.perception.world import Room, World

__all__ = ["TINY_WORLDS", "tiny_world"]

#: The tiny named worlds: name -> one-line description. Build one with :func:`tiny_world`.
TINY_WORLDS: dict[str, str] = {
    "empty_room": "a 4 x 3 m room, 0.1 m walls all round, start at the centre; known wall distances",
    "corridor": "a straight corridor 10 m long and 1.8 m wide, closed at both ends",
    "two_rooms": "a 4 x 3 m room and a 3 x 3 m room joined by one 0.9 m doorway (labelled DW)",
    "pillar": "a 6 x 4 m room with a 0.6 m square pillar; a point behind it is in its shadow",
    "wall_behind": "two rooms side by side with no opening; the other room is invisible from the start",
    "blocked_door": "two_rooms with a box closing the doorway on the far side: no path",
    "l_corridor": "an L-shaped corridor 1.6 m wide; the far end is hidden behind the corner",
    "office_corridor": "a corridor with one small office (1PO) and its doorway, with a desk",
}

_TINY_RES = 0.05
_TINY_WALL = 0.1
_TINY_MARGIN = 0.1


def _tiny_build(
    name: str,
    size: tuple[float, float],
    spaces: list[Rect],
    *,
    openings: list[Rect] = (),
    obstacles: list[Rect] = (),
    rooms: list[Room] = (),
    start: tuple[float, float, float],
    known: dict,
    doorways: list[dict] = (),
) -> World:
    """A tiny world: walls (0.1 m) around each free space, openings carved, obstacles added."""
    raster = Raster((0.0, 0.0, size[0], size[1]), _TINY_RES, margin=0.0)
    w = _TINY_WALL
    for x0, y0, x1, y1 in spaces:
        raster.rect((x0 - w, y0 - w, x1 + w, y1 + w), OCCUPIED)
    for r in spaces:
        raster.rect(r, FREE)
    for r in openings:
        raster.rect(r, FREE)
    for r in obstacles:
        raster.rect(r, OCCUPIED)
    grid = OccupancyMap(raster.cells, _TINY_RES, raster.origin, name=f"tiny:{name}")
    meta = {
        "description": TINY_WORLDS[name],
        "resolution": _TINY_RES,
        "start_pose": Pose2D(*start),
        "known": known,
        "doorways": list(doorways),
    }
    return World(f"tiny:{name}", grid, tuple(rooms), meta)


def _tiny_empty_room() -> World:
    interior = (0.2, 0.2, 4.2, 3.2)
    known = {
        "interior": interior,
        "n_rooms": 1,
        "ranges_from_start": (
            (0.0, 2.0),
            (math.pi / 2, 1.5),
            (math.pi, 2.0),
            (-math.pi / 2, 1.5),
            (math.atan2(1.5, 2.0), 2.5),  # to the north-east corner
        ),
        "free_cells": 80 * 60,
        "area_m2": 12.0,
        "visible_from_start": ((0.3, 0.3), (4.1, 3.1), (0.3, 3.1), (4.1, 0.3)),
        "hidden_from_start": (),
        "all_free_cells_visible_from_start": True,
    }
    return _tiny_build(
        "empty_room", (4.4, 3.4), [interior], rooms=[Room("1-1PO-1", "1PO", rect_polygon(interior))],
        start=(2.2, 1.7, 0.0), known=known,
    )


def _tiny_corridor() -> World:
    interior = (0.2, 0.2, 10.2, 2.0)
    known = {
        "interior": interior,
        "width": 1.8,
        "length": 10.0,
        "n_rooms": 1,
        "ranges_from_start": ((0.0, 9.5), (math.pi / 2, 0.9), (math.pi, 0.5), (-math.pi / 2, 0.9)),
        "visible_from_start": ((10.1, 1.1), (10.1, 0.3), (10.1, 1.9)),
        "hidden_from_start": (),
    }
    return _tiny_build(
        "corridor", (10.4, 2.2), [interior], rooms=[Room("1-CR-1", "CR", rect_polygon(interior))],
        start=(0.7, 1.1, 0.0), known=known,
    )


def _two_rooms_parts():
    a = (0.2, 0.2, 4.2, 3.2)
    b = (4.3, 0.2, 7.3, 3.2)
    opening = (4.2, 1.25, 4.3, 2.15)
    dw = (3.85, 1.25, 4.65, 2.15)
    rooms = [
        Room("1-1PO-1", "1PO", rect_polygon(a)),
        Room("1-2PO-1", "2PO", rect_polygon(b)),
        Room("1-DW-1", "DW", rect_polygon(dw)),
    ]
    doorway = {
        "id": "1-DW-1", "room": "1-2PO-1", "centre": (4.25, 1.7), "width": 0.9,
        "wall_thickness": 0.1, "normal": (1.0, 0.0),
    }
    return a, b, opening, rooms, doorway


def _tiny_two_rooms() -> World:
    a, b, opening, rooms, doorway = _two_rooms_parts()
    known = {
        "n_rooms": 2,
        "door_centre": (4.25, 1.7),
        "door_width": 0.9,
        "wall_thickness": 0.1,
        "ranges_from_start": ((0.0, 5.1), (math.pi / 2, 1.5), (math.pi, 2.0), (-math.pi / 2, 1.5)),
        "goal": (5.8, 1.7),
        "path_exists": True,
        "shortest_path_length": 3.6,  # straight through the doorway
        "visible_from_start": ((6.8, 1.7), (5.8, 2.0)),
        "hidden_from_start": ((5.0, 0.4), (5.0, 3.0)),
    }
    return _tiny_build(
        "two_rooms", (7.5, 3.4), [a, b], openings=[opening], rooms=rooms,
        start=(2.2, 1.7, 0.0), known=known, doorways=[doorway],
    )


def _tiny_pillar() -> World:
    interior = (0.2, 0.2, 6.2, 4.2)
    pillar = (2.9, 1.9, 3.5, 2.5)
    known = {
        "interior": interior,
        "pillar": pillar,
        "n_rooms": 1,
        "ranges_from_start": ((0.0, 1.7), (math.pi / 2, 2.0), (math.pi, 1.0), (-math.pi / 2, 2.0)),
        "shadow_half_angle": math.atan2(0.3, 1.7),  # seen from the start, about its heading 0
        "visible_from_start": ((5.2, 3.8), (5.2, 0.6), (2.0, 2.2)),
        "hidden_from_start": ((5.2, 2.2), (4.0, 2.2), (6.1, 2.5)),
    }
    return _tiny_build(
        "pillar", (6.4, 4.4), [interior], obstacles=[pillar],
        rooms=[Room("1-LO-1", "LO", rect_polygon(interior))], start=(1.2, 2.2, 0.0), known=known,
    )


def _tiny_wall_behind() -> World:
    a = (0.2, 0.2, 4.2, 3.2)
    b = (4.4, 0.2, 7.4, 3.2)  # a 0.2 m wall between them, x in [4.2, 4.4]
    known = {
        "n_rooms": 2,
        "wall_thickness": 0.2,
        "ranges_from_start": ((0.0, 2.0), (math.pi / 2, 1.5), (math.pi, 2.0), (-math.pi / 2, 1.5)),
        "hidden_room": "1-1PO-2",
        "goal": (5.9, 1.7),
        "path_exists": False,
        "visible_from_start": ((4.1, 1.7), (0.3, 0.3)),
        "hidden_from_start": ((5.9, 1.7), (4.5, 0.3), (7.3, 3.1)),
    }
    rooms = [Room("1-1PO-1", "1PO", rect_polygon(a)), Room("1-1PO-2", "1PO", rect_polygon(b))]
    return _tiny_build("wall_behind", (7.6, 3.4), [a, b], rooms=rooms, start=(2.2, 1.7, 0.0), known=known)


def _tiny_blocked_door() -> World:
    a, b, opening, rooms, doorway = _two_rooms_parts()
    box = (4.3, 1.05, 4.8, 2.35)  # against the wall on room B's side, 0.2 m past each jamb
    known = {
        "n_rooms": 2,
        "door_centre": (4.25, 1.7),
        "door_width": 0.9,
        "obstacle": box,
        "ranges_from_start": ((0.0, 2.1), (math.pi / 2, 1.5), (math.pi, 2.0), (-math.pi / 2, 1.5)),
        "goal": (5.8, 1.7),
        "path_exists": False,
        "visible_from_start": ((4.25, 1.7),),
        "hidden_from_start": ((5.8, 1.7), (6.8, 1.7)),
    }
    return _tiny_build(
        "blocked_door", (7.5, 3.4), [a, b], openings=[opening], obstacles=[box], rooms=rooms,
        start=(2.2, 1.7, 0.0), known=known, doorways=[doorway],
    )


def _tiny_l_corridor() -> World:
    h = (0.2, 0.2, 6.2, 1.8)
    v = (4.6, 0.2, 6.2, 6.2)
    poly = np.array([[0.2, 0.2], [6.2, 0.2], [6.2, 6.2], [4.6, 6.2], [4.6, 1.8], [0.2, 1.8]])
    known = {
        "width": 1.6,
        "n_rooms": 1,
        "ranges_from_start": ((0.0, 5.2), (math.pi / 2, 0.8), (math.pi, 0.8), (-math.pi / 2, 0.8)),
        "goal": (5.4, 5.4),
        "inner_corner": (4.6, 1.8),
        "path_exists": True,
        # a point robot's shortest path: start -> inner corner -> goal
        "shortest_path_length": 2 * math.hypot(3.6, 0.8),
        "visible_from_start": ((6.1, 1.0), (5.4, 1.7)),
        "hidden_from_start": ((5.4, 5.4), (4.7, 6.1)),
    }
    return _tiny_build(
        "l_corridor", (6.4, 6.4), [h, v], rooms=[Room("1-CR-1", "CR", poly)], start=(1.0, 1.0, 0.0), known=known,
    )


def _tiny_office_corridor() -> World:
    cr = (0.2, 0.2, 8.2, 2.0)
    office = (2.0, 2.1, 4.6, 6.6)  # 2.6 x 4.5 m = 11.7 m^2, a 0.1 m wall at y in [2.0, 2.1]
    opening = (2.2, 2.0, 3.1, 2.1)
    dw = (2.2, 1.65, 3.1, 2.45)
    desk = (3.0, 5.85, 4.6, 6.6)
    rooms = [
        Room("1-CR-1", "CR", rect_polygon(cr)),
        Room("1-1PO-1", "1PO", rect_polygon(office)),
        Room("1-DW-1", "DW", rect_polygon(dw)),
    ]
    doorway = {
        "id": "1-DW-1", "room": "1-1PO-1", "centre": (2.65, 2.05), "width": 0.9,
        "wall_thickness": 0.1, "normal": (0.0, 1.0),
    }
    known = {
        "n_rooms": 2,
        "codes": ("CR", "1PO", "DW"),
        "door_centre": (2.65, 2.05),
        "door_width": 0.9,
        "office_area_m2": 11.7,
        "desk": desk,
        "ranges_from_start": ((0.0, 6.7), (math.pi / 2, 0.9), (math.pi, 1.3), (-math.pi / 2, 0.9)),
        "goal": (2.65, 4.0),
        "path_exists": True,
        "visible_from_start": ((7.0, 1.1), (4.0, 4.0)),
        "hidden_from_start": ((2.1, 6.0), (4.5, 2.3)),
    }
    return _tiny_build(
        "office_corridor", (8.4, 6.8), [cr, office], openings=[opening], obstacles=[desk], rooms=rooms,
        start=(1.5, 1.1, 0.0), known=known, doorways=[doorway],
    )


_TINY_BUILDERS = {
    "empty_room": _tiny_empty_room,
    "corridor": _tiny_corridor,
    "two_rooms": _tiny_two_rooms,
    "pillar": _tiny_pillar,
    "wall_behind": _tiny_wall_behind,
    "blocked_door": _tiny_blocked_door,
    "l_corridor": _tiny_l_corridor,
    "office_corridor": _tiny_office_corridor,
}


def tiny_world(name: str) -> World:
    """One of the tiny named worlds of :data:`TINY_WORLDS`, built fresh.

    Every tiny world has 0.05 m cells, 0.1 m walls on cell boundaries (unless its facts say
    otherwise), UNKNOWN outside, a ``meta["start_pose"]`` and its known answers in
    ``meta["known"]``: ``ranges_from_start`` ((heading [rad], distance [m]) pairs from the
    start position to the first obstacle face; headings are absolute), ``visible_from_start``
    and ``hidden_from_start`` (points (x, y) [m] in free cells whose straight line from the
    start is clear or blocked), ``n_rooms`` (rooms, not counting doorways), and per world
    ``door_centre`` / ``door_width`` [m], ``goal``, ``path_exists``, ``shortest_path_length``
    [m] (a point robot's), ``width`` [m] of corridors, ``pillar`` / ``obstacle`` rectangles
    (x0, y0, x1, y1) [m].

    Raises:
        WorldNotFoundError: an unknown name (the message lists the known names).

    Examples:
        >>> tiny_world("corridor").meta["known"]["width"]
        1.8
    """
    builder = _TINY_BUILDERS.get(name) if isinstance(name, str) else None
    if builder is None:
        raise WorldNotFoundError(f"unknown tiny world {name!r}; known: {', '.join(sorted(TINY_WORLDS))}")
    return builder()
