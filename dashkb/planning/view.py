"""The planning view: the facts of the knowledge base a planner needs, in one frozen value.

A :class:`PlanningView` holds what the planning adapters read from the ABox, and nothing else:

* the **topological layer**: nodes (places and placeholders, by their integer ids), their
  positions [m], the paths between them with navigability probability and length [m], and the
  robot's place;
* the **semantic layer**: per known place a category distribution (category key -> P), the
  novelty flag, and rooms (groups of places with a category distribution);
* the **gaps**: per placeholder the categories the DGSM expects there (from the partial
  peripersonal grid at the placeholder, unknown cells marginalised), and what a person may
  answer when asked about a novel place (``novel_answers``, category -> P).

Views are built from the layers (:func:`planning_view_from_layers`), from plain facts
(:func:`planning_view`), from the knowledge base (:func:`planning_view_from_kb`), and restricted
to a part of the graph for the hierarchy (:func:`restrict_view`).

Category keys are planning object names: lower case, starting with a letter, then letters,
digits, ``_`` or ``-`` (``small_office``, ``meeting_room``), and none of the names the domain
files use (``room``, ``path``, ...).

Examples:
    >>> v = planning_view(places={0: (0, 0), 1: (0.8, 0)}, placeholders={2: (1.6, 0)},
    ...                   paths=[(0, 1, 0.9, 0.8), (1, 2, 0.7, 0.8)], robot=0,
    ...                   categories={1: {"kitchen": 0.8, "corridor": 0.2}},
    ...                   expectations={2: {"kitchen": 0.5}})
    >>> v.n_places, v.n_placeholders, v.n_paths, v.is_placeholder(2)
    (2, 1, 2, True)
"""

from __future__ import annotations

import functools
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import networkx as nx
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order

from dashkb.errors import InvalidInputError
from dashkb.tbox.ontology import categories

__all__ = [
    "RoomFacts",
    "PlanningView",
    "planning_view",
    "planning_view_from_layers",
    "planning_view_from_kb",
    "restrict_view",
    "default_novel_answers",
    "category_key",
    "node_name",
    "node_from_name",
]

_KEY = re.compile(r"^[a-z][a-z0-9_-]*$")
_NODE = re.compile(r"^n(\d+)$")
_OBJ = re.compile(r"^[ar]\d+$")


def node_name(node: int) -> str:
    """The planning object name of a node id: ``n<id>``.

    Examples:
        >>> node_name(12), node_from_name("n12")
        ('n12', 12)
    """
    return f"n{int(node)}"


def node_from_name(name: str) -> int:
    """The node id of a planning object name ``n<id>`` (or of a plain integer string)."""
    s = str(name).strip()
    m = _NODE.match(s.lower())
    if m:
        return int(m.group(1))
    if s.isdigit():
        return int(s)
    raise InvalidInputError(f"{name!r} is not a node name (n<id> or an integer id)")


def category_key(text: str) -> str:
    """A category name as a planning key: lower case, spaces and other separators as ``_``.

    Examples:
        >>> category_key("Meeting room"), category_key("professor's office")
        ('meeting_room', 'professor_s_office')
    """
    key = re.sub(r"[^a-z0-9_-]+", "_", str(text).strip().lower()).strip("_")
    if not _KEY.match(key):
        raise InvalidInputError(f"{text!r} does not make a category key (a letter first, then "
                                f"letters, digits, '_' or '-')")
    return key


@functools.lru_cache(maxsize=1)
def _reserved() -> frozenset:
    """Every name the domain files use (types, predicates, functions, actions, PDDL words): a
    category object may not share one (unified-planning keeps one namespace per problem)."""
    names: set[str] = {"object", "either", "number", "and", "or", "not", "define", "domain", "problem"}
    for f in (Path(__file__).resolve().parents[2] / "domains").glob("*.pddl"):
        text = re.sub(r";[^\n]*", "", f.read_text())
        names.update(re.findall(r"(?<![?:\w-])[a-z][a-z0-9_-]*", text.lower()))  # not ?variables, :keys
    return frozenset(names)


@functools.lru_cache(maxsize=4096)
def _key_ok(key: str) -> bool:
    return (bool(_KEY.match(key)) and not _NODE.match(key) and not _OBJ.match(key)
            and key not in _reserved())


def _check_key(key, what: str) -> str:
    if not isinstance(key, str) or not _key_ok(key):
        raise InvalidInputError(f"{what} {key!r} is not a category key: lower case, a letter first, then "
                                f"letters, digits, '_' or '-', not of the form n<id>, r<id>, a<id>, and "
                                f"not a name of the planning domains (such as 'room', 'path', 'explore')")
    return key


def _frozen_dist(d, what: str) -> Mapping[str, float]:
    if not isinstance(d, Mapping):
        raise InvalidInputError(f"{what} must be a mapping category -> probability, got {type(d).__name__}")
    out = {}
    for k, p in d.items():
        if not (isinstance(k, str) and _key_ok(k)):
            _check_key(k, f"{what}: category")
        p = float(p)
        if not (0.0 <= p <= 1.0):
            raise InvalidInputError(f"{what}: P({k}) must be in [0, 1], got {p!r}")
        out[k] = p
    if out and sum(out.values()) > 1.0 + 1e-4:
        raise InvalidInputError(f"{what}: probabilities sum to {sum(out.values()):.4f} > 1")
    return MappingProxyType(out)


@dataclass(frozen=True)
class RoomFacts:
    """A room of the semantic layer, as the planner sees it.

    Attributes:
        id: the room id (the semantic layer's: its smallest place id).
        places: ids of its places.
        categories: category key -> P(category | room).
        novel: whether the room is of a category the DGSM does not know.
        named: whether its categories are a person's answers (a fact), not the DGSM's posterior.
    """

    id: int
    places: tuple[int, ...]
    categories: Mapping[str, float]
    novel: bool = False
    named: bool = False


@dataclass(frozen=True)
class PlanningView:
    """The facts a planner needs (see the module docstring). Build it with :func:`planning_view`.

    Attributes:
        nodes: (N,) int64 node ids, increasing.
        placeholder: (N,) bool, True for placeholders (unexplored space).
        xy: (N, 2) float64 node positions [m].
        edges: (E, 2) int64 node ids of the paths, ``a < b``, each pair once (paths are
            travelled both ways).
        probability: (E,) float64 navigability probabilities, in (0, 1].
        length_m: (E,) float64 path lengths [m].
        robot: the id of the place the robot is at.
        categories: place id -> (category key -> P(category | place)); known places only.
        novel: ids of novel places.
        rooms: the semantic layer's rooms.
        expectations: placeholder id -> (category key -> P(category | partial grid)).
        novel_answers: category key -> P(a person names it at a novel place).
        room_prior: category key -> P(category | a room not yet seen): the room behind a
            door, and a category the DGSM does not know at a placeholder
            (:mod:`~dashkb.planning.bets`); empty: no such bets.
        named: place id -> the category key a person's answer gives it (the asked place and
            the places the answer covers, :func:`~dashkb.planning.goal_tests.answered_places`):
            facts for the bets' room gates.
    """

    nodes: np.ndarray
    placeholder: np.ndarray
    xy: np.ndarray
    edges: np.ndarray
    probability: np.ndarray
    length_m: np.ndarray
    robot: int
    categories: Mapping[int, Mapping[str, float]] = field(default_factory=dict)
    novel: frozenset = frozenset()
    rooms: tuple[RoomFacts, ...] = ()
    expectations: Mapping[int, Mapping[str, float]] = field(default_factory=dict)
    novel_answers: Mapping[str, float] = field(default_factory=dict)
    room_prior: Mapping[str, float] = field(default_factory=dict)
    named: Mapping[int, str] = field(default_factory=dict)
    _index: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        nodes = np.asarray(self.nodes, dtype=np.int64).reshape(-1)
        n = nodes.size
        ph = np.asarray(self.placeholder, dtype=bool).reshape(-1)
        xy = np.asarray(self.xy, dtype=float)
        edges = np.asarray(self.edges, dtype=np.int64).reshape(-1, 2)
        prob = np.asarray(self.probability, dtype=float).reshape(-1)
        length = np.asarray(self.length_m, dtype=float).reshape(-1)
        if n and (np.diff(nodes) <= 0).any():
            raise InvalidInputError("PlanningView.nodes must be strictly increasing ids")
        if ph.shape != (n,):
            raise InvalidInputError(f"PlanningView.placeholder must have shape ({n},), got {ph.shape}")
        if xy.shape != (n, 2) or not np.isfinite(xy).all():
            raise InvalidInputError(f"PlanningView.xy must be finite with shape ({n}, 2), got {xy.shape}")
        e = edges.shape[0]
        if prob.shape != (e,) or length.shape != (e,):
            raise InvalidInputError(f"PlanningView.probability and length_m must have shape ({e},) like the "
                                    f"edges, got {prob.shape} and {length.shape}")
        if e and not ((prob > 0) & (prob <= 1)).all():
            raise InvalidInputError("PlanningView.probability must be in (0, 1] (a path of probability 0 is "
                                    "no path: leave it out)")
        if e and not (np.isfinite(length) & (length >= 0)).all():
            raise InvalidInputError("PlanningView.length_m must be finite and >= 0 [m]")
        pos = np.searchsorted(nodes, edges) if n else np.zeros_like(edges)
        if e and ((pos >= n).any() or (nodes[np.minimum(pos, n - 1)] != edges).any()):
            bad = edges[(pos >= n) | (nodes[np.minimum(pos, max(n - 1, 0))] != edges)][:3]
            raise InvalidInputError(f"PlanningView.edges name nodes that are not in nodes, e.g. {bad.tolist()}")
        if e and (edges[:, 0] >= edges[:, 1]).any():
            raise InvalidInputError("PlanningView.edges must have a < b in each row (no loops, each pair once)")
        if e and np.unique(edges, axis=0).shape[0] != e:
            raise InvalidInputError("PlanningView.edges must not repeat a pair")
        index = {int(v): i for i, v in enumerate(nodes)}
        robot = int(self.robot)
        if robot not in index:
            raise InvalidInputError(f"PlanningView.robot {robot} is not a node")
        if ph[index[robot]]:
            raise InvalidInputError(f"PlanningView.robot {robot} is a placeholder; the robot is at a place")
        cats = {}
        for node, dist in dict(self.categories).items():
            i = index.get(int(node))
            if i is None or ph[i]:
                raise InvalidInputError(f"PlanningView.categories: {node} is not a place of the view")
            cats[int(node)] = _frozen_dist(dist, f"categories of place {node}")
        novel = frozenset(int(v) for v in self.novel)
        for v in novel:
            if v not in index or ph[index[v]]:
                raise InvalidInputError(f"PlanningView.novel: {v} is not a place of the view")
        rooms = []
        seen: dict[int, int] = {}
        for r in self.rooms:
            if not isinstance(r, RoomFacts):
                raise InvalidInputError(f"PlanningView.rooms must hold RoomFacts, got {type(r).__name__}")
            places = tuple(int(p) for p in r.places)
            for p in places:
                if p not in index or ph[index[p]]:
                    raise InvalidInputError(f"room {r.id}: {p} is not a place of the view")
                if p in seen:
                    raise InvalidInputError(f"place {p} is in two rooms, {seen[p]} and {r.id}")
                seen[p] = int(r.id)
            rooms.append(RoomFacts(int(r.id), places, _frozen_dist(r.categories, f"categories of room {r.id}"),
                                   bool(r.novel), bool(r.named)))
        if len({r.id for r in rooms}) != len(rooms):
            raise InvalidInputError("PlanningView.rooms must have distinct ids")
        exp = {}
        for node, dist in dict(self.expectations).items():
            i = index.get(int(node))
            if i is None or not ph[i]:
                raise InvalidInputError(f"PlanningView.expectations: {node} is not a placeholder of the view")
            exp[int(node)] = _frozen_dist(dist, f"expectations of placeholder {node}")
        answers = _frozen_dist(self.novel_answers, "novel_answers")
        room_prior = _frozen_dist(self.room_prior, "room_prior")
        named = {}
        for node, key in dict(self.named).items():
            i = index.get(int(node))
            if i is None or ph[i]:
                raise InvalidInputError(f"PlanningView.named: {node} is not a place of the view")
            named[int(node)] = _check_key(key, f"PlanningView.named[{node}]")
        for name, value in (("nodes", nodes), ("placeholder", ph), ("xy", xy), ("edges", edges),
                            ("probability", prob), ("length_m", length)):
            value = np.array(value, copy=True)
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "robot", robot)
        object.__setattr__(self, "categories", MappingProxyType(cats))
        object.__setattr__(self, "novel", novel)
        object.__setattr__(self, "rooms", tuple(rooms))
        object.__setattr__(self, "expectations", MappingProxyType(exp))
        object.__setattr__(self, "novel_answers", answers)
        object.__setattr__(self, "room_prior", room_prior)
        object.__setattr__(self, "named", MappingProxyType(named))
        object.__setattr__(self, "_index", index)

    # -- queries ----------------------------------------------------------------------------
    @property
    def n_nodes(self) -> int:
        return int(self.nodes.size)

    @property
    def n_places(self) -> int:
        return int((~self.placeholder).sum())

    @property
    def n_placeholders(self) -> int:
        return int(self.placeholder.sum())

    @property
    def n_paths(self) -> int:
        return int(self.edges.shape[0])

    def __contains__(self, node) -> bool:
        try:
            return int(node) in self._index
        except (TypeError, ValueError):
            return False

    def index(self, node: int) -> int:
        """The row of a node id in :attr:`nodes`."""
        try:
            return self._index[int(node)]
        except (KeyError, TypeError, ValueError):
            raise InvalidInputError(f"node {node!r} is not in the planning view") from None

    def is_placeholder(self, node: int) -> bool:
        return bool(self.placeholder[self.index(node)])

    def places(self) -> np.ndarray:
        """Ids of the places (int64)."""
        return self.nodes[~self.placeholder]

    def placeholders(self) -> np.ndarray:
        """Ids of the placeholders (int64)."""
        return self.nodes[self.placeholder]

    def position(self, node: int) -> np.ndarray:
        """(2,) position [m] of a node."""
        return self.xy[self.index(node)]

    def all_categories(self) -> set[str]:
        """Every category key named by a place, room, expectation or answer."""
        out: set[str] = set(self.novel_answers)
        for d in self.categories.values():
            out.update(d)
        for r in self.rooms:
            out.update(r.categories)
        for d in self.expectations.values():
            out.update(d)
        return out

    def graph(self):
        """The view's paths as an undirected networkx graph (edge attributes probability, length_m)."""
        g = nx.Graph()
        g.add_nodes_from(int(v) for v in self.nodes)
        for (a, b), p, length in zip(self.edges.tolist(), self.probability.tolist(), self.length_m.tolist()):
            g.add_edge(a, b, probability=p, length_m=length)
        return g

    def reachable(self, start: int | None = None) -> set[int]:
        """Ids of the nodes connected to ``start`` (default: the robot) by paths."""
        n = self.n_nodes
        s = self.index(self.robot if start is None else start)
        if self.n_paths == 0:
            return {int(self.nodes[s])}
        rows = np.searchsorted(self.nodes, self.edges[:, 0])
        cols = np.searchsorted(self.nodes, self.edges[:, 1])
        adj = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n)).tocsr()
        order = breadth_first_order(adj, s, directed=False, return_predecessors=False)
        return {int(v) for v in self.nodes[order]}


def planning_view(
    *,
    places: Mapping[int, Iterable[float]],
    placeholders: Mapping[int, Iterable[float]] | None = None,
    paths: Iterable[tuple] = (),
    robot: int,
    categories: Mapping[int, Mapping[str, float]] | None = None,
    novel: Iterable[int] = (),
    rooms: Iterable[RoomFacts] = (),
    expectations: Mapping[int, Mapping[str, float]] | None = None,
    novel_answers: Mapping[str, float] | None = None,
    room_prior: Mapping[str, float] | None = None,
    named: Mapping[int, str] | None = None,
) -> PlanningView:
    """A planning view from plain facts.

    Args:
        places: place id -> (x, y) [m].
        placeholders: placeholder id -> (x, y) [m].
        paths: ``(a, b, probability, length_m)`` per path (either order, each pair once;
            ``length_m`` may be omitted: the straight-line distance is used). Paths of
            probability 0 are dropped.
        robot: the robot's place.
        categories, novel, rooms, expectations, novel_answers, room_prior, named: see :class:`PlanningView`
            (``novel_answers`` defaults to :func:`default_novel_answers` when some place is
            novel, else to none).
    """
    placeholders = placeholders or {}
    overlap = set(places) & set(placeholders)
    if overlap:
        raise InvalidInputError(f"nodes {sorted(overlap)[:5]} are both places and placeholders")
    pos = {int(k): tuple(float(c) for c in v) for k, v in places.items()}
    pos.update({int(k): tuple(float(c) for c in v) for k, v in placeholders.items()})
    ids = np.array(sorted(pos), dtype=np.int64)
    xy = np.array([pos[int(i)] for i in ids], dtype=float).reshape(-1, 2)
    ph = np.isin(ids, np.array(sorted(int(k) for k in placeholders), dtype=np.int64))
    e, pr, ln = [], [], []
    for row in paths:
        row = tuple(row)
        if len(row) not in (3, 4):
            raise InvalidInputError(f"a path must be (a, b, probability[, length_m]), got {row!r}")
        a, b, p = int(row[0]), int(row[1]), float(row[2])
        if a not in pos or b not in pos:
            raise InvalidInputError(f"path {(a, b)} names a node that is neither a place nor a placeholder")
        if p == 0.0:
            continue
        length = float(row[3]) if len(row) == 4 else float(np.hypot(*np.subtract(pos[a], pos[b])))
        e.append((min(a, b), max(a, b)))
        pr.append(p)
        ln.append(length)
    novel = frozenset(int(v) for v in novel)
    if novel_answers is None:
        novel_answers = default_novel_answers() if novel else {}
    return PlanningView(ids, ph, xy, np.array(e, dtype=np.int64).reshape(-1, 2), np.array(pr, dtype=float),
                        np.array(ln, dtype=float), int(robot), categories or {}, novel, tuple(rooms),
                        expectations or {}, novel_answers, room_prior or {}, named or {})


def default_novel_answers() -> dict[str, float]:
    """What a person may name at a novel place, by default: the ontology's room categories
    that the DGSM does not know (``ontology/categories.ttl``), keyed by their labels
    (``meeting_room``, ``kitchen``, ...), each equally likely."""
    keys = sorted({category_key(c.label) for c in categories().values() if c.is_novel})
    return {k: 1.0 / len(keys) for k in keys} if keys else {}


def planning_view_from_layers(
    topological,
    semantic=None,
    *,
    robot: int | None = None,
    expectations: Mapping[int, Mapping[str, float]] | None = None,
    novel_answers: Mapping[str, float] | None = None,
    novel: Iterable[int] | None = None,
    semantic_rooms: Iterable | None = None,
) -> PlanningView:
    """The planning view of a topological layer and its semantics.

    Args:
        topological: a :class:`~dashkb.abox.topological.TopologicalLayer` (or anything with
            its ``graph``: node attributes ``kind``, ``xy``; edge attributes ``probability``,
            ``length_m``; and ``current_place``).
        semantic: a :class:`~dashkb.abox.semantic.SemanticLayer` (its place distributions over
            its ``classes``, novelty flags and :meth:`rooms`), or a mapping place id ->
            (category key -> P), or None.
        robot: the robot's place (default: the layer's ``current_place``).
        expectations: placeholder id -> (category key -> P), the DGSM's expectation at each
            placeholder; placeholders no longer in the layer are skipped.
        novel_answers: see :class:`PlanningView` (default :func:`default_novel_answers` when
            some place is novel).
        novel: novel place ids, when ``semantic`` is a mapping.
        semantic_rooms: the semantic layer's rooms if already computed (``rooms(graph)``: objects
            with ``id``, ``places``, ``probabilities``, ``novel``).

    Raises:
        InvalidInputError: the layer has no place for the robot.
    """
    g = topological.graph
    places = {int(n): d["xy"] for n, d in g.nodes(data=True) if d.get("kind") == "place"}
    holders = {int(n): d["xy"] for n, d in g.nodes(data=True) if d.get("kind") == "placeholder"}
    paths = [(a, b, float(d.get("probability", 1.0)), float(d.get("length_m", np.nan)))
             for a, b, d in g.edges(data=True)]
    paths = [(a, b, p) if not np.isfinite(length) else (a, b, p, length) for a, b, p, length in paths]
    if robot is None:
        robot = getattr(topological, "current_place", None)
    if robot is None:
        raise InvalidInputError("the topological layer has no current place; pass robot=")
    cats: dict[int, dict[str, float]] = {}
    rooms: list[RoomFacts] = []
    novel_set = set(int(v) for v in (novel or ()))
    if semantic is not None and hasattr(semantic, "classes") and hasattr(semantic, "get"):
        classes = [category_key(c) for c in semantic.classes]
        for p in places:
            s = semantic.get(p)
            if s is None:
                continue
            if s.novel:
                novel_set.add(p)
            cats[p] = {c: float(v) for c, v in zip(classes, s.probabilities)}
        for r in (semantic.rooms(g) if semantic_rooms is None else semantic_rooms):
            rooms.append(RoomFacts(int(r.id), tuple(int(p) for p in r.places if p in places),
                                   {c: float(v) for c, v in zip(classes, r.probabilities)}, bool(r.novel)))
    elif semantic is not None:
        cats = {int(p): dict(d) for p, d in semantic.items() if int(p) in places}
    exp = {int(k): dict(v) for k, v in (expectations or {}).items() if int(k) in holders}
    return planning_view(places=places, placeholders=holders, paths=paths, robot=int(robot),
                         categories=cats, novel=novel_set, rooms=rooms, expectations=exp,
                         novel_answers=novel_answers)


def planning_view_from_kb(kb, *, expectations: Mapping[int, Mapping[str, float]] | None = None,
                          **kwargs) -> PlanningView:
    """The planning view of a knowledge base (:class:`dashkb.abox.kb.KnowledgeBase`).

    The knowledge base's Python layers are its source of truth (its RDF store is their view),
    so the view is read from them, :func:`planning_view_from_layers` on ``kb.topology`` and
    ``kb.semantics``, in time linear in their size (no SPARQL round trip per fact).

    Args:
        kb: the knowledge base (anything with ``topology`` and ``semantics`` layers).
        expectations: the DGSM's expected categories per placeholder (the knowledge base does
            not hold them; default: a mapping ``kb.expectations`` if it has one).
        **kwargs: passed to :func:`planning_view_from_layers` (``robot``, ``novel_answers``).
    """
    topo = getattr(kb, "topology", None) or getattr(kb, "topological", None)
    if topo is None:
        raise InvalidInputError(f"{type(kb).__name__} has no topological layer (kb.topology)")
    semantic = getattr(kb, "semantics", None) or getattr(kb, "semantic", None)
    if expectations is None:
        expectations = getattr(kb, "expectations", None)
        if callable(expectations):
            expectations = expectations()
    if "semantic_rooms" not in kwargs and callable(getattr(kb, "rooms", None)):
        kwargs["semantic_rooms"] = kb.rooms()  # the knowledge base keeps them (recomputed when stale)
    return planning_view_from_layers(topo, semantic, expectations=expectations, **kwargs)


def restrict_view(view: PlanningView, nodes: Iterable[int], *, robot: int | None = None,
                  explored: Iterable[int] = ()) -> PlanningView:
    """The part of a view on a subset of its nodes (for the hierarchy's room-by-room plans).

    Args:
        view: the full view.
        nodes: the node ids to keep (the robot's place is always kept).
        robot: the robot's place in the part (default: the view's).
        explored: placeholders explored by earlier parts of a plan: they become places (the
            robot may stand on them), without expectations.

    Returns:
        A view with the kept nodes, the paths between them, their semantics, and the rooms
        cut to the kept places.
    """
    robot = view.robot if robot is None else int(robot)
    explored = {int(v) for v in explored}
    keep = np.isin(view.nodes, np.fromiter({int(v) for v in nodes} | {robot}, dtype=np.int64))
    ids = view.nodes[keep]
    ph = view.placeholder[keep] & ~np.isin(ids, np.fromiter(explored, dtype=np.int64, count=len(explored)))
    emask = np.isin(view.edges[:, 0], ids) & np.isin(view.edges[:, 1], ids)
    idset = set(ids.tolist())
    places = {int(v) for v, h in zip(ids.tolist(), ph.tolist()) if not h}
    rooms = []
    for r in view.rooms:
        kept = tuple(p for p in r.places if p in places)
        if kept:
            rooms.append(RoomFacts(r.id, kept, r.categories, r.novel, r.named))
    return PlanningView(
        ids, ph, view.xy[keep], view.edges[emask], view.probability[emask], view.length_m[emask], robot,
        {k: v for k, v in view.categories.items() if k in places},
        frozenset(v for v in view.novel if v in places), tuple(rooms),
        {k: v for k, v in view.expectations.items() if k in idset and k not in explored},
        view.novel_answers, view.room_prior, {k: a for k, a in view.named.items() if k in places})
