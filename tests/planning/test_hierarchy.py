"""The hierarchy: regions and doors, room-level plans refined room by room, grid-level paths."""

import numpy as np
import pytest

from dashkb.planning.hierarchy import plan, solve_hierarchical
from dashkb.planning.rooms import room_graph_from_view
from dashkb.planning.solve import PlanStatus, solve_flat
from dashkb.planning.synthetic import office_view, two_room_view


def test_regions_partition_the_places_and_doors_are_paths():
    v = office_view(300, rng=2)
    g = room_graph_from_view(v, max_region_hops=6)
    places = [p for r in g.regions for p in r.places]
    assert sorted(places) == sorted(v.places().tolist())                   # a partition
    assert sorted(h for r in g.regions for h in r.placeholders) == sorted(v.placeholders().tolist())
    edges = {tuple(e) for e in v.edges.tolist()}
    for (a, b), (u, x) in g.doors.items():
        assert (min(u, x), max(u, x)) in edges
        assert g.region_of[u] == a and g.region_of[x] == b
    assert all(r.centre in r.places for r in g.regions)
    # the corridor (one semantic room) is cut into several slabs; doorways join a room
    corridor = max(v.rooms, key=lambda r: len(r.places)).id
    assert sum(r.room == corridor for r in g.regions) > 1
    assert all(r.room is not None for r in g.regions)


@pytest.mark.parametrize("goal", ["at:18", "find-room:kitchen", "explore"])
def test_hierarchical_plan_costs_what_the_flat_plan_costs_on_two_rooms(goal):
    v = two_room_view()
    flat = solve_flat(v, goal, planner="fast-downward-opt")
    hier = solve_hierarchical(v, goal, planner="fast-downward-opt")
    assert flat.solved and hier.solved
    assert hier.cost == flat.cost
    assert hier.validated is True                               # a valid plan of the whole view
    assert [s.action for s in hier.room_steps][0] == "go"      # from the small office to the large
    assert sum(hier.segments) == len(hier.steps)
    assert hier.places[0] == v.robot and hier.places[-1] == flat.places[-1]


def test_hierarchical_plans_on_an_office_are_close_to_flat_ones():
    v = office_view(300, rng=0)
    far = int(v.places()[-1])
    for goal in (f"at:{far}", "find-room:large_office"):
        flat = solve_flat(v, goal, validate=False)
        hier = solve_hierarchical(v, goal)
        assert hier.solved and hier.cost <= 1.1 * flat.cost, (goal, hier.cost, flat.cost)
        edges = {tuple(e) for e in v.edges.tolist()}
        assert all((min(a, b), max(a, b)) in edges for a, b in hier.paths)
        assert hier.paths[0][0] == v.robot
        assert all(hier.paths[k][1] == hier.paths[k + 1][0] for k in range(len(hier.paths) - 1))


def test_hierarchical_unsolvable_and_not_installed_are_results():
    v = two_room_view()
    r = solve_hierarchical(v, "find-room:kitchen", assume=False)
    assert r.status is PlanStatus.UNSOLVABLE and "no known room of category kitchen" in r.reason
    r = solve_hierarchical(v, "at:18", planner="no-such-planner")
    assert r.status is PlanStatus.PLANNER_NOT_INSTALLED and "fast-downward" in r.installed


def test_grid_paths_follow_the_grid_through_the_door():
    from dashkb.perception.maps import OccupancyMap

    res = 0.05
    cells = np.zeros((int(4.0 / res), int(8.0 / res)), dtype=np.uint8)  # x in [-1, 7), y in [-1, 3)
    cells[[0, -1], :] = 1
    cells[:, [0, -1]] = 1
    wall = slice(int((1.95 + 1) / res), int((2.05 + 1) / res))
    cells[:, wall] = 1
    cells[int((0.35 + 1) / res):int((1.25 + 1) / res), wall] = 0          # the door around y = 0.8
    grid = OccupancyMap(cells, res, (-1.0, -1.0))
    v = two_room_view(placeholder=False)
    r = solve_hierarchical(v, "at:13", grid=grid)
    assert r.solved and len(r.grid_paths) == len(r.paths)
    for (a, b), path in zip(r.paths, r.grid_paths):
        assert len(path) > 0
        assert np.linalg.norm(path[0] - v.position(a)) < 2 * res and np.linalg.norm(path[-1] - v.position(b)) < 2 * res
        rows, cols = grid.cell_from_world(path)
        assert (grid.cells[rows, cols] == 0).all()
    crossing = r.grid_paths[r.paths.index((5, 9))]
    at_wall = crossing[np.abs(crossing[:, 0] - 2.0) < 0.1]
    assert len(at_wall) and (np.abs(at_wall[:, 1] - 0.8) < 0.45).all()


def test_plan_entry_point_for_a_loop():
    v = two_room_view()
    assert plan(v, "at:18").room_steps == ()                                # small: flat
    assert plan(v, "at:18", method="hierarchical").room_steps != ()

    class KB:   # what plan() reads of a knowledge base: its layers
        def __init__(self):
            from dashkb.abox.topological import TopologicalLayer

            self.topological = TopologicalLayer()
            g = self.topological.graph
            for n in range(3):
                g.add_node(n, kind="place" if n < 2 else "placeholder", xy=(0.8 * n, 0.0), lattice=(n, 0),
                           created=0, visited=0)
            g.add_edge(0, 1, probability=0.9, travelled=True, length_m=0.8, views={})
            g.add_edge(1, 2, probability=0.7, travelled=False, length_m=0.8, views={})
            self.topological.current_place = 0
            self.semantic = None
            self.expectations = {2: {"kitchen": 0.9}}

    r = plan(KB(), "find-place:kitchen")
    assert r.solved and r.places == (0, 1, 2) and r.assumptions == ((2, "kitchen"),)


def test_plan_from_a_knowledge_base():
    from dashkb.abox.kb import KnowledgeBase

    kb = KnowledgeBase("plan-test")
    a = kb.add_place((0.0, 0.0))
    b = kb.add_place((0.8, 0.0))
    c = kb.add_place((1.6, 0.0))
    h = kb.add_placeholder((2.4, 0.0))
    kb.add_path(a, b, probability=0.9, travelled=True)
    kb.add_path(b, c, probability=0.8)
    kb.add_path(c, h, probability=0.7)
    kb.set_current_place(a)
    kb.set_semantics(a, [0.8, 0.1, 0.05, 0.05], log_likelihood=-100.0)
    kb.set_semantics(b, [0.8, 0.1, 0.05, 0.05], log_likelihood=-100.0)
    kb.set_semantics(c, [0.1, 0.1, 0.7, 0.1], log_likelihood=-100.0)
    r = plan(kb, "find-room:small_office")
    assert r.solved and r.places == (a, b, c) and r.steps[-1].action == "recognise-room"
    r = plan(kb, "find-place:large_office", expectations={h: {"large_office": 0.6}})
    assert r.solved and r.assumptions == ((h, "large_office"),) and r.places[-1] == h


def test_refining_only_the_first_segment_for_a_loop():
    v = two_room_view()
    full = solve_hierarchical(v, "at:18")
    first = solve_hierarchical(v, "at:18", max_segments=1)
    assert first.solved and not first.complete and len(first.segments) == 1 and full.complete
    assert first.steps == full.steps[:len(first.steps)]
    assert first.places[-1] in range(10, 19)                   # the door's far side, in the large office
    assert first.validated is None                             # a partial plan is not checked
