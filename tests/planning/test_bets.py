"""The bets of assumptive exploration (dashkb.planning.bets) and their actions in places.pddl."""

import math
import shutil

import pytest

from dashkb.errors import InvalidInputError
from dashkb.planning.bets import (door_gates, goal_bets, novelty_rate, placeholder_bets, room_gates, room_prior_for_bets)
from dashkb.planning.costs import CostModel
from dashkb.planning.goal_tests import goal_achievable, with_named_places
from dashkb.planning.loop_config import ExploreConfig
from dashkb.planning.problems import pddl_problem_signature, pddl_problem_text, place_facts
from dashkb.planning.solve import PlanStatus, solve_flat
from dashkb.planning.view import RoomFacts, default_novel_answers, planning_view

KNOWN = ("corridor", "doorway", "small_office", "large_office")


def _exp(doorway, small, corridor=None):
    """An expectation over the four known classes."""
    corridor = 1.0 - doorway - small if corridor is None else corridor
    return {"doorway": doorway, "small_office": small, "corridor": corridor, "large_office": 0.0}


def corridor_view(**kw):
    """A corridor of places 0..4 (0.8 m apart); placeholder 10 beside place 1 (a door, 0.8 m
    from the robot's path), placeholder 11 at the corridor's end beside place 4 (3.2 m on)."""
    places = {i: (0.8 * i, 0.0) for i in range(5)}
    holders = {10: (0.8, 0.8), 11: (4.0, 0.0)}
    paths = [(i, i + 1, 0.9, 0.8) for i in range(4)] + [(1, 10, 0.9, 0.8), (4, 11, 0.9, 0.8)]
    base = dict(places=places, placeholders=holders, paths=paths, robot=0,
                expectations={10: _exp(0.6, 0.05), 11: _exp(0.02, 0.05)},
                room_prior={"small_office": 0.5, "large_office": 0.3, "meeting_room": 0.2 / 15})
    base.update(kw)
    return planning_view(**base)


def test_the_two_bets_by_hand():
    v = corridor_view()
    b = placeholder_bets(v, "small_office")
    # at it: P(C | n) (no room: gate 1); beyond it: P(doorway | n) * P(C | a room)
    assert b[10] == pytest.approx((0.05, 0.6 * 0.5)) and b[11] == pytest.approx((0.05, 0.02 * 0.5))
    # a category the DGSM does not know: P(a room | n) P(C | a room) at it (the expectation's mass
    # off the connectors: 1 - 0.6 - 0.35 at 10, 1 - 0.02 - 0.93 at 11), P(doorway | n) P(C | a room) behind a door
    u = placeholder_bets(v, "meeting_room")
    p = 0.2 / 15
    assert u[10] == pytest.approx((0.05 * p, 0.6 * p)) and u[11] == pytest.approx((0.05 * p, 0.02 * p))
    office = corridor_view(expectations={10: _exp(0.1, 0.8, 0.1), 11: _exp(0.02, 0.05)})
    assert placeholder_bets(office, "meeting_room")[10] == pytest.approx((0.8 * p, 0.1 * p))
    # a connector goal has no bet behind a door
    assert placeholder_bets(v, "corridor")[10] == pytest.approx((v.expectations[10]["corridor"], 0.0))


def test_a_room_recognised_as_another_category_makes_the_bet_inside_it_expensive():
    rooms = [RoomFacts(3, (3, 4), {"large_office": 0.8, "small_office": 0.1, "corridor": 0.1})]
    v = corridor_view(rooms=rooms)
    assert room_gates(v, "small_office") == pytest.approx({10: 1.0, 11: 0.2})   # 1 - P(large_office | r)
    # a door out of the room leads back to a connector: P(corridor | r) gates the bet through it
    assert door_gates(v) == pytest.approx({10: 1.0, 11: 0.1})
    assert placeholder_bets(v, "small_office")[11] == pytest.approx((0.05 * 0.2, 0.02 * 0.5 * 0.1))
    # a novel room is none of the known categories, and may be of an unknown one
    nv = corridor_view(rooms=[RoomFacts(3, (3, 4), {"large_office": 0.8, "corridor": 0.2}, novel=True)])
    assert room_gates(nv, "small_office")[11] == 0.0 and room_gates(nv, "meeting_room")[11] == 1.0
    # a room a person named is a fact: no bet on another category in it, at it or through a door
    named = with_named_places(corridor_view(rooms=rooms), {4: "Large office"})
    assert placeholder_bets(named, "small_office")[11] == pytest.approx((0.0, 0.0))
    named_c = with_named_places(corridor_view(rooms=rooms), {4: "corridor"})
    assert room_gates(named_c, "small_office")[11] == 1.0


def test_the_bets_are_facts_of_the_problem_with_their_costs():
    v = corridor_view()
    costs = CostModel()
    f = place_facts(v, "find-room:small_office", costs)
    val = f.value_of
    assert ("expected-category", "n10", "small_office") in f.atoms
    assert ("expected-beyond", "n10", "small_office") in f.atoms
    assert val[("assume-cost", "n10", "small_office")] == round(-100 * math.log(0.05))
    assert val[("beyond-cost", "n10", "small_office")] == round(-100 * math.log(0.3))
    # only the goal's category: the problem holds no other expectation
    assert {a[2] for a in f.atoms if a[0] in ("expected-category", "expected-beyond")} == {"small_office"}
    # an unknown category's bet is settled by a person: its cost adds the ask cost
    u = place_facts(v, "find-room:meeting_room", costs).value_of
    p = 0.2 / 15
    assert u[("assume-cost", "n10", "meeting_room")] == costs.ask_cost + round(-100 * math.log(0.05 * p))
    assert u[("beyond-cost", "n10", "meeting_room")] == costs.ask_cost + round(-100 * math.log(0.6 * p))
    # below min_bet_probability: no fact; then the relaxed test finds no plan
    weak = corridor_view(expectations={10: _exp(0.0, 0.0), 11: _exp(0.0, 0.0)}, room_prior={})
    assert goal_achievable(v, "find-room:small_office") and not goal_achievable(weak, "find-room:small_office")
    assert goal_achievable(v, "find-room:meeting_room")
    # the text the writer gives is the facts' (a round trip through the signature)
    sig = pddl_problem_signature(pddl_problem_text(v, "find-room:small_office"))
    assert "(expected-beyond n10 small_office)" in sig["init"]
    assert "(= (beyond-cost n10 small_office) 120)" in sig["init"]


def test_the_planner_takes_the_door_when_its_bet_outweighs_the_extra_travel():
    """Fast Downward on the bets: the doorway placeholder 10 (P 0.3 through the door, cost 120)
    beats the corridor's end (P 0.05 at it, cost 300) though it is no nearer; with the door
    expectation gone the planner goes to the nearer one (the nearest-frontier limit)."""
    v = corridor_view()
    r = solve_flat(v, "find-room:small_office")
    assert r.solved and r.validated is True
    assert [s.action for s in r.steps[-2:]] == ["explore", "assume-beyond"] and r.explored == (10,)
    assert r.assumptions == ((10, "small_office"),)
    # the cost is travel + the bet, the cheapest of the two placeholders by brute force
    costs = CostModel()
    travel = {10: costs.path(0.9, 0.8) * 2, 11: costs.path(0.9, 0.8) * 5}
    bets = placeholder_bets(v, "small_office")
    best = min(travel[h] + min(costs.probability(p) for p in b if p > 0) for h, b in bets.items())
    assert r.cost == best
    flat = corridor_view(expectations={10: _exp(0.0, 0.05), 11: _exp(0.0, 0.05)})
    r2 = solve_flat(flat, "find-room:small_office")
    assert r2.solved and r2.explored == (10,)            # 2 paths against 5
    far = corridor_view(expectations={10: _exp(0.0, 0.01), 11: _exp(0.0, 0.2)})
    assert solve_flat(far, "find-room:small_office").explored == (11,)   # a likelier office is worth 2.4 m


@pytest.mark.parametrize("planner", ["pyperplan", "enhsp"])
def test_other_planners_read_the_bets(planner):
    if planner == "enhsp" and shutil.which("java") is None:
        pytest.skip("java absent (enhsp runs on java)")
    r = solve_flat(corridor_view(), "find-room:small_office", planner=planner, timeout=60)
    assert r.status is PlanStatus.SOLVED and r.validated is True
    assert r.steps[-1].action in ("assume-category", "assume-beyond")


def test_room_prior_and_novelty_rate():
    class M:
        class_prior_ = [0.4, 0.1, 0.3, 0.2]

    nov = default_novel_answers()
    p = room_prior_for_bets(M(), KNOWN, novelty_rate(1, 18))   # (1 + 1) / (18 + 2)
    assert p["small_office"] == pytest.approx(0.9 * 0.6) and p["large_office"] == pytest.approx(0.9 * 0.4)
    assert p["meeting_room"] == pytest.approx(0.1 / len(nov)) and sum(p.values()) == pytest.approx(1.0)
    assert "corridor" not in p and "doorway" not in p
    with pytest.raises(InvalidInputError):
        novelty_rate(3, 2)
    with pytest.raises(InvalidInputError):
        room_prior_for_bets(M(), KNOWN, 1.5)
    with pytest.raises(InvalidInputError, match="min_bet_probability"):
        CostModel(min_bet_probability=0.5)


def test_asking_at_a_seen_place_is_priced_by_the_dgsm_there():
    """An unknown category (meeting_room): asking where the DGSM recognises a corridor costs
    -ln(P(a room | its grid) P(C | a room)), so the planner goes on to a room-like placeholder
    instead; at a place the DGSM takes for a room it asks where it stands. Without a room prior
    (the frontier policy) every novel place has the answer's prior, as before."""
    from dashkb.planning.bets import answer_probabilities

    p = 0.2 / 15
    corridor = {i: {"corridor": 0.95, "doorway": 0.03, "small_office": 0.02} for i in range(5)}
    office = {**corridor, 0: {"corridor": 0.1, "doorway": 0.05, "small_office": 0.85}}
    ask_all = dict(novel=range(5), novel_answers=default_novel_answers(),
                   expectations={10: _exp(0.1, 0.8, 0.1), 11: _exp(0.02, 0.05)})
    v = corridor_view(categories=corridor, **ask_all)
    assert answer_probabilities(v, "meeting_room") == pytest.approx({i: 0.02 * p for i in range(5)})
    costs = CostModel()
    f = place_facts(v, "find-room:meeting_room", costs).value_of
    assert f[("answer-cost", "n0", "meeting_room")] == costs.ask_cost + round(-100 * math.log(0.02 * p))
    best = ExploreConfig().bets_search                          # the cheapest plan (A* on LM-cut)
    r = solve_flat(v, "find-room:meeting_room", search=best)
    assert r.solved and not r.asked and r.explored == (10,)      # 0.8 p at the office-like placeholder
    assert r.cost == 2 * costs.path(0.9, 0.8) + costs.ask_cost + costs.probability(0.8 * p)
    w = corridor_view(categories=office, **ask_all)
    r2 = solve_flat(w, "find-room:meeting_room", search=best)
    assert r2.solved and r2.asked == ((0, "meeting_room"),) and not r2.explored
    # the frontier policy's view (no room prior): the answer's prior at every novel place
    plain = corridor_view(categories=corridor, room_prior={}, **ask_all)
    nov = default_novel_answers()["meeting_room"]
    assert answer_probabilities(plain, "meeting_room") == {i: nov for i in range(5)}
    # a category the DGSM knows is not asked for under the bets
    assert answer_probabilities(v, "small_office") == {}


def test_an_answer_covers_its_places_as_a_fact_for_the_gates():
    """A person named place 4 a kitchen: the placeholder hanging from it (11) is no meeting room
    (gate 0), whatever the DGSM's rooms; a corridor answer leaves the bet through a door."""
    v = corridor_view(named={4: "kitchen", 3: "kitchen"})
    assert room_gates(v, "meeting_room") == {10: 1.0, 11: 0.0}
    assert door_gates(v) == {10: 1.0, 11: 0.0}
    assert placeholder_bets(v, "meeting_room")[11] == (0.0, 0.0)      # neither bet inside the kitchen
    assert placeholder_bets(v, "meeting_room")[10][1] > 0
    # ... but it stays a bet of last resort, so that there is a plan while it is reachable
    costs = CostModel()
    last = [b for b in goal_bets(v, "meeting_room", costs) if b[0] == 11]
    assert last == [(11, "expected-category", "assume-cost", costs.min_bet_probability, costs.ask_cost)]
    only = corridor_view(named={4: "kitchen", 3: "kitchen", 1: "kitchen", 0: "kitchen"})
    r = solve_flat(only, "find-room:meeting_room", search=ExploreConfig().bets_search)
    assert r.solved and r.explored == (10,)                      # the nearer of two last resorts
    # a corridor answer: the space placeholder 11 extends there is the corridor (no bet at it)
    # but a door from it may lead into the room sought (the bet through the door stays)
    corr = corridor_view(named={4: "corridor"})
    assert room_gates(corr, "meeting_room") == {10: 1.0, 11: 0.0} and door_gates(corr)[11] == 1.0
    assert placeholder_bets(corr, "meeting_room")[11] == pytest.approx((0.0, 0.02 * 0.2 / 15))
    assert room_gates(corridor_view(named={4: "meeting_room"}), "meeting_room")[11] == 1.0
    with pytest.raises(InvalidInputError, match="named"):
        corridor_view(named={11: "kitchen"})                     # a placeholder is named by no one


def test_the_committed_plans_price_and_the_cheapest_plan_agree_with_the_planner():
    """``changes.plan_cost`` of Fast Downward's (A*) plan under the problem's facts is the
    planner's cost, and ``best_plan_cost`` equals it (the optimum), on a known place, a bet and
    an unknown category's ask; a step whose fact is gone prices the plan at infinity."""
    from dashkb.planning.changes import best_plan_cost, plan_cost

    search = ExploreConfig().bets_search
    rooms = [RoomFacts(3, (3, 4), {"large_office": 0.8, "small_office": 0.1, "corridor": 0.1})]
    cases = [(corridor_view(), "find-room:small_office"),
             (corridor_view(rooms=rooms), "find-room:small_office"),
             (corridor_view(categories={2: {"small_office": 0.9, "corridor": 0.1}}), "find-place:small_office"),
             (corridor_view(novel=[3], categories={3: {"small_office": 0.9, "corridor": 0.1}},
                            novel_answers=default_novel_answers()), "find-room:meeting_room")]
    for v, goal in cases:
        f = place_facts(v, goal)
        r = solve_flat(v, goal, search=search)
        assert r.solved, goal
        assert plan_cost(f, r.steps) == r.cost == best_plan_cost(f), (goal, [str(s) for s in r.steps])
    # the robot moved on and the bet's placeholder is gone: the rest of the plan no longer stands
    v = corridor_view()
    r = solve_flat(v, "find-room:small_office", search=search)
    gone = corridor_view(placeholders={11: (4.0, 0.0)}, paths=[(i, i + 1, 0.9, 0.8) for i in range(4)] + [(4, 11, 0.9, 0.8)],
                         expectations={11: _exp(0.02, 0.05)})
    fg = place_facts(gone, "find-room:small_office")
    assert plan_cost(fg, r.steps) == math.inf and best_plan_cost(fg) == 5 * CostModel().path(0.9, 0.8) + 300
    assert best_plan_cost(place_facts(v, "explore")) is None


def _hall(robot, door=0.7):
    """A corridor of places 0..9 (0.8 m apart) with a room recognised as a large office (place
    100 beside place 4, its placeholder 20), the corridor's two ends (placeholders 21 and 23) and
    a doorway placeholder 22 beside place 9 (P(doorway) = ``door``)."""
    places = {i: (0.8 * i, 0.0) for i in range(10)}
    places[100] = (3.2, 0.8)
    holders = {20: (3.2, 1.6), 21: (-0.8, 0.0), 22: (7.2, -0.8), 23: (8.0, 0.0)}
    paths = [(i, i + 1, 0.9, 0.8) for i in range(9)] + [(4, 100, 0.9, 0.8), (100, 20, 0.9, 0.8), (0, 21, 0.9, 0.8),
                                                         (9, 22, 0.9, 0.8), (9, 23, 0.9, 0.8)]
    exp = {20: {"doorway": 0.1, "small_office": 0.25, "corridor": 0.1, "large_office": 0.55}, 21: _exp(0.1, 0.1),
           22: _exp(door, 0.1), 23: _exp(0.1, 0.1)}
    rooms = [RoomFacts(1, (100,), {"large_office": 0.8, "small_office": 0.1, "corridor": 0.1}),
             RoomFacts(2, tuple(range(10)), {"corridor": 0.9, "small_office": 0.1})]
    return planning_view(places=places, placeholders=holders, paths=paths, robot=robot, expectations=exp, rooms=rooms,
                         room_prior={"small_office": 0.4, "large_office": 0.6})


def test_with_no_informative_bet_the_planner_explores_where_the_frontier_would():
    """The frontier policy's rules (doors first within ``door_margin_m``, rooms recognised as
    another category last, else the nearest) against Fast Downward's first exploration on the
    bets: the same placeholder from the corridor with a door 0.8 m farther than the corridor's
    end (and the large office's placeholder nearer still), from the corridor's other end (the
    door beyond the margin), and with no door expected; from inside the large office the bets
    differ (record 0017)."""
    from dashkb.planning.frontier import closed_room_places, nearest_placeholder_steps
    from dashkb.planning.goals import parse_goal
    from dashkb.planning.policy import door_placeholders

    goal = parse_goal("find-room:small_office")
    margin = ExploreConfig().door_margin_m
    search = ExploreConfig().bets_search
    for robot, door, want in ((4, 0.7, 22), (0, 0.7, 21), (1, 0.3, 21)):
        v = _hall(robot, door)
        frontier = nearest_placeholder_steps(v, avoid=closed_room_places(v, goal.category, novel_closed=True),
                                             prefer=door_placeholders(goal, v.expectations), prefer_margin_m=margin)
        r = solve_flat(v, goal, search=search)
        assert frontier[-1].target == want and r.explored == (want,), (robot, door, r.explored)
    # inside the large office its own placeholder, 0.8 m away, outprices the door 5.6 m away
    assert solve_flat(_hall(100), goal, search=search).explored == (20,)


def test_an_expectation_below_min_probability_is_no_evidence_the_nearer_placeholder_wins():
    """Placeholder 11 at the corridor's end is 1,000 times likelier than the door 10 by the DGSM
    (1e-3 against 1e-6, both below ``min_probability``): both bets count as ``min_probability``,
    so the planner takes the nearer; a gate still scales the floored bet."""
    costs = CostModel()
    v = corridor_view(expectations={10: _exp(0.0, 1e-6, 1.0 - 1e-6), 11: _exp(0.0, 1e-3)})
    b = placeholder_bets(v, "small_office", costs.min_probability)
    # P(doorway | n) of 0 counts as the floor too: 0.05 * P(small_office | a room) 0.5
    assert b[10] == pytest.approx((0.05, 0.025)) and b[11] == pytest.approx((0.05, 0.025))
    assert solve_flat(v, "find-room:small_office", search=ExploreConfig().bets_search).explored == (10,)
    rooms = [RoomFacts(3, (3, 4), {"large_office": 0.8, "small_office": 0.1, "corridor": 0.1})]
    gated = corridor_view(rooms=rooms, expectations={10: _exp(0.0, 1e-6, 1.0 - 1e-6), 11: _exp(0.0, 1e-3)})
    assert placeholder_bets(gated, "small_office", costs.min_probability)[11][0] == pytest.approx(0.05 * 0.2)


def test_for_an_unknown_category_the_room_mass_and_the_doorway_are_floored_too():
    """For a category the DGSM does not know the bets go through ``P(a room | n)`` and
    ``P(doorway | n)``: 1e-4 against 1e-2 (both below ``min_probability``, 4.6 nats or 18 m of
    travel apart unfloored) rank nothing, so the nearer placeholder wins; above the floor a
    doorway still counts."""
    costs = CostModel()
    p = 0.2 / 15
    exp = {10: _exp(1e-4, 0.0, 1.0 - 2e-4), 11: _exp(1e-2, 0.0, 1.0 - 2e-2)}
    v = corridor_view(expectations=exp)
    b = placeholder_bets(v, "meeting_room", costs.min_probability)
    assert b[10] == pytest.approx((0.05 * p, 0.05 * p)) and b[11] == pytest.approx((0.05 * p, 0.05 * p))
    unfloored = placeholder_bets(v, "meeting_room")
    assert unfloored[11][1] == pytest.approx(100 * unfloored[10][1])
    assert solve_flat(v, "find-room:meeting_room", search=ExploreConfig().bets_search).explored == (10,)
    door = placeholder_bets(corridor_view(expectations={10: _exp(0.6, 0.0), 11: exp[11]}), "meeting_room",
                            costs.min_probability)
    assert door[10][1] == pytest.approx(0.6 * p) and door[11][1] == pytest.approx(0.05 * p)
