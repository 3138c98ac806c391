"""The plan-and-explore loop: a simulated robot on tiny worlds, replanning when the world blocks
it, assumptive exploration, the goal reached, statuses as values, and the CLI's files.

The loop runs with a small stand-in for the DGSM (:class:`GeometryModel`: the duck type the
mapping loop and the explore loop read, with categories from the free extent of a polar grid),
so that these tests run in seconds; the DGSM itself is tested in tests/tbox.
"""

import json
import math

import numpy as np
import pytest

from dashkb.abox.kb import KnowledgeBase
from dashkb.errors import InvalidInputError
from dashkb.abox.mapping import MappingConfig
from dashkb.perception.tiny_worlds import tiny_world
from dashkb.perception.maps import FREE, OCCUPIED, UNKNOWN, OccupancyMap
from dashkb.perception.polar import ring_edges
from dashkb.perception.simulator import LaserConfig
from dashkb.perception.slam import SlamConfig
from dashkb.perception.world import Room, World
from dashkb.planning.explore import (
    ExploreConfig,
    ExploreLoop,
    corridor_end_pose,
    corridor_poses,
    expectations_from_window,
    explore,
    free_prefix,
    goal_achievable,
    goal_holds,
    loop_view,
    closed_room_places,
    nearest_placeholder_steps,
    person_answer,
)
from dashkb.planning.view import planning_view


class GeometryModel:
    """A stand-in for a fitted DGSM over the ontology's classes (indices 0..3: corridor, doorway,
    small office, large office). A grid's category follows from how far free space reaches from
    its centre along the map's axes (column 0 = +x, 14 = +y, 28 = -x, 42 = -y): less than 1.2 m
    across x is a doorway, 3 m or more a corridor, else 2.5 m or more along y a small office.
    A partial grid (with a mask) that sees 3 m or more along y looks into a room. With
    ``novel``, small-office grids have log-likelihood -100 (novel below a threshold of -50)."""

    classes_ = np.array([0, 1, 2, 3])

    def __init__(self, novel: bool = False):
        self.novel = novel
        self.calls = []

    @staticmethod
    def _reach(grids, mask):
        g = np.asarray(grids).reshape(-1, 56, 21)
        stop = g != FREE
        if mask is not None:
            stop = stop | np.asarray(mask).reshape(g.shape)
        first = np.where(stop.any(axis=2), stop.argmax(axis=2), 21)
        return ring_edges()[first]

    def predict_proba(self, grids, mask=None, temperature=1.0):   # (the DGSM's signature; no tempering here)
        self.calls.append((np.asarray(grids).copy(), None if mask is None else np.asarray(mask).copy()))
        r = self._reach(grids, mask)
        across, along = r[:, 0] + r[:, 28], r[:, 14] + r[:, 42]
        out = np.tile([0.45, 0.35, 0.1, 0.1], (len(r), 1))
        out[(across < 3.0) & (along >= 2.5)] = [0.1, 0.1, 0.7, 0.1]
        out[across >= 3.0] = [0.7, 0.1, 0.15, 0.05]
        out[across < 1.2] = [0.1, 0.7, 0.15, 0.05]
        if mask is not None:
            out[np.maximum(r[:, 14], r[:, 42]) >= 3.0] = [0.2, 0.1, 0.6, 0.1]
        return out

    def score_samples(self, grids, mask=None):
        if not self.novel:
            return np.zeros(len(np.asarray(grids)))
        return np.where(self.predict_proba(grids)[:, 2] > 0.5, -100.0, 0.0)


def _config(**kw) -> ExploreConfig:
    return ExploreConfig(mapping=MappingConfig(slam=SlamConfig(particles=5, linear_update=0.25, angular_update=0.25)),
                         laser=LaserConfig(n_beams=181, max_range=8.0), **kw)


# -- pieces with known answers -------------------------------------------------------------------

def test_free_prefix_stops_short_of_the_first_blocked_cell():
    cells = np.zeros((20, 60), np.uint8)
    cells[:, 40:] = OCCUPIED                       # a wall from x = 2.0 m (0.05 m cells)
    m = OccupancyMap(cells, 0.05)
    path = np.array([[0.5, 0.5], [1.5, 0.5], [2.5, 0.5]])
    pre, blocked = free_prefix(path, m, margin_m=0.2)
    assert blocked and np.allclose(pre[-1], [1.8, 0.5], atol=0.026) and np.allclose(pre[:2], path[:2])
    pre, blocked = free_prefix(path[:2], m)
    assert not blocked and np.array_equal(pre, path[:2])
    pre, blocked = free_prefix(np.array([[1.9, 0.5], [2.5, 0.5]]), m, margin_m=0.2)
    assert blocked and np.allclose(pre, [[1.9, 0.5], [1.9, 0.5]])   # it does not move at all


def test_corridor_end_pose_is_the_end_farther_from_the_centroid():
    # a corridor 10 m long that widens at its east end: its centroid lies east of the middle,
    # so the far end is the west one, and the robot faces east, back into the corridor
    cells = np.full((60, 210), OCCUPIED, np.uint8)
    cells[4:40, 4:204] = FREE                      # x 0.2..10.2, y 0.2..2.0
    cells[40:56, 160:204] = FREE                   # a bay x 8.0..10.2, y 2.0..2.8
    poly = np.array([[0.2, 0.2], [10.2, 0.2], [10.2, 2.8], [8.0, 2.8], [8.0, 2.0], [0.2, 2.0]])
    world = World("test:corridor", OccupancyMap(cells, 0.05), (Room("1-CR-1", "CR", poly),), {})
    p = corridor_end_pose(world)
    assert 0.5 <= p.x <= 1.6 and abs(p.y - 1.1) < 0.15 and abs(p.theta) < 0.2
    assert world.map.state_at(np.array([[p.x, p.y]]))[0] == FREE
    assert corridor_end_pose(world).as_tuple() == p.as_tuple()    # deterministic
    # spread along the corridor: the far end first, then eastwards, all facing east
    poses = corridor_poses(world, 4)
    assert poses[0].as_tuple() == p.as_tuple()
    xs = [q.x for q in poses]
    assert len(poses) == 4 and xs == sorted(xs) and xs[-1] > 8.5
    assert np.diff(xs).min() > 2.0 and all(abs(q.theta) < 0.2 for q in poses)
    assert (world.map.state_at(np.array([[q.x, q.y] for q in poses])) == FREE).all()
    with pytest.raises(InvalidInputError):
        corridor_poses(world, 0)


def test_person_answers_with_the_planners_category_names():
    w = tiny_world("office_corridor")
    assert person_answer(w, (3.3, 4.0)) == "small_office"           # 1PO: the DGSM's class key
    assert person_answer(w, (6.0, 1.0)) == "corridor"
    assert person_answer(w, (-5.0, -5.0)) is None


def test_nearest_placeholder_goes_through_places_only():
    # placeholder 3 is nearest as the crow flies but only through placeholder 2
    v = planning_view(places={0: (0, 0), 1: (0.8, 0), 4: (0, 0.8), 5: (0, 1.6)}, placeholders={2: (1.6, 0),
                      3: (2.0, 0), 6: (0, 2.4)}, paths=[(0, 1, 1.0), (1, 2, 0.9), (0, 4, 1.0), (4, 5, 1.0),
                      (5, 6, 0.9)], robot=0)
    assert [str(s) for s in nearest_placeholder_steps(v)] == ["(move n0 n1)", "(explore n1 n2)"]
    assert goal_achievable(v, "explore") and not goal_achievable(v, "find-room:kitchen")
    assert goal_achievable(v, "at:5") and not goal_achievable(v, "at:3")


def _small_kb():
    """Place 0 (corridor, robot), place 1 (small office), place 2 (novel), placeholder 3 beyond
    a path the robot found blocked, placeholder 4 open."""
    kb = KnowledgeBase("t")
    kb.set_novelty_threshold(-50.0)
    a = kb.add_place((0.0, 0.0))
    b = kb.add_place((0.8, 0.0))
    c = kb.add_place((0.0, 0.8))
    h = kb.add_placeholder((-0.8, 0.0))
    h2 = kb.add_placeholder((0.8, 0.8))
    for u, v in ((a, b), (a, c), (a, h), (b, h2)):
        kb.add_path(u, v, 0.9)
    kb.set_semantics(a, [0.6, 0.1, 0.3, 0.0], 0.0)
    kb.set_semantics(b, [0.2, 0.1, 0.6, 0.1], 0.0)
    kb.set_semantics(c, [0.1, 0.1, 0.4, 0.4], -100.0)
    kb.set_current_place(a)
    return kb, (a, b, c, h, h2)


def test_loop_view_filters_what_the_goal_test_would_not_accept():
    kb, (a, b, c, h, h2) = _small_kb()
    v = loop_view(kb, "find-room:small_office", blocked=[(a, h)])
    assert h not in v and h2 in v                                  # cut off by the blocked path
    assert "small_office" not in v.categories[a] and v.categories[b]["small_office"] == pytest.approx(0.6)
    room_cats = {r.places: dict(r.categories) for r in v.rooms}
    assert "small_office" not in room_cats[(a,)] and "small_office" in room_cats[(b,)]
    assert v.novel == {c} and v.novel_answers                      # the ask affordance in the view
    assert not goal_holds(kb, "find-room:small_office", v)
    assert goal_holds(kb, "find-room:small_office", v, asked={a: "small_office"})  # a person said so
    asked = loop_view(kb, "find-room:small_office", asked={c: "kitchen"})
    assert asked.novel == frozenset()
    kb.set_current_place(b)
    assert goal_holds(kb, "find-room:small_office", loop_view(kb, "find-room:small_office"))
    assert not goal_holds(kb, "explore", loop_view(kb, "explore"))
    assert goal_holds(kb, "explore", loop_view(kb, "explore", blocked=[(a, h), (b, h2)]))


def test_a_goal_the_model_cannot_recognise_may_be_asked_anywhere_not_yet_answered():
    kb, (a, b, c, h, h2) = _small_kb()
    plain = loop_view(kb, "find-room:meeting_room")
    assert plain.novel == {c}
    every = loop_view(kb, "find-room:meeting_room", ask_all=True)
    assert every.novel == {a, b, c} and every.novel_answers["meeting_room"] > 0
    assert goal_achievable(every, "find-room:meeting_room")
    # an answer covers the asked place and the places two paths from it
    assert loop_view(kb, "find-room:meeting_room", ask_all=True, asked={a: "corridor"}).novel == frozenset()
    assert loop_view(kb, "find-room:meeting_room", ask_all=True, asked={a: "corridor"}, answer_hops=0).novel == {b, c}
    assert loop_view(kb, "find-room:meeting_room", ask_all=True, ask_person=False).novel == frozenset()


def test_the_room_aware_frontier_explores_recognised_rooms_last():
    from dashkb.planning.view import RoomFacts

    # the robot in a recognised large office (0, 1); its placeholder 4 is nearer than the corridor's 5
    v = planning_view(places={0: (0, 0), 1: (0.8, 0), 2: (0, -0.8)}, placeholders={4: (0.8, 0.8), 5: (0, -2.4)},
                      paths=[(0, 1, 1.0), (0, 2, 1.0), (1, 4, 0.9), (2, 5, 0.9)], robot=0,
                      rooms=[RoomFacts(0, (0, 1), {"large_office": 0.9}), RoomFacts(2, (2,), {"corridor": 0.9})])
    avoid = closed_room_places(v, "meeting_room")
    assert avoid == {0, 1}
    assert [str(s) for s in nearest_placeholder_steps(v)][-1] == "(explore n1 n4)"
    assert [str(s) for s in nearest_placeholder_steps(v, avoid=avoid)] == ["(move n0 n2)", "(explore n2 n5)"]
    # when only avoided placeholders are left, they are explored
    only = planning_view(places={0: (0, 0), 1: (0.8, 0)}, placeholders={4: (0.8, 0.8)},
                         paths=[(0, 1, 1.0), (1, 4, 0.9)], robot=0)
    assert [str(s) for s in nearest_placeholder_steps(only, avoid={0, 1})][-1] == "(explore n1 n4)"
    # a room that may be the goal, or a weakly recognised one, is not closed
    assert closed_room_places(v, "large_office") == set()
    assert closed_room_places(v, "meeting_room", min_probability=0.95) == set()


def test_expectations_marginalise_the_unknown_cells_of_the_window():
    cells = np.full((100, 100), UNKNOWN, np.uint8)
    cells[20:80, 20:50] = FREE                    # seen: x 1.0..2.5 m; beyond it unknown
    window = OccupancyMap(cells, 0.05)
    model = GeometryModel()
    out = expectations_from_window(model, window, {7: (2.0, 2.5), 9: (1.5, 1.5)},
                                   ("corridor", "doorway", "small_office", "large_office"))
    assert set(out) == {7, 9} and set(out[7]) == {"corridor", "doorway", "small_office", "large_office"}
    grids, mask = model.calls[-1]
    assert mask is not None and np.array_equal(mask, grids == UNKNOWN) and mask.any() and not mask.all()
    assert sum(out[9].values()) == pytest.approx(1.0)


# -- the loop ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def office_run(tmp_path_factory):
    """find-room:small_office in the tiny office world, from the corridor in front of the office."""
    out = tmp_path_factory.mktemp("office")
    world = tiny_world("office_corridor")
    loop = ExploreLoop(world, "find-room:small_office", GeometryModel(), start=(2.5, 1.0, 0.0),
                       config=_config(max_steps=12), rng=0, pddl_dir=out / "pddl", log_path=out / "plans.jsonl")
    return world, loop, loop.run(), out


def test_an_assumptive_plan_is_chosen_when_no_known_place_satisfies_the_goal(office_run):
    world, loop, res, _ = office_run
    first = next(e for e in res.events if e["event"] == "plan")
    assert first["why"] == ["start"] and first["status"] == "solved" and first["source"] == "planner"
    # at the start the robot knows only corridor places: the plan bets on a placeholder
    assert first["assumptions"] and first["actions"][-1].startswith("(assume-category")
    assert first["assumptions"][0][1] == "small_office"


def test_the_loop_reaches_a_find_goal(office_run):
    world, loop, res, _ = office_run
    assert res.status == "succeeded", res.reason
    kb = res.kb
    here = kb.topology.current_place
    assert goal_holds(kb, "find-room:small_office", loop_view(kb, "find-room:small_office"))
    # the robot truly stands in the office (its true position, not the map's)
    assert world.room_at(res.true_trajectory[-1:])[0].code in ("1PO", "DW")
    assert kb.semantics.top_class(here) == "small_office"
    # before ending, the robot looked around there and the goal still held
    confirms = [e for e in res.events if e["event"] == "confirm"]
    assert confirms and confirms[-1]["holds"] and confirms[-1]["after"] == "small_office"
    assert res.events[-2] is confirms[-1] or res.events[-2]["event"] == "confirm"
    assert res.distance_m > 0.5 and res.steps >= 1 and len(res.planning_s) == res.replans + 1
    assert res.to_dict()["planning_s"]["max"] >= res.to_dict()["planning_s"]["mean"] > 0


def test_the_loop_writes_every_problem_and_a_log_line_per_event(office_run):
    _, loop, res, out = office_run
    lines = [json.loads(x) for x in (out / "plans.jsonl").read_text().splitlines()]
    assert [e["event"] for e in lines] == [e["event"] for e in res.events]
    problems = [e["problem"] for e in lines if e["event"] == "plan" and e.get("problem")]
    assert len(problems) == loop.planner_calls >= 1
    for name in problems:
        text = (out / "pddl" / name).read_text()
        assert text.startswith("(define (problem") and "(:domain dash-places)" in text
    assert (out / "pddl" / "domain-places.pddl").is_file()


class _ChangesItsMind(GeometryModel):
    """GeometryModel until ``flipped``; then every small office it would see is a large office."""

    flipped = False

    def predict_proba(self, grids, mask=None, temperature=1.0):
        out = super().predict_proba(grids, mask, temperature)
        if self.flipped:
            small = out[:, 2] > 0.5
            out[small] = [0.1, 0.1, 0.1, 0.7]
        return out


def test_a_recognition_that_fails_the_look_around_is_not_a_success():
    # the place's semantics are recomputed after the look around; this model then no longer sees
    # a small office there: the run must not end, but replan (and here run into its step limit)
    model = _ChangesItsMind()

    class Loop(ExploreLoop):
        def _confirm(self):
            model.flipped = True
            return super()._confirm()

    world = tiny_world("office_corridor")
    res = Loop(world, "find-room:small_office", model, start=(2.5, 1.0, 0.0), config=_config(max_steps=12),
               rng=0).run()
    confirms = [e for e in res.events if e["event"] == "confirm"]
    assert len(confirms) == 1 and confirms[0]["before"] == "small_office" and not confirms[0]["holds"]
    assert confirms[0]["after"] == "large_office"
    plans = [e for e in res.events if e["event"] == "plan"]
    assert any("after looking around" in w for p in plans for w in p["why"])
    assert res.status != "succeeded"
    # without the check the same model ends the run at its first recognition
    quick = explore(world, "find-room:small_office", _ChangesItsMind(), start=(2.5, 1.0, 0.0),
                    config=_config(max_steps=12, confirm_look_around=0.0), rng=0)
    assert quick.status == "succeeded" and not [e for e in quick.events if e["event"] == "confirm"]
    with pytest.raises(InvalidInputError):
        ExploreConfig(confirm_look_around=-1.0)


def test_a_replan_happens_when_the_true_world_blocks_the_path():
    # the robot maps two rooms with the door open; then the door closes (a box on the far side):
    # its map still shows the way, the true world blocks it
    world = tiny_world("two_rooms")
    closed = tiny_world("blocked_door").map
    swapped = []

    def close_the_door(loop, step):
        if not swapped and loop.kb.topology.graph.nodes[step.target]["xy"][0] > 4.35:
            loop.set_true_map(closed)
            swapped.append(str(step))

    # the planner's default search (weighted A*) plans through the door first; the loop's greedy
    # search for explore goals may take the near placeholders first
    res = explore(world, "explore", GeometryModel(), start=(3.6, 1.7, 0.0), config=_config(max_steps=3,
                  expectations=False, explore_search=None), rng=0, before_action=close_the_door)
    assert swapped, "no plan went through the door"
    actions = [e for e in res.events if e["event"] == "action"]
    hit = next(i for i, e in enumerate(actions) if e["action"] == swapped[0])
    assert actions[hit]["outcome"] == "blocked" and actions[hit]["true_pose"][0] < 4.3
    plans = [e for e in res.events if e["event"] == "plan"]
    assert any(f"{swapped[0]} failed: blocked" in w for p in plans for w in p["why"])
    assert res.replans >= 1 and res.failed_actions >= 1
    assert (res.true_trajectory[:, 0] < 4.3).all()                 # never through the closed door
    assert res.status == "failed" and res.reason.startswith("step limit")


def test_an_explore_goal_commits_to_the_first_placeholder_of_each_plan():
    """For ``explore`` the plan is cut after its first explore action: the robot goes there
    (new placeholders on the way do not make it replan) and replans there."""
    res = explore(tiny_world("two_rooms"), "explore", GeometryModel(), start=(1.0, 1.5, 0.0),
                  config=_config(max_steps=6), rng=0)
    events = [e for e in res.events if e["event"] in ("plan", "action")]
    plans = [i for i, e in enumerate(events) if e["event"] == "plan"]
    assert len(plans) >= 3
    for k, i in enumerate(plans):
        plan = events[i]
        assert not any("new placeholders" in w or "new places" in w for w in plan["why"]), plan["why"]
        full = plan.get("actions") or plan.get("frontier")
        first = next(j for j, a in enumerate(full) if a.startswith("(explore"))
        if plan["source"] == "planner" and first + 1 < len(full):
            assert plan["committed"] == first + 1
        done = [e["action"] for e in events[i + 1:plans[k + 1] if k + 1 < len(plans) else None]]
        assert done == full[:len(done)] and len(done) <= first + 1
        if k + 1 < len(plans) and events[plans[k + 1]]["why"] == ["the plan ran out"]:
            assert done[-1].startswith("(explore")
    # explore goals close lattice cells whose placeholder was dropped twice; find goals do not
    assert res.kb.topology.params.max_drops == 2
    find = ExploreLoop(tiny_world("two_rooms"), "find-room:small_office", GeometryModel(), start=(1.0, 1.5, 0.0),
                       config=_config(max_steps=1), rng=0)
    assert find.mapper.config.topology.max_drops is None
    with pytest.raises(InvalidInputError, match="explore_max_drops"):
        ExploreConfig(explore_max_drops=0)
    # without commitment the loop keeps the whole tour
    res = explore(tiny_world("two_rooms"), "explore", GeometryModel(), start=(1.0, 1.5, 0.0),
                  config=_config(max_steps=2, explore_commit=False), rng=0)
    assert not any("committed" in e for e in res.events if e["event"] == "plan")


def test_goal_true_checks_a_find_goal_against_the_annotation():
    from dashkb.planning.explore import goal_true

    office = {"id": "1-1PO-1", "code": "1PO", "category": "small_office"}
    workshop = {"id": "7-WS-1", "code": "WS", "category": "workshop"}
    assert goal_true("find-room:small_office", "succeeded", office) is True
    assert goal_true("find-place:small_office", "succeeded", workshop) is False   # taken for an office
    assert goal_true("find-room:small_office", "failed", office) is False
    assert goal_true("find-room:small_office", "succeeded", None) is None         # outside every room
    assert goal_true("explore", "succeeded", office) is None


def test_outcomes_are_statuses_not_exceptions():
    world = tiny_world("office_corridor")
    res = explore(world, "explore", GeometryModel(), start=(2.5, 1.0, 0.0),
                  config=_config(planner="no-such-planner"), rng=0)
    assert res.status == "failed" and "no-such-planner" in res.reason and res.steps == 0
    res = explore(world, "at:999", GeometryModel(), start=(2.5, 1.0, 0.0), config=_config(look_around=1.0), rng=0)
    assert res.status == "failed" and "999" in res.reason


def test_without_expectations_it_explores_the_nearest_placeholder():
    world = tiny_world("office_corridor")
    res = explore(world, "find-room:small_office", GeometryModel(), start=(2.5, 1.0, 0.0),
                  config=_config(max_steps=2, expectations=False), rng=0)
    plans = [e for e in res.events if e["event"] == "plan"]
    assert plans and all(p["source"] == "frontier" and p["frontier"][-1].startswith("(explore") for p in plans)
    assert res.planner_calls == 0 and res.status == "failed" and res.steps == 2


def test_a_novel_place_carries_the_ask_affordance_and_a_person_is_asked():
    # standing in the office, which the stand-in model finds novel: the goal `ask` is met by
    # asking the (simulated) person there, who answers from the world's annotation
    world = tiny_world("office_corridor")
    res = explore(world, "ask", GeometryModel(novel=True), start=(3.3, 4.0, 0.0), config=_config(max_steps=4),
                  rng=0, novelty_threshold=-50.0)
    assert res.status == "succeeded", res.reason
    assert res.novel_places and res.asked and res.asked[0][1] == "small_office"
    aff = {a["place"]: a for a in res.ask_affordances}
    p = res.asked[0][0]
    assert aff[p]["affordance"] is not None and aff[p]["in_view"]
    assert any(e["event"] == "plan" and any(a.startswith("(ask-person") for a in e.get("actions", []))
               for e in res.events)


# -- the CLI -------------------------------------------------------------------------------------

def test_cli_explore_and_plan_write_their_files_and_keys(tmp_path, monkeypatch, capsys):
    import dashkb.planning.explore as ex
    from dashkb.cli import main

    monkeypatch.setattr(ex, "_load_model", lambda *a, **k: (GeometryModel(), {"source": "test stand-in"}))
    out, js = tmp_path / "run", tmp_path / "run.json"
    assert main(["explore", "--world", "tiny:office_corridor", "--goal", "find-room:small_office", "--start", "2.5",
                 "1.0", "--out", str(out), "--json", str(js), "--max-steps", "2", "--particles", "5",
                 "--compare"]) == 0
    d = json.loads(js.read_text())
    for key in ("status", "distance_m", "replans", "planning_s", "places", "novel_places", "ask_affordances",
                "steps", "wall_s", "kb", "figures", "pddl", "plans_log", "compare"):
        assert key in d, key
    assert d["status"] in ("succeeded", "explored_all", "failed") and ("reason" in d)
    assert set(d["planning_s"]) >= {"mean", "max"}
    assert d["compare"]["expectations"]["distance_m"] == d["distance_m"]
    assert d["compare"]["nearest_placeholder"]["distance_m"] > 0
    # the success checked against the world's annotation (the office or a failed run)
    assert d["goal_true"] == (d["status"] == "succeeded" and d["final_true_room"]["category"] == "small_office")
    assert set(d["compare"]["nearest_placeholder"]) >= {"final_true_room", "goal_true"}
    assert (out / "knowledge.png").stat().st_size > 10_000 and (out / "kb" / "manifest.json").is_file()
    assert (out / "plans.jsonl").is_file() and list((out / "pddl").glob("*-problem.pddl"))
    assert (out / "nearest" / "knowledge.png").is_file()
    assert "knowledge base:" in capsys.readouterr().out

    pd, pj = tmp_path / "pddl", tmp_path / "plan.json"
    assert main(["plan", str(out / "kb"), "--goal", "explore", "--pddl-out", str(pd), "--json", str(pj)]) == 0
    p = json.loads(pj.read_text())
    assert p["status"] == "solved" and p["actions"] and p["goal"] == "explore"
    assert (pd / "domain.pddl").read_text().startswith(";") and "(:goal" in (pd / "problem.pddl").read_text()
    assert math.isfinite(p["cost"])


def test_the_doors_first_frontier_takes_a_door_within_the_margin_only():
    # a corridor: the robot at place 0; placeholder 2 ahead (0.8 m), a door placeholder 5 at
    # 2.4 m through place 1 and 4, and a far door placeholder 7 at 8 m
    v = planning_view(places={0: (0, 0), 1: (0, 0.8), 4: (0, 1.6), 6: (4, 0)},
                      placeholders={2: (0.8, 0), 5: (0, 2.4), 7: (8, 0)},
                      paths=[(0, 1, 1.0), (1, 4, 1.0), (4, 5, 1.0), (0, 2, 1.0), (0, 6, 1.0), (6, 7, 1.0)], robot=0)
    assert [s.target for s in nearest_placeholder_steps(v)] == [2]
    assert [s.target for s in nearest_placeholder_steps(v, prefer=[5], prefer_margin_m=0.5)] == [2]   # 2.4 > 0.8 + 0.5
    assert [s.target for s in nearest_placeholder_steps(v, prefer=[5], prefer_margin_m=2.0)] == [1, 4, 5]
    assert [s.target for s in nearest_placeholder_steps(v, prefer=[7], prefer_margin_m=5.0)] == [2]   # 8 m: too far
    # avoided places still come last, preferred or not
    assert [s.target for s in nearest_placeholder_steps(v, avoid=[0, 1, 4], prefer=[5], prefer_margin_m=9.0)] == [6, 7]
    with pytest.raises(InvalidInputError):
        nearest_placeholder_steps(v, prefer=[5], prefer_margin_m=-1.0)
    with pytest.raises(InvalidInputError):
        ExploreConfig(door_margin_m=float("nan"))


def test_a_robot_that_can_get_clear_is_not_stuck_when_the_way_is_missing():
    """``_grid_path``: a robot 0.1 m from a wall (inside its clearance) steps clear and drives on;
    when no way leads to the aim it is ``no_path`` (the edge gets blocked after two tries), not
    ``stuck``; stuck is a robot with no clear cell within ``ESCAPE_M``."""
    from dashkb.perception.sensors import Pose2D

    world = tiny_world("two_rooms")
    loop = ExploreLoop(world, "explore", GeometryModel(), start=(3.6, 1.7, 0.0), config=_config(), rng=0)
    loop._feed(loop.robot.turn(2 * math.pi))
    slam = loop.mapper.slam
    slam.best_pose = lambda: Pose2D(0.32, 1.7, 0.0)   # room a's west wall ends at x = 0.2 m
    path, stuck = loop._grid_path([np.array([2.0, 1.7])])
    assert path is not None and not stuck
    assert np.allclose(path[0], [0.32, 1.7]) and np.linalg.norm(path[1] - path[0]) <= 0.6 + 1e-9
    path, stuck = loop._grid_path([np.array([2.0, 5.5])])   # beyond the north wall: never seen
    assert path is None and not stuck
    slam.best_pose = lambda: Pose2D(2.0, 5.0, 0.0)      # outside the rooms, nothing clear near
    path, stuck = loop._grid_path([np.array([2.0, 1.7])])
    assert path is None and stuck


def test_an_aim_in_a_walls_clearance_is_reached_at_the_nearest_clear_cell():
    """A node whose point lies 10 cm from a wall, inside the robot radius's clearance (the
    topological layer's navigability snaps to it): the robot's path ends at the nearest clear
    cell, within the layer's snap distance (the robot radius)."""
    from dashkb.perception.sensors import Pose2D

    world = tiny_world("two_rooms")
    loop = ExploreLoop(world, "explore", GeometryModel(), start=(3.6, 1.7, 0.0), config=_config(), rng=0)
    loop._feed(loop.robot.turn(2 * math.pi))
    loop.mapper.slam.best_pose = lambda: Pose2D(2.0, 1.7, 0.0)
    aim = np.array([0.3, 1.7])                         # room a's west wall ends at x = 0.2 m
    path, stuck = loop._grid_path([aim])
    snap = loop.mapper.config.topology.placement.snap_radius_m
    assert path is not None and not stuck
    assert 0.0 < np.linalg.norm(path[-1] - aim) <= snap + 1e-9
    assert path[-1][0] > aim[0]                         # the room's side of the point
    path, stuck = loop._grid_path([np.array([0.25, 5.5])])   # nothing clear within the snap
    assert path is None and not stuck
