"""Place datasets from labelled maps: generated floors, COLD floors, a user's own building.

A labelled map is an occupancy map (a ROS ``map.yaml``) and room polygons with categories.
:func:`build_map_place_dataset` turns one into a :class:`~dashkb.tbox.dataset.PlaceDataset`
(``dashkb dataset map MAP.yaml --labels LABELS.json --out FILE``); the same builders serve the
generated floors the default model is trained on (:func:`build_world_place_dataset`).

**Labels** (:func:`load_room_categories`) are JSON in one of two forms:

* the COLD ``labels.json``: ``{"rooms": {"<floor>-<CODE>-<n>": {"outline": [segment, ...]}}}``
  (:func:`dashkb.perception.cold.load_room_labels`), the category code inside the room id;
* the simpler form::

      {"rooms": [{"id": "kitchen-1", "category": "kitchen", "polygon": [[x, y], ...]}, ...]}

  ``polygon`` is >= 3 vertices [m] in the map's frame (not closed), ``category`` a code of the
  ontology (``KT``) or its label (``kitchen``, ``Kitchen``, ``meeting_room``), ``id`` optional
  (default ``0-<CODE>-<n>``).

Every category goes through the ontology (``ontology/categories.ttl`` plus the user's Turtle
files, ``ontology=``/``--ontology EXTRA.ttl``; see :mod:`dashkb.tbox.ontology`): an unknown
one is an error naming the file and the room.

**Places and grids** (``grids=``):

* ``"map"``: the points of a 0.8 m lattice on the free space (with a clearance) plus every
  doorway, each place's polar grid from visibility in the map itself (the recipe of
  :func:`~dashkb.tbox.dataset.build_cold_place_dataset`);
* ``"drive"``: the simulated robot drives through every room
  (:func:`~dashkb.perception.simulator.route_through_rooms`, the project's laser and odometry
  simulator), maps as it goes (:func:`~dashkb.perception.slam.run_slam`: the graph SLAM by
  default, as ``dashkb map`` and ``build --log``; the RBPF with ``slam="rbpf"``), and a
  place is each lattice point the robot passed within half a lattice step of; its grid is the
  polar grid of the robot's own final map at the place (see :func:`drive_place_grids`).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from dashkb.errors import FileFormatError, InvalidInputError
from dashkb.perception.code_digest import code_of, perception_code_digest
from dashkb.perception.io import read_json_file
from dashkb.perception.polar import N_ANGLES, N_RINGS, polar_grid_from_occupancy_map, ring_edges
from dashkb.perception.visibility import DEFAULT_VISIBILITY, VisibilityParams
from dashkb.tbox.dataset import (
    PLACE_FIELDS,
    UNLABELLED_CODE,
    PlaceDataset,
    dataset_from_rows,
    labeller,
    topomap_place_fields,
)

__all__ = [
    "UNLABELLED_ROOM_ID",
    "GRIDS",
    "load_room_categories",
    "world_from_labelled_map",
    "build_world_place_dataset",
    "build_map_place_dataset",
    "drive_place_grids",
    "drive_code_digest",
    "route_along_points",
    "build_cold_drive_dataset",
    "DRIVE_SLAMS",
    "drive_slam_config",
]

#: Room id given to places that lie in no room polygon (the COLD convention).
UNLABELLED_ROOM_ID: str = "0-UN-0"
#: Where a place's grid comes from: the map itself, or the robot's own map along a drive.
GRIDS: tuple[str, ...] = ("map", "drive")
#: The SLAMs a drive maps with (``--slam``); the first, the graph SLAM, is the default, as for
#: ``dashkb map`` and ``dashkb build --log``.
DRIVE_SLAMS: tuple[str, ...] = ("graph", "rbpf")


def drive_slam_config(slam=None):
    """The SLAM configuration of a drive: ``None`` or ``"graph"`` the graph SLAM's defaults
    (:class:`~dashkb.perception.pose_graph.GraphSlamConfig`, as ``dashkb map``), ``"rbpf"`` the
    mapping loop's RBPF (GMapping's :class:`~dashkb.perception.slam.SlamConfig` with 0.25 m /
    0.25 rad update thresholds); a ``SlamConfig`` or ``GraphSlamConfig`` is returned as it is.

    Raises:
        InvalidInputError: another name or type.
    """
    from dashkb.perception.pose_graph import GraphSlamConfig
    from dashkb.perception.slam import SlamConfig

    if slam is None or slam == "graph":
        return GraphSlamConfig()
    if slam == "rbpf":
        return SlamConfig(linear_update=0.25, angular_update=0.25)
    if isinstance(slam, (SlamConfig, GraphSlamConfig)):
        return slam
    raise InvalidInputError(f"slam must be one of {DRIVE_SLAMS}, a SlamConfig or a GraphSlamConfig, got {slam!r}")


def _slam_method(config) -> str:
    from dashkb.perception.slam import SlamConfig

    return "rbpf" if isinstance(config, SlamConfig) else "graph"


def _slam_params(config) -> dict:
    """What a drive dataset records of its SLAM."""
    out = {"method": _slam_method(config), "linear_update": float(config.linear_update),
           "angular_update": float(config.angular_update)}
    if out["method"] == "rbpf":
        out["particles"] = int(config.particles)
    return out


# -- labels -----------------------------------------------------------------------------------

def load_room_categories(path: str | os.PathLike, *, ontology=()) -> list:
    """Room polygons with categories from a labels file (either form of the module docstring),
    every category resolved through the ontology.

    Returns:
        :class:`~dashkb.perception.world.Room` objects, in file order, ``code`` the ontology's code.

    Raises:
        FileFormatError: not JSON, neither form, a bad polygon, or a category the ontology
            (with ``ontology``) does not know (the message names the file, the room and the fix).

    Examples:
        >>> import json, tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "rooms.json"
        >>> _ = p.write_text(json.dumps({"rooms": [{"category": "meeting room",
        ...                                         "polygon": [[0, 0], [3, 0], [3, 2], [0, 2]]}]}))
        >>> [(r.id, r.code, r.area) for r in load_room_categories(p)]
        [('0-MR-1', 'MR', 6.0)]
    """
    from dashkb.perception.cold import load_room_labels
    from dashkb.perception.world import Room
    from dashkb.tbox.ontology import categories, category_from_name

    p = Path(path)
    data = read_json_file(p, "labels file")
    rooms_field = data.get("rooms") if isinstance(data, dict) else None
    known = categories(ontology)
    if isinstance(rooms_field, dict):  # the COLD form
        rooms = load_room_labels(p)
        for r in rooms:
            if r.code not in known:
                raise FileFormatError(
                    f"room {r.id!r}: category code {r.code!r} is not in the ontology; add it in a Turtle file "
                    "(a dash:RoomCategory with skos:notation and rdfs:label) and pass it with --ontology",
                    path=str(p))
        return rooms
    if not isinstance(rooms_field, list):
        raise FileFormatError('expected {"rooms": [{"category": ..., "polygon": [[x, y], ...]}, ...]} or the COLD '
                              'labels.json form {"rooms": {room_id: {"outline": [...]}}}', path=str(p))
    out = []
    counts: dict[str, int] = {}
    seen: set[str] = set()
    for k, entry in enumerate(rooms_field):
        where = f"rooms[{k}]"
        if not isinstance(entry, dict):
            raise FileFormatError(f"{where} must be an object with 'category' and 'polygon'", path=str(p))
        for key in ("category", "polygon"):
            if key not in entry:
                raise FileFormatError(f"{where}: missing field {key!r}", path=str(p))
        try:
            cat = category_from_name(entry["category"], ontology)
        except InvalidInputError as exc:
            raise FileFormatError(f"{where}: {exc}", path=str(p)) from None
        try:
            poly = np.asarray(entry["polygon"], dtype=float)
        except (TypeError, ValueError):
            raise FileFormatError(f"{where}: 'polygon' must be a list of [x, y] numbers", path=str(p)) from None
        if poly.ndim != 2 or poly.shape[1] != 2 or poly.shape[0] < 3 or not np.isfinite(poly).all():
            raise FileFormatError(f"{where}: 'polygon' must be >= 3 finite [x, y] vertices, got shape {poly.shape}",
                                  path=str(p))
        counts[cat.code] = counts.get(cat.code, 0) + 1
        rid = entry.get("id", f"0-{cat.code}-{counts[cat.code]}")
        if not isinstance(rid, str) or not rid:
            raise FileFormatError(f"{where}: 'id' must be a non-empty string", path=str(p))
        if rid in seen:
            raise FileFormatError(f"{where}: room id {rid!r} is used twice", path=str(p))
        seen.add(rid)
        room = Room(rid, cat.code, poly)
        if not room.area > 0:
            raise FileFormatError(f"{where} ({rid}): the polygon encloses no area", path=str(p))
        out.append(room)
    return out


def world_from_labelled_map(map_yaml: str | os.PathLike, labels: str | os.PathLike, *, name: str | None = None,
                            ontology=()):
    """A :class:`~dashkb.perception.world.World` from a ``map.yaml`` and a labels file
    (:func:`load_room_categories`); its name defaults to the map folder's name."""
    from dashkb.perception.maps import load_map_yaml
    from dashkb.perception.world import World

    path = Path(map_yaml)
    if not path.is_file():
        raise FileFormatError("no such map file", path=str(path))
    rooms = load_room_categories(labels, ontology=ontology)
    if not rooms:
        raise FileFormatError("the labels file holds no rooms", path=str(labels))
    grid = load_map_yaml(path)
    return World(name or path.resolve().parent.name or path.stem, grid, tuple(rooms),
                 {"map_yaml": str(path), "labels": str(labels)})


# -- places over worlds -------------------------------------------------------------------------

def _lattice_points(world, spacing: float, clearance: float, offset: tuple[float, float]) -> np.ndarray:
    """(K, 2) [m] lattice points ``offset + spacing * (i, j)`` that fall on free cells of the
    world's map with at least ``clearance`` [m] to the nearest non-free cell (cell centres,
    Euclidean distance transform), sorted by (y, x)."""
    from scipy import ndimage

    from dashkb.perception.maps import FREE

    grid = world.map
    res = grid.resolution
    free = grid.cells == FREE
    if not free.any():
        return np.zeros((0, 2))
    clear = ndimage.distance_transform_edt(free) * res >= clearance
    rows, cols = np.nonzero(free)
    (x0, y0) = grid.origin[0] + (cols.min()) * res, grid.origin[1] + rows.min() * res
    (x1, y1) = grid.origin[0] + (cols.max() + 1) * res, grid.origin[1] + (rows.max() + 1) * res
    ox, oy = offset
    ix = np.arange(math.ceil((x0 - ox) / spacing), math.floor((x1 - ox) / spacing) + 1)
    iy = np.arange(math.ceil((y0 - oy) / spacing), math.floor((y1 - oy) / spacing) + 1)
    gx, gy = np.meshgrid(ox + ix * spacing, oy + iy * spacing)
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    c = np.floor((pts[:, 0] - grid.origin[0]) / res).astype(np.int64)
    r = np.floor((pts[:, 1] - grid.origin[1]) / res).astype(np.int64)
    inside = (r >= 0) & (r < grid.cells.shape[0]) & (c >= 0) & (c < grid.cells.shape[1])
    keep = np.zeros(len(pts), dtype=bool)
    keep[inside] = clear[r[inside], c[inside]]
    pts = pts[keep]
    return pts[np.lexsort((pts[:, 0], pts[:, 1]))]


def _doorway_centres(world) -> np.ndarray:
    """(D, 2) [m] doorway centres: ``meta["doorways"][k]["centre"]`` when the world lists its
    doorways (generated floors), else the vertex mean of every ``DW`` room polygon."""
    doors = world.meta.get("doorways") if isinstance(world.meta, dict) else None
    if doors:
        return np.array([d["centre"] for d in doors], dtype=float).reshape(-1, 2)
    dws = [r.centroid for r in world.rooms if r.code == "DW"]
    return np.array(dws, dtype=float).reshape(-1, 2)


def route_along_points(world, points, *, snap_m: float = 0.6, path_grid=None) -> tuple[np.ndarray, int]:
    """A drivable route (K, 2) [m] through points in their order (a COLD sequence's nodes).

    Each point is snapped to the nearest cell with the robot's clearance within ``snap_m`` [m];
    the route keeps the points of the free region that holds most of them (a robot drives in
    one region), joined by :func:`~dashkb.perception.simulator.grid_path` legs. Points with no
    such cell or in another region are skipped. Returns ``(route, skipped)``.
    """
    from dashkb.errors import NoPathError
    from dashkb.perception.paths import grid_path, path_grid_from_map

    pg = path_grid if path_grid is not None else path_grid_from_map(world.map, robot_radius=0.2, resolution=0.1)
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    nodes = np.array([pg.node_at(xy) for xy in pts], dtype=np.int64)
    for k in np.flatnonzero(nodes < 0):
        nodes[k] = pg.nearest_node(pts[k], snap_m)
    ok = nodes >= 0
    if not ok.any():
        raise InvalidInputError(f"world {world.name!r}: no point of the sequence is drivable")
    comps = np.where(ok, pg.component[np.maximum(nodes, 0)], -1)
    main_comp = np.bincount(comps[ok]).argmax()
    keep = ok & (comps == main_comp)
    targets = [pts[k] if pg.node_at(pts[k]) == nodes[k] else pg.centres([nodes[k]])[0] for k in np.flatnonzero(keep)]
    route = [targets[0][None]]
    skipped = int((~keep).sum())
    last = targets[0]
    for t in targets[1:]:
        try:
            leg = grid_path(pg, last, t)
        except NoPathError:  # pragma: no cover - one region: every leg has a path
            skipped += 1
            continue
        route.append(leg[1:])
        last = t
    return np.vstack(route), skipped


def drive_place_grids(world, points: np.ndarray | None = None, *, route: np.ndarray | None = None,
                      spacing: float = 0.8, rng: np.random.Generator | int | None = 0,
                      visibility: VisibilityParams | None = None, edges: np.ndarray | None = None,
                      slam=None, progress: bool = False) -> tuple[np.ndarray, np.ndarray, dict]:
    """Places and their grids from the robot's own map along a simulated drive.

    The robot drives ``route`` (default :func:`~dashkb.perception.simulator.route_through_rooms`
    from a start drawn with ``rng``) in the world's map with the project's laser and odometry
    simulator (default noise), and a SLAM (:func:`~dashkb.perception.slam.run_slam`;
    :func:`drive_slam_config`: the graph SLAM by default) maps it. The places are ``points`` (true
    positions [m]), or by default the points of the ``spacing`` lattice (through the world
    origin) that the true trajectory passed within ``spacing / 2`` of. A place's grid is the
    polar grid (visibility first) of the robot's final map at the place as the robot's map
    has it: the true place moved by the error of the SLAM pose of the processed scan nearest
    to it (so a place sits where the robot thinks it is), column 0 along the world's +x axis
    as the robot's map has it (its heading corrected by that pose's rotation error).

    Args:
        world: the world (its map is what the laser sees; its rooms give the default route).
        points: the places' true positions (default: the lattice points along the drive).
        route: the waypoints to drive (e.g. :func:`route_along_points`).
        spacing: the default places' lattice [m].
        rng: the drive's randomness (start, laser and odometry noise, the SLAM).
        visibility, edges: the polar recipe's.
        slam: ``"graph"`` (default), ``"rbpf"`` or a configuration (:func:`drive_slam_config`).
        progress: tqdm bars.

    Returns:
        ``(points, cells, info)``: (K, 2) true positions, (K, 56, 21) uint8 grids, and
        ``info`` (``slam`` (the method), ``route_length_m``, ``scans``, ``processed``,
        ``slam_s``, ``pose_error_m``
        mean and max at the places, ``trajectory_distance_m`` mean and max (place to the
        nearest processed scan), ``map_resolution``).
    """
    from dashkb.perception.occupancy import occupancy_map_from_log_odds
    from dashkb.perception.simulator import LaserConfig, route_through_rooms, simulate_drive
    from dashkb.perception.slam import run_slam

    vis = DEFAULT_VISIBILITY if visibility is None else visibility
    e = ring_edges() if edges is None else edges
    if route is None:
        route = route_through_rooms(world, rng=rng)
    else:
        route = np.asarray(route, dtype=float)
    stream = simulate_drive(world, route, laser=LaserConfig(), rng=rng)
    config = drive_slam_config(slam)
    res = run_slam(stream, config, rng=rng, progress=progress)
    ref = np.asarray(res.reference, dtype=float)
    est = np.asarray(res.poses, dtype=float)
    ok = np.isfinite(ref).all(axis=1)
    ref, est = ref[ok], est[ok]
    if len(ref) == 0:
        raise InvalidInputError(f"world {world.name!r}: the drive processed no scan with a reference pose")
    if points is None:
        ox = np.floor(ref[:, :2].min(axis=0) / spacing) * spacing
        ij = np.unique(np.round((ref[:, :2] - ox) / spacing).astype(np.int64), axis=0)
        cand = ox + ij * spacing
    else:
        cand = np.asarray(points, dtype=float).reshape(-1, 2)
    from scipy.spatial import cKDTree

    dist, near = cKDTree(ref[:, :2]).query(cand)
    if points is None:
        keep = dist <= spacing / 2
        cand, near, dist = cand[keep], near[keep], dist[keep]
        cand_order = np.lexsort((cand[:, 0], cand[:, 1]))
        cand, near, dist = cand[cand_order], near[cand_order], dist[cand_order]
    robot_map = occupancy_map_from_log_odds(res.grid)
    cells = np.empty((len(cand), N_ANGLES, N_RINGS), dtype=np.uint8)
    errs = np.empty(len(cand))
    for k, (xy, j) in enumerate(zip(cand, near)):
        rx, ry, rt = ref[j]
        ex, ey, et = est[j]
        dth = math.atan2(math.sin(et - rt), math.cos(et - rt))
        dx, dy = xy[0] - rx, xy[1] - ry
        c, s = math.cos(dth), math.sin(dth)
        pm = (ex + c * dx - s * dy, ey + s * dx + c * dy)
        errs[k] = math.hypot(pm[0] - xy[0], pm[1] - xy[1])
        cells[k] = polar_grid_from_occupancy_map(robot_map, pm, heading=dth, visibility=vis, edges=e).cells
    length = float(np.linalg.norm(np.diff(route, axis=0), axis=1).sum()) if len(route) > 1 else 0.0
    info = {"slam": res.method, "route_length_m": round(length, 2), "scans": int(res.scans),
            "processed": int(res.processed), "linear_update": float(config.linear_update),
            **({"particles": int(config.particles)} if res.method == "rbpf" else {}),
            "slam_s": round(float(res.slam_s), 2), "map_resolution": float(robot_map.resolution),
            "pose_error_m": {"mean": float(errs.mean()) if len(errs) else None,
                             "max": float(errs.max()) if len(errs) else None},
            "trajectory_distance_m": {"mean": float(dist.mean()) if len(dist) else None,
                                      "max": float(dist.max()) if len(dist) else None}}
    return cand, cells, info


def build_world_place_dataset(
    worlds,
    *,
    spacing: float = 0.8,
    clearance: float = 0.25,
    rng: np.random.Generator | int | None = None,
    visibility: VisibilityParams | None = None,
    grids: str = "map",
    slam=None,
    ontology=(),
    progress: bool = False,
) -> PlaceDataset:
    """Places sampled over labelled worlds (generated office floors, COLD floors, any
    :class:`~dashkb.perception.world.World`), with the polar grid of each, as a dataset.

    With ``grids="map"`` (the default), per world, the places are

    * the points of a square lattice of ``spacing`` [m] (the topological layer's 0.8 m by
      default) that lie on FREE cells at least ``clearance`` [m] from the nearest non-free
      cell (so no place sits against a wall or in a gap a robot cannot stand in), sorted by
      (y, x); then
    * one place at every doorway centre (``World.meta["doorways"]``, else the vertex mean of
      each ``DW`` polygon), whatever its clearance, so that every doorway is represented
      (a 0.8 m lattice often misses the 1 m-deep doorway polygons).

    Each place gets the polar grid of the COLD recipe
    (:func:`~dashkb.tbox.dataset.build_cold_place_dataset`): visibility from the pose on the
    world's map, then the polar transform with heading 0 (the map's +x axis). With
    ``grids="drive"`` the places and grids come from a simulated drive and the robot's own map
    (:func:`drive_place_grids`, seeded by ``rng``, default 0). Labels come from the room polygons
    (:meth:`World.room_at`: doorway polygons win over the rooms they overlap): ``room_ids``,
    ``codes``, ``categories`` (the ontology's label) and ``classes`` (the known DGSM class or
    ``""``); a place in no polygon gets the room id ``0-UN-0`` and code ``UN`` (unlabelled, as
    in COLD). ``floors`` and ``sequences`` hold the world's name (so
    :func:`~dashkb.tbox.dataset.leave_one_floor_out` splits leave one *world* out) and
    ``node_ids`` number the places of each world from 0 (lattice places first, doorway places
    last).

    Args:
        worlds: a World or an iterable of Worlds with distinct names.
        spacing: lattice spacing [m], > 0.
        clearance: minimum distance [m] from a lattice place to the nearest non-free cell, >= 0.
        rng: with ``grids="map"``, None (the default) puts the lattice through the world origin
            (points at integer multiples of ``spacing``); an int seed or a Generator shifts each
            world's lattice by an offset drawn uniformly from ``[0, spacing)^2``. With
            ``grids="drive"``: the seed of the drive (start, noise, SLAM).
        visibility: the visibility parameters (default
            :data:`~dashkb.perception.visibility.DEFAULT_VISIBILITY`).
        grids: ``"map"`` or ``"drive"`` (see above).
        slam: with ``grids="drive"``, the drive's SLAM (:func:`drive_slam_config`; default the
            graph SLAM).
        ontology: the user's Turtle files of categories (see :mod:`dashkb.tbox.ontology`).
        progress: show a tqdm bar on stderr.

    Returns:
        The dataset (``building`` = ``"worlds"``; ``params`` records the recipe, the worlds
        and each world's lattice offset and place counts).

    Raises:
        InvalidInputError: no worlds, a non-World, repeated names, or a bad spacing/clearance.

    Examples:
        >>> from dashkb.perception.world import world_from_name
        >>> ds = build_world_place_dataset([world_from_name("tiny:office_corridor")], spacing=1.0)
        >>> len(ds) > 0, sorted(set(ds.classes.tolist())) <= ["corridor", "doorway", "small_office"]
        (True, True)
    """
    from dashkb.perception.io import progress_bar

    from dashkb.perception.world import World
    from dashkb.tbox.ontology import known_classes

    if isinstance(worlds, World):
        worlds = [worlds]
    worlds = list(worlds)
    if not worlds:
        raise InvalidInputError("build_world_place_dataset needs at least one world")
    for w in worlds:
        if not isinstance(w, World):
            raise InvalidInputError(f"worlds must be World objects, got {type(w).__name__}")
    names = [w.name for w in worlds]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise InvalidInputError(f"world names must be distinct (they become the 'floors'), repeated: {dup}")
    spacing = float(spacing)
    if not (math.isfinite(spacing) and spacing > 0):
        raise InvalidInputError(f"spacing must be a finite number > 0 [m], got {spacing!r}")
    clearance = float(clearance)
    if not (math.isfinite(clearance) and clearance >= 0):
        raise InvalidInputError(f"clearance must be a finite number >= 0 [m], got {clearance!r}")
    vis = DEFAULT_VISIBILITY if visibility is None else visibility
    if not isinstance(vis, VisibilityParams):
        raise InvalidInputError(f"visibility must be VisibilityParams, got {type(vis).__name__}")
    if grids not in GRIDS:
        raise InvalidInputError(f"grids must be one of {GRIDS}, got {grids!r}")
    slam_config = drive_slam_config(slam) if grids == "drive" else None
    edges = ring_edges()
    label = labeller(ontology)
    out: dict[str, list] = {name: [] for name in PLACE_FIELDS if name != "cells"}
    per_world = {}
    blocks = []
    if grids == "map":
        gen = None if rng is None else np.random.default_rng(rng)
        plan = []  # (world, offset, lattice points, doorway centres)
        for w in worlds:
            offset = (0.0, 0.0) if gen is None else tuple(float(v) for v in gen.uniform(0.0, spacing, 2))
            plan.append((w, offset, _lattice_points(w, spacing, clearance, offset), _doorway_centres(w)))
        total = sum(len(p) + len(d) for _, _, p, d in plan)
        with progress_bar(total, desc="places", unit="place", enabled=progress) as bar:
            for w, offset, lattice, doors in plan:
                pts = np.concatenate([lattice, doors]) if len(doors) else lattice
                block = np.empty((len(pts), N_ANGLES, N_RINGS), dtype=np.uint8)
                for j, xy in enumerate(pts):
                    block[j] = polar_grid_from_occupancy_map(w.map, (float(xy[0]), float(xy[1])), heading=0.0,
                                                             visibility=vis, edges=edges).cells
                    bar.update(1)
                blocks.append((w, pts, block))
                per_world[w.name] = {"lattice_offset": list(offset), "lattice_places": int(len(lattice)),
                                     "doorway_places": int(len(doors))}
    else:
        gen = np.random.default_rng(0 if rng is None else rng)
        for w in worlds:
            pts, block, info = drive_place_grids(w, spacing=spacing, rng=gen, visibility=vis, edges=edges,
                                                 slam=slam_config, progress=progress)
            blocks.append((w, pts, block))
            per_world[w.name] = {**info, "drive_places": int(len(pts))}
    for w, pts, _ in blocks:
        rooms = w.room_at(pts) if len(pts) else []
        for j, (xy, room) in enumerate(zip(pts, rooms)):
            code = room.code if room is not None else UNLABELLED_CODE
            name, cls = label(code)
            out["poses"].append(xy)
            out["floors"].append(w.name)
            out["sequences"].append(w.name)
            out["node_ids"].append(j)
            out["room_ids"].append(room.id if room is not None else UNLABELLED_ROOM_ID)
            out["codes"].append(code)
            out["categories"].append(name)
            out["classes"].append(cls)
    cells = np.concatenate([b for _, _, b in blocks]) if blocks else np.zeros((0, N_ANGLES, N_RINGS), np.uint8)
    params = {"visibility": {k_: getattr(vis, k_) for k_ in vis.__dataclass_fields__},
              "source": "worlds", "grids": grids, "spacing": spacing, "clearance": clearance, "heading": 0.0,
              "worlds": per_world,
              **({"slam": _slam_params(slam_config)} if slam_config is not None else {}),
              "source_resolution": sorted({float(w.map.resolution) for w in worlds}),
              "origin": "the centre of the map pixel holding the place"}
    if ontology:
        params["ontology"] = [str(p) for p in ((ontology,) if isinstance(ontology, (str, Path)) else ontology)]
    return dataset_from_rows(cells, edges, out, building="worlds", params=params,
                              class_names=known_classes(ontology))


def build_map_place_dataset(map_yaml: str | os.PathLike, labels: str | os.PathLike, *, grids: str = "map",
                            name: str | None = None, ontology=(), spacing: float = 0.8, clearance: float = 0.25,
                            rng: np.random.Generator | int | None = None, slam=None,
                            progress: bool = False) -> PlaceDataset:
    """The place dataset of one labelled map (``dashkb dataset map``): the map and labels as a
    world (:func:`world_from_labelled_map`), then :func:`build_world_place_dataset`. The
    dataset's ``building`` and ``floors`` are ``name`` (default the map folder's name)."""
    world = world_from_labelled_map(map_yaml, labels, name=name, ontology=ontology)
    ds = build_world_place_dataset([world], spacing=spacing, clearance=clearance, rng=rng, grids=grids,
                                   slam=slam, ontology=ontology, progress=progress)
    params = {**ds.params, "source": "map", "map_yaml": str(map_yaml), "labels": str(labels)}
    kw = {f: getattr(ds, f) for f in PLACE_FIELDS}
    return PlaceDataset(ring_edges=ds.ring_edges, heading=ds.heading, class_names=ds.class_names,
                        building=world.name, params=params, **kw)


_DRIVE_WORLDS: dict = {}


def _drive_sequence(root: str, building: str, floor_dir: str, pts: np.ndarray, seed: int,
                    vis: VisibilityParams, edges: np.ndarray, slam) -> tuple[np.ndarray, dict]:
    """One COLD sequence's drive (:func:`build_cold_drive_dataset`): ``(cells, info)``. The
    floor's world and path grid are loaded once per process."""
    import logging
    import warnings

    from dashkb.perception.cold import cold_floor_world
    from dashkb.perception.paths import path_grid_from_map

    key = (root, building, floor_dir)
    if key not in _DRIVE_WORLDS:
        maps_log = logging.getLogger("dashkb.perception.maps")
        level = maps_log.level
        maps_log.setLevel(logging.ERROR)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                world = cold_floor_world(Path(root), building, floor_dir)
        finally:
            maps_log.setLevel(level)
        _DRIVE_WORLDS.clear()  # one floor at a time: the sequences come sorted by floor
        _DRIVE_WORLDS[key] = (world, path_grid_from_map(world.map, robot_radius=0.2, resolution=0.1))
    world, pg = _DRIVE_WORLDS[key]
    route, skipped = route_along_points(world, pts, path_grid=pg)
    _, cells, info = drive_place_grids(world, pts, route=route, rng=seed, visibility=vis, edges=edges, slam=slam)
    info["skipped_points"] = int(skipped)
    return cells, info


def drive_code_digest(method: str = "graph") -> str:
    """SHA-256 (hex) of the code a drive's grids depend on: the SLAM's and the simulator's
    (:func:`~dashkb.perception.code_digest.perception_code_digest` of ``method``, ``"graph"`` or
    ``"rbpf"``) and this module's, docstrings and comments left out."""
    return perception_code_digest(method, extra=code_of(Path(__file__).read_text()))


def build_cold_drive_dataset(cold_root: str | os.PathLike, building: str = "Stockholm", *, sequences=None,
                             max_places_per_sequence: int | None = None, rng: int = 0,
                             visibility: VisibilityParams | None = None, cache_dir: str | os.PathLike | None = None,
                             slam=None, jobs: int = 1, progress: bool = False) -> PlaceDataset:
    """The COLD place dataset with each place's grid from the robot's own map
    (``dashkb dataset cold --grids drive``), as COLD-PlaceScans made its grids from the robot's
    local maps along its sequences.

    Per topological map sequence, the simulated robot drives through the sequence's places in
    file order (the order the real robot met them; :func:`route_along_points`) on the floor's
    map, maps with ``slam`` (:func:`drive_slam_config`: the graph SLAM by default, ``"rbpf"``
    the mapping loop's RBPF), and each place's grid is the polar grid of the robot's final map
    at the place (:func:`drive_place_grids`; drive seed ``rng`` + the sequence's index). The
    places and labels are those of :func:`~dashkb.tbox.dataset.build_cold_place_dataset` (every
    non-placeholder node), so the two datasets differ in their grids only. ``cache_dir`` keeps
    each sequence's grids (``<sequence>-drive-<method>-r<rng>-<SLAM configuration digest>-<code
    digest>.npz``, :func:`drive_code_digest`) so that a long build can resume and a change of
    the code that makes the grids builds them anew. ``jobs`` > 1
    drives that many sequences at once in worker processes (the same grids: each sequence has
    its own seed).

    Cost, per sequence of 150-240 m: the RBPF (30 particles, 0.25 m updates) spends 65-135 s
    of CPU in the filter, 85-95 % of the build; the graph SLAM 28-32 s on the 150-170 m ones.
    """
    from dashkb.perception.cold import list_topomaps
    from dashkb.perception.io import progress_bar
    from dashkb.tbox.dataset import cold_floor_dirs, floor_key, sequence_places

    root = Path(cold_root)
    vis = DEFAULT_VISIBILITY if visibility is None else visibility
    bdir, floors = cold_floor_dirs(root, building)
    seq_dirs = list_topomaps(root, building)
    # a sequence's drive seed is rng + its index among all the building's sequences, so that a
    # sequence's grids (and their cache entry) do not depend on which others were asked for
    index = {seq: i for i, seq in enumerate(seq_dirs)}
    if sequences is not None:
        wanted = sorted(set(sequences))
        missing = [q for q in wanted if q not in seq_dirs]
        if missing:
            raise InvalidInputError(f"COLD building {bdir.name}: no sequence {', '.join(map(repr, missing))}")
        seq_dirs = {q: seq_dirs[q] for q in wanted}
    plan = sequence_places(seq_dirs, floors, max_places_per_sequence)
    import dataclasses
    import hashlib

    cache = None if cache_dir is None else Path(cache_dir)
    slam = drive_slam_config(slam)
    slam_tag = (_slam_method(slam) + "-r" + str(int(rng)) + "-" + hashlib.sha256(
        json.dumps(dataclasses.asdict(slam), sort_keys=True, default=str).encode()).hexdigest()[:8]
        + "-" + drive_code_digest(_slam_method(slam))[:8])
    label = labeller()
    edges = ring_edges()
    blocks = {}
    per_seq = {}
    bar = progress_bar(len(plan), desc=f"drives {bdir.name}", unit="sequence", enabled=progress)
    todo = []
    for seq, f, topo, rows in sorted(plan, key=lambda p_: (floor_key(p_[1]), p_[0])):
        tag = f"{seq}-drive-{slam_tag}" + ("" if max_places_per_sequence is None
                                                   else f"-n{max_places_per_sequence}")
        hit = None if cache is None else cache / f"{tag}.npz"
        if hit is not None and hit.is_file():
            with np.load(hit, allow_pickle=False) as z:
                blocks[seq] = z["cells"]
                per_seq[seq] = json.loads(str(z["info"]))
            bar.update(1)
        else:
            todo.append((seq, tag, (str(root), bdir.name, floors[f].name, topo.poses[rows], int(rng) + index[seq],
                                    vis, edges, slam)))

    def done(seq, tag, cells, info):
        blocks[seq] = cells
        per_seq[seq] = info
        if cache is not None:
            cache.mkdir(parents=True, exist_ok=True)
            np.savez_compressed(cache / f"{tag}.npz", cells=cells, info=np.array(json.dumps(info)))
        bar.update(1)

    n_jobs = max(1, min(int(jobs), len(todo)))
    if n_jobs == 1:
        for seq, tag, task in todo:
            done(seq, tag, *_drive_sequence(*task))
    else:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(n_jobs) as pool:
            futures = [(seq, tag, pool.submit(_drive_sequence, *task)) for seq, tag, task in todo]
            for seq, tag, fut in futures:
                done(seq, tag, *fut.result())
    bar.close()
    out = topomap_place_fields(plan, label)
    cells = np.concatenate([blocks[seq] for seq, *_ in plan]) if plan else np.zeros((0, N_ANGLES, N_RINGS), np.uint8)
    params = {"visibility": {k_: getattr(vis, k_) for k_ in vis.__dataclass_fields__},
              "heading": 0.0, "source": "cold-graphspn", "grids": "drive", "drive_seed": int(rng),
              "slam": _slam_params(slam),
              "sequences": per_seq,
              "origin": "the node pose moved by the robot's pose error at the nearest processed scan"}
    return dataset_from_rows(cells, edges, out, building=bdir.name, params=params)
