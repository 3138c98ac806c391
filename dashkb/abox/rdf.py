"""The RDF view of the layers: minted IRIs and one rendering function per entity.

The knowledge base's layers are Python objects (the one source of truth); this module renders
them as RDF triples, with the terms of ``ontology/dash.ttl`` (:mod:`dashkb.abox.vocab`), IRIs
minted below ``https://dashkb.org/kb/{kb_id}`` (:class:`Minter`; the scheme is documented at the
top of dash.ttl) and no blank nodes. Triples are N-Triples lines (``"<s> <p> <o> ."``) with
literals in Oxigraph's canonical lexical form (doubles as ``str(pyoxigraph.Literal(v))``), so a
rendering and the lines read back from a store compare as plain strings.

The rendering is split into *entities* whose triples are disjoint, so the knowledge base can
re-render just what a mutation touched and send the difference to the store:

=====================  ===================================================================
key                    triples
=====================  ===================================================================
``("kb",)``            the knowledge base, its four layers, the novelty threshold
``("node", n)``        a place or placeholder; a place's 8 views
``("path", a, b)``     a path (a < b): types, ends, probability, travelled, length, the views
                       it leaves through, ``navigableTo`` both ways between two places
``("sem", n)``         a place's category beliefs, log-likelihood, novelty, and its
                       human-interaction affordance when novel
``("grid", n)``        a place's peripersonal grid (type, layer, unknown share)
``("room", r)``        a room: its places, beliefs, novelty, most likely category
``("region", r)``      a navigation region: ``inRegion`` of its places, ``frontierOf`` of
                       the exploration paths leaving them
``("robot",)``         the robot: pose and current place
=====================  ===================================================================

Rooms and regions are derived from the whole graph (and the semantics); the knowledge base
recomputes them when what they depend on changed. Otherwise a triple depends on other entities'
state in two places only: a path's types and views depend on whether its ends are places, and
the robot's ``atPlace`` on the topological layer's current place; the knowledge base
re-renders those when they change.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping

import numpy as np

from dashkb.abox.vocab import KB_BASE, RDF_TYPE, XSD, D
from dashkb.errors import InvalidInputError
from dashkb.perception.maps import UNKNOWN

__all__ = [
    "KB_ID_PATTERN",
    "Minter",
    "check_kb_id",
    "kb_id_from_name",
    "lit_double",
    "lit_int",
    "lit_bool",
    "lit_str",
    "kb_lines",
    "node_lines",
    "path_lines",
    "semantic_lines",
    "grid_lines",
    "room_lines",
    "robot_lines",
    "navigation_regions",
    "region_lines",
    "abox_lines",
    "entity_keys",
]

#: A knowledge base id: letters, digits, '.', '_' and '-', 1 to 64 characters, not starting
#: with '.' (it becomes a path segment of every minted IRI).
KB_ID_PATTERN = re.compile(r"^[A-Za-z0-9_-][A-Za-z0-9._-]{0,63}$")
_KEY_PATTERN = re.compile(r"^[A-Za-z0-9_-]+$")
_LAYERS = (("perceptual", "PerceptualLayer"), ("peripersonal", "PeripersonalLayer"),
           ("topological", "TopologicalLayer"), ("semantic", "SemanticLayer"))
_X_INT = f"<{XSD}integer>"
_X_BOOL = f"<{XSD}boolean>"


def check_kb_id(kb_id: str) -> str:
    """Validate a knowledge base id (see :data:`KB_ID_PATTERN`).

    Examples:
        >>> check_kb_id("floor-5")
        'floor-5'
    """
    if not isinstance(kb_id, str) or not KB_ID_PATTERN.match(kb_id):
        raise InvalidInputError(f"kb_id must be 1-64 characters of letters, digits, '.', '_', '-' "
                                f"(not starting with '.'), got {kb_id!r}")
    return kb_id


def kb_id_from_name(name: str) -> str:
    """A valid knowledge base id made from any name (a world name, a path): characters outside
    the id alphabet become ``-``, leading dots go, and a name longer than 64 characters keeps
    its end (the most specific part: the file name) behind an 8-hex-digit SHA-256 of the whole
    name, so two long paths stay apart. A valid id is returned as it is.

    Examples:
        >>> kb_id_from_name("cold:stockholm-5")
        'cold-stockholm-5'
        >>> kb_id_from_name("/data/" + "x" * 80 + "/map.yaml-explore")  # doctest: +ELLIPSIS
        '6631485f-xxx...xxx-map.yaml-explore'
        >>> len(kb_id_from_name("/data/" + "x" * 80 + "/map.yaml-explore"))
        64
    """
    if not isinstance(name, str):
        raise InvalidInputError(f"a knowledge base name must be text, got {type(name).__name__}")
    if KB_ID_PATTERN.match(name):
        return name
    import hashlib

    out = re.sub(r"[^A-Za-z0-9._-]", "-", name).lstrip(".") or "kb"
    if len(out) > 64:
        digest = hashlib.sha256(name.encode("utf-8", "surrogatepass")).hexdigest()[:8]
        out = f"{digest}-{out[-55:]}"
    return out


class Minter:
    """Minted IRIs of one knowledge base (the scheme of ``ontology/dash.ttl``).

    Examples:
        >>> m = Minter("demo")
        >>> m.node(12), m.path(7, 3)
        ('https://dashkb.org/kb/demo/place/12', 'https://dashkb.org/kb/demo/path/3-7')
    """

    def __init__(self, kb_id: str):
        self.kb_id = check_kb_id(kb_id)
        self.base = KB_BASE + kb_id

    @property
    def kb(self) -> str:
        """The knowledge base itself; also the name of the graph holding its ABox."""
        return self.base

    def layer(self, name: str) -> str:
        return f"{self.base}/layer/{name}"

    def node(self, n: int) -> str:
        return f"{self.base}/place/{int(n)}"

    def view(self, n: int, k: int) -> str:
        return f"{self.base}/place/{int(n)}/view/{int(k)}"

    def grid(self, n: int) -> str:
        return f"{self.base}/place/{int(n)}/grid"

    def belief(self, n: int, key: str) -> str:
        return f"{self.base}/place/{int(n)}/belief/{key}"

    def ask(self, n: int) -> str:
        return f"{self.base}/place/{int(n)}/ask"

    def path(self, a: int, b: int) -> str:
        a, b = sorted((int(a), int(b)))
        return f"{self.base}/path/{a}-{b}"

    def room(self, r: int) -> str:
        return f"{self.base}/room/{int(r)}"

    def region(self, r: int) -> str:
        return f"{self.base}/region/{int(r)}"

    def room_belief(self, r: int, key: str) -> str:
        return f"{self.base}/room/{int(r)}/belief/{key}"

    @property
    def robot(self) -> str:
        return f"{self.base}/robot"

    def node_id(self, iri: str) -> int | None:
        """The node id of a minted node IRI of this knowledge base, or None."""
        prefix = f"{self.base}/place/"
        if iri.startswith(prefix) and iri[len(prefix):].isdigit():
            return int(iri[len(prefix):])
        return None


# -- literals (canonical lexical forms, as Oxigraph writes them back) ---------------------------

def lit_double(v: float) -> str:
    """An xsd:double literal in N-Triples (canonical: ``1e-05`` is written ``0.00001``)."""
    import pyoxigraph as ox

    return str(ox.Literal(float(v)))


def lit_int(v: int) -> str:
    return f'"{int(v)}"^^{_X_INT}'


def lit_bool(v: bool) -> str:
    return f'"{"true" if v else "false"}"^^{_X_BOOL}'


def lit_str(v: str) -> str:
    """A plain (xsd:string) literal, escaped by pyoxigraph."""
    import pyoxigraph as ox

    return str(ox.Literal(str(v)))


def _t(s: str, p: str, o: str) -> str:
    """One triple; ``o`` is an already formatted object (``<iri>`` or a literal)."""
    return f"<{s}> <{p}> {o} ."


def class_iris_from_keys(classes: Iterable[str]) -> dict[str, str]:
    from dashkb.tbox.ontology import known_class

    out = {}
    for key in classes:
        if not _KEY_PATTERN.match(key):
            raise InvalidInputError(f"class key {key!r} cannot be part of an IRI")
        out[key] = known_class(key).iri
    return out


# -- entities ---------------------------------------------------------------------------------

def kb_lines(m: Minter, novelty_threshold: float) -> list[str]:
    """The knowledge base individual and its layers."""
    out = [_t(m.kb, RDF_TYPE, f"<{D.KnowledgeBase}>"), _t(m.kb, D.kbId, lit_str(m.kb_id))]
    for name, cls in _LAYERS:
        layer = m.layer(name)
        out.append(_t(m.kb, D.hasLayer, f"<{layer}>"))
        out.append(_t(layer, RDF_TYPE, f"<{getattr(D, cls)}>"))
    out.append(_t(m.layer("semantic"), D.noveltyThreshold, lit_double(novelty_threshold)))
    return out


def node_lines(m: Minter, graph, n: int) -> list[str]:
    """A node of the topological graph (networkx; attributes as in :mod:`dashkb.abox.topological`)."""
    d = graph.nodes[n]
    s = m.node(n)
    place = d["kind"] == "place"
    x, y = d["xy"]
    i, j = d["lattice"]
    out = [
        _t(s, RDF_TYPE, f"<{D.Node}>"),
        _t(s, RDF_TYPE, f"<{D.Place if place else D.Placeholder}>"),
        _t(s, D.nodeId, lit_int(n)),
        _t(s, D.x, lit_double(x)),
        _t(s, D.y, lit_double(y)),
        _t(s, D.latticeI, lit_int(i)),
        _t(s, D.latticeJ, lit_int(j)),
        _t(s, D.createdAtStep, lit_int(d["created"])),
        _t(s, D.inLayer, f"<{m.layer('topological')}>"),
    ]
    if d.get("visited") is not None:
        out.append(_t(s, D.visitedAtStep, lit_int(d["visited"])))
    if place:
        view_t, view_of, view_index = f"<{D.View}>", D.viewOf, D.viewIndex
        for k in range(8):
            v = m.view(n, k)
            out += [_t(v, RDF_TYPE, view_t), _t(v, view_of, f"<{s}>"), _t(v, view_index, lit_int(k))]
    return out


def path_lines(m: Minter, graph, a: int, b: int) -> list[str]:
    """A path (edge) of the topological graph."""
    a, b = sorted((int(a), int(b)))
    e = graph.edges[a, b]
    s = m.path(a, b)
    place_a = graph.nodes[a]["kind"] == "place"
    place_b = graph.nodes[b]["kind"] == "place"
    nav = place_a and place_b
    out = [
        _t(s, RDF_TYPE, f"<{D.Path}>"),
        _t(s, RDF_TYPE, f"<{D.NavigationAffordance if nav else D.ExplorationAffordance}>"),
        _t(s, D.connects, f"<{m.node(a)}>"),
        _t(s, D.connects, f"<{m.node(b)}>"),
        _t(s, D.navigabilityProbability, lit_double(e["probability"])),
        _t(s, D.travelled, lit_bool(e["travelled"])),
        _t(s, D.length, lit_double(e["length_m"])),
        _t(s, D.inLayer, f"<{m.layer('topological')}>"),
    ]
    views = e.get("views", {})
    for end, is_place in ((a, place_a), (b, place_b)):
        if is_place and end in views:
            out.append(_t(s, D.throughView, f"<{m.view(end, views[end])}>"))
    if nav:
        out.append(_t(m.node(a), D.navigableTo, f"<{m.node(b)}>"))
        out.append(_t(m.node(b), D.navigableTo, f"<{m.node(a)}>"))
    else:
        place, ph = (a, b) if place_a else (b, a)
        out.append(_t(s, D.fromPlace, f"<{m.node(place)}>"))
        out.append(_t(s, D.toPlaceholder, f"<{m.node(ph)}>"))
    return out


def semantic_lines(m: Minter, semantics, n: int, class_iris: Mapping[str, str] | None = None) -> list[str]:
    """A place's semantics (:class:`~dashkb.abox.semantic.SemanticLayer` entry)."""
    ps = semantics.get(n)
    if ps is None:
        return []
    iris = class_iris if class_iris is not None else class_iris_from_keys(semantics.classes)
    s = m.node(n)
    out = []
    belief_t, has, cat, prob = f"<{D.CategoryBelief}>", D.hasCategoryBelief, D.category, D.probability
    for key, p in zip(semantics.classes, ps.probabilities):
        b = m.belief(n, key)
        out += [_t(s, has, f"<{b}>"), _t(b, RDF_TYPE, belief_t), _t(b, cat, f"<{iris[key]}>"),
                _t(b, prob, lit_double(p))]
    for top in _most_likely(semantics.classes, ps.probabilities):
        out.append(_t(s, D.mostLikelyCategory, f"<{iris[top]}>"))
    out += [_t(s, D.maxProbability, lit_double(float(np.max(ps.probabilities)))),
            _t(s, D.logLikelihood, lit_double(ps.log_likelihood)),
            _t(s, D.isNovel, lit_bool(ps.novel))]
    if ps.novel:
        ask = m.ask(n)
        out += [_t(ask, RDF_TYPE, f"<{D.HumanInteractionAffordance}>"), _t(ask, D.affordedAt, f"<{s}>")]
    return out


def _most_likely(classes, probabilities) -> list[str]:
    p = np.asarray(probabilities)
    return [classes[i] for i in np.flatnonzero(p == p.max())]


def navigation_regions(graph) -> dict[int, list[int]]:
    """The navigation regions of a topological graph: region id (its smallest place id) ->
    its place ids (increasing); the components of places over paths between two places."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    places = [n for n, d in graph.nodes(data=True) if d["kind"] == "place"]
    if not places:
        return {}
    index = {p: i for i, p in enumerate(places)}
    rows, cols = [], []
    for a, b in graph.edges():
        ia, ib = index.get(a), index.get(b)
        if ia is not None and ib is not None:
            rows.append(ia)
            cols.append(ib)
    n = len(places)
    adj = coo_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(n, n)).tocsr()
    _, labels = connected_components(adj, directed=False)
    groups: dict[int, list[int]] = {}
    for p, lab in zip(places, labels.tolist()):
        groups.setdefault(lab, []).append(p)
    return {min(ps): sorted(ps) for ps in groups.values()}


def region_lines(m: Minter, graph, region: int, places: Iterable[int]) -> list[str]:
    """A navigation region: its type, ``inRegion`` of its places, ``frontierOf`` of the
    exploration paths leaving them."""
    r = m.region(region)
    out = [_t(r, RDF_TYPE, f"<{D.Region}>")]
    in_region, frontier = D.inRegion, D.frontierOf
    nodes = graph.nodes
    for p in places:
        out.append(_t(m.node(p), in_region, f"<{r}>"))
        for q in graph.neighbors(p):
            if nodes[q]["kind"] == "placeholder":
                out.append(_t(m.path(p, q), frontier, f"<{r}>"))
    return out


def grid_lines(m: Minter, n: int, cells: np.ndarray) -> list[str]:
    """A place's peripersonal grid."""
    g = m.grid(n)
    unknown = float(np.count_nonzero(cells == UNKNOWN)) / max(1, cells.size)
    return [
        _t(m.node(n), D.hasPeripersonalGrid, f"<{g}>"),
        _t(g, RDF_TYPE, f"<{D.PeripersonalGrid}>"),
        _t(g, D.inLayer, f"<{m.layer('peripersonal')}>"),
        _t(g, D.unknownFraction, lit_double(unknown)),
    ]


def room_lines(m: Minter, room, classes: tuple[str, ...], class_iris: Mapping[str, str] | None = None) -> list[str]:
    """A room (:class:`~dashkb.abox.semantic.Room`)."""
    iris = class_iris if class_iris is not None else class_iris_from_keys(classes)
    r = m.room(room.id)
    out = [
        _t(r, RDF_TYPE, f"<{D.Room}>"),
        _t(r, D.roomId, lit_int(room.id)),
        _t(r, D.placeCount, lit_int(len(room.places))),
        _t(r, D.isNovel, lit_bool(room.novel)),
        _t(r, D.inLayer, f"<{m.layer('semantic')}>"),
    ]
    for top in _most_likely(classes, room.probabilities):
        out.append(_t(r, D.mostLikelyCategory, f"<{iris[top]}>"))
    for p in room.places:
        out.append(_t(r, D.containsPlace, f"<{m.node(p)}>"))
    for key, p in zip(classes, room.probabilities):
        b = m.room_belief(room.id, key)
        out += [_t(r, D.hasCategoryBelief, f"<{b}>"), _t(b, RDF_TYPE, f"<{D.CategoryBelief}>"),
                _t(b, D.category, f"<{iris[key]}>"), _t(b, D.probability, lit_double(p))]
    return out


def robot_lines(m: Minter, pose, current_place: int | None) -> list[str]:
    """The robot: its pose (x [m], y [m], theta [rad]) when known, and its current place."""
    r = m.robot
    out = [_t(r, RDF_TYPE, f"<{D.Robot}>")]
    if pose is not None:
        out += [_t(r, D.x, lit_double(pose.x)), _t(r, D.y, lit_double(pose.y)),
                _t(r, D.theta, lit_double(pose.theta))]
    if current_place is not None:
        out.append(_t(r, D.atPlace, f"<{m.node(current_place)}>"))
    return out


def entity_keys(graph, semantics, grids: Mapping[int, np.ndarray], rooms) -> list[tuple]:
    """Every entity key of a knowledge base's layers (see the module docstring)."""
    keys: list[tuple] = [("kb",), ("robot",)]
    keys += [("node", n) for n in graph.nodes]
    keys += [("path", *sorted((a, b))) for a, b in graph.edges]
    keys += [("sem", n) for n in semantics.places()]
    keys += [("grid", n) for n in grids]
    keys += [("room", r.id) for r in rooms]
    return keys


def abox_lines(kb_id: str, topology, semantics, grids: Mapping[int, np.ndarray], pose,
               rooms=None) -> list[str]:
    """A fresh rendering of a whole knowledge base's ABox from its layers.

    Args:
        kb_id: the knowledge base id.
        topology: the :class:`~dashkb.abox.topological.TopologicalLayer`.
        semantics: the :class:`~dashkb.abox.semantic.SemanticLayer`.
        grids: place id -> (A, R) uint8 peripersonal grid.
        pose: the robot's :class:`~dashkb.perception.sensors.Pose2D` or None.
        rooms: the rooms (default: ``semantics.rooms(topology.graph)``).

    Returns:
        The N-Triples lines (no duplicates).
    """
    m = Minter(kb_id)
    g = topology.graph
    if rooms is None:
        rooms = semantics.rooms(g)
    iris = class_iris_from_keys(semantics.classes)
    out = kb_lines(m, semantics.novelty_threshold) + robot_lines(m, pose, topology.current_place)
    for n in g.nodes:
        out += node_lines(m, g, n)
    for a, b in g.edges:
        out += path_lines(m, g, a, b)
    for n in semantics.places():
        out += semantic_lines(m, semantics, n, iris)
    for n, cells in grids.items():
        out += grid_lines(m, n, cells)
    for r in rooms:
        out += room_lines(m, r, semantics.classes, iris)
    for rid, places in navigation_regions(g).items():
        out += region_lines(m, g, rid, places)
    return out
