"""Worlds: an occupancy map with labelled room polygons, and worlds by name.

A :class:`World` is what the simulator drives through and what figures draw: a map, the rooms
annotated on it (each a polygon with a category code such as the COLD codes ``1PO``, ``CR``,
``DW``), and a name. The COLD loaders and the generated worlds return this same type.

World names, one syntax for every command that takes a world (see :func:`world_from_name`):

* ``generated`` or ``generated:SEED``: a seeded generated office floor;
* ``tiny:NAME``: one of the tiny named worlds with known answers (tests and examples);
* ``cold:stockholm-N``: COLD-Stockholm floor N, under ``data_dir`` (``--data DIR``, else
  ``$DASHKB_DATA``, else ``../shared/data``);
* a path to a ``map.yaml``, with an optional ``labels.json`` (COLD room format) beside it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dashkb.errors import InvalidInputError, WorldNotFoundError
from dashkb.perception.maps import OccupancyMap

__all__ = ["Room", "World", "world_from_name", "room_code_from_id"]


def room_code_from_id(room_id: str) -> str:
    """The category code of a COLD-style room id ``<floor>-<CODE>-<n>``.

    Examples:
        >>> room_code_from_id("4-1PO-2")
        '1PO'
        >>> room_code_from_id("0-EV-1")
        'EV'
    """
    parts = room_id.split("-")
    if len(parts) < 3:
        raise InvalidInputError(f"room id {room_id!r} is not of the form <floor>-<CODE>-<n>")
    return "-".join(parts[1:-1])


@dataclass(frozen=True, eq=False)
class Room:
    """One annotated room.

    Attributes:
        id: room id, ``<floor>-<CODE>-<n>`` (e.g. ``4-1PO-2``).
        code: category code (COLD abbreviations: ``CR``, ``DW``, ``1PO``, ``MR``, ...).
        polygon: vertices (K, 2) [m] of the closed outline, in the map's world frame (the
            last vertex is not repeated).
    """

    id: str
    code: str
    polygon: np.ndarray

    def __post_init__(self) -> None:
        poly = np.array(self.polygon, dtype=float)
        if poly.ndim != 2 or poly.shape[1] != 2 or poly.shape[0] < 3:
            raise InvalidInputError(f"room {self.id!r}: polygon must have shape (K>=3, 2), got {poly.shape}")
        if np.allclose(poly[0], poly[-1]) and poly.shape[0] > 3:
            poly = poly[:-1]
        poly.setflags(write=False)
        object.__setattr__(self, "polygon", poly)

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """Boolean mask: which points (N, 2) [m] lie inside the polygon."""
        from matplotlib.path import Path as MplPath

        pts = np.asarray(xy, dtype=float).reshape(-1, 2)
        return MplPath(self.polygon).contains_points(pts)

    @property
    def area(self) -> float:
        """Polygon area [m^2] (shoelace formula)."""
        x, y = self.polygon[:, 0], self.polygon[:, 1]
        return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))

    @property
    def centroid(self) -> np.ndarray:
        """Mean of the vertices (2,) [m] (a label anchor, not the area centroid)."""
        return self.polygon.mean(axis=0)


@dataclass(frozen=True, eq=False)
class World:
    """A map with its labelled rooms.

    Attributes:
        name: the world's name (as given to :func:`world_from_name`).
        map: the occupancy map.
        rooms: the annotated rooms (may be empty).
        meta: facts about the world (for generated worlds: the seed, the doorways, a route).
    """

    name: str
    map: OccupancyMap
    rooms: tuple[Room, ...] = ()
    meta: dict = field(default_factory=dict)

    def room_at(self, xy: np.ndarray) -> list[Room | None]:
        """The room each point (N, 2) [m] lies in (doorway polygons win over the rooms they
        overlap, the smallest polygon wins otherwise), or None."""
        pts = np.asarray(xy, dtype=float).reshape(-1, 2)
        out: list[Room | None] = [None] * len(pts)
        best = np.full(len(pts), np.inf)
        for room in self.rooms:
            inside = room.contains(pts)
            if not inside.any():
                continue
            area = room.area if room.code != "DW" else 0.0
            for i in np.flatnonzero(inside & (area < best)):
                out[i] = room
                best[i] = area
        return out

    def rooms_by_code(self, code: str) -> list[Room]:
        """The rooms with a category code."""
        return [r for r in self.rooms if r.code == code]


def world_from_name(name: str, data_dir: str | os.PathLike | None = None) -> World:
    """Resolve a world name (see the module docstring) into a :class:`World`.

    Raises:
        WorldNotFoundError: the name has no known form, or its files are absent.
    """
    from dashkb.perception.io import default_data_dir

    if not isinstance(name, str) or not name:
        raise InvalidInputError(f"a world name must be a non-empty string, got {name!r}")
    if name == "generated" or name.startswith("generated:"):
        from dashkb.perception.generated import generated_office_floor

        seed_text = name.partition(":")[2] or "0"
        try:
            seed = int(seed_text)
        except ValueError:
            raise WorldNotFoundError(f"world {name!r}: the seed after 'generated:' must be an integer") from None
        return generated_office_floor(seed)
    if name.startswith("tiny:"):
        from dashkb.perception.tiny_worlds import TINY_WORLDS, tiny_world

        key = name.partition(":")[2]
        if key not in TINY_WORLDS:
            raise WorldNotFoundError(f"world {name!r}: unknown tiny world; known: {', '.join(sorted(TINY_WORLDS))}")
        return tiny_world(key)
    if name.startswith("cold:"):
        from dashkb.perception.cold import cold_floor_world

        spec = name.partition(":")[2]
        building, _, floor = spec.rpartition("-")
        if not building or not floor:
            raise WorldNotFoundError(f"world {name!r}: expected cold:<building>-<floor>, e.g. cold:stockholm-5")
        root = Path(data_dir) if data_dir is not None else default_data_dir()
        return cold_floor_world(root / "cold-graphspn", building, floor, name=name)
    path = Path(name)
    if path.suffix in (".yaml", ".yml"):
        if not path.is_file():
            raise WorldNotFoundError(f"world {name!r}: no such map file")
        from dashkb.perception.cold import load_room_labels
        from dashkb.perception.maps import load_map_yaml

        grid = load_map_yaml(path)
        labels = path.parent / "labels.json"
        rooms = load_room_labels(labels) if labels.is_file() else ()
        return World(name, grid, tuple(rooms))
    raise WorldNotFoundError(
        f"world {name!r}: not a known form; use generated[:SEED], tiny:NAME, "
        "cold:stockholm-N, or a path to a map.yaml"
    )
