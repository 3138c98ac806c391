"""The RDF view: declared terms, minted IRIs, and the view equal to the Python layers after
random updates (a property test)."""

import math
import re
from pathlib import Path

import networkx as nx
import numpy as np
import pyoxigraph as ox
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dashkb.abox import rdf
from dashkb.abox.kb import KnowledgeBase
from dashkb.abox.queries import NAMED_QUERIES, bind_arguments, sparql_of
from dashkb.abox.vocab import DASH, KB_BASE, D, declared_terms, iri
from dashkb.errors import InvalidInputError
from dashkb.tbox.ontology import known_class, known_classes

ROOT = Path(__file__).resolve().parents[2]
CLASSES = ("corridor", "doorway", "small_office", "large_office")


# ---------------------------------------------------------------------------------------------
# vocabulary
# ---------------------------------------------------------------------------------------------

def _terms_used_in_code() -> set[str]:
    used = set()
    for path in sorted((ROOT / "dashkb").rglob("*.py")):
        # doctest lines are examples (one shows that an undeclared name is refused)
        text = "\n".join(ln for ln in path.read_text(encoding="utf-8").splitlines() if ">>>" not in ln)
        used |= set(re.findall(r"\bD\.([A-Za-z_]\w*)", text))
        used |= set(re.findall(r"\bdash:([A-Za-z_]\w*)", text))
        used |= set(re.findall(r'\biri\("([A-Za-z_]\w*)"\)', text))
    return used


def _terms_used_in_queries() -> set[str]:
    used = set()
    for name, q in NAMED_QUERIES.items():
        for hops in (None, 1, 3):
            args = {"category": "corridor", "min_probability": 0.5 if hops != 1 else 0.2,
                    "place": 0, "max_hops": hops}
            values = bind_arguments(q, (), {p.name: args[p.name] for p in q.params})
            for text in sparql_of(name, values, rdf.Minter("x").node):
                used |= set(re.findall(r"\bdash:([A-Za-z_]\w*)", text))
    return used


def test_every_term_the_code_uses_is_declared_in_the_ontology():
    declared = declared_terms()
    used = _terms_used_in_code() | _terms_used_in_queries()
    assert {"Place", "Placeholder", "Path", "connects", "navigabilityProbability", "CategoryBelief"} <= used
    missing = sorted(used - declared - {"ttl"})  # "dash.ttl" in prose
    assert missing == []


def test_the_vocabulary_has_the_layers_affordances_and_the_imported_categories():
    declared = declared_terms()
    for name in ("PerceptualLayer", "PeripersonalLayer", "TopologicalLayer", "SemanticLayer", "Node", "Place",
                 "Placeholder", "View", "Path", "Room", "NavigationAffordance", "ExplorationAffordance",
                 "HumanInteractionAffordance", "CategoryBelief", "hasCategoryBelief", "probability",
                 "logLikelihood", "isNovel"):
        assert name in declared, name
    for key in known_classes():  # categories.ttl, same namespace, imported
        assert known_class(key).iri.startswith(DASH)
        assert known_class(key).iri[len(DASH):] in declared
    with pytest.raises(InvalidInputError, match="not declared"):
        iri("Plcae")
    with pytest.raises(InvalidInputError):
        D.NoSuchTerm  # noqa: B018


def test_dash_ttl_declares_its_subclasses_and_import():
    g = ox.Store()
    g.load(path=str(ROOT / "ontology" / "dash.ttl"), format=ox.RdfFormat.TURTLE)
    sub = ox.NamedNode("http://www.w3.org/2000/01/rdf-schema#subClassOf")

    def parents(name):
        return {q.object.value for q in g.quads_for_pattern(ox.NamedNode(DASH + name), sub, None)}

    assert parents("Place") == {DASH + "Node"} and parents("Placeholder") == {DASH + "Node"}
    assert parents("ExplorationAffordance") == {DASH + "Affordance"}
    assert parents("SemanticLayer") == {DASH + "Layer"}
    imports = list(g.quads_for_pattern(ox.NamedNode("https://dashkb.org/ontology"),
                                       ox.NamedNode("http://www.w3.org/2002/07/owl#imports"), None))
    assert [q.object.value for q in imports] == ["https://dashkb.org/ontology/categories"]


# ---------------------------------------------------------------------------------------------
# rendering
# ---------------------------------------------------------------------------------------------

def _small_kb(kb_id="small", store=None):
    kb = KnowledgeBase(kb_id, store=store)
    a = kb.add_place((0.0, 0.0))
    b = kb.add_place((0.8, 0.0))
    c = kb.add_placeholder((1.6, 0.0))
    kb.add_path(a, b, 0.75, travelled=True)
    kb.add_path(b, c, 0.5)
    kb.set_semantics(a, [0.7, 0.1, 0.1, 0.1], -420.0)
    kb.set_semantics(b, [0.1, 0.1, 0.2, 0.6], -1e-5)
    kb.set_grid(a, np.full((56, 21), 2, np.uint8))
    kb.set_pose((0.1, 0.0, 0.5))
    kb.set_current_place(a)
    return kb, (a, b, c)


def test_rendering_has_minted_iris_only_and_canonical_literals():
    kb, (a, b, c) = _small_kb()
    lines = kb.rendered_lines()
    triples = list(ox.parse("\n".join(lines), format=ox.RdfFormat.N_TRIPLES))
    assert len(triples) == len(lines)
    for t in triples:
        assert not isinstance(t.subject, ox.BlankNode) and not isinstance(t.object, ox.BlankNode)
        assert t.subject.value.startswith(KB_BASE + "small")
        assert t.predicate.value.startswith(DASH) or t.predicate.value.endswith("#type")
    # the store gives back exactly the rendered lines (canonical lexical forms: -1e-05 -> -0.00001)
    assert kb.rdf_lines() == lines
    assert f'<{kb.minter.node(b)}> <{D.logLikelihood}> "-0.00001"^^<http://www.w3.org/2001/XMLSchema#double> .' in lines
    # the path to the placeholder is an exploration affordance tied to view 0 of place b
    p = kb.minter.path(b, c)
    assert f"<{p}> <{rdf.RDF_TYPE}> <{D.ExplorationAffordance}> ." in lines
    assert f"<{p}> <{D.throughView}> <{kb.minter.view(b, 0)}> ." in lines
    assert f"<{p}> <{D.fromPlace}> <{kb.minter.node(b)}> ." in lines
    # 8 views per place, none for the placeholder
    views = [t for t in triples if t.predicate.value == D.viewOf]
    assert len(views) == 16
    assert f"<{kb.minter.grid(a)}> <{D.unknownFraction}> {rdf.lit_double(1.0)} ." in lines


def test_kb_id_and_class_keys_are_checked():
    with pytest.raises(InvalidInputError):
        KnowledgeBase("bad id with spaces")
    with pytest.raises(InvalidInputError):
        KnowledgeBase("x/../y")
    from dashkb.abox.semantic import SemanticLayer

    with pytest.raises(InvalidInputError):
        KnowledgeBase("ok", semantics=SemanticLayer(("corridor", "kitchen")))


# ---------------------------------------------------------------------------------------------
# the property test: random updates, then RDF view == fresh rendering of the layers
# ---------------------------------------------------------------------------------------------

_OPS = ("place", "placeholder", "path", "promote", "semantics", "remove_path", "set_path", "remove_node",
        "grid", "threshold", "pose", "current", "clear_semantics")


def _apply(kb: KnowledgeBase, op: str, k: int, u: float) -> None:
    g = kb.graph
    nodes = sorted(g.nodes)
    places = kb.topology.places()
    placeholders = kb.topology.placeholders()
    if op in ("place", "placeholder"):
        # a free lattice cell next to an existing node (or the origin)
        base = g.nodes[nodes[k % len(nodes)]]["lattice"] if nodes else (0, 0)
        di, dj = [(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)][k % 8]
        ij = (base[0] + di, base[1] + dj)
        if kb.topology.node_at_lattice(ij) is None:
            xy = (ij[0] * 0.8 + 0.3 * (u - 0.5), ij[1] * 0.8)
            (kb.add_place if op == "place" else kb.add_placeholder)(xy, lattice=ij)
    elif op == "path" and nodes:
        a = nodes[k % len(nodes)]
        ia = g.nodes[a]["lattice"]
        for di, dj in [(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)]:
            b = kb.topology.node_at_lattice((ia[0] + di, ia[1] + dj))
            if (b is not None and not g.has_edge(a, b)
                    and "place" in (g.nodes[a]["kind"], g.nodes[b]["kind"])):
                kb.add_path(a, b, u, travelled=k % 3 == 0)
                break
    elif op == "promote" and placeholders:
        kb.promote(placeholders[k % len(placeholders)])
    elif op == "semantics" and places:
        p = np.array([u, 1.0 - u, (k % 7) / 7.0, 0.25]) + 1e-3
        kb.set_semantics(places[k % len(places)], p / p.sum(), -300.0 - 400.0 * u)
    elif op == "clear_semantics" and places:
        kb.clear_semantics(places[k % len(places)])
    elif op in ("remove_path", "set_path") and g.number_of_edges():
        a, b = sorted(g.edges)[k % g.number_of_edges()]
        if op == "remove_path":
            kb.remove_path(a, b)
        else:
            kb.set_path(a, b, probability=u, travelled=bool(k % 2))
    elif op == "remove_node" and nodes and k % 4 == 0:
        kb.remove_node(nodes[k % len(nodes)])
    elif op == "grid" and places:
        rng = np.random.default_rng(k)
        kb.set_grid(places[k % len(places)], rng.integers(0, 3, (56, 21), dtype=np.uint8))
    elif op == "threshold":
        kb.set_novelty_threshold(-500.0 if k % 3 else -math.inf)
    elif op == "pose":
        kb.set_pose(None if k % 5 == 0 else (u, -u, 3.0 * u - 1.5))
    elif op == "current":
        kb.set_current_place(None if not places or k % 4 == 0 else places[k % len(places)])


_steps = st.lists(st.tuples(st.sampled_from(_OPS), st.integers(0, 10_000), st.floats(0.0, 1.0)),
                  min_size=1, max_size=40)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(steps=_steps, batched=st.booleans())
def test_rdf_view_equals_a_fresh_rendering_after_random_updates(steps, batched):
    kb = KnowledgeBase("prop")
    kb.add_place((0.0, 0.0), lattice=(0, 0))
    if batched:
        with kb.batch():
            for op, k, u in steps:
                _apply(kb, op, k, u)
    else:
        for op, k, u in steps:
            _apply(kb, op, k, u)
            # write-through: after every single mutation the store is in step
            assert kb.store.graph_lines(kb.graph_iri) == kb.rendered_lines()
    view = kb.rdf_lines()
    fresh = set(rdf.abox_lines(kb.kb_id, kb.topology, kb.semantics, kb.grids, kb.pose))
    assert view == fresh
    # and a knowledge base built anew from the same layers renders the same graph
    again = KnowledgeBase("prop", topology=kb.topology, semantics=kb.semantics, grids=kb.grids, pose=kb.pose)
    assert again.rdf_lines() == view
    # the view counts what the layers hold (checked against the layers, not the renderer)
    def count(where):
        return kb.sparql(f"SELECT (COUNT(DISTINCT ?s) AS ?n) WHERE {{ {where} }}").rows[0][0]

    g = kb.graph
    places = kb.topology.places()
    assert count("?s a dash:Place") == len(places)
    assert count("?s a dash:Placeholder") == len(kb.topology.placeholders())
    assert count("?s a dash:Path") == g.number_of_edges()
    assert count("?s a dash:ExplorationAffordance") == sum(
        1 for a, b in g.edges if "placeholder" in (g.nodes[a]["kind"], g.nodes[b]["kind"]))
    assert count("?s a dash:View") == 8 * len(places)
    assert count("?s a dash:CategoryBelief ; ^dash:hasCategoryBelief/a dash:Place") == 4 * len(kb.semantics)
    novel = sum(kb.semantics.get(p).novel for p in kb.semantics.places())
    assert count("?s a dash:HumanInteractionAffordance") == novel
    assert count("?s a dash:Room") == len(kb.rooms())
    assert count("?s a dash:PeripersonalGrid") == len(kb.grids)
    assert count("?s a dash:Region") == nx.number_connected_components(g.subgraph(places))


def test_sync_repairs_changes_that_bypassed_the_api():
    kb, (a, b, c) = _small_kb("sync")
    kb.graph.edges[a, b]["probability"] = 0.123   # behind the knowledge base's back
    assert not kb.in_step()
    assert kb.sync() == 2  # one triple out, one in
    assert kb.in_step()


def test_rdflib_graph_reads_the_same_abox():
    import rdflib

    kb, (a, b, c) = _small_kb("rdflibview")
    g = kb.rdflib_graph()
    assert len(g) == len(kb.rdf_lines())
    node = rdflib.URIRef(kb.minter.node(a))
    assert (node, rdflib.RDF.type, rdflib.URIRef(D.Place)) in g


def test_fast_result_parsing_equals_reading_the_terms():
    from dashkb.abox.store import _result_from_ox, _result_from_tsv

    store = ox.Store()
    rng = np.random.default_rng(0)
    xsd = "http://www.w3.org/2001/XMLSchema#"
    values = [ox.Literal(float(v)) for v in rng.normal(size=40) * 10.0 ** rng.integers(-20, 20, 40)]
    values += [ox.Literal(int(v)) for v in rng.integers(-10**12, 10**12, 10)]
    values += [ox.Literal(True), ox.Literal(False), ox.Literal('a"b\tc\nd\\e é ✓ \u0001'),
               ox.Literal("x", language="en"), ox.NamedNode("http://a/b?c=d#e")]
    values += [ox.Literal(lex, datatype=ox.NamedNode(xsd + dt)) for lex, dt in
               [("5", "decimal"), ("1.5E3", "double"), ("007", "integer"), ("bad", "integer"), ("INF", "double"),
                ("-INF", "double"), ("2020-01-01", "date"), ("1", "boolean")]]
    for i, v in enumerate(values):
        store.add(ox.Quad(ox.NamedNode(f"http://s/{i}"), ox.NamedNode("http://p"), v))
    q = "SELECT ?s ?o ?u WHERE { ?s <http://p> ?o OPTIONAL { ?s <http://q> ?u } } ORDER BY ?s"
    slow = _result_from_ox(store.query(q))
    fast = _result_from_tsv(store.query(q).serialize(format=ox.QueryResultsFormat.TSV))
    assert fast == slow and len(fast) == len(values)
    assert all(type(a) is type(b) for ra, rb in zip(fast.rows, slow.rows) for a, b in zip(ra, rb))


def test_any_name_makes_a_valid_kb_id():
    from dashkb.abox.rdf import KB_ID_PATTERN, check_kb_id, kb_id_from_name

    deep = "/some/" + "very-long-folder/" * 8
    names = ["floor-5", "cold:stockholm-5", ".hidden", "...", "", "ü/ä map.yaml", deep + "a/map.yaml",
             deep + "b/map.yaml", deep + "a/map.yaml-explore"]
    ids = [kb_id_from_name(n) for n in names]
    assert all(KB_ID_PATTERN.match(i) and check_kb_id(i) == i for i in ids), ids
    assert ids[:3] == ["floor-5", "cold-stockholm-5", "hidden"] and ids[4] == "kb"
    assert len(set(ids[6:])) == 3  # long paths stay apart
    assert ids[6].endswith("-a-map.yaml") and ids[8].endswith("-a-map.yaml-explore")
    assert [kb_id_from_name(i) for i in ids] == ids  # a valid id is kept


def test_a_mapper_takes_a_path_as_its_knowledge_base_name():
    import numpy as np

    from dashkb.abox.mapping import Mapper

    class Fitted:  # the Mapper only needs a fitted model's classes here
        classes_ = np.array([0, 1, 2, 3])

    long_name = "/some/" + "very-long-folder/" * 8 + "map.yaml-explore"
    m = Mapper(Fitted(), kb_id=long_name)
    assert len(m.kb_id) == 64 and m.kb_id.endswith("-map.yaml-explore")
