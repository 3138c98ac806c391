"""Knowledge-base change detection: what changed since a snapshot that matters to a plan.

The loop replans when :func:`kb_changes` reports something: new placeholders or places, a
path of the remaining plan removed or its probability changed by at least
``probability_change``, a node of the remaining plan gone, or the semantics of a place of the
remaining plan changed.

A loop that commits to its plan (FF-Replan's execution monitoring; Dora's replanning when an
assumption fails) replaces the new-node and semantics triggers by the plan's cost in the new
view: :func:`plan_cost` prices the remaining steps with the facts the planner would now be
given (infinite when a step's fact is gone: its bet or path no longer stands), and
:func:`best_plan_cost` is the cheapest plan of a find goal under the same facts (a shortest
path to the cheapest goal action; exact for ``domains/places.pddl``, where one goal action
ends a plan). The loop replans when the first exceeds the second by more than its margin
(:func:`plan_outpriced`).
"""

from __future__ import annotations

from collections.abc import Iterable
import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from dashkb.planning.problems import ProblemFacts
from dashkb.planning.solve import PlanStep
from dashkb.planning.view import node_name

__all__ = ["KbSnapshot", "kb_snapshot", "kb_changes", "plan_cost", "best_plan_cost", "plan_outpriced",
           "STEP_COST_FUNCTIONS"]

#: The cost function of each place-level action (``domains/places.pddl``), read with the
#: step's arguments (``recognise-room`` with its room and category).
STEP_COST_FUNCTIONS = {"move": "path-cost", "explore": "path-cost", "assume-category": "assume-cost",
                       "assume-beyond": "beyond-cost", "ask-person": "answer-cost",
                       "recognise-place": "category-cost", "recognise-room": "room-cost"}


@dataclass(frozen=True)
class KbSnapshot:
    """What :func:`kb_changes` compares: node kinds, path probabilities, top categories and novelty."""

    kinds: dict
    paths: dict
    semantics: dict


def kb_snapshot(kb) -> KbSnapshot:
    """The knowledge base's state as :func:`kb_changes` compares it."""
    g = kb.topology.graph
    sem = kb.semantics
    kinds = {int(n): d["kind"] for n, d in g.nodes(data=True)}
    paths = {(min(a, b), max(a, b)): float(d["probability"]) for a, b, d in g.edges(data=True)}
    tops = {}
    for p in sem.places():
        s = sem.get(p)
        tops[int(p)] = (int(np.argmax(s.probabilities)), bool(s.novel))
    return KbSnapshot(kinds, paths, tops)


def kb_changes(before: KbSnapshot, kb, remaining: Iterable[PlanStep] = (), *, target: int | None = None,
               probability_change: float = 0.3, new_nodes: bool = True, semantics: bool = True) -> list[str]:
    """What changed in the knowledge base since a snapshot that matters to a plan (see the
    module docstring); [] when nothing did. ``target`` is the node the last action went to
    (its promotion from placeholder to place is expected). Paths count when the remaining
    plan uses them (a path removed elsewhere leaves the plan as good as it was). ``new_nodes``
    and ``semantics`` False leave out new nodes and changed semantics of plan places (a loop
    that commits to its plan prices them through :func:`plan_cost` instead)."""
    after = kb_snapshot(kb)
    out = []
    if new_nodes:
        new = [n for n in after.kinds if n not in before.kinds]
        n_new_ph = sum(1 for n in new if after.kinds[n] == "placeholder")
        promoted = [n for n, k in after.kinds.items() if k == "place" and before.kinds.get(n) == "placeholder"
                    and n != target]
        n_new_pl = sum(1 for n in new if after.kinds[n] == "place") + len(promoted)
        if n_new_ph:
            out.append(f"{n_new_ph} new placeholders")
        if n_new_pl:
            out.append(f"{n_new_pl} new places")
    rem = list(remaining)
    plan_paths = {(min(s.source, s.target), max(s.source, s.target)) for s in rem
                  if s.source is not None and s.target is not None}
    removed = [e for e in before.paths if e not in after.paths and e in plan_paths]
    if removed:
        out.append(f"{len(removed)} plan paths removed")
    plan_nodes = {s.target for s in rem if s.target is not None} | {s.source for s in rem if s.source is not None}
    plan_nodes |= {s.node for s in rem if s.node is not None}
    gone = [n for n in plan_nodes if n not in after.kinds]
    if gone:
        out.append(f"plan nodes gone: {', '.join(node_name(n) for n in sorted(gone))}")
    moved = []
    for s in rem:
        if s.source is None or s.target is None:
            continue
        e = (min(s.source, s.target), max(s.source, s.target))
        if e in before.paths and e in after.paths and abs(after.paths[e] - before.paths[e]) >= probability_change:
            moved.append(e)
    if moved:
        out.append(f"{len(moved)} plan paths changed probability")
    sem_changed = [n for n in plan_nodes if n in before.semantics and after.semantics.get(n) != before.semantics[n]]
    if semantics and sem_changed:
        out.append(f"semantics of plan places changed: {', '.join(node_name(n) for n in sorted(sem_changed))}")
    return out


def plan_cost(facts: ProblemFacts, steps: Iterable[PlanStep]) -> float:
    """The cost of place-level steps under a problem's facts: the sum of each step's cost
    function (:data:`STEP_COST_FUNCTIONS`) at its arguments; ``inf`` when a step's value is
    not stated (its path, bet, answer or category no longer stands) or its action has no
    place-level cost function.

    Examples:
        >>> from dashkb.planning.problems import place_facts
        >>> from dashkb.planning.view import planning_view
        >>> v = planning_view(places={0: (0, 0)}, placeholders={1: (0.8, 0)}, paths=[(0, 1, 1.0, 0.8)], robot=0,
        ...                   expectations={1: {"kitchen": 0.5}})
        >>> f = place_facts(v, "find-room:kitchen")
        >>> steps = [PlanStep("explore", ("n0", "n1"), 20), PlanStep("assume-category", ("n1", "kitchen"), 69)]
        >>> plan_cost(f, steps), plan_cost(f, [PlanStep("assume-category", ("n1", "office"), 1)])
        (89.0, inf)
    """
    total = 0.0
    for s in steps:
        fn = STEP_COST_FUNCTIONS.get(s.action)
        args = tuple(s.args[1:]) if s.action == "recognise-room" else tuple(s.args)
        v = facts.value_of.get((fn, *args)) if fn is not None else None
        if v is None:
            return math.inf
        total += float(v)
    return total


def best_plan_cost(facts: ProblemFacts) -> float | None:
    """The cheapest plan's cost of a ``find-place`` / ``find-room`` problem (``found-place C`` or
    ``found-room C``) under its facts: the shortest path (``path-cost``) from the robot to a
    node plus the cheapest action there that achieves the goal (``assume-category``,
    ``assume-beyond``, ``ask-person``, ``recognise-place`` or ``recognise-room``); ``inf`` when
    none is reachable; None for any other goal (or a problem without costs).

    Exact for ``domains/places.pddl``: one goal action ends a plan, ``explore`` and ``move``
    cost the same along a path, and a plan may pass through the placeholders it explores.

    Examples:
        >>> from dashkb.planning.problems import place_facts
        >>> from dashkb.planning.view import planning_view
        >>> v = planning_view(places={0: (0, 0)}, placeholders={1: (0.8, 0), 2: (0, 1.6)},
        ...                   paths=[(0, 1, 1.0, 0.8), (0, 2, 1.0, 1.6)], robot=0,
        ...                   expectations={1: {"kitchen": 0.1}, 2: {"kitchen": 0.5}})
        >>> best_plan_cost(place_facts(v, "find-room:kitchen"))  # 40 + 69 beats 20 + 230
        109.0
    """
    if not facts.costs or len(facts.goals) != 1 or facts.goals[0][0] not in ("found-place", "found-room"):
        return None
    want, cat = facts.goals[0]
    names = facts.objects.get("node", [])
    index = {nm: i for i, nm in enumerate(names)}
    val = facts.value_of
    end = np.full(len(names), np.inf)

    def offer(node: str, v) -> None:
        if v is not None and node in index:
            end[index[node]] = min(end[index[node]], float(v))

    by_pred: dict[str, list[tuple[str, ...]]] = {}
    for a in facts.atoms:
        by_pred.setdefault(a[0], []).append(a)
    novel = {a[1] for a in by_pred.get("novel", ())}
    for pred, fn in (("expected-category", "assume-cost"), ("expected-beyond", "beyond-cost")):
        for _, n, c in by_pred.get(pred, ()):
            if c == cat:
                offer(n, val.get((fn, n, c)))
    for _, n, c in by_pred.get("novel-answer", ()):
        if c == cat and n in novel:
            offer(n, val.get(("answer-cost", n, c)))
    if want == "found-place":
        for _, n, c in by_pred.get("of-category", ()):
            if c == cat:
                offer(n, val.get(("category-cost", n, c)))
    else:
        room_cost = {r: val.get(("room-cost", r, c)) for _, r, c in by_pred.get("room-category", ()) if c == cat}
        for _, n, r in by_pred.get("in-room", ()):
            offer(n, room_cost.get(r))
    robot = next((a[1] for a in by_pred.get("at", ())), None)
    if robot not in index or not np.isfinite(end).any():
        return math.inf
    arcs: dict[tuple[int, int], float] = {}
    for _, a, b in by_pred.get("path", ()):
        v = val.get(("path-cost", a, b))
        if v is not None and a in index and b in index:
            k = (index[a], index[b])
            arcs[k] = min(arcs.get(k, math.inf), float(v))
    rows, cols = (list(x) for x in zip(*arcs)) if arcs else ([], [])
    adj = coo_matrix((list(arcs.values()), (rows, cols)), shape=(len(names), len(names))).tocsr()
    dist = dijkstra(adj, directed=True, indices=index[robot])
    return float(np.min(dist + end))


def plan_outpriced(facts: ProblemFacts, steps: Iterable[PlanStep], *, tail: float = 0.0,
                   margin: float = 0.0) -> tuple[float, float | None, list[str]]:
    """``(remaining cost, cheapest cost, reasons)``: the steps' :func:`plan_cost` plus ``tail``
    (a hierarchical plan's unrefined room-level steps), the :func:`best_plan_cost`, and a reason
    to replan when the remaining cost exceeds the cheapest by more than ``margin`` (cost units;
    [] otherwise, and for a goal without a cheapest plan).

    Examples:
        >>> from dashkb.planning.problems import place_facts
        >>> from dashkb.planning.view import planning_view
        >>> v = planning_view(places={0: (0, 0)}, placeholders={1: (0.8, 0), 2: (0, 1.6)},
        ...                   paths=[(0, 1, 1.0, 0.8), (0, 2, 1.0, 1.6)], robot=0,
        ...                   expectations={1: {"kitchen": 0.1}, 2: {"kitchen": 0.5}})
        >>> f = place_facts(v, "find-room:kitchen")
        >>> steps = [PlanStep("explore", ("n0", "n1"), 20), PlanStep("assume-category", ("n1", "kitchen"), 230)]
        >>> plan_outpriced(f, steps, margin=69)
        (250.0, 109.0, ['a plan cheaper by 141 than the remaining 250 (margin 69)'])
        >>> plan_outpriced(f, steps, margin=200)[2]
        []
    """
    left = plan_cost(facts, steps) + float(tail)
    best = best_plan_cost(facts)
    if best is None or left <= best + margin:
        return left, best, []
    if math.isinf(left):
        return left, best, ["the plan's next bet or path no longer stands in the new view"]
    return left, best, [f"a plan cheaper by {left - best:.0f} than the remaining {left:.0f} (margin {margin:.0f})"]
