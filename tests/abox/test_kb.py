"""The knowledge base: the query suite on the embedded store and on an Oxigraph server,
adversarial arguments, raw SPARQL errors, write-through of the mapping update, save/load
exactness and crash safety, and the `dashkb query` command."""

import itertools
import json
import math
import os
import uuid
from pathlib import Path

import networkx as nx
import numpy as np
import pytest

from dashkb.abox import kb as kb_module
from dashkb.abox.kb import FORMAT_VERSION, KnowledgeBase
from dashkb.abox.oxigraph_server import OxigraphServer, oxigraph_binary
from dashkb.abox.store import EmbeddedStore, RemoteStore
from dashkb.cli import main
from dashkb.errors import DataNotFoundError, FileFormatError, InvalidInputError, RefusedError, StoreError
from dashkb.perception import io as file_io
from dashkb.perception.maps import FREE, OCCUPIED, OccupancyMap

CORRIDOR_ROOM = [(0.8 + 0.6 + 0.5) / 3, (0.1 + 0.2 + 0.3) / 3, (0.05 + 0.1 + 0.1) / 3, (0.05 + 0.1 + 0.1) / 3]


# ---------------------------------------------------------------------------------------------
# stores
# ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """An `oxigraph serve` on a free loopback port for this module's tests, stopped after."""
    if oxigraph_binary() is None:
        pytest.skip("the `oxigraph` server command is absent (it comes with the PyPI package `oxigraph`)")
    with OxigraphServer(tmp_path_factory.mktemp("oxigraph-data")) as srv:
        yield srv


@pytest.fixture(params=["embedded", "remote"])
def make_store(request):
    if request.param == "embedded":
        return EmbeddedStore
    srv = request.getfixturevalue("server")
    return lambda: RemoteStore(srv.url)


def _kb_id() -> str:
    return "t-" + uuid.uuid4().hex[:10]  # distinct graphs on the shared server


# ---------------------------------------------------------------------------------------------
# a hand-built knowledge base with known answers
# ---------------------------------------------------------------------------------------------

def _known_kb(store=None, kb_id=None) -> KnowledgeBase:
    """
    j=1:   3 corridor --- 4 corridor (novel) --- 5 placeholder
           |              |                    /
    j=0:   0 corridor --- 1 doorway ---------- 2 small office (novel) --- 6 placeholder
           |
    j=-1:  7 placeholder
    paths: 0-1 0.9 travelled, 1-2 0.8, 0-3 0.95, 3-4 0.7, 4-1 0.6; exploration 4-5 0.5, 2-6 0.4,
    0-7 0.3, 1-5 0.2. Novelty threshold -600.
    """
    kb = KnowledgeBase(kb_id or _kb_id(), store=store)
    with kb.batch():
        ids = [kb.add_place((0.0, 0.0)), kb.add_place((0.8, 0.0)), kb.add_place((1.6, 0.0)),
               kb.add_place((0.0, 0.8)), kb.add_place((0.8, 0.8)), kb.add_placeholder((1.6, 0.8)),
               kb.add_placeholder((2.4, 0.0)), kb.add_placeholder((0.0, -0.8))]
        assert ids == list(range(8))
        for a, b, p in [(0, 1, 0.9), (1, 2, 0.8), (0, 3, 0.95), (3, 4, 0.7), (4, 1, 0.6), (4, 5, 0.5),
                        (2, 6, 0.4), (0, 7, 0.3), (1, 5, 0.2)]:
            kb.add_path(a, b, p, travelled=(a, b) == (0, 1))
        kb.set_novelty_threshold(-600.0)
        for n, p, ll in [(0, [0.8, 0.1, 0.05, 0.05], -400.0), (1, [0.1, 0.7, 0.1, 0.1], -450.0),
                         (2, [0.05, 0.05, 0.6, 0.3], -900.0), (3, [0.6, 0.2, 0.1, 0.1], -420.0),
                         (4, [0.5, 0.3, 0.1, 0.1], -800.0)]:
            kb.set_semantics(n, p, ll)
        kb.set_pose((0.0, 0.0, 0.0))
        kb.set_current_place(0)
    return kb


def test_named_queries_give_the_known_answers(make_store):
    kb = _known_kb(make_store())
    assert kb.in_step()
    poc = kb.places_of_category("corridor", 0.5)
    assert poc.columns == ("place", "probability", "x", "y")
    assert [(r[0], r[1]) for r in poc] == [(0, 0.8), (3, 0.6), (4, 0.5)]
    assert kb.places_of_category("corridor", 0.55).column("place") == [0, 3]
    assert kb.places_of_category("small_office", 0.2).column("place") == [2]
    assert kb.places_of_category("small_office", 0.05).column("place") == [2, 1, 3, 4, 0]  # full scan form
    assert kb.places_of_category("large_office", 0.25).column("place") == [2]

    reach = kb.placeholders_reachable(0)
    assert [(r[0], r[1], r[2]) for r in reach] == [(5, 1, 0.2), (5, 4, 0.5), (6, 2, 0.4), (7, 0, 0.3)]
    assert reach.column("hops") == [None] * 4
    one = kb.placeholders_reachable(0, 1).to_dicts()
    assert [(d["placeholder"], d["via"], d["hops"], d["probability"]) for d in one] == [(7, 0, 1, 0.3)]
    two = kb.placeholders_reachable(0, 2)
    assert [(r[0], r[1], r[3]) for r in two] == [(7, 0, 1), (5, 1, 2)]
    assert two.column("probability") == pytest.approx([0.3, 0.9 * 0.2])
    three = kb.placeholders_reachable(0, 3)
    assert [(r[0], r[1], r[3]) for r in three] == [(5, 4, 3), (7, 0, 1), (6, 2, 3), (5, 1, 2)]
    assert three.column("probability") == pytest.approx([0.95 * 0.7 * 0.5, 0.3, 0.9 * 0.8 * 0.4, 0.18])
    assert three.column("path_probability") == [0.5, 0.3, 0.4, 0.2]

    paths = kb.path_affordances(1).to_dicts()
    assert [(d["neighbour"], d["kind"], d["affordance"], d["probability"], d["travelled"], d["view"])
            for d in paths] == [(0, "place", "navigation", 0.9, True, 4),
                                (2, "place", "navigation", 0.8, False, 0),
                                (4, "place", "navigation", 0.6, False, 2),
                                (5, "placeholder", "exploration", 0.2, False, 1)]
    assert paths[0]["length"] == pytest.approx(0.8)
    ph = kb.path_affordances(5).to_dicts()
    assert [(d["neighbour"], d["affordance"], d["view"]) for d in ph] == [(1, "exploration", None),
                                                                          (4, "exploration", None)]

    novel = kb.novel_places()
    assert novel.column("place") == [2, 4] and novel.column("log_likelihood") == [-900.0, -800.0]
    assert novel.column("affordance") == [kb.minter.ask(2), kb.minter.ask(4)]

    rooms = kb.room_categories().to_dicts()
    assert [(d["room"], d["category"], d["places"], d["novel"]) for d in rooms] == [
        (0, "corridor", 3, False), (2, "small_office", 1, True)]
    assert rooms[0]["probability"] == pytest.approx(CORRIDOR_ROOM[0])
    assert kb.room_categories("small_office").column("room") == [2]

    cats = kb.place_categories(4)
    assert [(r[0], r[1], r[2]) for r in cats] == [("corridor", 0.5, True), ("doorway", 0.3, False),
                                                   ("large_office", 0.1, False), ("small_office", 0.1, False)]


def _brute_force_reachable(g: nx.Graph, start: int, hops: int) -> dict:
    """(placeholder, via) -> (fewest paths, best product) over simple chains of <= hops paths."""
    out = {}

    def walk(node, seen, prob, n):
        for nb in g.neighbors(node):
            p = prob * g.edges[node, nb]["probability"]
            if g.nodes[nb]["kind"] == "placeholder":
                key = (nb, node)
                h, q = out.get(key, (math.inf, 0.0))
                out[key] = (min(h, n + 1), max(q, p))
            elif nb not in seen and n + 1 < hops:
                walk(nb, seen | {nb}, p, n + 1)

    walk(start, {start}, 1.0, 0)
    return out


def test_reachable_placeholders_agree_with_brute_force_on_a_random_map():
    rng = np.random.default_rng(3)
    kb = KnowledgeBase(_kb_id())
    with kb.batch():
        for i, j in itertools.product(range(6), range(6)):
            if rng.random() < 0.75:
                (kb.add_place if rng.random() < 0.8 else kb.add_placeholder)((0.8 * i, 0.8 * j), lattice=(i, j))
        g = kb.graph
        for a, b in itertools.combinations(sorted(g.nodes), 2):
            ia, ib = g.nodes[a]["lattice"], g.nodes[b]["lattice"]
            both_ph = g.nodes[a]["kind"] == g.nodes[b]["kind"] == "placeholder"
            if max(abs(ia[0] - ib[0]), abs(ia[1] - ib[1])) == 1 and not both_ph and rng.random() < 0.6:
                kb.add_path(a, b, float(rng.uniform(0.1, 1.0)))
    g = kb.graph
    for start in kb.topology.places()[:6]:
        for hops in (1, 2, 3):
            got = {(r[0], r[1]): (r[3], r[4]) for r in kb.placeholders_reachable(start, hops)}
            want = _brute_force_reachable(g, start, hops)
            assert got.keys() == want.keys()
            for k in want:
                assert got[k][0] == want[k][0] and got[k][1] == pytest.approx(want[k][1], rel=1e-12)
        # unbounded: every exploration path out of the start's navigation component
        comp = nx.node_connected_component(g.subgraph(kb.topology.places()), start)
        want = {(q, p) for p in comp for q in g.neighbors(p) if g.nodes[q]["kind"] == "placeholder"}
        assert {(r[0], r[1]) for r in kb.placeholders_reachable(start)} == want


ADVERSARIAL = ['corridor" } DROP ALL { "', "corridor'", "} ; DROP ALL ; SELECT * WHERE {", "DROP ALL",
               'corridor\\', "<http://x>", "?key", "corridor\n", '""" ) } . CLEAR DEFAULT', "", "corridor "]


def test_adversarial_arguments_return_nothing_and_change_nothing(make_store):
    kb = _known_kb(make_store())
    before = kb.rdf_lines()
    size = kb.store.size()
    for text in ADVERSARIAL:
        assert len(kb.places_of_category(text, 0.0)) == 0
        assert len(kb.places_of_category(text, 0.9)) == 0
        assert len(kb.room_categories(text)) == 0
    for bad in ["0 } DROP ALL {", "1; DROP ALL", "-1", "1.5", "<x>", None, True]:
        with pytest.raises(InvalidInputError):
            kb.path_affordances(bad)
        with pytest.raises(InvalidInputError):
            kb.placeholders_reachable(bad)
    for bad in ["DROP ALL", 0, 6, 2.5, True]:
        with pytest.raises(InvalidInputError):
            kb.placeholders_reachable(0, bad)
    for bad in ["0.5) } DROP ALL {", 1.5, -0.1, math.nan]:
        with pytest.raises(InvalidInputError):
            kb.places_of_category("corridor", bad)
    with pytest.raises(InvalidInputError, match="no named query"):
        kb.query("DROP ALL")
    assert kb.rdf_lines() == before and kb.store.size() == size
    assert kb.places_of_category("corridor").column("place") == [0, 3, 4]


def test_raw_sparql_from_a_file_and_its_errors(make_store, tmp_path):
    kb = _known_kb(make_store())
    good = tmp_path / "novel.rq"
    good.write_text("SELECT ?id WHERE {\n  ?p a dash:Place ; dash:isNovel true ; dash:nodeId ?id .\n}\nORDER BY ?id\n")
    assert kb.sparql_file(good).column("id") == [2, 4]
    assert kb.sparql("ASK { ?p a dash:Room }").rows == ((True,),)
    bad = tmp_path / "bad.rq"
    bad.write_text("SELECT ?p WHERE {\n  ?p a dash:Place ;\n     dash:nodeId }\nORDER BY ?p\n")
    with pytest.raises(FileFormatError) as info:
        kb.sparql_file(bad)
    assert info.value.line == 3 and info.value.path == str(bad)
    assert str(info.value).startswith(f"{bad}:3: SPARQL syntax error: error at 3:18: expected one of")
    update = tmp_path / "drop.rq"
    update.write_text("DROP ALL\n")
    size = kb.store.size()
    with pytest.raises(FileFormatError) as info:   # an update is not a query: refused, not run
        kb.sparql_file(update)
    assert info.value.path == str(update) and info.value.line is not None
    assert kb.store.size() == size
    with pytest.raises(DataNotFoundError):
        kb.sparql_file(tmp_path / "absent.rq")
    with pytest.raises(InvalidInputError, match="line 1"):
        kb.sparql("SELECT WHERE")


def test_mutations_are_validated():
    kb = _known_kb()
    with pytest.raises(InvalidInputError, match="already holds node"):
        kb.add_place((0.1, 0.1))
    with pytest.raises(InvalidInputError, match="not in neighbouring"):
        kb.add_path(0, 2, 0.5)
    with pytest.raises(InvalidInputError, match="both placeholders"):
        kb.add_path(5, 6, 0.5)
    with pytest.raises(InvalidInputError, match="exists already"):
        kb.add_path(0, 1, 0.5)
    with pytest.raises(InvalidInputError):
        kb.add_path(0, 3, 1.5)
    with pytest.raises(InvalidInputError, match="is a placeholder"):
        kb.set_semantics(5, [1, 0, 0, 0], 0.0)
    with pytest.raises(InvalidInputError, match=r"shape \(56, 21\)"):
        kb.set_grid(0, np.zeros((21, 56), np.uint8))
    with pytest.raises(InvalidInputError):
        kb.promote(0)
    assert kb.in_step()


def test_promote_and_remove_keep_the_view_in_step(make_store):
    kb = _known_kb(make_store())
    kb.promote(5)
    assert kb.path_affordances(4).to_dicts()[-1]["affordance"] == "navigation"
    assert (5, 1) not in {(r[0], r[1]) for r in kb.placeholders_reachable(0)}
    kb.set_grid(5, np.zeros((56, 21), np.uint8))
    kb.remove_node(0)                    # also the robot's place: the robot is nowhere now
    assert kb.topology.current_place is None
    kb.remove_path(1, 2)                 # 2 becomes its own region
    assert kb.placeholders_reachable(2).column("placeholder") == [6]
    assert kb.in_step()


# ---------------------------------------------------------------------------------------------
# the mapping update, written through
# ---------------------------------------------------------------------------------------------

def _two_rooms(res=0.05):
    cells = np.zeros((int(3 / res), int(8 / res)), np.uint8)
    cells[0, :] = cells[-1, :] = OCCUPIED
    cells[:, 0] = cells[:, -1] = OCCUPIED
    cells[:, int(4 / res)] = OCCUPIED
    cells[int(1.05 / res):int(1.95 / res), int(4 / res)] = FREE
    return OccupancyMap(cells, res)


def test_update_topology_is_written_through():
    from dashkb.abox.topological import TopologicalLayer

    world = _two_rooms()
    kb = KnowledgeBase(_kb_id(), topology=TopologicalLayer(origin=(1.0, 1.5)))
    changed = 0
    for x in np.arange(1.0, 5.01, 0.4):
        win = world.crop(x - 5, 1.5 - 5, x + 5, 1.5 + 5)
        rep = kb.update_topology(win, (x, 1.5))
        changed += rep.changed
        assert kb.in_step()
    assert changed >= 3 and len(kb.topology.places()) >= 4
    here = kb.minter.node(kb.topology.current_place)
    assert kb.sparql(f"ASK {{ <{kb.minter.robot}> dash:atPlace <{here}> }}").rows == ((True,),)


# ---------------------------------------------------------------------------------------------
# save and load
# ---------------------------------------------------------------------------------------------

def _rich_kb(kb_id="saved", store=None) -> KnowledgeBase:
    kb = _known_kb(store, kb_id)
    rng = np.random.default_rng(7)
    with kb.batch():
        for p in kb.topology.places():
            kb.set_grid(p, rng.integers(0, 3, (56, 21), dtype=np.uint8))
        kb.set_pose((1.25, -0.5, 0.1))  # 0.1 + pi - pi is not 0.1 in floating point
        kb.set_semantics(3, [1 / 3, 1 / 3, 1 / 6, 1 / 6], -512.25)
    kb.topology.step = 17
    kb.topology.graph.graph["dropped_cells"] = {"3,-2": 2, "0,5": 1}  # TopologyParams.max_drops counts
    kb.topology.graph.graph["path_misses"] = {"1,2": 1}  # TopologyParams.remove_after counts
    kb.set_metadata("world", "hand-built")
    kb.set_metadata("seeds", [1, 2, 3])
    return kb


def _assert_same(a: KnowledgeBase, b: KnowledgeBase) -> None:
    ga, gb = a.topology.graph, b.topology.graph
    assert ga.graph == gb.graph
    assert dict(ga.nodes(data=True)) == dict(gb.nodes(data=True))
    assert {tuple(sorted(e[:2])): e[2] for e in ga.edges(data=True)} == {
        tuple(sorted(e[:2])): e[2] for e in gb.edges(data=True)}
    for name in ("step", "next_id", "current_place", "_by_lattice", "params"):
        assert getattr(a.topology, name) == getattr(b.topology, name), name
    assert a.topology.lattice == b.topology.lattice
    sa, sb = a.semantics.arrays(), b.semantics.arrays()
    for x, y in zip(sa, sb):
        assert x.dtype == y.dtype and np.array_equal(x, y)
    assert a.semantics.classes == b.semantics.classes
    assert a.semantics.novelty_threshold == b.semantics.novelty_threshold
    assert a.grids.keys() == b.grids.keys()
    for p in a.grids:
        assert a.grids[p].dtype == b.grids[p].dtype == np.uint8 and np.array_equal(a.grids[p], b.grids[p])
    assert dict(a.grid_headings) == dict(b.grid_headings)
    assert a.pose == b.pose and dict(a.metadata) == dict(b.metadata) and a.kb_id == b.kb_id
    assert [(r.id, r.places, r.novel) for r in a.rooms()] == [(r.id, r.places, r.novel) for r in b.rooms()]
    assert a.rdf_lines() == b.rdf_lines()  # no blank nodes: isomorphic = equal


def test_save_and_load_reproduce_every_layer(tmp_path):
    kb = _rich_kb()
    out = kb.save(tmp_path / "kb")
    assert sorted(p.name for p in out.iterdir()) == ["abox.nt", "layers.npz", "manifest.json"]
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["format"] == "dashkb.knowledge_base" and manifest["version"] == FORMAT_VERSION
    back = KnowledgeBase.load(out)
    _assert_same(kb, back)
    # the saved RDF is the view, line for line
    saved = {ln for ln in (out / "abox.nt").read_text().splitlines() if ln}
    assert saved == kb.rdf_lines()
    # and the loaded knowledge base keeps working (write-through after load)
    back.promote(7)
    assert back.in_step()


def test_save_and_load_through_the_server(server, tmp_path):
    kb = _rich_kb(_kb_id(), RemoteStore(server.url))
    kb.save(tmp_path / "remote")
    back = KnowledgeBase.load(tmp_path / "remote", store=RemoteStore(server.url))
    _assert_same(kb, back)
    local = KnowledgeBase.load(tmp_path / "remote")  # the same folder into the embedded store
    assert local.rdf_lines() == kb.rdf_lines()


def test_a_failure_while_writing_leaves_the_previous_version(tmp_path, monkeypatch):
    kb = _rich_kb()
    target = kb.save(tmp_path / "kb")
    kb.promote(5)
    kb.set_metadata("version", 2)

    def broken(*args, **kwargs):
        raise OSError("disk full (injected)")

    monkeypatch.setattr(kb_module.np, "savez_compressed", broken)
    with pytest.raises(OSError, match="injected"):
        kb.save(target)
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kb"]  # no half-written sibling left
    old = KnowledgeBase.load(target)
    assert "version" not in old.metadata and old.graph.nodes[5]["kind"] == "placeholder"
    kb.save(target)
    assert KnowledgeBase.load(target).metadata["version"] == 2


def test_a_crash_between_the_two_renames_is_recovered_on_load(tmp_path, monkeypatch):
    kb = _rich_kb()
    target = kb.save(tmp_path / "kb")
    kb.set_metadata("version", 2)
    monkeypatch.setattr(file_io, "exchange_paths", lambda a, b: False)  # no renameat2: two renames
    real_rename = os.rename
    calls = []

    def rename(src, dst):
        calls.append((Path(src).name, Path(dst).name))
        if len(calls) == 2:
            raise OSError("power cut (injected)")
        return real_rename(src, dst)

    monkeypatch.setattr(kb_module.os, "rename", rename)
    with pytest.raises(OSError, match="injected"):
        kb.save(target)
    monkeypatch.setattr(kb_module.os, "rename", real_rename)
    assert calls[0] == ("kb", ".kb.old")
    assert not target.exists() and (tmp_path / ".kb.old" / "manifest.json").is_file()
    with pytest.warns(RuntimeWarning, match="interrupted save"):
        old = KnowledgeBase.load(target)
    assert "version" not in old.metadata
    kb.save(target)  # the next save completes and removes the leftover
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kb"]
    assert KnowledgeBase.load(target).metadata["version"] == 2


def test_damaged_or_foreign_folders_are_refused(tmp_path):
    kb = _rich_kb()
    target = kb.save(tmp_path / "kb")
    (target / "layers.npz").write_bytes(b"garbage")
    with pytest.raises(FileFormatError, match="checksum"):
        KnowledgeBase.load(target)
    kb.save(target)
    m = json.loads((target / "manifest.json").read_text())
    m["version"] = FORMAT_VERSION + 1
    (target / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(FileFormatError, match="not supported"):
        KnowledgeBase.load(target)
    other = tmp_path / "photos"
    other.mkdir()
    (other / "cat.jpg").write_bytes(b"x")
    with pytest.raises(InvalidInputError, match="not overwriting"):
        kb.save(other)
    assert (other / "cat.jpg").read_bytes() == b"x"
    with pytest.raises(DataNotFoundError):
        KnowledgeBase.load(tmp_path / "nothing")


def test_an_on_disk_embedded_store_keeps_the_view(tmp_path):
    store = EmbeddedStore(tmp_path / "oxigraph")
    kb = _known_kb(store, "ondisk")
    lines = kb.rdf_lines()
    with pytest.raises(StoreError, match="cannot open"):
        EmbeddedStore(tmp_path / "oxigraph")  # one process at a time
    store.store.flush()
    del kb, store
    import gc

    gc.collect()
    again = EmbeddedStore(tmp_path / "oxigraph")
    assert again.graph_lines("https://dashkb.org/kb/ondisk") == lines


def test_a_server_that_is_gone_is_a_clear_error():
    from dashkb.abox.oxigraph_server import free_loopback_port

    with pytest.raises(StoreError, match="cannot reach"):
        KnowledgeBase(_kb_id(), store=RemoteStore(f"http://127.0.0.1:{free_loopback_port()}", timeout=2))


# ---------------------------------------------------------------------------------------------
# the command
# ---------------------------------------------------------------------------------------------

def test_cli_query_prints_a_table_and_writes_json(tmp_path, capsys):
    target = _rich_kb().save(tmp_path / "kb")
    assert main(["query", str(target), "places_of_category", "corridor", "min_probability=0.55",
                 "--json", str(tmp_path / "out.json")]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0].split() == ["place", "probability", "x", "y"] and "(1 row)" in out
    data = json.loads((tmp_path / "out.json").read_text())
    from tests.cli_docs import assert_json_documented

    assert_json_documented("query", data)
    assert data["columns"] == ["place", "probability", "x", "y"] and data["rows"] == [[0, 0.8, 0.0, 0.0]]
    assert main(["query", str(target), "placeholders_reachable", "0", "2"]) == 0
    assert "(2 rows)" in capsys.readouterr().out
    q = tmp_path / "q.rq"
    q.write_text("SELECT ?id WHERE {\n  ?r a dash:Room ; dash:roomId ?id\n} ORDER BY ?id\n")
    assert main(["query", str(target), "--sparql", str(q)]) == 0
    assert capsys.readouterr().out.split()[:4] == ["id", "--", "0", "2"]
    q.write_text("SELECT ?id WHERE {\n  ?r a dash:Room ;\n   dash:roomId }\n")
    assert main(["query", str(target), "--sparql", str(q)]) == 2
    err = capsys.readouterr().err
    assert f"{q}:3: SPARQL syntax error" in err and "Traceback" not in err
    assert main(["query", str(target), "nosuch"]) == 2
    assert "no named query 'nosuch'" in capsys.readouterr().err
    assert main(["query", str(target), "path_affordances", "0 } DROP ALL {"]) == 2
    assert "node id" in capsys.readouterr().err


def test_cli_help_lists_the_named_queries(capsys):
    with pytest.raises(SystemExit):
        main(["query", "--help"])
    out = capsys.readouterr().out
    for name in ("places_of_category", "placeholders_reachable", "path_affordances", "novel_places", "rooms"):
        assert name in out


def test_move_nodes_moves_positions_keeps_cells_and_paths_and_writes_through(tmp_path):
    kb = KnowledgeBase("move")
    a = kb.add_place((0.0, 0.0))
    b = kb.add_place((0.8, 0.0))
    c = kb.add_placeholder((1.6, 0.0))
    kb.add_path(a, b, 1.0, travelled=True)
    kb.add_path(b, c, 0.5)
    kb.move_nodes({b: (1.25, 0.3), c: np.array([2.0, 0.35])})
    g = kb.topology.graph
    assert g.nodes[b]["xy"] == (1.25, 0.3) and g.nodes[c]["xy"] == (2.0, 0.35)
    assert g.nodes[b]["lattice"] == (1, 0) and kb.topology.node_at_lattice((1, 0)) == b
    assert g.has_edge(a, b) and g.edges[a, b]["travelled"] and g.has_edge(b, c)
    assert kb.in_step()
    back = KnowledgeBase.load(kb.save(tmp_path / "kb"))
    assert back.topology.graph.nodes[b]["xy"] == (1.25, 0.3) and back.in_step()
    with pytest.raises(InvalidInputError, match="node 7 is not in the topological layer"):
        kb.move_nodes({7: (0.0, 0.0)})
    with pytest.raises(InvalidInputError, match="xy must be finite"):
        kb.move_nodes({a: (math.nan, 0.0)})


def _damage(target, edit_manifest=None, edit_arrays=None, layers_bytes=None):
    """Change a saved knowledge base and update its checksums to match the damage."""
    import hashlib
    import io as _io

    if edit_arrays is not None:
        with np.load(target / "layers.npz") as z:
            a = {k: z[k] for k in z.files}
        edit_arrays(a)
        buf = _io.BytesIO()
        np.savez_compressed(buf, **a)
        (target / "layers.npz").write_bytes(buf.getvalue())
    if layers_bytes is not None:
        (target / "layers.npz").write_bytes(layers_bytes((target / "layers.npz").read_bytes()))
    m = json.loads((target / "manifest.json").read_text())
    for name in ("layers.npz", "abox.nt"):
        m["files"][name]["sha256"] = hashlib.sha256((target / name).read_bytes()).hexdigest()
    if edit_manifest is not None:
        m = edit_manifest(m)
    (target / "manifest.json").write_text(json.dumps(m))
    return target


@pytest.mark.parametrize("damage, message", [
    (dict(layers_bytes=lambda b: b[: len(b) // 2]), "layers.npz: not a readable npz: BadZipFile: "),
    (dict(edit_arrays=lambda a: a["node_kind"].__setitem__(0, 99)),
     "layers.npz: array 'node_kind' row 0 (99) breaks the rule: a node kind is 0 (place) or 1 (placeholder), below 2"),
    (dict(edit_arrays=lambda a: a.pop("edge_ends")), "layers.npz: array 'edge_ends' is missing"),
    (dict(edit_arrays=lambda a: a["edge_ends"].__setitem__((0, 1), 12345)),
     "layers.npz: array 'edge_ends' row 0 ("),
    (dict(edit_arrays=lambda a: a["node_xy"].__setitem__((1, 0), np.nan)),
     "layers.npz: array 'node_xy' row 1 ([nan, "),
    (dict(edit_manifest=lambda m: [m]), "manifest.json: the manifest must be a JSON object, got list"),
    (dict(edit_manifest=lambda m: {**m, "files": None}),
     "manifest.json: field 'files' must be an object of file entries, got None"),
    (dict(edit_manifest=lambda m: {**m, "topology": {**m["topology"], "origin": "here"}}),
     "manifest.json: field topology.'origin' must be [x, y] (finite numbers), got 'here'"),
    (dict(edit_manifest=lambda m: {**m, "semantics": {**m["semantics"], "classes": 3}}),
     "manifest.json: field semantics.'classes' must be a list of distinct class names, got 3"),
])
def test_damaged_content_with_matching_checksums_is_refused(tmp_path, damage, message):
    target = _rich_kb().save(tmp_path / "kb")
    _damage(target, **damage)
    with pytest.raises(FileFormatError) as info:
        KnowledgeBase.load(target)
    assert str(info.value).startswith(f"{target}/{message}"), str(info.value)


def test_sparql_service_is_refused_unless_allowed(tmp_path, capsys):
    import http.server
    import threading

    hits = []

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_POST(self):  # noqa: N802 - http.server's name
            hits.append(self.path)
            self.send_response(500)
            self.end_headers()

        do_GET = do_POST  # noqa: N815

        def log_message(self, *a):
            pass

    httpd = http.server.HTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    try:
        url = f"http://127.0.0.1:{httpd.server_port}/sparql"
        target = _rich_kb().save(tmp_path / "kb")
        q = tmp_path / "q.rq"
        q.write_text(f"SELECT * WHERE {{\n  ?s ?p ?o .\n  SERVICE <{url}> {{ ?s ?p ?o }}\n}}\n")
        assert main(["query", str(target), "--sparql", str(q)]) == 2
        assert capsys.readouterr().err == (
            f"dashkb query: error: {q}:3: SPARQL SERVICE <{url}> would send the query to another server over the "
            "network; refused (allow it with allow_service=True, on the command line --allow-service)\n")
        assert hits == []  # nothing was sent
        kb = KnowledgeBase.load(target)
        with pytest.raises(RefusedError, match=r"^line 1: SPARQL SERVICE SILENT <"):
            kb.sparql(f"SELECT * {{ SERVICE SILENT <{url}> {{ ?s ?p ?o }} }}")
        assert kb.sparql("SELECT ?s WHERE { ?s rdfs:label 'SERVICE' } # SERVICE <http://x>").rows == ()
        # allowed: the request is made, and its failure is a clear error, not a traceback
        assert main(["query", str(target), "--sparql", str(q), "--allow-service"]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"dashkb query: error: a SPARQL SERVICE call of {q} failed: ") and len(hits) == 1, err
    finally:
        httpd.shutdown()


def test_a_save_removes_the_leftovers_of_saves_killed_before_their_swap(tmp_path):
    import subprocess
    import sys

    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    stale = tmp_path / f".kb.new-{gone.pid}-0123abcd"
    live = tmp_path / f".kb.new-{os.getppid()}-4567cdef"  # a save in progress elsewhere
    for d in (stale, live):
        d.mkdir()
        (d / "layers.npz").write_bytes(b"x" * 1000)
    _rich_kb().save(tmp_path / "kb")
    assert not stale.exists() and live.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["kb", live.name])


def test_saved_files_follow_the_umask(tmp_path):
    from dashkb.perception.io import atomic_write_text

    old = os.umask(0o027)
    try:
        p = atomic_write_text(tmp_path / "a.json", "{}")
        assert p.stat().st_mode & 0o777 == 0o640
        os.umask(0o022)
        target = _rich_kb().save(tmp_path / "kb")
        assert atomic_write_text(tmp_path / "b.json", "{}").stat().st_mode & 0o777 == 0o644
        assert {f.stat().st_mode & 0o777 for f in target.iterdir()} == {0o644}
    finally:
        os.umask(old)
