"""The topological layer grown from windows of a known map as a robot moves through it."""

import numpy as np
import pytest

from dashkb.abox.topological import TopologicalLayer
from dashkb.errors import InvalidInputError
from dashkb.perception.maps import FREE, OCCUPIED, OccupancyMap


def _two_rooms(res=0.05):
    """Two 4 x 3 m rooms side by side, joined by a 0.9 m door at (4, 1.5)."""
    cells = np.zeros((int(3 / res), int(8 / res)), np.uint8)
    cells[0, :] = cells[-1, :] = OCCUPIED
    cells[:, 0] = cells[:, -1] = OCCUPIED
    cells[:, int(4 / res)] = OCCUPIED
    cells[int(1.05 / res):int(1.95 / res), int(4 / res)] = FREE
    return OccupancyMap(cells, res)


def _drive(layer, world, route, window=10.0):
    reports = []
    for xy in route:
        win = world.crop(xy[0] - window / 2, xy[1] - window / 2, xy[0] + window / 2, xy[1] + window / 2)
        reports.append(layer.update(win, xy))
    return reports


def test_first_update_makes_a_place_and_placeholders_around_it():
    world = _two_rooms()
    layer = TopologicalLayer(origin=(1.0, 1.5))
    rep = _drive(layer, world, [(1.0, 1.5)])[0]
    assert rep.new_places == [0] and layer.current_place == 0
    assert len(rep.new_placeholders) >= 3
    g = layer.graph
    ij = [g.nodes[n]["lattice"] for n in g]
    assert len(ij) == len(set(ij))  # one node per lattice cell
    for a, b, d in g.edges(data=True):
        assert 0 < d["probability"] <= 1 and not d["travelled"]
        # a path is tied to one view at each end, pointing at the other end's lattice cell
        va, vb = d["views"][a], d["views"][b]
        assert layer.views(a)[va]["node"] == b if g.nodes[a]["kind"] == "place" else True
        assert (va + 4) % 8 == vb


def test_placeholders_turn_into_places_along_a_route_and_paths_get_travelled():
    world = _two_rooms()
    layer = TopologicalLayer(origin=(1.0, 1.5))
    route = [(x, 1.5) for x in np.arange(1.0, 7.01, 0.2)]
    reps = _drive(layer, world, route)
    places = layer.places()
    assert len(places) >= 6
    promoted = [p for r in reps for p in r.new_places]
    assert len(promoted) == len(set(promoted)) == len(places)
    travelled = [(a, b) for a, b, d in layer.graph.edges(data=True) if d["travelled"]]
    assert len(travelled) >= len(places) - 1
    # the places of the left room and of the right room are joined only through the door
    left = [p for p in places if layer.xy(p)[0] < 4.0]
    right = [p for p in places if layer.xy(p)[0] > 4.0]
    assert left and right
    for a, b in layer.graph.edges():
        xa, xb = layer.xy(a)[0], layer.xy(b)[0]
        if (xa - 4.0) * (xb - 4.0) < 0:  # a path across the wall
            mid_y = (layer.xy(a)[1] + layer.xy(b)[1]) / 2
            assert 1.0 <= mid_y <= 2.0
    # every node stays in free space
    for n in layer.graph:
        assert world.state_at(layer.xy(n)[None])[0] == FREE


def test_no_placeholder_behind_a_closed_wall():
    world = _two_rooms()
    cells = world.cells.copy()
    cells[:, 80] = OCCUPIED  # close the door
    closed = OccupancyMap(cells, world.resolution)
    layer = TopologicalLayer(origin=(1.0, 1.5))
    _drive(layer, closed, [(x, 1.5) for x in np.arange(1.0, 3.41, 0.2)])
    assert all(layer.xy(n)[0] < 4.0 for n in layer.graph)


def test_promote_rejects_a_place():
    layer = TopologicalLayer()
    _drive(layer, _two_rooms(), [(1.0, 1.5)])
    with pytest.raises(InvalidInputError, match="not a placeholder"):
        layer.promote(0)


def test_a_path_goes_after_remove_after_failed_checks_in_a_row():
    """A door that closes: its paths survive one window without a way, and go at the second
    (``remove_after=2``); with 1 at the first. A way found again resets the count."""
    from dashkb.abox.topological import TopologyParams

    world = _two_rooms()
    cells = world.cells.copy()
    cells[:, 80] = OCCUPIED
    closed = OccupancyMap(cells, world.resolution)
    route = [(x, 1.5) for x in np.arange(1.0, 3.61, 0.2)]

    def across(layer):
        return {(a, b) for a, b in layer.graph.edges() if (layer.xy(a)[0] - 4.0) * (layer.xy(b)[0] - 4.0) < 0}

    for remove_after in (1, 2):
        layer = TopologicalLayer(origin=(1.0, 1.5), params=TopologyParams(remove_after=remove_after))
        _drive(layer, world, route)
        door = across(layer)
        assert door, "no path through the open door"
        here = route[-1]
        first = _drive(layer, closed, [here])[0]
        if remove_after == 1:
            assert door & {tuple(sorted(p)) for p in first.removed_paths}
            continue
        assert not door & {tuple(sorted(p)) for p in first.removed_paths}   # one miss: kept
        # the count is part of the graph's attributes (saved with the knowledge base)
        assert {f"{min(a, b)},{max(a, b)}" for a, b in door} <= set(layer.graph.graph["path_misses"])
        _drive(layer, world, [here])                                        # open again: reset
        again = _drive(layer, closed, [here])[0]
        assert not door & {tuple(sorted(p)) for p in again.removed_paths}
        gone = _drive(layer, closed, [here])[0]                             # two misses in a row
        assert door & {tuple(sorted(p)) for p in gone.removed_paths}
    with pytest.raises(InvalidInputError, match="remove_after"):
        TopologyParams(remove_after=0)


def test_a_cell_whose_placeholder_was_dropped_max_drops_times_gets_none_again():
    """A door that opens and closes: each time it closes, the placeholders behind it lose their
    paths and are dropped; each time it opens they come back, until their lattice cells were
    dropped ``max_drops`` times. Without a limit they come back every time."""
    from dashkb.abox.topological import TopologyParams

    world = _two_rooms()
    cells = world.cells.copy()
    cells[:, 80] = OCCUPIED
    closed = OccupancyMap(cells, world.resolution)
    route = [(x, 1.5) for x in np.arange(1.0, 3.61, 0.2)]
    here = route[-1]

    def behind(layer):
        return {layer.graph.nodes[n]["lattice"] for n in layer.placeholders() if layer.xy(n)[0] > 4.0}

    for max_drops in (None, 2):
        layer = TopologicalLayer(origin=(1.0, 1.5), params=TopologyParams(max_drops=max_drops))
        _drive(layer, world, route)
        first = behind(layer)
        assert first, "no placeholder behind the open door"
        counts = []
        for _ in range(3):
            _drive(layer, closed, [here, here])                  # two misses: paths and placeholders go
            assert not behind(layer)
            counts.append(max(layer.drops(ij) for ij in first))
            _drive(layer, world, [here])                         # open again
        assert counts == [1, 2, 3] if max_drops is None else counts[:2] == [1, 2]
        if max_drops is None:
            assert behind(layer) & first                         # back in the same cells
        else:
            assert layer.closed_cells() >= {ij for ij in first if layer.drops(ij) >= 2}
            assert not behind(layer) & layer.closed_cells()      # no placeholder in a closed cell
    # the counts are part of the graph's attributes (saved with the knowledge base)
    assert layer.graph.graph["dropped_cells"]
    with pytest.raises(InvalidInputError, match="max_drops"):
        TopologyParams(max_drops=0)


@pytest.mark.parametrize("snap_m, linked", [(None, True), (0.0, False)])
def test_a_place_in_a_door_frames_clearance_links_to_both_rooms(snap_m, linked):
    """The robot stands in the door, 0.10 m from its frame (inside the robot radius' clearance):
    its place still gets paths to placeholders in both rooms (the navigability search starts at
    the nearest traversable cell); without the snap it gets none and is cut off."""
    from dashkb.abox.placement import PlacementParams
    from dashkb.abox.topological import TopologyParams

    world = _two_rooms()
    layer = TopologicalLayer(origin=(4.025, 1.15),
                             params=TopologyParams(placement=PlacementParams(snap_m=snap_m)))
    rep = _drive(layer, world, [(4.025, 1.15)])[0]
    here = rep.current_place
    g = layer.graph
    sides = {bool(layer.xy(n)[0] > 4.0) for n in g.neighbors(here)}
    if linked:
        assert sides == {False, True}
        assert all(g.nodes[n]["kind"] == "placeholder" for n in g.neighbors(here))
    else:
        assert g.degree(here) == 0


def _unknown_window(xy, size=10.0, res=0.05):
    """A window in which nothing was observed: the potentials link nothing."""
    n = int(size / res)
    return OccupancyMap(np.full((n, n), 2, np.uint8), res, origin=(xy[0] - size / 2, xy[1] - size / 2))


def _segment_distance(p, a, b):
    a, b, p = np.asarray(a, float), np.asarray(b, float), np.asarray(p, float)
    d = b - a
    u = np.clip((p - a) @ d / (d @ d), 0.0, 1.0)
    return float(np.linalg.norm(a + u * d - p))


def test_what_the_robot_drove_stays_connected_where_the_potentials_link_nothing():
    """Jumps of several lattice cells between updates (a thinned log) in a window with no
    known cell: every crossed cell gets a place on the driven segment, joined by travelled
    paths between lattice neighbours, and all places form one piece."""
    layer = TopologicalLayer(origin=(0.0, 0.0))
    route = [(0.0, 0.0), (2.05, 0.1), (2.1, 2.5), (0.3, 0.2), (0.35, 0.25)]
    prev = None
    for xy in route:
        rep = layer.update(_unknown_window(xy), xy)
        assert rep.new_placeholders == []
        if prev is not None:
            a = layer.xy(prev)
            for n in rep.new_places:
                assert _segment_distance(layer.xy(n), a, xy) < 1e-9
        prev = layer.current_place
    g = layer.graph
    assert layer.placeholders() == []
    assert len(layer.components()) == 1
    assert len(layer.places()) >= 9  # 3 + 3 + 3 cells crossed, at least
    for a, b, d in g.edges(data=True):
        assert d["travelled"] and d["probability"] == 1.0
        ia, ib = g.nodes[a]["lattice"], g.nodes[b]["lattice"]
        assert max(abs(ia[0] - ib[0]), abs(ia[1] - ib[1])) == 1
        assert (d["views"][a] + 4) % 8 == d["views"][b]
    for n, d in g.nodes(data=True):  # every place lies in its own lattice cell
        assert tuple(layer.lattice.index_of([d["xy"]])[0]) == d["lattice"]
    # the drive's last step stays in the start cell region: no new place, same piece
    assert layer.current_place == layer.node_at_lattice((0, 0))


def test_drive_links_path_joins_consecutive_places_by_one_travelled_path():
    """``drive_links="path"``: the same jumps make places only where the robot was at an
    update, each joined to the one before by one travelled path (views nearest its direction),
    and the places still form one piece; the RDF view follows."""
    from dashkb.abox.kb import KnowledgeBase
    from dashkb.abox.topological import TopologyParams

    layer = TopologicalLayer(origin=(0.0, 0.0), params=TopologyParams(drive_links="path"))
    kb = KnowledgeBase("drive", topology=layer)
    route = [(0.0, 0.0), (2.05, 0.1), (2.1, 2.5), (0.3, 0.2), (0.35, 0.25)]
    visited = []
    for xy in route:
        rep = kb.update_topology(_unknown_window(xy), xy)
        assert len(rep.new_places) <= 1
        visited.append(layer.current_place)
    g = layer.graph
    assert len(layer.places()) == 3 and len(layer.components()) == 1  # cells (0, 0), (3, 0), (3, 3)
    assert visited[0] == visited[3] == visited[4] == layer.node_at_lattice((0, 0))
    for u, v in zip(visited[:3], visited[1:4]):
        d = g.edges[u, v]
        assert d["travelled"] and d["probability"] == 1.0
        assert d["length_m"] == pytest.approx(np.hypot(*(layer.xy(u) - layer.xy(v))))
        (iu, ju), (iv, jv) = g.nodes[u]["lattice"], g.nodes[v]["lattice"]
        assert d["views"][u] == round(np.degrees(np.arctan2(jv - ju, iv - iu)) / 45.0) % 8
        assert (d["views"][u] + 4) % 8 == d["views"][v]
    assert g.number_of_edges() == 3
    assert kb.in_step()
    with pytest.raises(InvalidInputError, match="drive_links must be one of"):
        TopologyParams(drive_links="chain")


def test_a_placeholder_in_a_crossed_cell_is_promoted_and_the_rdf_view_follows():
    from dashkb.abox.kb import KnowledgeBase

    layer = TopologicalLayer(origin=(0.0, 0.0))
    kb = KnowledgeBase("drive", topology=layer)
    kb.update_topology(_unknown_window((0.0, 0.0)), (0.0, 0.0))
    start = layer.current_place
    ph = kb.add_placeholder((0.85, 0.05))
    kb.add_path(start, ph, 0.4)
    rep = kb.update_topology(_unknown_window((2.4, 0.0)), (2.4, 0.0))
    assert ph in rep.new_places and layer.graph.nodes[ph]["kind"] == "place"
    here = layer.current_place
    assert [layer.graph.nodes[n]["lattice"] for n in (start, ph, here)] == [(0, 0), (1, 0), (3, 0)]
    mid = layer.node_at_lattice((2, 0))
    assert mid in rep.new_places
    assert nx_path(layer, start, here) == [start, ph, mid, here]
    assert all(layer.graph.edges[e]["travelled"] for e in [(start, ph), (ph, mid), (mid, here)])
    assert kb.in_step()


def nx_path(layer, a, b):
    import networkx as nx

    return nx.shortest_path(layer.graph, a, b)
