"""Costs, goals and the planning view: known values, validation, restriction, layers."""

import math

import numpy as np
import pytest

from dashkb.errors import InvalidInputError
from dashkb.planning.costs import CostModel, path_cost, path_costs, probability_cost, probability_costs
from dashkb.planning.goals import Goal, parse_goal
from dashkb.planning.synthetic import office_view, two_room_view
from dashkb.planning.view import (RoomFacts, planning_view, planning_view_from_layers, restrict_view)


# -- costs ----------------------------------------------------------------------------------

def test_probability_cost_known_values():
    # round(100 * -ln p), at least 1
    assert probability_cost(1.0) == 1
    assert probability_cost(0.5) == 69          # 69.31
    assert probability_cost(0.1) == 230         # 230.26
    assert probability_cost(math.exp(-3)) == 300
    assert CostModel(scale=1000).probability(0.5) == 693


def test_path_cost_adds_travel_and_vectorises():
    # 100 * -ln 0.9 = 10.54, + 25 * 0.8 = 20 -> 30.54 -> 31
    assert path_cost(0.9, 0.8) == 31
    assert path_cost(1.0, 0.0) == 1
    p = np.array([0.9, 0.5, 1.0])
    length = np.array([0.8, 1.13, 0.0])
    assert path_costs(p, length).tolist() == [path_cost(a, b) for a, b in zip(p, length)]
    assert probability_costs(p).tolist() == [probability_cost(a) for a in p]


@pytest.mark.parametrize("bad", [0.0, -0.1, 1.5, float("nan")])
def test_cost_of_impossible_probability_raises(bad):
    with pytest.raises(InvalidInputError, match="in \\(0, 1\\]"):
        probability_cost(bad)


def test_cost_model_validates():
    with pytest.raises(InvalidInputError, match="min_known_probability"):
        CostModel(min_probability=0.3, min_known_probability=0.2)
    with pytest.raises(InvalidInputError, match="scale"):
        CostModel(scale=0)


# -- goals ----------------------------------------------------------------------------------

def test_goal_syntax():
    assert parse_goal("at:12") == Goal("at", node=12)
    assert parse_goal("at:n12") == Goal("at", node=12)
    assert parse_goal("find-place:kitchen") == Goal("find-place", category="kitchen")
    assert parse_goal("find-room: Meeting room") == Goal("find-room", category="meeting_room")
    assert parse_goal("explore") == Goal("explore")
    assert parse_goal("ask") == Goal("ask")
    assert parse_goal("ask:7") == Goal("ask", node=7)
    assert str(parse_goal("find-room:small_office")) == "find-room:small_office"


@pytest.mark.parametrize("bad", ["", "go:3", "at:", "at:kitchen", "find-room:", "explore:5", "find-place:3x!"])
def test_goal_syntax_errors_name_the_forms(bad):
    with pytest.raises(InvalidInputError):
        parse_goal(bad)


# -- the view -------------------------------------------------------------------------------

def test_view_validates_its_facts():
    base = dict(places={0: (0, 0), 1: (1, 0)}, placeholders={2: (2, 0)}, paths=[(0, 1, 0.9), (1, 2, 0.8)])
    with pytest.raises(InvalidInputError, match="placeholder; the robot is at a place"):
        planning_view(**base, robot=2)
    with pytest.raises(InvalidInputError, match="is not a placeholder"):
        planning_view(**base, robot=0, expectations={1: {"kitchen": 0.5}})
    with pytest.raises(InvalidInputError, match="sum to"):
        planning_view(**base, robot=0, categories={1: {"kitchen": 0.8, "corridor": 0.5}})
    with pytest.raises(InvalidInputError, match="category key"):
        planning_view(**base, robot=0, categories={1: {"Kitchen Sink": 0.8}})
    with pytest.raises(InvalidInputError, match="two rooms"):
        planning_view(**base, robot=0, rooms=[RoomFacts(0, (0, 1), {}), RoomFacts(1, (1,), {})])
    with pytest.raises(InvalidInputError, match="neither a place nor a placeholder"):
        planning_view(places={0: (0, 0)}, paths=[(0, 5, 0.5)], robot=0)


def test_view_drops_zero_probability_paths_and_measures_length():
    v = planning_view(places={0: (0, 0), 1: (3, 4), 2: (0, 1)}, paths=[(1, 0, 0.5), (0, 2, 0.0)], robot=0)
    assert v.edges.tolist() == [[0, 1]]
    assert v.length_m.tolist() == [5.0]
    assert v.reachable() == {0, 1}


def test_restrict_view_keeps_the_part_and_turns_explored_placeholders_into_places():
    v = two_room_view()
    sub = restrict_view(v, range(10, 20), robot=15, explored=[19])
    assert sub.nodes.tolist() == list(range(10, 20))
    assert sub.n_placeholders == 0 and 19 not in sub.expectations
    assert [r.id for r in sub.rooms] == [10]
    assert sub.n_paths == sum(1 for a, b in v.edges.tolist() if a >= 10 and b >= 10)


def test_office_view_is_an_office():
    v = office_view(300, rng=1)
    assert 250 <= v.n_nodes <= 380
    assert v.reachable() == set(v.nodes.tolist())          # one connected floor
    corridor = max(v.rooms, key=lambda r: len(r.places))
    assert max(corridor.categories, key=corridor.categories.get) == "corridor"
    assert all(v.is_placeholder(h) for h in v.expectations)
    assert v.novel and set(v.novel) <= set(v.categories)


def test_view_from_topological_and_semantic_layers():
    from dashkb.abox.semantic import SemanticLayer
    from dashkb.abox.topological import TopologicalLayer

    topo = TopologicalLayer()
    g = topo.graph
    for n, kind, xy in [(0, "place", (0.0, 0.0)), (1, "place", (0.8, 0.0)), (2, "place", (1.6, 0.0)),
                        (3, "placeholder", (2.4, 0.0))]:
        g.add_node(n, kind=kind, xy=xy, lattice=(n, 0), created=0, visited=0 if kind == "place" else None)
    for a, b, p in [(0, 1, 0.9), (1, 2, 0.8), (2, 3, 0.6)]:
        g.add_edge(a, b, probability=p, travelled=False, length_m=0.8, views={})
    topo.current_place = 0
    sem = SemanticLayer(novelty_threshold=-500.0)
    sem.set(0, [0.7, 0.1, 0.1, 0.1], log_likelihood=-100.0)
    sem.set(1, [0.6, 0.2, 0.1, 0.1], log_likelihood=-100.0)
    sem.set(2, [0.1, 0.1, 0.2, 0.6], log_likelihood=-900.0)   # novel
    v = planning_view_from_layers(topo, sem, expectations={3: {"small_office": 0.7}, 99: {"kitchen": 1.0}})
    assert v.robot == 0 and v.places().tolist() == [0, 1, 2] and v.placeholders().tolist() == [3]
    assert v.probability.tolist() == [0.9, 0.8, 0.6]
    assert v.categories[0]["corridor"] == pytest.approx(0.7)
    assert v.novel == frozenset({2})
    assert dict(v.expectations) == {3: {"small_office": 0.7}}          # 99 is gone from the layer
    assert {tuple(r.places) for r in v.rooms} == {(0, 1), (2,)}
    assert "meeting_room" in v.novel_answers                            # the ontology's novel categories


def test_category_keys_may_not_be_domain_names():
    for bad in ("room", "path", "explore", "n12"):
        with pytest.raises(InvalidInputError, match="category key"):
            planning_view(places={0: (0, 0)}, robot=0, categories={0: {bad: 1.0}})
