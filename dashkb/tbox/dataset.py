"""The COLD place dataset: one peripersonal polar grid per visited place, with its labels.

For every non-placeholder node of every topological map of a COLD building
(``<cold_root>/topomaps/<Building>/<sequence>/nodes.dat``), the place is the polar grid
(:mod:`dashkb.perception.polar`, the authors' recipe: 56 x 21 cells, the 1 % rule, visibility
first) computed from its floor's map (``<cold_root>/groundtruth/<Building>/<floor>/map.yaml``)
at the node's pose, **with heading 0 = the map's x axis** (the COLD nodes carry no
orientation; column 0 of every grid looks along +x, column 14 along +y). Each place keeps:

* ``floors``: the floor, named as its groundtruth folder without the ``floor`` prefix
  (``floor4`` -> ``"4"``; a folder without that prefix keeps its whole name);
* ``sequences`` and ``node_ids``: where it came from;
* ``room_ids`` (``rooms.dat``, ``0-UN-0`` outside every annotated room) and ``codes`` (the
  node's category code, e.g. ``1PO``);
* ``categories``: the category's name in the ontology (``ontology/categories.ttl``), e.g.
  ``one-person office``; a code the ontology does not know keeps the code as its name;
* ``classes``: the DGSM class key (``corridor``, ``doorway``, ``small_office``,
  ``large_office``: CR, DW, 1PO, {2PO, MPO, LO, PRO}, from the ontology), or ``""`` when the
  category is not a known class. Such places are *novel* (meeting rooms, kitchens, ...),
  except those with the code ``UN`` (no annotated room), which are *unlabelled*: neither
  known nor novel (see :attr:`PlaceDataset.is_known`, :attr:`PlaceDataset.is_novel`).

Datasets from other labelled maps (generated floors, a user's own building, COLD floors as
plain maps) and from the robot's own maps along simulated drives (``--grids drive``) are built
by :mod:`dashkb.tbox.map_dataset`; :func:`with_classes` chooses other classes than the four.

File format (:mod:`dashkb.tbox.dataset_file`: ``save_dataset`` / ``load_dataset``): a
compressed ``.npz`` without pickled objects, with ``format = "dashkb.place_dataset"`` and ``version = 1`` and one array per field
of :class:`PlaceDataset` (strings as fixed-width unicode arrays, ``params`` as JSON text).
The loader refuses another format name or version and any field of the wrong shape or type,
with a :class:`~dashkb.errors.FileFormatError` naming the file and the field.
"""

from __future__ import annotations

import os
import re
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dashkb.errors import DataNotFoundError, InvalidInputError, WorldNotFoundError
from dashkb.perception.polar import (
    N_ANGLES, N_RINGS, PolarGrid, check_ring_edges, polar_grid_from_occupancy_map, ring_edges,
)
from dashkb.perception.sensors import readonly_array
from dashkb.perception.visibility import DEFAULT_VISIBILITY, VisibilityParams

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "UNLABELLED_CODE",
    "PlaceDataset",
    "build_cold_place_dataset",
    "leave_one_floor_out",
    "dataset_counts",
    "place_title",
    "place_panels",
    "example_indices",
    "with_classes",
    "PLACE_FIELDS",
    "sequence_places",
    "dataset_from_rows",
    "labeller",
    "floor_key",
    "floor_of_sequence",
    "topomap_place_fields",
]

#: The ``format`` entry of a place dataset file.
FORMAT_NAME: str = "dashkb.place_dataset"
#: The file format version this code writes and reads.
FORMAT_VERSION: int = 1
#: The COLD code of nodes outside every annotated room: such places are unlabelled.
UNLABELLED_CODE: str = "UN"

# per-place fields: name -> (numpy dtype kind(s), trailing shape); N is the number of places
PLACE_FIELDS: dict[str, tuple[str, tuple[int, ...]]] = {
    "cells": ("u", (N_ANGLES, N_RINGS)),  # trailing shape checked against ring_edges too
    "poses": ("f", (2,)),
    "floors": ("U", ()),
    "sequences": ("U", ()),
    "node_ids": ("i", ()),
    "room_ids": ("U", ()),
    "codes": ("U", ()),
    "categories": ("U", ()),
    "classes": ("U", ()),
}


@dataclass(frozen=True, eq=False)
class PlaceDataset:
    """Polar grids of places with their labels (row ``i`` of every array is place ``i``).

    Attributes:
        cells: uint8 (N, n_angles, n_rings) polar grids, FREE 0 / OCCUPIED 1 / UNKNOWN 2.
        ring_edges: (n_rings + 1,) ring edges [m] shared by all grids.
        heading: direction [rad] of column 0 in the map frame, shared by all grids (0 for COLD).
        poses: (N, 2) node positions x, y [m] in the floor's map frame.
        floors: (N,) str floor of each place (``"4"`` .. ``"7"`` for Stockholm).
        sequences: (N,) str topological map sequence (``floor4_cloudy_a1``).
        node_ids: (N,) int64 node id within its sequence.
        room_ids: (N,) str annotated room (``4-1PO-2``; ``0-UN-0`` outside every room).
        codes: (N,) str category code (``1PO``).
        categories: (N,) str category name (``one-person office``).
        classes: (N,) str DGSM class key, or ``""`` for a category that is not a known class.
        class_names: the known class keys in class-index order.
        building: the building's name (``Stockholm``).
        params: how the grids were made (visibility parameters, source resolution), JSON-able.
    """

    cells: np.ndarray
    ring_edges: np.ndarray
    heading: float
    poses: np.ndarray
    floors: np.ndarray
    sequences: np.ndarray
    node_ids: np.ndarray
    room_ids: np.ndarray
    codes: np.ndarray
    categories: np.ndarray
    classes: np.ndarray
    class_names: tuple[str, ...]
    building: str = ""
    params: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        cells = np.asarray(self.cells)
        if cells.ndim != 3:
            raise InvalidInputError(f"PlaceDataset.cells must have shape (N, n_angles, n_rings), got {cells.shape}")
        n = cells.shape[0]
        if cells.dtype != np.uint8:
            raise InvalidInputError(f"PlaceDataset.cells must be uint8, got {cells.dtype}")
        if cells.size and cells.max() > 2:
            raise InvalidInputError(f"PlaceDataset.cells must hold 0, 1, 2 only; found {int(cells.max())}")
        edges = check_ring_edges(self.ring_edges, cells.shape, "PlaceDataset", axis=2)
        object.__setattr__(self, "cells", readonly_array(cells))
        object.__setattr__(self, "ring_edges", readonly_array(edges))
        object.__setattr__(self, "heading", float(self.heading))
        for name, (kind, trail) in PLACE_FIELDS.items():
            if name == "cells":
                continue
            arr = np.asarray(getattr(self, name))
            if kind == "U":
                arr = arr.astype(str) if arr.size else np.zeros(arr.shape, dtype="<U1")
            elif kind == "i":
                arr = arr.astype(np.int64)
            elif kind == "f":
                arr = arr.astype(float)
            if arr.shape != (n, *trail):
                raise InvalidInputError(
                    f"PlaceDataset.{name} must have shape {(n, *trail)} (N = {n} places), got {arr.shape}")
            object.__setattr__(self, name, readonly_array(arr))
        names = tuple(str(c) for c in self.class_names)
        object.__setattr__(self, "class_names", names)
        bad = sorted(set(self.classes.tolist()) - set(names) - {""})
        if bad:
            raise InvalidInputError(f"PlaceDataset.classes holds {bad}, which are not in class_names {names}")

    def __len__(self) -> int:
        return int(self.cells.shape[0])

    @property
    def labels(self) -> np.ndarray:
        """(N,) int64 index of each place's class in :attr:`class_names`; -1 if not a known class."""
        lookup = {c: i for i, c in enumerate(self.class_names)}
        return np.array([lookup.get(c, -1) for c in self.classes.tolist()], dtype=np.int64)

    @property
    def is_known(self) -> np.ndarray:
        """(N,) bool: the place's category is a known DGSM class."""
        return self.classes != ""

    @property
    def is_unlabelled(self) -> np.ndarray:
        """(N,) bool: the place lies in no annotated room (code ``UN``)."""
        return self.codes == UNLABELLED_CODE

    @property
    def is_novel(self) -> np.ndarray:
        """(N,) bool: a labelled place whose category is not a known class."""
        return ~self.is_known & ~self.is_unlabelled

    def polar_grid(self, i: int) -> PolarGrid:
        """Place ``i`` as a :class:`~dashkb.perception.polar.PolarGrid` (centred on its pose)."""
        i = int(i)
        if not -len(self) <= i < len(self):
            raise InvalidInputError(f"place index {i} is out of range for {len(self)} places")
        return PolarGrid(self.cells[i], self.ring_edges, self.heading, tuple(self.poses[i]))

    def index_of(self, sequence: str, node_id: int) -> int:
        """The row of a place given by sequence name and node id.

        Raises:
            InvalidInputError: no such place (the message says which part is missing).
        """
        in_seq = self.sequences == sequence
        if not in_seq.any():
            raise InvalidInputError(f"no sequence {sequence!r} in the dataset; sequences: "
                                    f"{', '.join(sorted(set(self.sequences.tolist())))}")
        hit = np.flatnonzero(in_seq & (self.node_ids == int(node_id)))
        if len(hit) == 0:
            raise InvalidInputError(f"sequence {sequence!r} has no place with node id {node_id} "
                                    "(placeholders are not places)")
        return int(hit[0])

    def subset(self, idx) -> PlaceDataset:
        """The places at the given indices (or boolean mask)."""
        idx = np.asarray(idx)
        if idx.dtype == bool:
            if idx.shape != (len(self),):
                raise InvalidInputError(f"a boolean mask must have shape ({len(self)},), got {idx.shape}")
            idx = np.flatnonzero(idx)
        kw = {name: getattr(self, name)[idx] for name in PLACE_FIELDS}
        return PlaceDataset(ring_edges=self.ring_edges, heading=self.heading, class_names=self.class_names,
                            building=self.building, params=dict(self.params), **kw)


# -- building the COLD dataset -----------------------------------------------------------------

def cold_floor_dirs(cold_root: Path, building: str) -> tuple[Path, dict[str, Path]]:
    """The building's groundtruth folder and its floor folders (floor label -> folder)."""
    gt = cold_root / "groundtruth"
    if not gt.is_dir():
        raise DataNotFoundError(f"no COLD groundtruth folder {gt} (is --data right?)")
    names = sorted(d.name for d in gt.iterdir() if d.is_dir())
    hits = [n for n in names if n.lower() == building.lower()]
    if not hits:
        raise WorldNotFoundError(
            f"COLD building {building!r} is not in {gt}; buildings there: {', '.join(names) or '(none)'}")
    bdir = gt / hits[0]
    floors = {}
    for d in sorted(p for p in bdir.iterdir() if p.is_dir() and (p / "map.yaml").is_file()):
        label = d.name[len("floor"):] if d.name.lower().startswith("floor") and len(d.name) > 5 else d.name
        floors[label] = d
    if not floors:
        raise DataNotFoundError(f"COLD building {bdir.name}: no floor folder with a map.yaml in {bdir}")
    return bdir, floors


def sequence_places(seq_dirs: dict[str, Path], floors: dict[str, Path],
                    max_places_per_sequence: int | None = None) -> list[tuple]:
    """The places of each COLD sequence, from its topological map: ``(sequence, floor, topomap,
    rows)`` in the order of ``seq_dirs`` (rows: the map's places, not its placeholders, at most
    ``max_places_per_sequence`` of them; floor: :func:`floor_of_sequence`)."""
    from dashkb.perception.cold import load_topomap

    plan = []
    for seq, folder in seq_dirs.items():
        topo = load_topomap(folder)
        rows = np.flatnonzero(~topo.placeholder)
        if max_places_per_sequence is not None:
            rows = rows[: int(max_places_per_sequence)]
        plan.append((seq, floor_of_sequence(seq, topo.floor, floors), topo, rows))
    return plan


def floor_of_sequence(seq: str, topo_floor: str | None, floors: dict[str, Path]) -> str:
    """Which floor folder a sequence belongs to: the floor in its name (``floor6_base_x`` ->
    ``6``) if that folder exists, else the longest folder name the sequence name starts with
    (followed by ``_`` or the end)."""
    if topo_floor is not None:
        for label in floors:
            if label.lower() == topo_floor.lower():
                return label
    best = None
    for label, folder in floors.items():
        name = folder.name.lower()
        if re.match(re.escape(name) + r"(_|$)", seq.lower()) and (best is None or len(name) > len(floors[best].name)):
            best = label
    if best is None:
        raise DataNotFoundError(
            f"topological map {seq!r}: no groundtruth floor folder matches its name; floor folders: "
            f"{', '.join(f.name for f in floors.values())}")
    return best


def labeller(extra=()):
    """A cached function: COLD category code -> (category label, DGSM class key or ``""``);
    a code the ontology (with the ``extra`` Turtle files) does not know is its own label, with
    no class."""
    from dashkb.tbox.ontology import category_from_code

    cache: dict[str, tuple[str, str]] = {}

    def label(code: str) -> tuple[str, str]:
        if code not in cache:
            try:
                cat = category_from_code(code, extra)
                cache[code] = (cat.label, cat.dgsm_class or "")
            except InvalidInputError:
                cache[code] = (code, "")
        return cache[code]

    return label


def dataset_from_rows(cells: np.ndarray, edges: np.ndarray, out: dict, *, building: str,
                       params: dict, class_names=None) -> PlaceDataset:
    """A :class:`PlaceDataset` (heading 0) from the per-place lists the builders collect
    (``class_names`` default: the ontology's known classes)."""
    from dashkb.tbox.ontology import known_classes

    total = cells.shape[0]
    return PlaceDataset(
        cells=cells,
        ring_edges=edges,
        heading=0.0,
        poses=np.array(out["poses"], dtype=float).reshape(total, 2),
        floors=np.array(out["floors"], dtype=str),
        sequences=np.array(out["sequences"], dtype=str),
        node_ids=np.array(out["node_ids"], dtype=np.int64),
        room_ids=np.array(out["room_ids"], dtype=str),
        codes=np.array(out["codes"], dtype=str),
        categories=np.array(out["categories"], dtype=str),
        classes=np.array(out["classes"], dtype=str),
        class_names=known_classes() if class_names is None else tuple(class_names),
        building=building,
        params=params,
    )


def build_cold_place_dataset(
    cold_root: str | os.PathLike,
    building: str = "Stockholm",
    *,
    sequences: Iterable[str] | None = None,
    max_places_per_sequence: int | None = None,
    visibility: VisibilityParams | None = None,
    progress: bool = False,
) -> PlaceDataset:
    """Build the place dataset of a COLD building (see the module docstring).

    Args:
        cold_root: the COLD data folder (``<data>/cold-graphspn``), holding ``groundtruth/`` and
            ``topomaps/``.
        building: building folder name, matched case-insensitively (default ``Stockholm``).
        sequences: only these topological map sequences (default: all, sorted by name).
        max_places_per_sequence: keep only the first places (file order) of each sequence
            (for quick tests; default all).
        visibility: visibility parameters (default the peripersonal layer's).
        progress: show a tqdm progress bar on stderr (when it is a terminal).

    Returns:
        The dataset, places ordered by sequence name then file order.

    Raises:
        DataNotFoundError, WorldNotFoundError: the data folders are absent (the message says
            which), or a sequence matches no floor.
        FileFormatError: a data file is malformed.
    """
    import logging
    import warnings

    from dashkb.perception.cold import cold_floor_world, list_topomaps

    root = Path(cold_root)
    if not isinstance(building, str) or not building:
        raise InvalidInputError(f"building must be a non-empty string, got {building!r}")
    if max_places_per_sequence is not None and (int(max_places_per_sequence) != max_places_per_sequence
                                                or max_places_per_sequence < 1):
        raise InvalidInputError(f"max_places_per_sequence must be a positive integer, got {max_places_per_sequence!r}")
    vis = DEFAULT_VISIBILITY if visibility is None else visibility
    if not isinstance(vis, VisibilityParams):
        raise InvalidInputError(f"visibility must be VisibilityParams, got {type(vis).__name__}")
    bdir, floors = cold_floor_dirs(root, building)
    seq_dirs = list_topomaps(root, building)
    if not seq_dirs:
        raise DataNotFoundError(f"COLD building {bdir.name}: no topological map sequences under {root / 'topomaps'}")
    if sequences is not None:
        wanted = list(sequences)
        missing = [s for s in wanted if s not in seq_dirs]
        if missing:
            raise DataNotFoundError(f"COLD building {bdir.name}: no sequence {', '.join(map(repr, missing))}; "
                                    f"sequences there: {', '.join(seq_dirs)}")
        seq_dirs = {s: seq_dirs[s] for s in sorted(set(wanted))}

    # read every topological map first: the work per floor, the rows of each sequence
    plan = sequence_places(seq_dirs, floors, max_places_per_sequence)
    starts = np.cumsum([0] + [len(rows) for *_, rows in plan])
    total = int(starts[-1])

    label = labeller()

    edges = ring_edges()
    cells = np.empty((total, N_ANGLES, N_RINGS), dtype=np.uint8)
    resolution = None
    from dashkb.perception.io import progress_bar

    maps_log = logging.getLogger("dashkb.perception.maps")
    with progress_bar(total, desc=f"places {bdir.name}", unit="place", enabled=progress) as bar:
        for floor in sorted({f for _, f, _, _ in plan}, key=floor_key):
            # each floor's map is loaded once; COLD's map.yaml names map.pgm, map.png is used
            level = maps_log.level
            maps_log.setLevel(logging.ERROR)
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    grid = cold_floor_world(root, bdir.name, floors[floor].name).map
            finally:
                maps_log.setLevel(level)
            resolution = grid.resolution
            for i, (_, f, topo, rows) in enumerate(plan):
                if f != floor:
                    continue
                for j, r in enumerate(rows):
                    polar = polar_grid_from_occupancy_map(grid, topo.poses[r], heading=0.0, visibility=vis,
                                                          edges=edges)
                    cells[starts[i] + j] = polar.cells
                    bar.update(1)
            del grid

    out = topomap_place_fields(plan, label)
    params = {"visibility": {k_: getattr(vis, k_) for k_ in vis.__dataclass_fields__},
              "source_resolution": resolution, "heading": 0.0, "source": "cold-graphspn",
              "origin": "the centre of the map pixel holding the node pose"}
    return dataset_from_rows(cells, edges, out, building=bdir.name, params=params)


# -- splits and counts ---------------------------------------------------------------------------


def topomap_place_fields(plan, label) -> dict[str, list]:
    """The per-place fields but ``cells`` of the places of topological maps, in ``plan`` order:
    ``plan`` holds ``(sequence, floor, topomap, rows)`` (the rows of the topomap's nodes that
    are places), ``label(code) -> (category name, class)``."""
    out: dict[str, list] = {name: [] for name in PLACE_FIELDS if name != "cells"}
    for seq, floor, topo, rows in plan:
        for r in rows:
            code = str(topo.codes[r])
            name, cls = label(code)
            out["poses"].append(topo.poses[r])
            out["floors"].append(floor)
            out["sequences"].append(seq)
            out["node_ids"].append(int(topo.node_ids[r]))
            out["room_ids"].append(str(topo.room_ids[r]))
            out["codes"].append(code)
            out["categories"].append(name)
            out["classes"].append(cls)
    return out

def floor_key(f: str):
    return (0, int(f), f) if f.isdigit() else (1, 0, f)


def leave_one_floor_out(dataset: PlaceDataset, floors: Iterable[str] | None = None
                        ) -> list[tuple[np.ndarray, np.ndarray, str]]:
    """Leave-one-floor-out splits: for each floor, train on the places of the other floors and
    test on that floor's places.

    Args:
        dataset: the places.
        floors: the floors to split over (default every floor of the dataset, in numeric order:
            ``4, 5, 6, 7`` for Stockholm). Places on other floors are in no split.

    Returns:
        ``[(train_idx, test_idx, floor), ...]`` (int64 index arrays into ``dataset``). All places
        are included, whatever their class: select known classes with ``dataset.is_known``.

    Examples:
        >>> import numpy as np
        >>> ds = PlaceDataset(np.zeros((4, 56, 21), np.uint8), ring_edges(), 0.0, np.zeros((4, 2)),
        ...                   np.array(["4", "5", "4", "6"]), np.array(["s"] * 4), np.arange(4),
        ...                   np.array(["r"] * 4), np.array(["CR"] * 4), np.array(["corridor"] * 4),
        ...                   np.array(["corridor"] * 4), ("corridor",))
        >>> [(tr.tolist(), te.tolist(), f) for tr, te, f in leave_one_floor_out(ds)]
        [([1, 3], [0, 2], '4'), ([0, 2, 3], [1], '5'), ([0, 1, 2], [3], '6')]
    """
    if not isinstance(dataset, PlaceDataset):
        raise InvalidInputError(f"leave_one_floor_out needs a PlaceDataset, got {type(dataset).__name__}")
    present = sorted(set(dataset.floors.tolist()), key=floor_key)
    chosen = present if floors is None else [str(f) for f in floors]
    missing = [f for f in chosen if f not in present]
    if missing:
        raise InvalidInputError(f"floors {missing} have no places; the dataset's floors are {present}")
    if len(chosen) < 2:
        raise InvalidInputError(f"leave-one-floor-out needs >= 2 floors, got {chosen}")
    pool = np.isin(dataset.floors, chosen)
    splits = []
    for f in chosen:
        test = dataset.floors == f
        splits.append((np.flatnonzero(pool & ~test), np.flatnonzero(test), f))
    return splits


def dataset_counts(dataset: PlaceDataset) -> dict:
    """Counts of places: ``{"places": N, "by_floor": {floor: {code: n}}, "by_category": {code: n},
    "by_class": {class or "novel"/"unlabelled": n}, "by_floor_class": {floor: {class: n}}}``.

    Categories are counted by their code; classes are the DGSM classes with ``novel`` and
    ``unlabelled`` for the rest.
    """
    floors = sorted(set(dataset.floors.tolist()), key=floor_key)
    cls = np.where(dataset.is_known, dataset.classes, np.where(dataset.is_unlabelled, "unlabelled", "novel"))
    class_order = list(dataset.class_names) + ["novel", "unlabelled"]

    def ordered(counter: Counter, order=None) -> dict:
        keys = order if order is not None else sorted(counter, key=lambda c: (-counter[c], c))
        return {k: int(counter[k]) for k in keys if counter[k]}

    by_floor = {f: ordered(Counter(dataset.codes[dataset.floors == f].tolist())) for f in floors}
    by_floor_class = {f: ordered(Counter(cls[dataset.floors == f].tolist()), class_order) for f in floors}
    return {
        "places": len(dataset),
        "by_floor": by_floor,
        "by_category": ordered(Counter(dataset.codes.tolist())),
        "by_class": ordered(Counter(cls.tolist()), class_order),
        "by_floor_class": by_floor_class,
    }


# -- figures -------------------------------------------------------------------------------------

def place_title(dataset: PlaceDataset, i: int) -> str:
    """A one-line description of place ``i``: category, code, class, sequence and node."""
    cls = dataset.classes[i] or ("unlabelled" if dataset.codes[i] == UNLABELLED_CODE else "novel")
    return (f"{dataset.categories[i]} ({dataset.codes[i]}, {cls.replace('_', ' ')}) - "
            f"{dataset.sequences[i]} node {int(dataset.node_ids[i])}, room {dataset.room_ids[i]}")


def place_panels(dataset: PlaceDataset, indices: Iterable[int], cold_root: str | os.PathLike
                 ) -> list[tuple]:
    """(visible local grid, polar grid, title) of dataset places, for
    :func:`dashkb.perception.place_figure.draw_places`.

    The polar grid is the stored one; the local grid is recomputed from the floor's map with
    the dataset's visibility parameters (``params["visibility"]``).
    """
    import logging
    import warnings

    from dashkb.perception.cold import cold_floor_world
    from dashkb.perception.polar import local_grid_at

    idx = [int(i) for i in indices]
    for i in idx:
        if not -len(dataset) <= i < len(dataset):
            raise InvalidInputError(f"place index {i} is out of range for {len(dataset)} places")
    vis_kw = dict(dataset.params.get("visibility", {}))
    vis = VisibilityParams(**vis_kw) if vis_kw else DEFAULT_VISIBILITY
    maps_log = logging.getLogger("dashkb.perception.maps")
    grids = {}
    panels = []
    for i in idx:
        floor = str(dataset.floors[i])
        if floor not in grids:
            level = maps_log.level
            maps_log.setLevel(logging.ERROR)
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    grids[floor] = cold_floor_world(cold_root, dataset.building, floor).map
            finally:
                maps_log.setLevel(level)
        local = local_grid_at(grids[floor], dataset.poses[i], visibility=vis)
        panels.append((local, dataset.polar_grid(i), place_title(dataset, i)))
    return panels


def example_indices(dataset: PlaceDataset, *, rng: np.random.Generator | int | None = 0) -> list[int]:
    """One place per known class (in class order), drawn at random: the set of DASH's Fig. 2."""
    gen = np.random.default_rng(rng)
    out = []
    for c in dataset.class_names:
        hits = np.flatnonzero(dataset.classes == c)
        if len(hits):
            out.append(int(gen.choice(hits)))
    return out


# -- classes beyond the paper's four ------------------------------------------------------------

def with_classes(dataset: PlaceDataset, classes: Iterable[str], *, ontology=(), strict: bool = True) -> PlaceDataset:
    """The dataset with other classes: ``class_names`` = ``classes`` (in that order) and each
    place's class the key its category is trained as
    (:func:`~dashkb.tbox.ontology.class_key_from_code`: its known class, else its label as a
    key, e.g. ``meeting_room``) when that key is one of ``classes``, else ``""``: novel.
    Unlabelled places (code ``UN``) stay unlabelled. A code the ontology (with the
    ``ontology`` Turtle files) does not know is keyed by its stored category name.

    Raises:
        InvalidInputError: fewer than 2 classes, a repeated class, or (with ``strict``, for
            training) a class no place has (the message lists the keys the dataset holds).

    Examples:
        >>> import numpy as np
        >>> ds = PlaceDataset(np.zeros((3, 56, 21), np.uint8), ring_edges(), 0.0, np.zeros((3, 2)),
        ...                   np.array(["4"] * 3), np.array(["s"] * 3), np.arange(3), np.array(["r"] * 3),
        ...                   np.array(["CR", "MR", "KT"]), np.array(["corridor", "meeting room", "kitchen"]),
        ...                   np.array(["corridor", "", ""]), ("corridor",))
        >>> with_classes(ds, ["corridor", "meeting_room"]).classes.tolist()
        ['corridor', 'meeting_room', '']
    """
    from dashkb.tbox.ontology import class_key_from_code, key_from_label

    if not isinstance(dataset, PlaceDataset):
        raise InvalidInputError(f"with_classes needs a PlaceDataset, got {type(dataset).__name__}")
    names = tuple(str(c) for c in classes)
    if len(names) < 2 or len(set(names)) != len(names):
        raise InvalidInputError(f"classes must be >= 2 distinct class keys, got {list(names)}")
    keys = {}
    for code, cat in set(zip(dataset.codes.tolist(), dataset.categories.tolist())):
        try:
            keys[code] = class_key_from_code(code, ontology)
        except InvalidInputError:
            keys[code] = key_from_label(cat)
    place_keys = np.array([keys[c] for c in dataset.codes.tolist()], dtype=str) if len(dataset) else \
        np.zeros(0, dtype="<U1")
    labelled = ~dataset.is_unlabelled
    held = sorted(set(place_keys[labelled].tolist()))
    missing = [c for c in names if c not in held]
    if missing and strict:
        raise InvalidInputError(f"classes {missing} have no places in the dataset; its categories as class keys: "
                                f"{', '.join(held)}")
    cls = np.where(labelled & np.isin(place_keys, names), place_keys, "")
    kw = {name: getattr(dataset, name) for name in PLACE_FIELDS}
    kw["classes"] = cls
    return PlaceDataset(ring_edges=dataset.ring_edges, heading=dataset.heading, class_names=names,
                        building=dataset.building, params={**dataset.params, "classes": list(names)}, **kw)


def __getattr__(name: str):
    # the builders over worlds and labelled maps live in dashkb.tbox.map_dataset
    if name in ("build_world_place_dataset", "UNLABELLED_ROOM_ID"):
        from dashkb.tbox import map_dataset

        return getattr(map_dataset, name)
    # the file format lives in dashkb.tbox.dataset_file
    if name in ("save_dataset", "load_dataset"):
        from dashkb.tbox import dataset_file

        return getattr(dataset_file, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
