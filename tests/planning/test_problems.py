"""The domains and the problem adapters: parsing, real planners, the fast writer vs PDDLWriter."""

import warnings

import pytest

from dashkb.planning.costs import CostModel
from dashkb.planning.rooms import room_facts, room_graph_from_view
from dashkb.planning.problems import (domain_path, pddl_from_facts, pddl_problem_signature, place_facts,
                                      problem_from_facts)
from dashkb.planning.solve import run_planner
from dashkb.planning.synthetic import office_view, two_room_view
from dashkb.planning.view import RoomFacts, planning_view


def _small():
    """Every kind of fact: places, a placeholder with expectations, a room, a novel place."""
    return planning_view(
        places={0: (0, 0), 1: (0.8, 0), 3: (0.8, 0.8), 4: (0, 0.8)}, placeholders={2: (1.6, 0)},
        paths=[(0, 1, 0.9, 0.8), (1, 2, 0.7, 0.8), (1, 3, 0.5), (0, 4, 1.0)], robot=0,
        categories={1: {"kitchen": 0.8, "corridor": 0.2}, 3: {"corridor": 1.0}, 4: {"corridor": 0.9}},
        novel=[3], rooms=[RoomFacts(1, (1,), {"kitchen": 0.7, "corridor": 0.3})],
        expectations={2: {"kitchen": 0.5, "corridor": 0.2}}, novel_answers={"meeting_room": 0.6, "kitchen": 0.4})


def test_every_domain_parses_with_the_pddl_reader():
    from unified_planning.io import PDDLReader

    for level, actions in (("places", {"move", "explore", "recognise-place", "recognise-room", "assume-category", "assume-beyond",
                                       "ask-person"}),
                           ("rooms", {"go", "recognise-room", "recognise-place", "assume-category", "ask-person",
                                      "explore-from"})):
        problem = PDDLReader().parse_problem(str(domain_path(level)))
        assert {a.name for a in problem.actions} == actions


def _write_and_read(facts, tmp_path):
    """The fast writer's text, read back by unified-planning's reader with the domain file."""
    from unified_planning.io import PDDLReader

    f = tmp_path / "problem.pddl"
    f.write_text(pddl_from_facts(facts))
    return PDDLReader().parse_problem(str(domain_path(facts.level)), str(f))


@pytest.mark.parametrize("planner", ["fast-downward", "pyperplan"])
def test_every_domain_is_solved_by_real_planners(planner, tmp_path):
    from unified_planning.shortcuts import OneshotPlanner, get_environment

    get_environment().credits_stream = None
    v = two_room_view()
    places = place_facts(v, "find-room:kitchen")
    rooms = room_facts(v, room_graph_from_view(v), "find-room:kitchen")
    for facts, last in ((places, "assume-category"), (rooms, "assume-category")):
        problem = _write_and_read(facts, tmp_path)   # the text the fast writer gives, parsed
        if planner == "pyperplan":
            problem = problem_from_facts(type(facts)(facts.domain, facts.name, facts.objects, facts.atoms, [],
                                                     facts.goals, costs=False))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with OneshotPlanner(name=planner) as engine:
                engine.skip_checks = True
                result = engine.solve(problem)
        assert result.status.name.startswith("SOLVED"), (facts.domain, result.status)
        assert result.plan.actions[-1].action.name == last


@pytest.mark.parametrize("goal", ["at:2", "find-place:kitchen", "find-room:kitchen", "find-room:meeting_room",
                                  "explore", "ask", "ask:3"])
@pytest.mark.parametrize("prune", [True, False])
def test_fast_writer_matches_pddlwriter_up_to_order(goal, prune):
    from unified_planning.io import PDDLWriter

    facts = place_facts(_small(), goal, prune=prune)
    fast = pddl_problem_signature(pddl_from_facts(facts))
    up = pddl_problem_signature(PDDLWriter(problem_from_facts(facts)).get_problem())
    assert fast == up
    assert sum(fast["init"].values()) == facts.n_facts + 1      # + (= (total-cost) 0)


def test_fast_writer_matches_pddlwriter_on_an_office_and_the_room_level():
    from unified_planning.io import PDDLWriter

    v = office_view(60, rng=3)
    for facts in (place_facts(v, "find-room:meeting_room", prune=False),
                  room_facts(v, room_graph_from_view(v), "find-place:small_office")):
        assert (pddl_problem_signature(pddl_from_facts(facts))
                == pddl_problem_signature(PDDLWriter(problem_from_facts(facts)).get_problem()))


def test_facts_state_what_the_view_holds():
    v = _small()
    f = place_facts(v, "find-place:kitchen", costs=CostModel())
    atoms = set(f.atoms)
    assert ("path", "n1", "n0") in atoms and ("path", "n0", "n1") in atoms
    assert ("placeholder", "n2") in atoms and ("explored", "n2") not in atoms
    assert ("of-category", "n1", "kitchen") in atoms
    assert ("of-category", "n1", "corridor") not in atoms          # 0.2 < min_known_probability
    assert ("of-category", "n3", "corridor") not in atoms          # novel: its classes do not hold
    assert f.value_of[("assume-cost", "n2", "kitchen")] == 69
    assert f.value_of[("answer-cost", "n3", "kitchen")] == 300 + 92  # ask cost + round(100 * -ln 0.4)
    assert ("novel-answer", "n3", "kitchen") in atoms
    assert not any(a[0] == "novel-answer" and a[2] == "meeting_room" for a in atoms)  # not the goal's answer
    assert f.goals == [("found-place", "kitchen")]
    # pruning: an at goal needs no semantics
    assert {a[0] for a in place_facts(v, "at:4").atoms} == {"at", "explored", "placeholder", "path"}
    # without expectations, no assumptive facts
    assert not any(a[0] == "expected-category" for a in place_facts(v, "find-place:kitchen",
                                                                     assume=False).atoms)


def test_a_fact_file_round_trips_through_fast_downward(tmp_path):
    facts = place_facts(_small(), "find-room:meeting_room")
    run = run_planner(facts, "fast-downward", timeout=30)
    assert run.status.value == "solved"
    assert run.lines[-1].startswith("(ask-person n3 meeting_room")
