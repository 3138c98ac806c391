"""The loop's choice of what to do next: a plan from the planner, else a frontier step.

:func:`choose_steps` plans on the loop's view when the relaxed test
(:func:`~dashkb.planning.goal_tests.goal_achievable`) allows a plan (flat, or hierarchical from
:data:`~dashkb.planning.hierarchy.HIERARCHY_MIN_NODES` nodes on, refining only the first
room-level segment). With ``ExploreConfig.policy = "bets"`` (the default) every placeholder carries a bet on
a find goal's category (:mod:`~dashkb.planning.bets`), so there is a plan while one is
reachable, and the frontier (:func:`~dashkb.planning.frontier.nearest_placeholder_steps`, the
nearest placeholder) covers planner errors and timeouts. The ``"frontier"`` policy (the
heuristic the bets replaced) chooses the frontier whenever there is no plan: room-aware with expectations on
(:func:`~dashkb.planning.frontier.closed_room_places`; for a goal category the DGSM does not
know, the places a person named as another room category) and doors first
(:func:`door_placeholders`, within ``ExploreConfig.door_margin_m``).
"""

from __future__ import annotations

import resource
import shutil
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from dashkb.errors import InvalidInputError
from dashkb.perception.io import atomic_write_text
from dashkb.planning.frontier import CONNECTOR_CATEGORIES, closed_room_places, nearest_placeholder_steps
from dashkb.planning.goal_tests import answered_places, goal_achievable
from dashkb.planning.goals import Goal
from dashkb.planning.hierarchy import HIERARCHY_MIN_NODES, solve_hierarchical
from dashkb.planning.rooms import room_facts, room_graph_from_view
from dashkb.planning.loop_config import ExploreConfig
from dashkb.planning.problems import domain_path, pddl_from_facts, pddl_problem_text
from dashkb.planning.solve import PlanResult, PlanStatus, PlanStep, solve_flat
from dashkb.planning.view import PlanningView, category_key

__all__ = ["ProblemFiles", "PlanChoice", "choose_steps", "door_placeholders", "known_find_goal", "unknown_find_goal", "ask_all"]


@dataclass(frozen=True)
class PlanChoice:
    """What :func:`choose_steps` chose: the steps (may be []), their source (``planner``,
    ``frontier`` or ``none``), a failure reason (the run ends) or None, and the planning time [s]
    (the relaxed test, the problem and the planner; not the writing of the problem file), and its CPU
time [s] (this process's and the planner processes', :func:`cpu_seconds`: comparable under load).

    :attr:`decision` names the choice for the loop's count: ``planner``, ``fallback`` (frontier
    steps) or None (no steps were chosen by the frontier, or the run ends). ``tail_cost`` is the
    cost of a hierarchical plan's room-level steps not refined yet (0 for a flat plan)."""

    steps: list[PlanStep]
    source: str
    failure: str | None
    planning_s: float
    planning_cpu_s: float = 0.0
    tail_cost: float = 0.0

    @property
    def decision(self) -> str | None:
        if self.failure is not None:
            return None
        if self.source == "planner":
            return "planner"
        return "fallback" if self.source == "frontier" and self.steps else None


def cpu_seconds() -> float:
    """[s] CPU time (user + system) of this process and of its finished child processes (the
    planners run as children)."""
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + ch.ru_utime + ch.ru_stime


def unknown_find_goal(goal: Goal, classes: Iterable) -> bool:
    """Whether the goal is a find goal of a category the DGSM (its ``classes``) does not know."""
    return goal.kind in ("find-place", "find-room") and goal.category not in {category_key(str(k)) for k in classes}


def known_find_goal(goal: Goal, classes: Iterable) -> bool:
    """Whether the goal is a find goal of a category the DGSM knows."""
    return goal.kind in ("find-place", "find-room") and not unknown_find_goal(goal, classes)


def ask_all(goal: Goal, config: ExploreConfig, classes: Iterable) -> bool:
    """Whether any place not covered by an answer may be asked about (``ask_unknown_goal``)."""
    return bool(config.ask_unknown_goal and config.ask_person and unknown_find_goal(goal, classes))


def door_placeholders(goal: Goal, expectations: Mapping[int, Mapping[str, float]]) -> set[int]:
    """The placeholders whose expected category is a doorway (the doors-first frontier; the
    loop holds expectations only for a find goal of a category the DGSM knows, with
    expectations on), unless the goal is a connector itself."""
    if goal.category in CONNECTOR_CATEGORIES:
        return set()
    return {int(n) for n, d in expectations.items() if d and max(d, key=d.get) == "doorway"}


def choose_steps(view: PlanningView, goal: Goal, config: ExploreConfig, ev: dict, *, classes: Iterable,
                 expectations: Mapping[int, Mapping[str, float]], asked: Mapping[int, str | None],
                 committing: bool = False, keep_pddl: bool = False,
                 on_planned: Callable[[PlanningView, PlanResult, bool], str | None] | None = None) -> PlanChoice:
    """Plan, or choose a frontier step (see the module docstring); the ``plan`` event ``ev`` gets
    the details (status, source, actions or frontier, ...).

    Args:
        view: the loop's planning view.
        goal: the goal.
        config: the loop's configuration.
        ev: the plan event to fill in.
        classes: the DGSM's classes.
        expectations: the placeholders' expected categories (node -> category -> P).
        asked: place -> a person's answer there.
        committing: cut a plan after its first ``explore`` action (an explore goal).
        keep_pddl: keep the problem text in the result (the loop writes it).
        on_planned: called as ``on_planned(view, result, hierarchical)`` after each planner call;
            returns the problem file's name (or None).
    """
    c = config
    t0, c0 = time.perf_counter(), cpu_seconds()
    classes = tuple(classes)
    if goal.node is not None and goal.node not in view:
        ev.update(status="unsolvable", source="none", reason=f"node {goal.node} is not in the knowledge base")
        return PlanChoice([], "none", f"the goal {goal} names node {goal.node}, which the knowledge base does not "
                          f"hold", time.perf_counter() - t0)
    res = None
    search = None
    if c.planner == "fast-downward":
        search = c.explore_search if goal.kind == "explore" else (c.bets_search if c.policy == "bets" else None)
    if goal_achievable(view, goal, c.costs, assume=c.expectations):
        method = c.method
        if method == "auto":
            method = "hierarchical" if view.n_nodes >= HIERARCHY_MIN_NODES else "flat"
        if method == "hierarchical":
            res = solve_hierarchical(view, goal, planner=c.planner, timeout=c.plan_timeout_s, costs=c.costs,
                                     assume=c.expectations, validate=False, max_segments=1, search=search)
        else:
            res = solve_flat(view, goal, planner=c.planner, timeout=c.plan_timeout_s, costs=c.costs,
                             assume=c.expectations, validate=False, keep_pddl=keep_pddl, search=search)
        dt, dc = time.perf_counter() - t0, cpu_seconds() - c0
        ev["method"] = method
        ev["problem"] = on_planned(view, res, method == "hierarchical") if on_planned is not None else None
    else:
        dt, dc = time.perf_counter() - t0, cpu_seconds() - c0
    ev["planning_s"] = round(dt, 4)
    ev["planning_cpu_s"] = round(dc, 4)
    if res is not None:
        ev.update(status=res.status.value, planner=res.planner, reason=res.reason, cost=res.cost,
                  actions=list(res.actions), assumptions=[list(a) for a in res.assumptions],
                  asked=[list(a) for a in res.asked], timings={k: round(v, 4) for k, v in res.timings.items()})
        if res.status in (PlanStatus.PLANNER_NOT_INSTALLED, PlanStatus.ERROR):
            ev["source"] = "none"
            return PlanChoice([], "none", f"planner {c.planner}: {res.status.value}: {res.reason}", dt, dc)
        if res.solved:
            steps = list(res.steps)
            if committing:
                first = next((i for i, st in enumerate(steps) if st.action == "explore"), None)
                if first is not None and first + 1 < len(steps):
                    ev["committed"] = first + 1
                    steps = steps[:first + 1]
            if res.unrefined:
                ev["unrefined"] = [str(s) for s in res.unrefined]
            ev["source"] = "planner"
            return PlanChoice(steps, "planner", None, dt, dc, tail_cost=float(sum(s.cost for s in res.unrefined)))
    else:
        ev.update(status="unsolvable", reason="no action reachable achieves the goal (relaxed test)",
                  source="relaxed")
    # why the planner's plan was not taken: the relaxed test, or the planner's status
    ev["fallback_for"] = "relaxed" if res is None else res.status.value
    # no plan: frontier exploration; the frontier policy's is room-aware with expectations on
    avoid: set[int] = set()
    heuristic = c.policy == "frontier"
    if heuristic and c.expectations and known_find_goal(goal, classes):
        avoid = closed_room_places(view, goal.category, novel_closed=True)
        ev["avoided_places"] = len(avoid)
    elif heuristic and c.expectations and unknown_find_goal(goal, classes):
        # rooms the DGSM recognises as another category; when the robot asks anywhere, only
        # what a person named (the DGSM may take a room of the goal for a known one)
        avoid = set() if ask_all(goal, c, classes) else closed_room_places(view, goal.category)
        # a person named another room category (not a connector: corridors lead on to rooms)
        named = [q for q, a in asked.items() if a is not None and a != goal.category and a not in CONNECTOR_CATEGORIES]
        avoid |= answered_places(view, named, view.rooms, hops=c.answer_hops)
        ev["avoided_places"] = len(avoid)
    prefer = door_placeholders(goal, expectations) if heuristic and c.door_margin_m > 0 else set()
    if prefer:
        ev["door_placeholders"] = len(prefer)
    steps = nearest_placeholder_steps(view, c.costs, avoid=avoid, prefer=prefer, prefer_margin_m=c.door_margin_m)
    ev["frontier"] = [str(s) for s in steps]
    ev["source"] = "frontier" if steps else "none"
    return PlanChoice(steps, "frontier", None, dt, dc)


class ProblemFiles:
    """The problems given to the planner, written into a folder: ``NNN-problem.pddl`` per call
    (``NNN-rooms-problem.pddl`` too for a hierarchical one), the domain files beside them."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self._domains: set[str] = set()

    def write(self, k: int, view: PlanningView, res: PlanResult | None, goal: Goal, config: ExploreConfig,
              hierarchical: bool) -> str:
        """Write call ``k``'s problem; returns its file name."""
        self.folder.mkdir(parents=True, exist_ok=True)
        for level in (("places", "rooms") if hierarchical else ("places",)):
            if level not in self._domains:
                shutil.copyfile(domain_path(level), self.folder / f"domain-{level}.pddl")
                self._domains.add(level)
        name = f"{k:03d}-problem.pddl"
        text = res.pddl if (res is not None and res.pddl) else pddl_problem_text(
            view, goal, config.costs, assume=config.expectations)
        atomic_write_text(self.folder / name, text)
        if hierarchical:
            try:
                rf = room_facts(view, room_graph_from_view(view, config.costs), goal, config.costs,
                                assume=config.expectations)
                atomic_write_text(self.folder / f"{k:03d}-rooms-problem.pddl", pddl_from_facts(rf))
            except InvalidInputError:
                pass
        return name
