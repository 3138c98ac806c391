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
from dashkb.perception.tiny_worlds import tiny_world
from dashkb.perception.maps import FREE, UNKNOWN, OccupancyMap
from dashkb.planning.frontier import closed_room_places, expectations_from_window, nearest_placeholder_steps
from dashkb.planning.goal_tests import goal_achievable, goal_holds, loop_view
from dashkb.planning.loop_config import ExploreConfig
from dashkb.planning.motion import path_in_own_map
from dashkb.planning.view import planning_view
from dashkb.simulation import simulated_loop
from tests.planning.stand_in import MAPPING, SIMULATOR, GeometryModel


def _config(**kw) -> ExploreConfig:
    return ExploreConfig(**kw)


def _loop(world, goal, model, **kw):
    """The loop, robot and person of a simulated run with the fast settings."""
    return simulated_loop(world, goal, model, mapping=MAPPING, simulator=SIMULATOR, **kw)


def explore(world, goal, model, **kw):
    loop, robot, person = _loop(world, goal, model, **kw)
    return loop.run(robot, person)


# -- pieces with known answers -------------------------------------------------------------------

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


def test_a_persons_answer_is_a_fact_of_the_loops_view():
    from dashkb.planning.costs import path_cost
    from dashkb.planning.solve import solve_flat

    kb, (a, b, c, h, h2) = _small_kb()
    v = loop_view(kb, "find-place:server_room", asked={c: "server room"})
    assert dict(v.categories[c]) == {"server_room": 1.0} and c not in v.novel
    assert goal_achievable(v, "find-place:server_room")
    r = solve_flat(v, "find-place:server_room")
    assert r.solved and r.places[-1] == c and r.steps[-1].action == "recognise-place"
    assert r.cost == path_cost(0.9, 0.8) + 1                       # the answer's fact costs the floor, 1
    # a person named another category: the goal's category is not believed there any more
    v = loop_view(kb, "find-room:small_office", asked={b: "kitchen"})
    assert dict(v.categories[b]) == {"kitchen": 1.0}
    assert all("small_office" not in r.categories for r in v.rooms if b in r.places)
    # "don't know" states nothing
    assert dict(loop_view(kb, "find-room:small_office", asked={c: None}).categories[c]) == dict(
        loop_view(kb, "find-room:small_office").categories[c])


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
    loop, robot, person = _loop(world, "find-room:small_office", GeometryModel(), start=(2.5, 1.0, 0.0),
                                config=_config(max_steps=12), rng=0, pddl_dir=out / "pddl", log_path=out / "plans.jsonl")
    return world, loop, loop.run(robot, person), out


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
    # the CPU time of each planning call: the loop's and its Fast Downward processes'
    cpu = res.to_dict()["planning_cpu_s"]
    assert len(res.planning_cpu_s) == len(res.planning_s) and cpu["n"] == len(res.planning_s) and cpu["total"] > 0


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


def test_an_exported_decision_given_to_fast_downward_outside_dashkb_gives_the_same_first_action(office_run, tmp_path):
    """The files the loop wrote for a decision (``domain-places.pddl``, ``NNN-problem.pddl``),
    copied elsewhere and given to the Fast Downward driver by hand (a plain subprocess, the
    search configuration the loop used), give the plan's first action."""
    import shutil
    import subprocess
    import sys

    from dashkb.planning.solve import FD_SEARCH, fast_downward_driver

    driver = fast_downward_driver()
    if driver is None:
        pytest.skip("up-fast-downward is not installed")
    _, loop, res, out = office_run
    solved = [e for e in res.events if e["event"] == "plan" and e.get("problem") and e["status"] == "solved"
              and e["actions"]]
    assert solved
    for k, e in enumerate(solved[:2]):
        d = tmp_path / f"d{k}"
        d.mkdir()
        shutil.copyfile(out / "pddl" / "domain-places.pddl", d / "domain.pddl")
        shutil.copyfile(out / "pddl" / e["problem"], d / "problem.pddl")
        proc = subprocess.run([sys.executable, str(driver), "--plan-file", "plan", "domain.pddl", "problem.pddl",
                               "--search", FD_SEARCH["fast-downward"]], cwd=d, capture_output=True, text=True,
                              timeout=120)
        assert proc.returncode == 0, proc.stdout[-2000:]
        lines = [x.strip() for x in (d / "plan").read_text().splitlines() if x.strip() and not x.startswith(";")]
        assert lines[0] == e["actions"][0], (e["problem"], lines, e["actions"])


def test_every_decision_records_its_source_and_the_result_counts_them(office_run):
    _, loop, res, _ = office_run
    plans = [e for e in res.events if e["event"] == "plan"]
    counted = {"planner": 0, "fallback": 0}
    for e in plans:
        if "decision" in e:
            counted[e["decision"]] += 1
            assert (e["decision"] == "planner") == (e["source"] == "planner")
            if e["decision"] == "fallback":
                assert e["source"] == "frontier" and e["frontier"] and e["fallback_for"] in ("relaxed", "unsolvable")
    # and each later move or question of a plan the loop kept: a decision of that plan's source
    for e in res.events:
        if e["event"] in ("action", "ask") and "decision" in e:
            counted[e["decision"]] += 1
    assert counted == res.decisions == res.to_dict()["decisions"] and counted["planner"] >= 1
    kept = sum(1 for e in res.events if e["event"] in ("action", "ask") and e.get("decision") == "fallback")
    assert sum(res.to_dict()["fallback_for"].values()) == counted["fallback"] - kept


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

    world = tiny_world("office_corridor")
    loop, robot, person = _loop(world, "find-room:small_office", model, start=(2.5, 1.0, 0.0),
                                config=_config(max_steps=12), rng=0)
    confirm = loop._confirm

    def flip_then_confirm():
        model.flipped = True
        return confirm()

    loop._confirm = flip_then_confirm
    res = loop.run(robot, person)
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
    robots = []

    def close_the_door(loop, step):
        if not swapped and loop.kb.topology.graph.nodes[step.target]["xy"][0] > 4.35:
            robots[0].set_map(closed)
            swapped.append(str(step))

    # the planner's default search (weighted A*) plans through the door first; the loop's greedy
    # search for explore goals may take the near placeholders first
    loop, robot, person = _loop(world, "explore", GeometryModel(), start=(3.6, 1.7, 0.0), config=_config(
                                max_steps=3, expectations=False, explore_search=None), rng=0,
                                before_action=close_the_door)
    robots.append(robot)
    res = loop.run(robot, person)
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
    find, _, _ = _loop(tiny_world("two_rooms"), "find-room:small_office", GeometryModel(), start=(1.0, 1.5, 0.0),
                       config=_config(max_steps=1), rng=0)
    assert find.mapper.config.topology.max_drops is None
    with pytest.raises(InvalidInputError, match="explore_max_drops"):
        ExploreConfig(explore_max_drops=0)
    # without commitment the loop keeps the whole tour
    res = explore(tiny_world("two_rooms"), "explore", GeometryModel(), start=(1.0, 1.5, 0.0),
                  config=_config(max_steps=2, explore_commit=False), rng=0)
    assert not any("committed" in e for e in res.events if e["event"] == "plan")


def test_goal_true_checks_a_find_goal_against_the_annotation():
    from dashkb.simulation import goal_true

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
    assert res.decisions == {"planner": 0, "fallback": 2} and res.fallback_for == {"relaxed": 2}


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
    import dashkb.jobs as jobs
    from dashkb.cli import main

    monkeypatch.setattr(jobs, "load_model", lambda *a, **k: (GeometryModel(), {"source": "test stand-in"}))
    out, js = tmp_path / "run", tmp_path / "run.json"
    assert main(["explore", "--world", "tiny:office_corridor", "--goal", "find-room:small_office", "--start", "2.5",
                 "1.0", "--out", str(out), "--json", str(js), "--max-steps", "2", "--particles", "5",
                 "--compare"]) == 0
    d = json.loads(js.read_text())
    from tests.cli_docs import assert_json_documented

    assert_json_documented("explore", d)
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
    """``path_in_own_map``: a robot 0.1 m from a wall (inside its clearance) steps clear and drives on;
    when no way leads to the aim it is ``no_path`` (the edge gets blocked after two tries), not
    ``stuck``; stuck is a robot with no clear cell within ``ESCAPE_M``."""
    from dashkb.perception.sensors import Pose2D

    world = tiny_world("two_rooms")
    loop, robot, _ = _loop(world, "explore", GeometryModel(), start=(3.6, 1.7, 0.0), config=_config(), rng=0)
    robot.turn(2 * math.pi)
    loop._take(robot.observe())
    slam = loop.mapper.slam
    slam.best_pose = lambda: Pose2D(0.32, 1.7, 0.0)   # room a's west wall ends at x = 0.2 m
    path, stuck = path_in_own_map(loop.mapper, [np.array([2.0, 1.7])], loop.config.robot_radius)
    assert path is not None and not stuck
    assert np.allclose(path[0], [0.32, 1.7]) and np.linalg.norm(path[1] - path[0]) <= 0.6 + 1e-9
    path, stuck = path_in_own_map(loop.mapper, [np.array([2.0, 5.5])], loop.config.robot_radius)   # beyond the north wall: never seen
    assert path is None and not stuck
    slam.best_pose = lambda: Pose2D(2.0, 5.0, 0.0)      # outside the rooms, nothing clear near
    path, stuck = path_in_own_map(loop.mapper, [np.array([2.0, 1.7])], loop.config.robot_radius)
    assert path is None and stuck


def test_an_aim_in_a_walls_clearance_is_reached_at_the_nearest_clear_cell():
    """A node whose point lies 10 cm from a wall, inside the robot radius's clearance (the
    topological layer's navigability snaps to it): the robot's path ends at the nearest clear
    cell, within the layer's snap distance (the robot radius)."""
    from dashkb.perception.sensors import Pose2D

    world = tiny_world("two_rooms")
    loop, robot, _ = _loop(world, "explore", GeometryModel(), start=(3.6, 1.7, 0.0), config=_config(), rng=0)
    robot.turn(2 * math.pi)
    loop._take(robot.observe())
    loop.mapper.slam.best_pose = lambda: Pose2D(2.0, 1.7, 0.0)
    aim = np.array([0.3, 1.7])                         # room a's west wall ends at x = 0.2 m
    path, stuck = path_in_own_map(loop.mapper, [aim], loop.config.robot_radius)
    snap = loop.mapper.config.topology.placement.snap_radius_m
    assert path is not None and not stuck
    assert 0.0 < np.linalg.norm(path[-1] - aim) <= snap + 1e-9
    assert path[-1][0] > aim[0]                         # the room's side of the point
    path, stuck = path_in_own_map(loop.mapper, [np.array([0.25, 5.5])], loop.config.robot_radius)   # nothing clear within the snap
    assert path is None and not stuck


def test_step_returns_the_command_under_way_until_its_outcome_comes():
    """The step API: a command without an outcome is still under way (the same command comes
    back, its messages are fed); with the outcome the loop moves on; the simulated run's
    events are the same whether it is stepped by hand or by ``run``."""
    from dashkb.planning.protocols import FollowPath, Observations, Turn

    world = tiny_world("office_corridor")
    kw = dict(start=(2.5, 1.0, 0.0), config=_config(max_steps=2, ask_person=False), rng=0)
    loop, robot, _ = _loop(world, "find-room:small_office", GeometryModel(), **kw)
    first = loop.step()
    assert isinstance(first, Turn) and first.angle == pytest.approx(2 * math.pi)
    robot.turn(first.angle)
    msgs = robot.observe()
    half = len(msgs) // 2
    assert loop.step(Observations(msgs[:half])) is first and loop.mapper.kb is not None   # still turning
    n_events = len(loop.events)
    nxt = loop.step(Observations(msgs[half:], ("reached", "")))
    assert isinstance(nxt, (FollowPath, Turn)) and len(loop.events) > n_events
    by_hand = [nxt]
    while True:
        if isinstance(nxt, FollowPath):
            out = robot.follow_path(nxt.poses)
        else:
            out = robot.turn(nxt.angle)
        nxt = loop.step(Observations(robot.observe(), out))
        if not isinstance(nxt, (FollowPath, Turn)):
            break
        by_hand.append(nxt)
    res = nxt
    assert res.status in ("succeeded", "failed") and loop.step() is res      # over: the result again
    loop2, robot2, person2 = _loop(world, "find-room:small_office", GeometryModel(), **kw)
    res2 = loop2.run(robot2, person2)
    strip = [{k: v for k, v in e.items() if k not in ("t", "seconds", "planning_s", "planning_cpu_s", "timings")} for e in res.events]
    strip2 = [{k: v for k, v in e.items() if k not in ("t", "seconds", "planning_s", "planning_cpu_s", "timings")} for e in res2.events]
    assert strip == strip2
    with pytest.raises(InvalidInputError, match="Observations"):
        loop2.step("scans")
    loop3, robot3, _ = _loop(world, "find-room:small_office", GeometryModel(), start=(2.5, 1.0, 0.0), rng=0)
    with pytest.raises(InvalidInputError, match="no person"):
        loop3.run(robot3)


def test_bets_let_the_planner_decide_where_the_frontier_did():
    """``ExploreConfig.policy``: from the far end of the tiny office corridor the frontier
    policy takes frontier steps (no expectation of the office reaches ``min_expectation``); with
    the bets (the default) every decision comes from the planner, and the office is found."""
    from dashkb.planning.bets import learned_room_prior

    runs = {}
    for policy in ("frontier", "bets"):
        runs[policy] = explore(tiny_world("office_corridor"), "find-room:small_office", GeometryModel(),
                               start=(0.8, 1.0, 3.14), config=_config(max_steps=30, policy=policy), rng=0)
    old, new = runs["frontier"], runs["bets"]
    assert old.decisions["fallback"] >= 1 and old.fallback_for.get("relaxed", 0) >= 1
    assert new.status == "succeeded" and new.decisions["fallback"] == 0
    assert new.decisions["planner"] >= 1
    bets = [a for e in new.events if e["event"] == "plan" for a in e.get("assumptions", [])]
    assert bets and all(c == "small_office" for _, c in bets)
    # the bets' plan is kept after each move unless a plan cheaper by the margin exists there
    margin = ExploreConfig().costs.scale * ExploreConfig().commit_margin_nats
    commits = [e for e in new.events if e["event"] == "commit"]
    assert new.to_dict()["commit_cpu_s"]["n"] == len(commits)
    for e in commits:
        assert e["replan"] == (e["remaining_cost"] is None or e["remaining_cost"] > e["best_cost"] + margin), e
    kept = [e for e in new.events if e["event"] == "action" and e.get("decision") == "planner"]
    plans = [e for e in new.events if e["event"] == "plan" and e.get("decision") == "planner"]
    assert new.decisions["planner"] == len(plans) + len(kept)
    prior = learned_room_prior(GeometryModel(), ["corridor", "doorway", "small_office", "large_office"])
    assert prior == {"small_office": 0.5, "large_office": 0.5}
    with pytest.raises(InvalidInputError, match="policy"):
        ExploreConfig(policy="nearest")


def test_the_loop_plans_only_on_placeholders_its_own_map_has_a_way_to():
    """A placeholder beyond room a's west wall (no way in the robot's map, even through the space
    it has not seen: the wall is seen) is left out of the loop's view, so no plan walks to it; the
    layer's own placeholders stay. ``reachable_in_own_map`` agrees with ``path_in_own_map`` on
    every placeholder, and with the unseen space free it reaches at least as many."""
    from dashkb.planning.motion import reachable_in_own_map

    loop, robot, _ = _loop(tiny_world("two_rooms"), "explore", GeometryModel(), start=(1.0, 1.5, 0.0),
                           config=_config(), rng=0)
    robot.turn(2 * math.pi)
    loop._take(robot.observe())
    kb = loop.kb
    here = kb.topology.current_place
    i, j = kb.topology.graph.nodes[here]["lattice"]
    x, y = kb.topology.lattice.point_of([(i - 1, j)])[0]        # the cell west of the place
    assert x < 0.5, "the start place is not beside room a's west wall"
    other = kb.topology.node_at_lattice((i - 1, j))
    if other is not None:                                        # the layer's own placeholder there
        kb.remove_node(other)
    h = kb.add_placeholder((x - 0.3, y))                         # outside the wall at x = 0.1-0.2 m
    kb.add_path(here, h, 0.99)
    holders = [int(n) for n, k in kb.topology.graph.nodes(data="kind") if k == "placeholder"]
    assert len(holders) >= 3
    radius = loop.config.robot_radius
    reach = reachable_in_own_map(loop.mapper, {n: loop._aims(n) for n in holders}, radius)
    assert h not in reach and reach
    for n in holders:
        assert (n in reach) == (path_in_own_map(loop.mapper, loop._aims(n), radius)[0] is not None), n
    hopeful = reachable_in_own_map(loop.mapper, {n: loop._aims(n) for n in holders}, radius, unknown_free=True)
    assert reach <= hopeful and h not in hopeful                 # the wall is seen: no way even through unseen space
    view = loop._view(kb.rooms())
    assert h not in view and all(n in view for n in hopeful)
    assert (min(here, h), max(here, h)) not in loop.blocked      # left out, not blocked: it may come back
    assert reachable_in_own_map(loop.mapper, {}, radius) == set()


def test_a_bet_on_an_unknown_category_is_not_settled_by_asking_where_an_answer_covers_the_place():
    """A bet that place ``here`` is a meeting room (a category the stand-in DGSM does not know)
    is settled by asking there, unless an answer naming a room already covers it: a person asked
    one path away said "kitchen" (the same room to them); "don't know" covers nothing, and
    "corridor" does not stop the question."""
    from dashkb.planning.solve import PlanStep

    loop, robot, _ = _loop(tiny_world("two_rooms"), "find-room:meeting_room", GeometryModel(),
                           start=(1.0, 1.5, 0.0), config=_config(policy="bets"), rng=0)
    robot.turn(2 * math.pi)
    loop._take(robot.observe())
    kb = loop.kb
    here = kb.topology.current_place
    i, j = kb.topology.graph.nodes[here]["lattice"]
    other = kb.topology.node_at_lattice((i + 1, j))
    if other is not None:
        kb.remove_node(other)
    other = kb.add_place(tuple(kb.topology.lattice.point_of([(i + 1, j)])[0]))
    kb.add_path(here, other, 0.95)
    bet = PlanStep("assume-category", (f"n{here}", "meeting_room"), 1, node=here, category="meeting_room")
    assert loop._settled_by_asking(bet)
    loop.asked[other] = None                          # "don't know"
    assert loop._settled_by_asking(bet)
    loop.asked[other] = "corridor"                    # the robot may have stepped through a door
    assert loop._settled_by_asking(bet)
    loop.asked[other] = "kitchen"
    assert loop._view().named[here] == "kitchen" and not loop._settled_by_asking(bet)
