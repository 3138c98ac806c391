"""The knowledge base: the Python layers as the one source of truth, their RDF view in a store.

:class:`KnowledgeBase` holds the topological layer (:class:`~dashkb.abox.topological.TopologicalLayer`),
the semantic layer (:class:`~dashkb.abox.semantic.SemanticLayer`), the peripersonal grid of each
place ((56, 21) uint8, :mod:`dashkb.perception.polar`), the robot pose and free-form metadata.
Its RDF view (``ontology/dash.ttl`` terms, IRIs minted below ``https://dashkb.org/kb/{kb_id}``,
no blank nodes; :mod:`dashkb.abox.rdf`) lives in a triple store, in the named graph
``https://dashkb.org/kb/{kb_id}``, beside the TBox (both ontology files) in
``https://dashkb.org/ontology``. The store is the embedded Oxigraph
(:class:`~dashkb.abox.store.EmbeddedStore`, the default) or a SPARQL 1.1 server
(:class:`~dashkb.abox.store.RemoteStore`); queries see the union of the two graphs.

**Write-through.** Every mutation through the API (:meth:`~KnowledgeBase.add_place`,
:meth:`~KnowledgeBase.add_path`, :meth:`~KnowledgeBase.promote`,
:meth:`~KnowledgeBase.set_semantics`, :meth:`~KnowledgeBase.update_topology`, ...) re-renders the
entities it touches before and after the change and sends the difference to the store in one
transaction. Inside ``with kb.batch():`` the differences accumulate and go in one update when
the block ends (and before any query). Rooms (from the semantic layer) and navigation regions
(the components of places over navigation paths, which make "every placeholder reachable from
here" a lookup instead of a traversal) are recomputed when what they depend on changed, before
the next write. Changes made to the layers directly, bypassing the API, reach the store with
:meth:`~KnowledgeBase.sync`. Mutations use the topological layer's own ``add_node``,
``add_path`` and ``remove_node``, so ids, lattice cells and views follow its rules.

**Queries.** The named affordance queries (:mod:`dashkb.abox.queries`: places of a category,
reachable placeholders, path affordances, novel places, rooms, a place's categories) bind their
arguments as RDF terms; :meth:`~KnowledgeBase.sparql` and :meth:`~KnowledgeBase.sparql_file` run
raw SPARQL (read-only), and a malformed query raises with the parser's message and line.

**Save and load** (:meth:`~KnowledgeBase.save`, :meth:`~KnowledgeBase.load`): one directory
holding ``manifest.json``, ``layers.npz`` and ``abox.nt``, replaced atomically
(:mod:`dashkb.abox.kb_files`).

**Where the parts live.** This module holds the state, its validation, the mutations and the
query facade; the RDF synchronisation (rendering, write-through diffing, derived rooms and
regions, batches) is :class:`~dashkb.abox.kb_sync.RdfSync` and saving and loading is
:class:`~dashkb.abox.kb_files.Persistence`, both parts of :class:`KnowledgeBase`.

Examples:
    >>> kb = KnowledgeBase("doc")
    >>> a = kb.add_place((0.0, 0.0))
    >>> b = kb.add_placeholder((0.8, 0.0))
    >>> kb.add_path(a, b, probability=0.9)
    >>> kb.path_affordances(a).to_dicts()[0]["affordance"]
    'exploration'
    >>> kb.placeholders_reachable(a).column("placeholder")
    [1]
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from dashkb.abox import rdf
from dashkb.abox.kb_files import FORMAT_NAME, FORMAT_VERSION, Persistence, grid_shape
from dashkb.abox.kb_sync import RdfSync
from dashkb.abox.queries import run_named
from dashkb.abox.semantic import Room, SemanticLayer
from dashkb.abox.store import EmbeddedStore, QueryResult
from dashkb.abox.topological import TopologicalLayer, UpdateReport
from dashkb.abox.vocab import TBOX_GRAPH
from dashkb.errors import DataNotFoundError, FileFormatError, InvalidInputError
from dashkb.perception.sensors import Pose2D

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "KnowledgeBase"]


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------

def _check_grid(place: int, grid) -> tuple[np.ndarray, float]:
    cells = np.asarray(getattr(grid, "cells", grid))
    heading = float(getattr(grid, "heading", 0.0))
    shape = grid_shape()
    if cells.shape != shape:
        raise InvalidInputError(f"the peripersonal grid of place {place} must have shape {shape}, got {cells.shape}")
    if cells.dtype != np.uint8:
        if not np.isin(cells, (0, 1, 2)).all():
            raise InvalidInputError(f"the grid of place {place} must hold only FREE (0), OCCUPIED (1), UNKNOWN (2)")
        cells = cells.astype(np.uint8)
    elif cells.size and int(cells.max()) > 2:
        raise InvalidInputError(f"the grid of place {place} must hold only 0, 1, 2; found {int(cells.max())}")
    if not math.isfinite(heading):
        raise InvalidInputError(f"the grid heading of place {place} must be finite, got {heading!r}")
    out = np.array(cells, dtype=np.uint8, copy=True)
    out.setflags(write=False)
    return out, heading


def _check_xy(xy, where: str = "") -> tuple[float, float]:
    """A position (x [m], y [m]) as finite floats; ``where`` begins the error message."""
    try:
        x, y = (float(v) for v in np.asarray(xy, dtype=float).reshape(2))
    except (TypeError, ValueError):
        raise InvalidInputError(f"{where}xy must be (x [m], y [m]), got {xy!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise InvalidInputError(f"{where}xy must be finite, got {(x, y)}")
    return x, y


def _as_pose(pose) -> Pose2D | None:
    if pose is None or isinstance(pose, Pose2D):
        return pose
    try:
        x, y, theta = (float(v) for v in pose)
    except (TypeError, ValueError):
        raise InvalidInputError(f"pose must be a Pose2D or (x [m], y [m], theta [rad]), got {pose!r}") from None
    out = Pose2D(x, y, theta)
    if -math.pi < theta <= math.pi and out.theta != theta:
        # already in (-pi, pi]: keep the value bit for bit (wrapping may round it)
        object.__setattr__(out, "theta", theta)
    return out


# ---------------------------------------------------------------------------------------------
# the knowledge base
# ---------------------------------------------------------------------------------------------

class KnowledgeBase(RdfSync, Persistence):
    """The DASH knowledge base of one robot (see the module docstring).

    Args:
        kb_id: its id (letters, digits, ``.``, ``_``, ``-``); it names the ABox graph and every
            minted IRI.
        topology: the topological layer (default: an empty one at the origin).
        semantics: the semantic layer (default: the ontology's known classes, no threshold).
        grids: place id -> its peripersonal grid ((56, 21) uint8 array or PolarGrid).
        pose: the robot pose (Pose2D or (x [m], y [m], theta [rad])) or None.
        metadata: JSON-serialisable facts about the knowledge base (kept in the manifest).
        store: where the RDF view lives (default: a new in-memory embedded Oxigraph store).
        autoflush: send every mutation to the store at once (False: only on :meth:`flush`,
            at the end of a :meth:`batch`, and before any read of the store).
    """

    def __init__(self, kb_id: str = "kb", *, topology: TopologicalLayer | None = None,
                 semantics: SemanticLayer | None = None, grids: Mapping[int, object] | None = None,
                 pose=None, metadata: Mapping | None = None, store=None, autoflush: bool = True):
        self._setup(kb_id, topology, semantics, grids, None, pose, metadata, store, autoflush)
        self._write_all()

    # -- construction ------------------------------------------------------------------------
    def _setup(self, kb_id, topology, semantics, grids, headings, pose, metadata, store, autoflush) -> None:
        self.minter = rdf.Minter(kb_id)
        self.kb_id = kb_id
        self.topology = topology if topology is not None else TopologicalLayer()
        if not isinstance(self.topology, TopologicalLayer):
            raise InvalidInputError(f"topology must be a TopologicalLayer, got {type(self.topology).__name__}")
        self.semantics = semantics if semantics is not None else SemanticLayer()
        if not isinstance(self.semantics, SemanticLayer):
            raise InvalidInputError(f"semantics must be a SemanticLayer, got {type(self.semantics).__name__}")
        self._class_iris = rdf.class_iris_from_keys(self.semantics.classes)  # every class must be in the ontology
        for p in self.semantics.places():
            self._require_place(p, "semantics")
        self._grids: dict[int, np.ndarray] = {}
        self._headings: dict[int, float] = {}
        for p, g in (grids or {}).items():
            self._require_place(int(p), "a peripersonal grid")
            cells, heading = _check_grid(int(p), g)
            self._grids[int(p)] = cells
            self._headings[int(p)] = float(headings[p]) if headings is not None else heading
        self._pose = _as_pose(pose)
        self._metadata: dict = {}
        for k, v in (metadata or {}).items():
            self._set_meta(k, v)
        self.store = store if store is not None else EmbeddedStore()
        self.graph_iri = self.minter.kb
        self.autoflush = bool(autoflush)
        self._pending_del: set[str] = set()
        self._pending_ins: set[str] = set()
        self._batch_depth = 0
        self._rooms: list[Room] = []
        self._room_lines: dict[int, list[str]] = {}
        self._region_lines: dict[int, list[str]] = {}
        self._rooms_dirty = True
        self._regions_dirty = True

    def __repr__(self) -> str:
        g = self.topology.graph
        return (f"KnowledgeBase({self.kb_id!r}: {len(self.topology.places())} places, "
                f"{len(self.topology.placeholders())} placeholders, {g.number_of_edges()} paths, "
                f"{len(self.semantics)} with semantics, store {self.store.name})")

    # -- read access -------------------------------------------------------------------------
    @property
    def graph(self):
        """The topological layer's networkx graph (read it; change it through the API)."""
        return self.topology.graph

    @property
    def grids(self) -> Mapping[int, np.ndarray]:
        """Place id -> its peripersonal grid ((56, 21) uint8, read-only)."""
        from types import MappingProxyType

        return MappingProxyType(self._grids)

    @property
    def grid_headings(self) -> Mapping[int, float]:
        """Place id -> the heading [rad] its grid is expressed in (column 0)."""
        from types import MappingProxyType

        return MappingProxyType(self._headings)

    @property
    def pose(self) -> Pose2D | None:
        return self._pose

    @property
    def metadata(self) -> Mapping:
        from types import MappingProxyType

        return MappingProxyType(self._metadata)

    def rooms(self) -> list[Room]:
        """The current rooms (recomputed if the layers changed)."""
        self._refresh_derived()
        return list(self._rooms)

    # -- validation --------------------------------------------------------------------------
    def _require_node(self, n) -> int:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
            raise InvalidInputError(f"a node id must be an integer, got {n!r}")
        n = int(n)
        if n not in self.topology.graph:
            raise InvalidInputError(f"node {n} is not in the topological layer")
        return n

    def _require_place(self, n, what: str) -> int:
        n = self._require_node(n)
        kind = self.topology.graph.nodes[n]["kind"]
        if kind != "place":
            raise InvalidInputError(f"{what} belongs to a place; node {n} is a {kind}")
        return n

    def _set_meta(self, key, value) -> None:
        if not isinstance(key, str):
            raise InvalidInputError(f"metadata keys must be text, got {key!r}")
        try:
            json.dumps(value, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(f"metadata {key!r} must be JSON-serialisable: {exc}") from None
        self._metadata[key] = json.loads(json.dumps(value))

    # -- topological mutations -----------------------------------------------------------------
    def _add_node(self, kind: str, xy, lattice) -> int:
        x, y = _check_xy(xy)
        if lattice is None:
            ij = tuple(int(v) for v in self.topology.lattice.index_of([[x, y]])[0])
        else:
            try:
                ij = tuple(int(v) for v in lattice)
            except (TypeError, ValueError):
                raise InvalidInputError(f"lattice must be (i, j) integers, got {lattice!r}") from None
            if len(ij) != 2:
                raise InvalidInputError(f"lattice must be (i, j), got {lattice!r}")
        other = self.topology.node_at_lattice(ij)
        if other is not None:
            raise InvalidInputError(f"lattice cell {ij} already holds node {other} (one node per cell)")
        with self._tracking((), regions=kind == "place") as extra:
            n = self.topology.add_node(kind, (x, y), ij)
            extra.add(("node", n))
        return n

    def add_place(self, xy, *, lattice=None) -> int:
        """Add a place at xy [m] (in lattice cell ``lattice``, default: the cell of xy).

        Raises:
            InvalidInputError: the cell already holds a node, or xy is not finite.
        """
        return self._add_node("place", xy, lattice)

    def add_placeholder(self, xy, *, lattice=None) -> int:
        """Add a placeholder at xy [m]; see :meth:`add_place`."""
        return self._add_node("placeholder", xy, lattice)

    def add_path(self, a: int, b: int, probability: float, *, length_m: float | None = None,
                 travelled: bool = False) -> None:
        """Add a path between two nodes of neighbouring lattice cells (not two placeholders).

        Args:
            a, b: node ids.
            probability: navigability in [0, 1].
            length_m: [m] (default: the straight-line distance).
            travelled: whether the robot drove along it.

        Raises:
            InvalidInputError: a node is missing, the cells are not neighbours, both are
                placeholders, the path exists, or a value is out of range.
        """
        a, b = self._require_node(a), self._require_node(b)
        g = self.topology.graph
        if a == b:
            raise InvalidInputError(f"a path joins two different nodes, got {a} twice")
        if g.has_edge(a, b):
            raise InvalidInputError(f"the path {a}-{b} exists already (use set_path)")
        if g.nodes[a]["kind"] == "placeholder" and g.nodes[b]["kind"] == "placeholder":
            raise InvalidInputError(f"nodes {a} and {b} are both placeholders; a path has a place at one end")
        ia, ib = g.nodes[a]["lattice"], g.nodes[b]["lattice"]
        if max(abs(ia[0] - ib[0]), abs(ia[1] - ib[1])) != 1:
            raise InvalidInputError(f"nodes {a} {ia} and {b} {ib} are not in neighbouring lattice cells")
        p = self._check_probability(probability)
        length = (float(np.linalg.norm(np.subtract(g.nodes[a]["xy"], g.nodes[b]["xy"])))
                  if length_m is None else self._check_length(length_m))
        with self._tracking([("path", *sorted((a, b)))], rooms=True, regions=True):
            self.topology.add_path(a, b, p, length)
            g.edges[a, b]["travelled"] = bool(travelled)

    @staticmethod
    def _check_probability(p) -> float:
        p = float(p)
        if not (0.0 <= p <= 1.0):
            raise InvalidInputError(f"probability must be in [0, 1], got {p!r}")
        return p

    @staticmethod
    def _check_length(v) -> float:
        v = float(v)
        if not (math.isfinite(v) and v >= 0):
            raise InvalidInputError(f"length_m must be finite and >= 0, got {v!r}")
        return v

    def set_path(self, a: int, b: int, *, probability: float | None = None, travelled: bool | None = None,
                 length_m: float | None = None) -> None:
        """Change a path's probability, travelled flag or length."""
        a, b = self._require_node(a), self._require_node(b)
        g = self.topology.graph
        if not g.has_edge(a, b):
            raise InvalidInputError(f"there is no path {a}-{b}")
        p = None if probability is None else self._check_probability(probability)
        length = None if length_m is None else self._check_length(length_m)
        with self._tracking([("path", *sorted((a, b)))]):
            e = g.edges[a, b]
            if p is not None:
                e["probability"] = p
            if travelled is not None:
                e["travelled"] = bool(travelled)
            if length is not None:
                e["length_m"] = length

    def remove_path(self, a: int, b: int) -> None:
        """Remove a path."""
        a, b = self._require_node(a), self._require_node(b)
        if not self.topology.graph.has_edge(a, b):
            raise InvalidInputError(f"there is no path {a}-{b}")
        with self._tracking([("path", *sorted((a, b)))], rooms=True, regions=True):
            self.topology.remove_path(a, b)

    def promote(self, placeholder: int) -> None:
        """Turn a placeholder into a place (the robot reached it); its IRI stays."""
        n = self._require_node(placeholder)
        if self.topology.graph.nodes[n]["kind"] != "placeholder":
            raise InvalidInputError(f"node {n} is a place already, not a placeholder")
        with self._tracking([("node", n), *self._incident(n)], regions=True):
            self.topology.promote(n)

    def remove_node(self, n: int) -> None:
        """Remove a node with its paths, grid and semantics."""
        n = self._require_node(n)
        keys = [("node", n), ("sem", n), ("grid", n), ("robot",), *self._incident(n)]
        with self._tracking(keys, rooms=True, regions=True):
            self.semantics.remove(n)
            self._grids.pop(n, None)
            self._headings.pop(n, None)
            self.topology.remove_node(n)
            if self.topology.current_place == n:
                self.topology.current_place = None

    def move_nodes(self, positions: Mapping[int, object]) -> None:
        """Move nodes to new positions [m] (``{node: (x, y)}``; what a SLAM correction of the
        poses they are anchored to asks; :meth:`TopologicalLayer.move_node`), in one update."""
        moves = {}
        for n, xy in positions.items():
            n = self._require_node(n)
            moves[n] = _check_xy(xy, f"node {n}: ")
        keys = {("node", n) for n in moves}
        for n in moves:
            keys.update(self._incident(n))
        with self._tracking(keys):
            for n, xy in moves.items():
                self.topology.move_node(n, xy)

    def set_current_place(self, place: int | None) -> None:
        """Set the place the robot is at (None: unknown)."""
        if place is not None:
            place = self._require_place(place, "the robot's current place")
        with self._tracking([("robot",)]):
            self.topology.current_place = place

    def update_topology(self, window, robot_xy) -> UpdateReport:
        """One update of the topological layer (:meth:`TopologicalLayer.update`), written through.

        Args:
            window: the perceptual window (an :class:`~dashkb.perception.maps.OccupancyMap`).
            robot_xy: the robot position (x [m], y [m]).
        """
        g = self.topology.graph
        x0, x1, y0, y1 = window.extent
        near = [n for n, d in g.nodes(data=True) if x0 <= d["xy"][0] <= x1 and y0 <= d["xy"][1] <= y1]
        if self.topology.current_place is not None and self.topology.current_place in g:
            near.append(self.topology.current_place)
        near += self.topology.drive_nodes(robot_xy)  # the cells the robot crossed since its place
        keys = {("robot",)}
        for n in near:
            keys.add(("node", n))
            keys.update(self._incident(n))
        with self._tracking(keys, rooms=True, regions=True) as extra:
            rep = self.topology.update(window, robot_xy)
            for n in rep.new_places + rep.new_placeholders:
                extra.add(("node", n))
                extra.update(self._incident(n))
            for a, b in rep.new_paths:
                extra.add(("path", *sorted((a, b))))
        return rep

    # -- peripersonal, semantic, robot ---------------------------------------------------------
    def set_grid(self, place: int, grid) -> None:
        """Set a place's peripersonal grid ((56, 21) uint8 array or PolarGrid)."""
        place = self._require_place(place, "a peripersonal grid")
        cells, heading = _check_grid(place, grid)
        with self._tracking([("grid", place)]):
            self._grids[place] = cells
            self._headings[place] = heading

    def set_semantics(self, place: int, probabilities, log_likelihood: float) -> None:
        """Set a place's category distribution (semantic layer's class order) and log-likelihood."""
        place = self._require_place(place, "semantics")
        with self._tracking([("sem", place)], rooms=True):
            self.semantics.set(place, probabilities, log_likelihood)

    def clear_semantics(self, place: int) -> None:
        """Forget a place's semantics."""
        place = self._require_node(place)
        with self._tracking([("sem", place)], rooms=True):
            self.semantics.remove(place)

    def update_semantics(self, model, places: Iterable[int] | None = None, *, class_names=None,
                         unknown: str = "value") -> list[int]:
        """Classify places from their grids with a DGSM-like model (duck-typed: ``classes_``,
        ``predict_proba``, ``score_samples``; see :func:`~dashkb.abox.semantic.semantics_from_model`).

        Args:
            model: the fitted model.
            places: the places (default: every place with a grid).
            class_names: the keys of integer class labels (default: the ontology's known
                classes, the DGSM's convention).
            unknown: how the posterior reads UNKNOWN cells: ``"value"`` (as trained),
                ``"marginalise"`` or ``"both"`` (see :func:`~dashkb.abox.semantic.semantics_from_model`).

        Returns:
            The ids updated.
        """
        ids = sorted(self._grids) if places is None else [self._require_place(p, "semantics") for p in places]
        missing = [p for p in ids if p not in self._grids]
        if missing:
            raise InvalidInputError(f"places {missing[:10]} have no peripersonal grid")
        with self._tracking([("sem", p) for p in ids], rooms=True):
            self.semantics.update_from_model(model, {p: self._grids[p] for p in ids}, class_names=class_names,
                                             unknown=unknown)
        return ids

    def set_novelty_threshold(self, threshold: float) -> None:
        """Change the novelty threshold (re-flags every place and room)."""
        keys = [("kb",)] + [("sem", p) for p in self.semantics.places()]
        with self._tracking(keys, rooms=True):
            self.semantics.set_novelty_threshold(threshold)

    def set_pose(self, pose) -> None:
        """Set the robot pose (Pose2D or (x [m], y [m], theta [rad]), or None)."""
        pose = _as_pose(pose)
        with self._tracking([("robot",)]):
            self._pose = pose

    def set_metadata(self, key: str, value) -> None:
        """Set one JSON-serialisable metadata entry (kept in the saved manifest, not in RDF)."""
        self._set_meta(key, value)

    # -- queries -----------------------------------------------------------------------------
    def query(self, name: str, *args, **kwargs) -> QueryResult:
        """Run a named query (:data:`~dashkb.abox.queries.NAMED_QUERIES`) with its arguments.

        Raises:
            InvalidInputError: unknown query or an argument that breaks its rule.
        """
        self.flush()
        graphs = [self.graph_iri, TBOX_GRAPH]
        return run_named(name, args, kwargs, self.minter.node,
                         lambda text: self.store.query(text, default_graphs=graphs))

    def places_of_category(self, category: str, min_probability: float = 0.5) -> QueryResult:
        """Places whose probability of ``category`` (a class key) is at least ``min_probability``:
        columns place, probability, x, y (most probable first)."""
        return self.query("places_of_category", category, min_probability)

    def placeholders_reachable(self, place: int, max_hops: int | None = None) -> QueryResult:
        """Placeholders reachable from a place over navigation paths: columns placeholder, via
        (the place the exploration path leaves from), path_probability (of that path), hops
        and probability (the best product of path probabilities over chains of at most
        ``max_hops`` paths; None when ``max_hops`` is None: any number of paths), x, y."""
        return self.query("placeholders_reachable", place, max_hops)

    def path_affordances(self, place: int) -> QueryResult:
        """The paths at a node: columns path (IRI), neighbour, kind (of the neighbour),
        affordance (navigation / exploration), probability, travelled, length, view."""
        return self.query("path_affordances", place)

    def novel_places(self) -> QueryResult:
        """Places of novel categories: columns place, log_likelihood, x, y, affordance (the IRI
        of its human-interaction affordance)."""
        return self.query("novel_places")

    def room_categories(self, category: str | None = None) -> QueryResult:
        """Rooms: columns room, category (most likely), probability, places, novel."""
        return self.query("rooms", category)

    def place_categories(self, place: int) -> QueryResult:
        """A place's category distribution: columns category, probability, most_likely."""
        return self.query("place_categories", place)

    def sparql(self, text: str, *, source: str | None = None, allow_service: bool = False) -> QueryResult:
        """Run a raw, read-only SPARQL query over the ABox and the TBox (prefixes dash, rdf,
        rdfs, owl, xsd, skos predeclared). A ``SERVICE`` clause (a request to another server)
        is refused unless ``allow_service``.

        Raises:
            RefusedError: the query calls a ``SERVICE`` and ``allow_service`` is false.
            InvalidInputError / FileFormatError (with ``source``): the query does not parse; the
                message is the parser's, with its line.
            StoreError: an allowed ``SERVICE`` call failed.
        """
        from dashkb.abox.store import refuse_service

        if not isinstance(text, str):
            raise InvalidInputError(f"a SPARQL query must be text, got {type(text).__name__}")
        if not allow_service:
            refuse_service(text, source=source)
        self.flush()
        return self.store.query(text, default_graphs=[self.graph_iri, TBOX_GRAPH], source=source)

    def sparql_file(self, path: str | os.PathLike, *, allow_service: bool = False) -> QueryResult:
        """Run the SPARQL query in a file (see :meth:`sparql`).

        Raises:
            DataNotFoundError: the file is absent.
            FileFormatError: it is not UTF-8 text or does not parse (message with file and line).
        """
        p = Path(path)
        if not p.is_file():
            raise DataNotFoundError(f"no SPARQL file {p}")
        try:
            text = p.read_text(encoding="utf-8")
        except UnicodeDecodeError as exc:
            raise FileFormatError(f"not UTF-8 text: {exc}", path=str(p)) from None
        return self.sparql(text, source=str(p), allow_service=allow_service)

    def rdflib_graph(self):
        """The ABox as an rdflib ``Graph`` over the embedded Oxigraph store (oxrdflib), for code
        that wants rdflib's API. Read it only: changes made through it bypass the layers."""
        if not isinstance(self.store, EmbeddedStore):
            raise InvalidInputError("rdflib_graph() needs the embedded store; use sparql() with a remote store")
        import rdflib
        from oxrdflib import OxigraphStore

        self.flush()
        return rdflib.Graph(store=OxigraphStore(store=self.store.store), identifier=rdflib.URIRef(self.graph_iri))
