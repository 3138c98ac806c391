"""COLD annotations: room polygons (``labels.json``), floors as worlds, topological maps.

The files are those of the COLD-derived data set of GraphSPN (``../shared/data/cold-graphspn``,
see its SOURCE.md)::

    <cold_root>/groundtruth/<Building>/floor<N>/   labels.json  map.yaml  map.png
    <cold_root>/topomaps/<Building>/<sequence>/    nodes.dat    rooms.dat

All of them share one metric world frame per floor (the frame of ``map.yaml``), so room
polygons, map cells and node poses can be compared directly.

Category codes (``1PO``, ``CR``, ``DW``, ...) are kept as the strings the files hold. What a
code means (its name, the DGSM class it maps to) is the ontology's business
(``ontology/categories.ttl``, read by :mod:`dashkb.tbox.ontology`), not this module's.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dashkb.errors import DataNotFoundError, FileFormatError, InvalidInputError, WorldNotFoundError
from dashkb.perception.io import read_json_file
from dashkb.perception.maps import load_map_yaml
from dashkb.perception.sensors import readonly_array
from dashkb.perception.world import Room, World, room_code_from_id

__all__ = [
    "UNASSIGNED_ROOM",
    "NUM_VIEWS",
    "load_room_labels",
    "cold_floor_world",
    "TopoMap",
    "load_topomap",
    "list_topomaps",
    "floor_from_sequence_name",
]

#: Room id that ``rooms.dat`` gives to nodes outside every annotated room (it has no polygon).
UNASSIGNED_ROOM: str = "0-UN-0"

#: Views (45 degree sectors) around a topological node; view k is centred at k * 45 degrees.
NUM_VIEWS: int = 8

#: Fields per line of ``nodes.dat``: id, flag, 3 poses (x, y), code, timestamp, 8 triples.
_NODE_FIELDS: int = 10 + 3 * NUM_VIEWS

#: Largest gap [m] between consecutive segments of an outline (and between the end of the last
#: segment and the start of the first) that still counts as joined. The annotation tool does not
#: snap the closing click: the Stockholm outlines close to within 0.15 m.
_CHAIN_TOL: float = 0.2


# -- room polygons -------------------------------------------------------------------------

def _pt(xy) -> str:
    return f"({float(xy[0]):.3f}, {float(xy[1]):.3f})"


def _outline_vertices(room_id: str, outline, path: str, tol: float) -> np.ndarray:
    """Vertices (K, 2) [m] of one outline (a list of segments [[x1, y1, z], [x2, y2, z]])."""
    if not isinstance(outline, list) or len(outline) < 3:
        n = len(outline) if isinstance(outline, list) else type(outline).__name__
        raise FileFormatError(f"room {room_id!r}: 'outline' must be a list of >= 3 segments, got {n}", path=path)
    segs = np.empty((len(outline), 2, 2), dtype=float)
    for i, seg in enumerate(outline):
        try:
            if len(seg) != 2:
                raise ValueError
            for j in (0, 1):
                pt = seg[j]
                if not (2 <= len(pt) <= 3):
                    raise ValueError
                segs[i, j] = (float(pt[0]), float(pt[1]))
        except (TypeError, ValueError):
            raise FileFormatError(
                f"room {room_id!r}: segment {i} must be [[x1, y1, z1], [x2, y2, z2]] of numbers, got {seg!r}",
                path=path) from None
    if not np.isfinite(segs).all():
        i = int(np.flatnonzero(~np.isfinite(segs).all(axis=(1, 2)))[0])
        raise FileFormatError(f"room {room_id!r}: segment {i} has a non-finite coordinate", path=path)
    ends = segs[:, 1]
    starts_next = np.roll(segs[:, 0], -1, axis=0)
    gaps = np.hypot(*(ends - starts_next).T)
    k = len(segs)
    for i in range(k - 1):
        if gaps[i] > tol:
            raise FileFormatError(
                f"room {room_id!r}: segment {i} ends at {_pt(ends[i])} but segment {i + 1} starts "
                f"at {_pt(segs[i + 1, 0])} ({gaps[i]:.3f} m apart, more than {tol} m): "
                "the segments do not chain", path=path)
    if gaps[k - 1] > tol:
        raise FileFormatError(
            f"room {room_id!r}: the outline does not close: the last segment ends at "
            f"{_pt(ends[-1])}, {gaps[-1]:.3f} m from the first vertex {_pt(segs[0, 0])} "
            f"(more than {tol} m)", path=path)
    verts = segs[:, 0]
    x, y = verts[:, 0], verts[:, 1]
    area = 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
    if not area > 0:
        raise FileFormatError(f"room {room_id!r}: the outline encloses no area", path=path)
    return verts


def load_room_labels(path: str | os.PathLike, *, tol: float = _CHAIN_TOL) -> list[Room]:
    """Read the room annotation of a floor from a COLD ``labels.json``.

    The file is ``{"rooms": {"<floor>-<CODE>-<n>": {"outline": [segment, ...]}, ...}}`` with each
    segment ``[[x1, y1, z1], [x2, y2, z2]]`` [m]. The segments must chain (each ends where the
    next starts) and the last must end where the first starts, each to within ``tol`` [m]; the
    polygon's vertices are the segments' start points, in file order. ``z`` is ignored.

    Args:
        path: the ``labels.json`` file.
        tol: largest gap [m] between segment ends that still counts as joined (default 0.2 m,
            10 cells of a COLD map; the Stockholm outlines close to within 0.15 m).

    Returns:
        The rooms in file order; ``Room.code`` is the code in the id (``4-1PO-2`` -> ``1PO``).

    Raises:
        FileFormatError: naming the file (and the room id) when the file is not of this form.

    Examples:
        >>> import json, tempfile, pathlib
        >>> seg = lambda a, b: [[*a, 0], [*b, 0]]
        >>> sq = [seg((0, 0), (2, 0)), seg((2, 0), (2, 1)), seg((2, 1), (0, 1)), seg((0, 1), (0, 0))]
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "labels.json"
        >>> _ = p.write_text(json.dumps({"rooms": {"4-1PO-1": {"outline": sq}}}))
        >>> [(r.id, r.code, r.area) for r in load_room_labels(p)]
        [('4-1PO-1', '1PO', 2.0)]
    """
    p = Path(path)
    if not math.isfinite(tol) or tol < 0:
        raise InvalidInputError(f"tol must be a finite number >= 0 [m], got {tol!r}")
    data = read_json_file(p, "labels file")
    if not isinstance(data, dict) or not isinstance(data.get("rooms"), dict):
        raise FileFormatError('expected an object {"rooms": {room_id: {"outline": [...]}, ...}}', path=str(p))
    rooms: list[Room] = []
    for room_id, entry in data["rooms"].items():
        try:
            code = room_code_from_id(room_id)
        except InvalidInputError as exc:
            raise FileFormatError(str(exc), path=str(p)) from None
        if not code:
            raise FileFormatError(f"room id {room_id!r} has an empty category code", path=str(p))
        if not isinstance(entry, dict) or "outline" not in entry:
            raise FileFormatError(f"room {room_id!r}: missing field 'outline'", path=str(p))
        verts = _outline_vertices(room_id, entry["outline"], str(p), tol)
        rooms.append(Room(room_id, code, verts))
    return rooms


# -- floors as worlds ----------------------------------------------------------------------

def _subdirs(folder: Path) -> list[str]:
    return sorted(d.name for d in folder.iterdir() if d.is_dir()) if folder.is_dir() else []


def _match_building(parent: Path, building: str, what: str) -> Path:
    """The folder of ``parent`` whose name equals ``building`` case-insensitively."""
    if not parent.is_dir():
        raise WorldNotFoundError(
            f"no COLD {what} folder {parent} (is the data folder right? use --data DIR or $DASHKB_DATA)")
    names = _subdirs(parent)
    hits = [n for n in names if n.lower() == building.lower()]
    if not hits:
        raise WorldNotFoundError(
            f"COLD building {building!r} is not in {parent}; buildings there: {', '.join(names) or '(none)'}")
    return parent / hits[0]


def cold_floor_world(cold_root: str | os.PathLike, building: str, floor: str | int, *,
                     name: str | None = None) -> World:
    """One COLD floor as a :class:`World`: its ``map.yaml`` map and its ``labels.json`` rooms.

    Args:
        cold_root: the COLD data folder (``<data>/cold-graphspn``), holding ``groundtruth/``.
        building: building name, matched case-insensitively to a folder of
            ``cold_root/groundtruth`` (``"stockholm"`` -> ``Stockholm``).
        floor: the floor: ``"5"`` (or 5) means the folder ``floor5``; the folder name itself
            (``"floor5"``) works too.
        name: the world's name (default ``cold:<building>-<floor>``, lower case building).

    The map's ``image`` (``map.pgm`` in COLD) falls back to ``map.png`` beside it with a
    warning (see :func:`dashkb.perception.maps.load_map_yaml`).

    Returns:
        World with ``meta`` = ``{"building", "floor", "folder", "map_yaml", "labels"}``.

    Raises:
        WorldNotFoundError: the building or floor folder is absent; the message lists the
            buildings (or that building's floors) that exist.
        FileFormatError: a file of the floor is malformed.
    """
    root = Path(cold_root)
    if not isinstance(building, str) or not building:
        raise InvalidInputError(f"building must be a non-empty string, got {building!r}")
    floor_text = str(floor)
    if not floor_text:
        raise InvalidInputError("floor must be non-empty, e.g. '5' or 'floor5'")
    bdir = _match_building(root / "groundtruth", building, "groundtruth")
    floors = _subdirs(bdir)
    lower = {f.lower(): f for f in floors}
    folder = lower.get(floor_text.lower()) or lower.get(f"floor{floor_text}".lower())
    if folder is None:
        shown = [f[len("floor"):] if f.lower().startswith("floor") else f for f in floors]
        raise WorldNotFoundError(
            f"COLD {bdir.name} has no floor {floor_text!r}; floors there: {', '.join(shown) or '(none)'} "
            f"(folders {', '.join(floors) or '(none)'} in {bdir})")
    fdir = bdir / folder
    floor_id = folder[len("floor"):] if folder.lower().startswith("floor") else folder
    yaml_path = fdir / "map.yaml"
    labels_path = fdir / "labels.json"
    for f in (yaml_path, labels_path):
        if not f.is_file():
            raise WorldNotFoundError(f"COLD {bdir.name} floor {floor_id}: {f.name} is missing from {fdir}")
    grid = load_map_yaml(yaml_path)
    rooms = load_room_labels(labels_path)
    world_name = name if name is not None else f"cold:{bdir.name.lower()}-{floor_id}"
    meta = {"building": bdir.name, "floor": floor_id, "folder": str(fdir),
            "map_yaml": str(yaml_path), "labels": str(labels_path)}
    return World(world_name, grid, tuple(rooms), meta)


# -- topological maps ----------------------------------------------------------------------

_FLOOR_RE = re.compile(r"^floor([^_]+)", re.IGNORECASE)


def floor_from_sequence_name(seq_name: str) -> str | None:
    """The floor of a COLD topological-map sequence, from its folder name, or None.

    Examples:
        >>> floor_from_sequence_name("floor6_base_cloudy_a1")
        '6'
        >>> floor_from_sequence_name("floor4_night_b")
        '4'
        >>> floor_from_sequence_name("seq1_cloudy1") is None
        True
    """
    m = _FLOOR_RE.match(seq_name)
    return m.group(1) if m else None


@dataclass(frozen=True, eq=False)
class TopoMap:
    """One COLD topological map sequence: places (nodes) with poses, categories and edges.

    Node ``i`` (row ``i`` of every array) has id ``node_ids[i]``; the edge arrays refer to
    neighbours by id (see :meth:`index_from_id`). Poses are in the floor's map frame.

    Attributes:
        name: sequence name (its folder name, e.g. ``floor4_cloudy_a1``).
        floor: the floor parsed from the name (``floor6_base_cloudy_a1`` -> ``"6"``), or None.
        node_ids: (N,) int64 node ids.
        placeholder: (N,) bool; True for placeholders (places not yet visited).
        poses: (N, 2) node positions x, y [m].
        vscan_poses: (N, 2) positions [m] of the matched COLD virtual scans.
        anchor_poses: (N, 2) anchor positions [m] (a lattice of about 0.8 m).
        codes: (N,) str, the place category code of each node (``UN`` = unknown).
        timestamps: (N,) float64 Unix time [s] of the matched virtual scan.
        neighbors: (N, 8) int64 neighbour id in each of the 8 edge slots, -1 for none.
        weights: (N, 8) float64 edge weight (GraphSPN's "affordance", not a distance), -1.0
            for none.
        views: (N, 8) int64 view index 0..7 of each edge (the 45 degree sector around the
            node in which the neighbour lies; view k is centred at k * 45 deg), -1 for none.
        room_ids: (N,) str, the annotated room of each node (``rooms.dat``),
            ``"0-UN-0"`` for nodes outside every annotated room.
        source: the folder the map was read from.
    """

    name: str
    floor: str | None
    node_ids: np.ndarray
    placeholder: np.ndarray
    poses: np.ndarray
    vscan_poses: np.ndarray
    anchor_poses: np.ndarray
    codes: np.ndarray
    timestamps: np.ndarray
    neighbors: np.ndarray
    weights: np.ndarray
    views: np.ndarray
    room_ids: np.ndarray
    source: str = ""

    def __post_init__(self) -> None:
        ids = np.asarray(self.node_ids, dtype=np.int64).reshape(-1)
        n = len(ids)
        shapes = {"placeholder": (n,), "poses": (n, 2), "vscan_poses": (n, 2), "anchor_poses": (n, 2),
                  "codes": (n,), "timestamps": (n,), "neighbors": (n, NUM_VIEWS),
                  "weights": (n, NUM_VIEWS), "views": (n, NUM_VIEWS), "room_ids": (n,)}
        dtypes = {"placeholder": bool, "poses": float, "vscan_poses": float, "anchor_poses": float,
                  "codes": str, "timestamps": float, "neighbors": np.int64, "weights": float,
                  "views": np.int64, "room_ids": str}
        for key, shape in shapes.items():
            arr = np.asarray(getattr(self, key), dtype=dtypes[key])
            if arr.shape != shape:
                raise InvalidInputError(f"TopoMap.{key} must have shape {shape} (N = {n} nodes), got {arr.shape}")
            object.__setattr__(self, key, readonly_array(arr))
        if len(np.unique(ids)) != n:
            raise InvalidInputError("TopoMap.node_ids must be unique")
        object.__setattr__(self, "node_ids", readonly_array(ids))

    def __len__(self) -> int:
        return len(self.node_ids)

    @property
    def num_placeholders(self) -> int:
        """Number of placeholder nodes."""
        return int(self.placeholder.sum())

    def index_from_id(self, ids) -> np.ndarray:
        """Row indices of node ids (any shape); -1 for ids that are not nodes (e.g. -1)."""
        q = np.asarray(ids, dtype=np.int64)
        order = np.argsort(self.node_ids, kind="stable")
        sorted_ids = self.node_ids[order]
        pos = np.clip(np.searchsorted(sorted_ids, q), 0, max(len(sorted_ids) - 1, 0))
        if len(sorted_ids) == 0:
            return np.full(q.shape, -1, dtype=np.int64)
        found = sorted_ids[pos] == q
        return np.where(found, order[pos], -1).astype(np.int64)

    def edge_list(self) -> list[tuple[int, int, float, int]]:
        """Every stored edge as ``(node_id, neighbour_id, weight, view)``, in file order.

        Edges are stored per node, so an edge usually appears twice (once from each end, with
        opposite views); in the Stockholm maps about 2 % of the edges are stored from one end
        only. See :meth:`undirected_edges` for each pair once.
        """
        rows, slots = np.nonzero(self.neighbors >= 0)
        return [(int(self.node_ids[r]), int(self.neighbors[r, s]), float(self.weights[r, s]), int(self.views[r, s]))
                for r, s in zip(rows, slots)]

    def undirected_edges(self) -> list[tuple[int, int, float]]:
        """Each connected pair once as ``(u, v, weight)`` with ``u < v``, sorted.

        The weight is the one stored at ``u`` when ``u`` stores the edge, else the one stored
        at ``v`` (in the Stockholm maps both ends agree wherever both store it).
        """
        best: dict[tuple[int, int], tuple[int, float]] = {}
        for a, b, w, _ in self.edge_list():
            u, v = (a, b) if a < b else (b, a)
            rank = 0 if a == u else 1
            old = best.get((u, v))
            if old is None or rank < old[0]:
                best[(u, v)] = (rank, w)
        return [(u, v, w) for (u, v), (_, w) in sorted(best.items())]

    def category_counts(self, *, placeholders: bool | None = None) -> dict[str, int]:
        """Number of nodes per category code (all nodes, or only placeholders / only places)."""
        mask = np.ones(len(self), bool) if placeholders is None else (self.placeholder == placeholders)
        codes, counts = np.unique(self.codes[mask], return_counts=True)
        return {str(c): int(k) for c, k in zip(codes, counts)}


def _parse_int(text: str, what: str, path: str, line: int) -> int:
    try:
        return int(text)
    except ValueError:
        raise FileFormatError(f"field {what}: expected an integer, got {text!r}", path=path, line=line) from None


def _parse_float(text: str, what: str, path: str, line: int) -> float:
    try:
        v = float(text)
    except ValueError:
        raise FileFormatError(f"field {what}: expected a number, got {text!r}", path=path, line=line) from None
    if not math.isfinite(v):
        raise FileFormatError(f"field {what}: expected a finite number, got {text!r}", path=path, line=line)
    return v


def load_topomap(seq_dir: str | os.PathLike) -> TopoMap:
    """Read one COLD topological map sequence: ``nodes.dat`` and ``rooms.dat`` of a folder.

    ``nodes.dat`` has one node per line, 34 space-separated fields: id, placeholder flag (0/1),
    pose x y [m], virtual-scan pose x y [m], anchor pose x y [m], category code, Unix
    timestamp [s], then 8 triples ``neighbour_id weight view_index`` (``-1 -1.0 k`` = no edge).
    ``rooms.dat`` has ``node_id room_id`` per line; nodes it does not list (or all nodes, when
    the file is absent) get room ``0-UN-0``. Blank lines are skipped.

    Raises:
        DataNotFoundError: the folder or its ``nodes.dat`` is absent.
        FileFormatError: naming the file and line of the first malformed line (wrong field
            count, non-numeric or non-finite field, placeholder flag not 0/1, view index not in
            0..7, a view used twice by one node, duplicate node id, a neighbour or a
            ``rooms.dat`` node that is not a node, a malformed room id).
    """
    folder = Path(seq_dir)
    nodes_path = folder / "nodes.dat"
    if not nodes_path.is_file():
        raise DataNotFoundError(f"no topological map in {folder}: nodes.dat is missing")
    npath = str(nodes_path)
    ids: list[int] = []
    lines_of: list[int] = []
    flags: list[bool] = []
    poses: list[tuple[float, ...]] = []
    codes: list[str] = []
    stamps: list[float] = []
    nbrs: list[list[int]] = []
    wts: list[list[float]] = []
    vws: list[list[int]] = []
    seen: dict[int, int] = {}
    with open(nodes_path, encoding="utf-8", errors="strict") as fh:
        for lineno, raw in enumerate(fh, start=1):
            fields = raw.split()
            if not fields:
                continue
            if len(fields) != _NODE_FIELDS:
                raise FileFormatError(f"expected {_NODE_FIELDS} fields, got {len(fields)}", path=npath, line=lineno)
            nid = _parse_int(fields[0], "0 (node id)", npath, lineno)
            if nid < 0:
                raise FileFormatError(f"field 0 (node id): must be >= 0, got {nid}", path=npath, line=lineno)
            if nid in seen:
                raise FileFormatError(f"node id {nid} already defined on line {seen[nid]}", path=npath, line=lineno)
            seen[nid] = lineno
            flag = _parse_int(fields[1], "1 (placeholder flag)", npath, lineno)
            if flag not in (0, 1):
                raise FileFormatError(f"field 1 (placeholder flag): must be 0 or 1, got {flag}", path=npath, line=lineno)
            xy = tuple(_parse_float(fields[k], f"{k} (pose)", npath, lineno) for k in range(2, 8))
            code = fields[8]
            stamp = _parse_float(fields[9], "9 (timestamp)", npath, lineno)
            n_row, w_row, v_row = [], [], []
            used_views: set[int] = set()
            for k in range(NUM_VIEWS):
                base = 10 + 3 * k
                nb = _parse_int(fields[base], f"{base} (neighbour id of slot {k})", npath, lineno)
                w = _parse_float(fields[base + 1], f"{base + 1} (edge weight of slot {k})", npath, lineno)
                v = _parse_int(fields[base + 2], f"{base + 2} (view index of slot {k})", npath, lineno)
                if not 0 <= v < NUM_VIEWS:
                    raise FileFormatError(f"field {base + 2} (view index of slot {k}): must be in 0..7, got {v}",
                                          path=npath, line=lineno)
                if nb == -1:
                    n_row.append(-1), w_row.append(-1.0), v_row.append(-1)
                    continue
                if nb < 0:
                    raise FileFormatError(f"field {base} (neighbour id of slot {k}): must be a node id or -1, got {nb}",
                                          path=npath, line=lineno)
                if nb == nid:
                    raise FileFormatError(f"field {base} (neighbour id of slot {k}): node {nid} is its own neighbour",
                                          path=npath, line=lineno)
                if v in used_views:
                    raise FileFormatError(f"field {base + 2} (view index of slot {k}): view {v} holds two neighbours",
                                          path=npath, line=lineno)
                used_views.add(v)
                n_row.append(nb), w_row.append(w), v_row.append(v)
            ids.append(nid)
            lines_of.append(lineno)
            flags.append(bool(flag))
            poses.append(xy)
            codes.append(code)
            stamps.append(stamp)
            nbrs.append(n_row)
            wts.append(w_row)
            vws.append(v_row)
    for i, row in enumerate(nbrs):
        for k, nb in enumerate(row):
            if nb >= 0 and nb not in seen:
                raise FileFormatError(f"field {10 + 3 * k} (neighbour id of slot {k}): {nb} is not a node of this map",
                                      path=npath, line=lines_of[i])

    room_of: dict[int, str] = {}
    rooms_path = folder / "rooms.dat"
    if rooms_path.is_file():
        rpath = str(rooms_path)
        with open(rooms_path, encoding="utf-8") as fh:
            for lineno, raw in enumerate(fh, start=1):
                fields = raw.split()
                if not fields:
                    continue
                if len(fields) != 2:
                    raise FileFormatError(f"expected 2 fields (node_id room_id), got {len(fields)}", path=rpath, line=lineno)
                nid = _parse_int(fields[0], "0 (node id)", rpath, lineno)
                if nid not in seen:
                    raise FileFormatError(f"node {nid} is not in nodes.dat", path=rpath, line=lineno)
                if nid in room_of:
                    raise FileFormatError(f"node {nid} is given a room twice", path=rpath, line=lineno)
                try:
                    room_code_from_id(fields[1])
                except InvalidInputError as exc:
                    raise FileFormatError(str(exc), path=rpath, line=lineno) from None
                room_of[nid] = fields[1]

    n = len(ids)
    pose_arr = np.array(poses, dtype=float).reshape(n, 6)
    return TopoMap(
        name=folder.name,
        floor=floor_from_sequence_name(folder.name),
        node_ids=np.array(ids, dtype=np.int64),
        placeholder=np.array(flags, dtype=bool),
        poses=pose_arr[:, 0:2],
        vscan_poses=pose_arr[:, 2:4],
        anchor_poses=pose_arr[:, 4:6],
        codes=np.array(codes, dtype=str).reshape(n),
        timestamps=np.array(stamps, dtype=float),
        neighbors=np.array(nbrs, dtype=np.int64).reshape(n, NUM_VIEWS),
        weights=np.array(wts, dtype=float).reshape(n, NUM_VIEWS),
        views=np.array(vws, dtype=np.int64).reshape(n, NUM_VIEWS),
        room_ids=np.array([room_of.get(i, UNASSIGNED_ROOM) for i in ids], dtype=str).reshape(n),
        source=str(folder),
    )


def list_topomaps(cold_root: str | os.PathLike, building: str) -> dict[str, Path]:
    """The topological map sequences of a building: sequence name -> folder, sorted by name.

    Any building laid out as ``cold_root/topomaps/<Building>/<sequence>/nodes.dat`` works;
    ``building`` is matched case-insensitively and sequences are named as their folders.

    Raises:
        WorldNotFoundError: no such building (the message lists the buildings there).
    """
    if not isinstance(building, str) or not building:
        raise InvalidInputError(f"building must be a non-empty string, got {building!r}")
    bdir = _match_building(Path(cold_root) / "topomaps", building, "topomaps")
    return {name: bdir / name for name in _subdirs(bdir) if (bdir / name / "nodes.dat").is_file()}
