"""Goal tests of the plan-and-explore loop, and the planning view they agree with.

* :func:`loop_view`: the planning view the loop plans on (blocked paths out, a find goal's
  category only where the goal test would accept it, answered places out of the novel set,
  cut to what the robot can reach);
* :func:`goal_holds`: whether the goal holds where the robot is: ``at:N`` the robot is at N;
  ``find-place:C`` the robot's place has top category C and is not novel, or a person named C
  there; ``find-room:C`` the robot's place is in a room (of the semantic layer) whose top
  category is C and that is not novel, or a person named C there; ``explore`` no reachable
  placeholder is left; ``ask`` every reachable novel place has been asked (``ask:N``: N has);
* :func:`goal_achievable`: a relaxed reachability test that proves most unsolvable problems
  so without calling the planner;
* :func:`answered_places`: the places a person's answers cover;
* :func:`with_named_places`: a person's answers as facts of the view (the named place is of
  the named category with P = 1, and so is its room).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import replace

import numpy as np

from dashkb.planning.bets import CONNECTOR_CATEGORIES, goal_answers, goal_bets
from dashkb.planning.costs import CostModel
from dashkb.planning.goals import Goal, parse_goal
from dashkb.planning.view import (PlanningView, category_key, default_novel_answers, planning_view_from_kb,
                                  restrict_view)

__all__ = ["loop_view", "goal_holds", "goal_achievable", "answered_places", "room_of", "with_named_places"]


def room_of(rooms, place: int):
    """The semantic room holding a place, or None."""
    for r in rooms:
        if place in r.places:
            return r
    return None


def answered_places(view: PlanningView, asked: Iterable[int], rooms=(), *, hops: int = 2) -> set[int]:
    """The places a person's answers cover: each asked place, the places of its semantic room,
    and the places within ``hops`` paths of it over places (a person names the room the robot
    stands in, and the places a lattice step or two away are in it too, whatever the DGSM
    made of them)."""
    out: set[int] = set()
    nbrs: dict[int, set[int]] = {}
    ph = {int(v) for v in view.placeholders()}
    for a, b in view.edges.tolist():
        if a not in ph and b not in ph:
            nbrs.setdefault(a, set()).add(b)
            nbrs.setdefault(b, set()).add(a)
    for p in asked:
        p = int(p)
        out.add(p)
        r = room_of(rooms, p)
        if r is not None:
            out.update(r.places)
        frontier = {p}
        for _ in range(max(0, int(hops))):
            frontier = {q for f in frontier for q in nbrs.get(f, ())} - out
            out.update(frontier)
    return out


def with_named_places(view: PlanningView, asked: Mapping[int, str | None]) -> PlanningView:
    """The view with a person's answers as facts: a place where a person named category C
    (``asked``: place -> answer; None, "don't know", states nothing) is of category C with
    P = 1 and not novel, and so is the semantic room holding it (the answers in a room share
    its distribution when a person named several of its places). The planner can then plan to
    go back to a named place (``recognise-place`` / ``recognise-room`` at cost 1), as the goal
    test accepts it there.

    Examples:
        >>> from dashkb.planning.view import planning_view
        >>> v = planning_view(places={0: (0, 0), 1: (0.8, 0)}, paths=[(0, 1, 0.9)], robot=0, novel=[1])
        >>> w = with_named_places(v, {1: "Server room", 0: None})
        >>> dict(w.categories[1]), sorted(w.novel)
        ({'server_room': 1.0}, [])
    """
    named = {int(q): category_key(a) for q, a in asked.items() if a is not None and int(q) in view}
    named = {q: a for q, a in named.items() if not view.placeholder[view.index(q)]}
    if not named:
        return view
    cats = {int(k): dict(v) for k, v in view.categories.items()}
    for q, a in named.items():
        cats[q] = {a: 1.0}
    rooms = []
    for r in view.rooms:
        said = [named[q] for q in r.places if q in named]
        if said:
            r = replace(r, categories={a: said.count(a) / len(said) for a in sorted(set(said))}, novel=False,
                        named=True)
        rooms.append(r)
    return replace(view, categories=cats, rooms=tuple(rooms), novel=frozenset(v for v in view.novel if v not in named))


def loop_view(kb, goal: str | Goal, *, expectations: Mapping | None = None, blocked: Iterable = (),
              asked: Mapping[int, str | None] | None = None, ask_person: bool = True,
              rooms=None, answer_hops: int = 2, ask_all: bool = False,
              room_prior: Mapping[str, float] | None = None) -> PlanningView:
    """The planning view the loop plans on: the knowledge base's
    (:func:`~dashkb.planning.view.planning_view_from_kb`), with

    * the paths the robot found blocked (``blocked``: pairs of node ids) taken out;
    * for a ``find-place:C`` / ``find-room:C`` goal, C kept only for the places and rooms whose
      top category it is and that are not novel (so that ``recognise-*`` holds where the loop
      checks the goal);
    * the novel places already asked about, and the other novel places their answers cover
      (:func:`answered_places`: the same semantic room, or within ``answer_hops`` paths), taken
      out of the novel set (``asked``: place -> answer); with ``ask_person`` False, every one;
    * with ``ask_all`` (and ``ask_person``), every place not covered by an answer in the novel
      set (may be asked about), with :func:`~dashkb.planning.view.default_novel_answers`;
    * a person's answers as facts (:func:`with_named_places`);
    * ``room_prior``, P(category | a room not yet seen), for the bets (:mod:`~dashkb.planning.bets`);
    * ``named``: each answer for the places it covers (:func:`answered_places`; an answer naming a
      connector, its asked place's semantic room only), for the bets;
    * cut to the nodes the robot can reach over the remaining paths (a placeholder no path
      leads to is not left to explore).
    """
    goal = parse_goal(goal)
    asked = dict(asked or {})
    rooms = kb.rooms() if rooms is None else rooms
    view = planning_view_from_kb(kb, expectations=dict(expectations or {}), semantic_rooms=rooms)
    changes: dict = {}
    bl = {tuple(sorted((int(a), int(b)))) for a, b in blocked}
    if bl and view.n_paths:
        keep = np.array([(int(a), int(b)) not in bl for a, b in view.edges.tolist()], dtype=bool)
        if not keep.all():
            changes.update(edges=view.edges[keep], probability=view.probability[keep], length_m=view.length_m[keep])
    if goal.kind in ("find-place", "find-room"):
        c = goal.category
        cats = {}
        for p, d in view.categories.items():
            d = dict(d)
            if c in d and (p in view.novel or max(d, key=d.get) != c):
                del d[c]
            cats[p] = d
        new_rooms = []
        for r in view.rooms:
            d = dict(r.categories)
            if c in d and (r.novel or max(d, key=d.get) != c):
                del d[c]
            new_rooms.append(replace(r, categories=d))
        changes.update(categories=cats, rooms=tuple(new_rooms))
    if ask_all and ask_person:
        gone = answered_places(view, asked, rooms, hops=answer_hops) if asked else set()
        changes["novel"] = frozenset(int(v) for v in view.nodes[~view.placeholder] if int(v) not in gone)
        if not view.novel_answers:
            changes["novel_answers"] = default_novel_answers()
    elif view.novel:
        if not ask_person:
            changes["novel"] = frozenset()
        elif asked:
            gone = answered_places(view, asked, rooms, hops=answer_hops)
            changes["novel"] = frozenset(v for v in view.novel if v not in gone)
    if room_prior:
        changes["room_prior"] = dict(room_prior)
    said = [(int(q), category_key(a)) for q, a in asked.items() if a is not None and int(q) in view]
    if said:  # the places each answer covers, then the asked places themselves
        places = {int(v) for v in view.nodes[~view.placeholder]}
        # a connector's answer names the asked place's own semantic room only: the places a
        # step or two from a corridor may be through a door, in the room the bets are about
        named = {p: a for q, a in said
                 for p in answered_places(view, [q], rooms, hops=0 if a in CONNECTOR_CATEGORIES else answer_hops)
                 if p in places}
        named.update((q, a) for q, a in said if q in places)
        changes["named"] = named
    view = replace(view, **changes) if changes else view
    view = with_named_places(view, asked)
    reach = view.reachable()
    if len(reach) < view.n_nodes:  # plan on the robot's connected part (unreachable goals make no plan)
        view = restrict_view(view, sorted(reach))
    return view


def goal_holds(kb, goal: str | Goal, view: PlanningView, *, asked: Mapping[int, str | None] | None = None,
               rooms=None) -> bool:
    """Whether the goal holds in the knowledge base where the robot is (see the module docstring).

    Args:
        kb: the knowledge base.
        goal: the goal.
        view: the loop's planning view (:func:`loop_view`): for ``explore`` and ``ask``.
        asked: place -> the answer a person gave there.
        rooms: the semantic layer's rooms if already computed.
    """
    goal = parse_goal(goal)
    asked = dict(asked or {})
    here = kb.topology.current_place
    if goal.kind == "explore":
        reach = view.reachable()
        return not any(int(h) in reach for h in view.placeholders())
    if goal.kind == "ask":
        if goal.node is not None:
            return goal.node in asked
        reach = view.reachable()
        return not any(v in reach for v in view.novel)
    if here is None:
        return False
    if goal.kind == "at":
        return here == goal.node
    c = goal.category
    if asked.get(here) == c:
        return True
    sem = kb.semantics
    if goal.kind == "find-place":
        s = sem.get(here)
        return s is not None and not s.novel and sem.top_class(here) == c
    r = room_of(kb.rooms() if rooms is None else rooms, here)
    return r is not None and not r.novel and category_key(r.category) == c


def goal_achievable(view: PlanningView, goal: str | Goal, costs: CostModel = CostModel(), *,
                    assume: bool = True) -> bool:
    """A relaxed test: whether some action that achieves the goal is reachable at all (ignoring
    costs and order). False proves the planner would find no plan, so the loop need not call it.

    Examples:
        >>> from dashkb.planning.view import planning_view
        >>> v = planning_view(places={0: (0, 0)}, placeholders={1: (0.8, 0)}, paths=[(0, 1, 0.9)], robot=0,
        ...                   expectations={1: {"kitchen": 0.3}})
        >>> goal_achievable(v, "find-room:kitchen"), goal_achievable(v, "find-room:kitchen", assume=False)
        (True, False)
    """
    goal = parse_goal(goal)
    reach = view.reachable()
    minp, mink = costs.min_probability, costs.min_known_probability
    if goal.kind == "at":
        return goal.node in reach
    if goal.kind == "explore":
        return any(int(h) in reach for h in view.placeholders())
    if goal.kind == "ask":
        if not any(p >= minp for p in view.novel_answers.values()):
            return False
        if goal.node is not None:
            return goal.node in view.novel and goal.node in reach
        return any(v in reach for v in view.novel)
    c = goal.category
    if any(v in reach for v in goal_answers(view, c, costs)):
        return True
    if assume and any(h in reach for h, *_ in goal_bets(view, c, costs)):
        return True
    if goal.kind == "find-place":
        return any(p in reach and p not in view.novel and d.get(c, 0.0) >= mink for p, d in view.categories.items())
    return any(r.categories.get(c, 0.0) >= mink and any(p in reach for p in r.places) for r in view.rooms)
