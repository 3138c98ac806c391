"""Planning through real planners: plans, validation, and every expected outcome as a result."""

import shutil

import networkx as nx
import pytest

from dashkb.errors import InvalidInputError
from dashkb.planning.costs import CostModel
from dashkb.planning.problems import place_facts
from dashkb.planning.solve import PlanStatus, solve_flat
from dashkb.planning.synthetic import two_room_view
from dashkb.planning.view import planning_view


def _check_walk(result, view):
    """places start at the robot; each path is a path of the view and continues the last."""
    assert result.places[0] == view.robot
    edges = {tuple(e) for e in view.edges.tolist()}
    at = view.robot
    for a, b in result.paths:
        assert a == at and (min(a, b), max(a, b)) in edges
        at = b
    assert result.places[-1] == at
    assert result.cost == sum(s.cost for s in result.steps)


def test_at_goal_plan_is_a_cheapest_walk_and_validates():
    v = two_room_view()
    r = solve_flat(v, "at:18", planner="fast-downward-opt")
    assert r.status is PlanStatus.SOLVED and r.validated is True
    _check_walk(r, v)
    # the optimum by Dijkstra over the same costs
    g = v.graph()
    costs = CostModel()
    for a, b, d in g.edges(data=True):
        d["w"] = costs.path(d["probability"], d["length_m"])
    assert r.cost == nx.dijkstra_path_length(g, 0, 18, weight="w")
    assert r.places[-1] == 18 and all(s.action == "move" for s in r.steps)


def test_assumptive_exploration_is_chosen_when_no_known_place_satisfies_the_goal():
    v = two_room_view()   # no kitchen is known; placeholder 19 is expected to be one (P = 0.6)
    r = solve_flat(v, "find-place:kitchen")
    assert r.solved and r.validated is True
    _check_walk(r, v)
    assert [s.action for s in r.steps[-2:]] == ["explore", "assume-category"]
    assert r.explored == (19,) and r.assumptions == ((19, "kitchen"),)
    assert "assumes placeholder n19 is kitchen (P=0.60)" in r.reason
    # with a room prior (the bets), the bet is gated by the room it extends: the large office
    # (P = 0.9 of known offices), 0.6 x 0.1
    from dataclasses import replace
    g = solve_flat(replace(v, room_prior={"kitchen": 0.1}), "find-place:kitchen")
    assert "assumes placeholder n19 is kitchen or leads to one (P=0.06 at it, 0 through a door)" in g.reason
    # a known place of the category is preferred to the bet: recognised, no exploration
    r2 = solve_flat(v, "find-place:large_office")
    assert r2.solved and r2.steps[-1].action == "recognise-place" and not r2.explored
    assert r2.steps[-1].node in range(10, 19)


def test_unsolvable_comes_back_as_a_result_with_the_reason():
    v = two_room_view()
    r = solve_flat(v, "find-place:kitchen", assume=False)
    assert r.status is PlanStatus.UNSOLVABLE and not r.steps and r.cost is None
    assert r.reason == ("no known place of category kitchen; 1 placeholder could lead to one "
                        "(assumptive exploration off)")
    v4 = planning_view(places={0: (0, 0)}, placeholders={i: (0.8 * i, 0.8) for i in range(1, 5)},
                       paths=[(0, i, 0.9) for i in range(1, 5)], robot=0)
    r4 = solve_flat(v4, "find-room:kitchen")
    assert r4.status is PlanStatus.UNSOLVABLE
    assert r4.reason == ("no known room of category kitchen; 4 placeholders could lead to one, "
                         "none expected to be kitchen")
    cut = planning_view(places={0: (0, 0), 1: (5, 0)}, robot=0)
    r5 = solve_flat(cut, "at:1")
    assert r5.status is PlanStatus.UNSOLVABLE and r5.reason == "n1 is not reachable from n0 over known paths"


def _hard_explore_view():
    """A 7 x 7 open lattice with 21 placeholders on three sides: exploring all of them optimally
    is a travelling-salesman search (49 x 2^21 states) that A* with LM-cut does not finish in
    seconds."""
    places = {10 * i + j: (0.8 * i, 0.8 * j) for i in range(7) for j in range(7)}
    paths = [(10 * i + j, 10 * (i + di) + j + dj, 0.9) for i in range(7) for j in range(7)
             for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)) if 0 <= i + di < 7 and 0 <= j + dj < 7]
    holders = {}
    for i in range(7):
        holders[100 + i], holders[200 + i] = (0.8 * i, -0.8), (0.8 * i, 5.6)
        holders[300 + i] = (-0.8, 0.8 * i)
        paths += [(10 * i, 100 + i, 0.8), (10 * i + 6, 200 + i, 0.8), (i, 300 + i, 0.8)]
    return planning_view(places=places, placeholders=holders, paths=paths, robot=33)


def test_timeout_comes_back_as_a_result():
    v = _hard_explore_view()
    r = solve_flat(v, "explore", planner="fast-downward-opt", timeout=1.5)
    assert r.status is PlanStatus.TIMEOUT and not r.steps
    assert "no plan within 1.5 s" in r.reason
    assert r.timings["planner_s"] < 10


def test_explore_everything_visits_every_placeholder():
    v = _hard_explore_view()
    r = solve_flat(v, "explore", timeout=60)
    assert r.solved and r.validated is True
    assert sorted(r.explored) == sorted(v.placeholders().tolist())
    _check_walk(r, v)


@pytest.mark.parametrize("name", ["tamer", "no-such-planner"])
def test_planner_not_installed_lists_the_installed_engines(name):
    r = solve_flat(two_room_view(), "at:18", planner=name)
    assert r.status is PlanStatus.PLANNER_NOT_INSTALLED
    assert "fast-downward" in r.installed and "pyperplan" in r.installed
    assert f"planner {name!r} is not installed; installed: " in r.reason


def test_novel_place_affords_asking_a_person():
    v = planning_view(places={0: (0, 0), 1: (0.8, 0), 2: (1.6, 0)}, paths=[(0, 1, 0.9), (1, 2, 0.9)], robot=0,
                      categories={1: {"corridor": 0.9}, 2: {"small_office": 0.5, "large_office": 0.5}},
                      novel=[2], novel_answers={"meeting_room": 0.5, "kitchen": 0.5})
    r = solve_flat(v, "find-room:meeting_room")
    assert r.solved and r.validated is True
    assert r.steps[-1].action == "ask-person" and r.asked == ((2, "meeting_room"),)
    assert r.cost == sum(s.cost for s in r.steps) and r.steps[-1].cost == 300 + 69
    ask = solve_flat(v, "ask")
    assert ask.solved and ask.steps[-1].action == "ask-person" and ask.places[-1] == 2
    assert solve_flat(v, "ask:1").status is PlanStatus.UNSOLVABLE      # place 1 is not novel


def test_goal_that_holds_already_and_bad_goals():
    v = two_room_view(placeholder=False)
    r = solve_flat(v, "explore")       # nothing left to explore
    assert r.solved and r.steps == () and r.cost == 0
    with pytest.raises(InvalidInputError, match="not in the planning view"):
        solve_flat(v, "at:77")


@pytest.mark.parametrize("planner", ["pyperplan", "enhsp"])
def test_other_planners_through_unified_planning(planner):
    if planner == "enhsp" and shutil.which("java") is None:
        pytest.skip("java absent (enhsp runs on java)")
    v = two_room_view()
    r = solve_flat(v, "find-room:kitchen", planner=planner, timeout=60)
    assert r.status is PlanStatus.SOLVED and r.validated is True
    assert r.steps[-1].action == "assume-category" and r.explored == (19,)
    _check_walk(r, v)   # costs are the domain's even for pyperplan, which plans without them


def test_up_route_agrees_with_the_direct_route():
    v = two_room_view()
    a = solve_flat(v, "at:15", planner="fast-downward-opt")
    b = solve_flat(v, "at:15", planner="fast-downward-opt", route="up")
    assert a.solved and b.solved and a.cost == b.cost


def test_result_to_dict_is_json_ready():
    import json

    r = solve_flat(two_room_view(), "find-place:kitchen", keep_pddl=True)
    d = json.loads(json.dumps(r.to_dict()))
    assert d["status"] == "solved" and d["actions"][-1] == "(assume-category n19 kitchen)"
    assert "(:goal (and" in r.pddl
    assert place_facts(two_room_view(), "find-place:kitchen").n_facts > 0


def test_the_validator_rejects_a_broken_plan():
    from dashkb.planning.solve import validate_plan

    v = two_room_view()
    r = solve_flat(v, "find-place:kitchen")
    facts = place_facts(v, "find-place:kitchen")
    assert validate_plan(facts, r.steps)
    assert not validate_plan(facts, r.steps[1:])            # starts from a place the robot is not at
    assert not validate_plan(facts, r.steps[:-1])           # stops before the goal holds


def test_explore_and_ask_plan_for_the_reachable_targets_and_list_the_rest():
    # robot at 0; placeholder 1 and novel place 3 reachable; placeholder 2 and novel place 4 in
    # a part no path reaches
    v = planning_view(places={0: (0, 0), 3: (0, 0.8), 4: (6, 6)}, placeholders={1: (0.8, 0), 2: (5, 5)},
                      paths=[(0, 1, 0.9), (0, 3, 0.9), (4, 2, 0.9)], robot=0, novel=[3, 4])
    facts = place_facts(v, "explore")
    assert facts.goals == [("explored", "n1")] and facts.left_out == (2,)
    r = solve_flat(v, "explore")
    assert r.solved and r.explored == (1,) and r.left_out == (2,) and "left out: n2" in r.reason
    r = solve_flat(v, "ask")
    assert r.solved and [q[0] for q in r.asked] == [3] and r.left_out == (4,)
    assert r.to_dict()["left_out"] == [4]
    # nothing of the goal reachable: unsolvable, with the reason and what was left out
    w = planning_view(places={0: (0, 0), 4: (6, 6)}, placeholders={2: (5, 5)}, paths=[(4, 2, 0.9)], robot=0)
    r = solve_flat(w, "explore")
    assert r.status is PlanStatus.UNSOLVABLE and r.left_out == (2,) and "not reachable" in r.reason
    # goals of one node are not filtered: an unreachable at: goal stays unsolvable
    assert place_facts(w, "at:2").left_out == () and not solve_flat(w, "at:2").solved


def test_a_one_second_limit_that_ends_fast_downwards_translator_is_a_timeout():
    # the driver's CPU limit ends the translator with SIGXCPU (exit code 232), not 21/23
    r = solve_flat(_hard_explore_view(), "explore", planner="fast-downward-opt", timeout=1.0)
    assert r.status is PlanStatus.TIMEOUT and r.reason == "fast-downward-opt found no plan within 1 s"


def test_a_planner_that_ignores_its_time_limit_is_ended_at_the_deadline():
    import time

    v = _hard_explore_view()
    t0 = time.perf_counter()
    r = solve_flat(v, "explore", planner="pyperplan-opt", timeout=1.0)
    wall = time.perf_counter() - t0
    assert r.status is PlanStatus.TIMEOUT and not r.steps
    assert r.reason == "pyperplan-opt found no plan within 1 s (ended at the deadline)"
    assert wall < 8, wall  # up_pyperplan alone was still searching at 45 s


def test_a_planner_in_its_child_process_still_solves():
    r = solve_flat(two_room_view(), "at:18", planner="pyperplan", timeout=60)
    assert r.solved and r.steps and r.validated is True


def test_an_unknown_planner_is_refused_by_the_commands(tmp_path, capsys):
    from dashkb.cli import main

    assert main(["explore", "--world", "tiny:two-rooms", "--goal", "explore", "--planner", "nosuch",
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("dashkb explore: error: planner 'nosuch' is not installed; installed: "), err
    assert not (tmp_path / "o").exists()


def test_a_problem_planned_already_is_answered_from_memory():
    """Incremental replanning: the same problem text gets the same plan without a planner run."""
    from dashkb.planning import solve

    solve._PLAN_CACHE.clear()
    v = two_room_view()
    first = solve_flat(v, "at:18", validate=False)
    again = solve_flat(v, "at:18", validate=False)
    assert "cached" not in first.timings and again.timings["cached"] == 1.0
    assert again.steps == first.steps and again.cost == first.cost
    other = solve_flat(v, "at:17", validate=False)      # another problem: planned
    assert "cached" not in other.timings and other.places[-1] == 17
