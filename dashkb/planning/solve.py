"""Planning through real planners, with every expected outcome returned as a value.

:func:`solve_flat` plans one place-level problem (``domains/places.pddl``) and returns a
:class:`PlanResult` whose ``status`` is one of :class:`PlanStatus`: ``solved``, ``unsolvable``
(with the reason, e.g. "no known place of category kitchen; 4 placeholders could lead to one,
none expected to be kitchen"), ``timeout``, ``planner_not_installed`` (listing the installed
engines) or ``error`` (a planner that crashed). None of these raise.

Planners are unified-planning engines, chosen by their unified-planning names:

* ``fast-downward`` (the default) and ``fast-downward-opt`` (A* with LM-cut, optimal): the
  problem text comes from the fast writer and goes straight to the Fast Downward driver that
  the ``up-fast-downward`` package ships (``up_fast_downward/downward/fast-downward.py``), whose
  plan file is parsed here. unified-planning's own route would first write the problem with its
  ``PDDLWriter``, which grounds every fluent over all object tuples (minutes for a thousand
  places). ``route="up"`` takes that route anyway (through ``OneshotPlanner``), for checks.
* every other installed one-shot planner (``pyperplan``, ``pyperplan-opt``, ``enhsp``, ...)
  through ``OneshotPlanner`` on the unified-planning ``Problem``. Planners without action
  costs (pyperplan) get the problem without costs: their plans are then shortest in steps,
  and the result's ``cost`` is still the plan's cost in the domain's units.

The default Fast Downward search, ``FD_SEARCH["fast-downward"]``, is weighted A* (w = 2) on the
FF heuristic with preferred operators: satisficing, and aware of action costs. LAMA-first
(unified-planning's default alias for Fast Downward) ignores action costs, and with them the
probabilities the costs carry. On the 280-node office floor ``office_view(300, rng=0)``
its plans cost the optimum (``fast-downward-opt``: A* with LM-cut) for ``at``,
``find-place`` and ``find-room`` goals, and 1.5 % more for ``explore`` (1,447 vs 1,425); on the
1,000-node floor the optimal search times out on ``explore`` (25 placeholders) while this one
plans in seconds, 22 % cheaper than greedy best-first search.

**Incremental replanning.** The Fast Downward searches are deterministic, so a problem text
that was planned already (the view did not change in anything the problem states) gets the
same plan again: :func:`solve_flat` keeps the last :data:`PLAN_CACHE_SIZE` solved or unsolvable
runs by (planner, search, problem text) and answers those from memory (``timings["cached"]``).

Plans are validated with unified-planning's ``SequentialPlanValidator`` on problems small
enough (``validate="auto"``: up to ``VALIDATE_MAX_NODES`` nodes; the validator, like the
writer, grounds every fluent).
"""

from __future__ import annotations

import time
import warnings
from collections import OrderedDict
from dataclasses import dataclass, field

from dashkb.planning.bets import answer_probabilities, goal_answers, goal_bets, placeholder_bets
from dashkb.planning.costs import CostModel
from dashkb.planning.goals import Goal, parse_goal
from dashkb.planning.planners import (
    DEFAULT_PLANNER,
    FD_SEARCH,
    PlannerRun,
    PlanStatus,
    check_planner,
    fast_downward_driver,
    installed_planners,
    run_planner,
)
from dashkb.planning.problems import ProblemFacts, pddl_from_facts, place_facts, problem_from_facts
from dashkb.planning.view import PlanningView, node_from_name, node_name

__all__ = [
    "PlanStatus",
    "PlanStep",
    "PlanResult",
    "FD_SEARCH",
    "VALIDATE_MAX_NODES",
    "DEFAULT_PLANNER",
    "installed_planners",
    "fast_downward_driver",
    "PlannerRun",
    "run_planner",
    "check_planner",
    "solve_flat",
    "diagnose",
    "left_out_reason",
    "validate_plan",
]

#: validate="auto" validates plans of problems with at most this many nodes.
VALIDATE_MAX_NODES = 200

#: Fast Downward runs remembered by (planner, search, problem text) (see the module docstring).
PLAN_CACHE_SIZE = 32
_PLAN_CACHE: OrderedDict = OrderedDict()


def _cached_run(facts: ProblemFacts, planner: str, timeout, search, route, text) -> tuple[PlannerRun, bool]:
    """``run_planner``, answered from :data:`_PLAN_CACHE` for a problem text planned already."""
    key = (planner, search, text) if text is not None and planner in FD_SEARCH and route != "up" else None
    if key is not None and key in _PLAN_CACHE:
        _PLAN_CACHE.move_to_end(key)
        return _PLAN_CACHE[key], True
    run = run_planner(facts, planner, timeout=timeout, search=search, route=route, text=text)
    if key is not None and run.status in (PlanStatus.SOLVED, PlanStatus.UNSOLVABLE):
        _PLAN_CACHE[key] = run
        while len(_PLAN_CACHE) > PLAN_CACHE_SIZE:
            _PLAN_CACHE.popitem(last=False)
    return run, False


@dataclass(frozen=True)
class PlanStep:
    """One action of a plan.

    Attributes:
        action: the action's name (``move``, ``explore``, ``recognise-place``, ...; room level:
            ``go``, ``explore-from``, ...).
        args: its arguments (object names).
        cost: its cost in the domain's units (:mod:`dashkb.planning.costs`).
        source, target: for ``move`` / ``explore``: the node ids it goes from and to.
        node: the node the action happens at (the target of a move), if any.
        category: the category the action recognises, assumes or is told, if any.
    """

    action: str
    args: tuple[str, ...]
    cost: int
    source: int | None = None
    target: int | None = None
    node: int | None = None
    category: str | None = None

    def __str__(self) -> str:
        return f"({self.action} {' '.join(self.args)})"


@dataclass(frozen=True)
class PlanResult:
    """The outcome of planning (see the module docstring).

    Attributes:
        status: the :class:`PlanStatus`.
        goal: the goal planned for.
        planner: the planner's name.
        reason: why there is no plan (unsolvable, timeout, not installed, error), or a
            summary of the bets a plan makes; "" when there is nothing to say.
        steps: the plan's actions (place level), in order.
        cost: the plan's cost (sum of step costs), None without a plan.
        places: the nodes the robot is at, from its place to the plan's end.
        paths: the paths the plan travels, ``(from, to)`` per move or exploration.
        explored: the placeholders the plan explores.
        assumptions: ``(placeholder, category)`` bets of assumptive exploration.
        asked: ``(place, category)`` of the questions to a person the plan asks.
        validated: True when unified-planning's validator accepted the plan, False when it
            rejected it, None when not checked.
        installed: the installed one-shot planners (for ``planner_not_installed``).
        timings: seconds spent: ``problem_s`` (facts and text), ``planner_s``, ``total_s``;
            the hierarchy adds ``rooms_s`` and ``refine_s``.
        room_steps: the room-level plan of a hierarchical result.
        segments: per refined segment (the room-level actions of one room), the number of
            place-level steps.
        unrefined: room-level steps not refined yet (a hierarchical plan cut short by
            ``max_segments``): the plan goes on with them.
        complete: False when the steps are only the start of the plan (``max_segments``).
        grid_paths: per move or exploration step, the grid-level path (K, 2) [m], when a
            grid was given to the hierarchy.
        pddl: the problem text, when asked for.
        left_out: the targets of an ``explore`` / ``ask`` goal the robot cannot reach, left
            out of the goal (:func:`~dashkb.planning.problems.unreachable_targets`).
    """

    status: PlanStatus
    goal: Goal
    planner: str
    reason: str = ""
    steps: tuple[PlanStep, ...] = ()
    cost: int | None = None
    places: tuple[int, ...] = ()
    paths: tuple[tuple[int, int], ...] = ()
    explored: tuple[int, ...] = ()
    assumptions: tuple[tuple[int, str], ...] = ()
    asked: tuple[tuple[int, str], ...] = ()
    validated: bool | None = None
    installed: tuple[str, ...] = ()
    timings: dict = field(default_factory=dict)
    room_steps: tuple[PlanStep, ...] = ()
    segments: tuple[int, ...] = ()
    unrefined: tuple[PlanStep, ...] = ()
    complete: bool = True
    grid_paths: tuple | None = None
    pddl: str | None = None
    left_out: tuple[int, ...] = ()

    @property
    def solved(self) -> bool:
        return self.status is PlanStatus.SOLVED

    @property
    def actions(self) -> tuple[str, ...]:
        """The steps as PDDL action strings, ``(move n0 n1)``."""
        return tuple(str(s) for s in self.steps)

    def to_dict(self) -> dict:
        """A JSON-ready summary."""
        return {
            "status": self.status.value, "goal": str(self.goal), "planner": self.planner,
            "reason": self.reason, "cost": self.cost, "actions": list(self.actions),
            "places": list(self.places), "paths": [list(p) for p in self.paths],
            "explored": list(self.explored), "assumptions": [list(a) for a in self.assumptions],
            "asked": [list(a) for a in self.asked], "validated": self.validated,
            "installed": list(self.installed), "timings": dict(self.timings),
            "room_actions": [str(s) for s in self.room_steps], "segments": list(self.segments),
            "unrefined": [str(s) for s in self.unrefined], "complete": self.complete,
            "left_out": list(self.left_out),
        }


# -- plans ----------------------------------------------------------------------------------

def plan_steps_from_lines(lines, facts: ProblemFacts) -> list[PlanStep]:
    """The steps of a planner's plan lines (``(action args)``), each with its cost from ``facts``."""
    value = facts.value_of
    fn = {"move": "path-cost", "explore": "path-cost", "recognise-place": "category-cost",
          "recognise-room": "room-cost", "assume-category": "assume-cost", "assume-beyond": "beyond-cost",
          "ask-person": None,
          "go": "door-cost", "explore-from": "explore-cost"}
    room_fn = {"recognise-room": "room-cost", "recognise-place": "place-cost", "assume-category": "expect-cost",
               "ask-person": "ask-cost"}
    rooms = facts.level == "rooms"
    steps = []
    for ln in lines:
        toks = ln.strip().strip("()").split()
        if not toks:
            continue
        name, args = toks[0].lower(), tuple(t.lower() for t in toks[1:])
        if rooms:
            f = room_fn.get(name, fn.get(name))
            key = (f, *args)
        elif name == "ask-person":
            key = ("answer-cost", args[0], args[1])
        elif name == "recognise-room":
            key = ("room-cost", args[1], args[2])
        else:
            key = (fn.get(name), *args)
        cost = int(value.get(key, 0)) if facts.costs else 0
        src = tgt = node = cat = None
        if not rooms:
            if name in ("move", "explore"):
                src, tgt = node_from_name(args[0]), node_from_name(args[1])
                node = tgt
            elif name in ("recognise-place", "assume-category", "assume-beyond", "ask-person"):
                node, cat = node_from_name(args[0]), args[1]
            elif name == "recognise-room":
                node, cat = node_from_name(args[0]), args[2]
        elif name in ("recognise-room", "recognise-place", "assume-category", "ask-person"):
            cat = args[1]
        steps.append(PlanStep(name, args, cost, src, tgt, node, cat))
    return steps


def plan_summary(steps) -> tuple[tuple, tuple, tuple, tuple, tuple]:
    """``(places, paths, explored, assumptions, asked)`` of a plan's steps."""
    places, paths, explored, assumptions, asked = [], [], [], [], []
    for s in steps:
        if s.action in ("move", "explore"):
            paths.append((s.source, s.target))
            places.append(s.target)
            if s.action == "explore":
                explored.append(s.target)
        elif s.action in ("assume-category", "assume-beyond"):
            assumptions.append((s.node, s.category))
        elif s.action == "ask-person":
            asked.append((s.node, s.category))
    return tuple(places), tuple(paths), tuple(explored), tuple(assumptions), tuple(asked)


def validate_plan(facts: ProblemFacts, steps) -> bool:
    """Whether unified-planning's sequential plan validator accepts the steps on the facts."""
    from unified_planning.engines import ValidationResultStatus
    from unified_planning.environment import get_environment
    from unified_planning.plans import ActionInstance, SequentialPlan
    from unified_planning.shortcuts import PlanValidator

    problem = problem_from_facts(facts)
    env = get_environment()
    env.credits_stream = None
    objects = {o.name: o for o in problem.all_objects}
    acts = []
    for s in steps:
        acts.append(ActionInstance(problem.action(s.action), [objects[a] for a in s.args]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with PlanValidator(name="sequential_plan_validator") as v:
            res = v.validate(problem, SequentialPlan(acts))
    return res.status == ValidationResultStatus.VALID


def bets_text(assumptions, asked, view: PlanningView) -> str:
    """The reason text of a plan's bets: the placeholders it assumes and the people it asks."""
    parts = []
    for node, c in assumptions:
        if view.room_prior:
            p_at, p_beyond = placeholder_bets(view, c).get(node, (0.0, 0.0)) if node in view else (0.0, 0.0)
            parts.append(f"assumes placeholder {node_name(node)} is {c} or leads to one (P={p_at:.2g} at it, "
                         f"{p_beyond:.2g} through a door)")
        else:
            parts.append(f"assumes placeholder {node_name(node)} is {c} "
                         f"(P={view.expectations.get(node, {}).get(c, 0):.2f})")
    for node, c in asked:
        parts.append(f"asks a person at novel place {node_name(node)}, hoping for {c} "
                     f"(P={answer_probabilities(view, c).get(node, 0.0):.2g})")
    return "; ".join(parts)


def left_out_reason(view: PlanningView, goal: Goal, left_out) -> str:
    """The words a plan's reason has for the unreachable targets it leaves out ("" for none)."""
    if not left_out:
        return ""
    what = "placeholders" if goal.kind == "explore" else "novel places"
    total = view.n_placeholders if goal.kind == "explore" else len(view.novel)
    return (f"{len(left_out)} of {total} {what} are not reachable from {node_name(view.robot)} and are left out: "
            + " ".join(node_name(v) for v in left_out[:20]) + (" ..." if len(left_out) > 20 else ""))


def diagnose(view: PlanningView, goal: str | Goal, costs: CostModel = CostModel(), *,
             assume: bool = True) -> str:
    """Why a goal has no plan in a view, in words (for ``unsolvable`` results).

    Examples:
        >>> from dashkb.planning.view import planning_view
        >>> v = planning_view(places={0: (0, 0)}, placeholders={1: (0.8, 0), 2: (0, 0.8)},
        ...                   paths=[(0, 1, 0.9), (0, 2, 0.9)], robot=0)
        >>> diagnose(v, "find-place:kitchen")
        'no known place of category kitchen; 2 placeholders could lead to one, none expected to be kitchen'
    """
    goal = parse_goal(goal)
    reach = view.reachable()
    minp = costs.min_probability
    holders = [int(h) for h in view.placeholders()]
    h_reach = [h for h in holders if h in reach]
    if goal.kind == "at":
        if goal.node not in view:
            return f"node {goal.node} is not in the knowledge base"
        return f"{node_name(goal.node)} is not reachable from {node_name(view.robot)} over known paths"
    if goal.kind == "explore":
        lost = len(holders) - len(h_reach)
        return f"{lost} of {len(holders)} placeholders are not reachable from {node_name(view.robot)}"
    if goal.kind == "ask":
        novel = [goal.node] if goal.node is not None else sorted(view.novel)
        if goal.node is not None and goal.node not in view.novel:
            return f"{node_name(goal.node)} is not a novel place"
        if not novel:
            return "no novel place is known"
        if not any(p >= minp for p in view.novel_answers.values()):
            return "there is no answer a person could give (novel_answers is empty)"
        return f"none of the {len(novel)} novel places is reachable from {node_name(view.robot)}"
    c = goal.category
    what = "place" if goal.kind == "find-place" else "room"
    mink = costs.min_known_probability
    if what == "place":
        known = [n for n, d in view.categories.items() if d.get(c, 0.0) >= mink and n not in view.novel]
    else:
        known = [r.id for r in view.rooms if r.categories.get(c, 0.0) >= mink]
    parts = []
    if not known:
        parts.append(f"no known {what} of category {c}")
    else:
        parts.append(f"no known {what} of category {c} is reachable from {node_name(view.robot)} "
                     f"({len(known)} known)")
    betted = {h for h, *_ in goal_bets(view, c, costs)}
    exp = [h for h in h_reach if h in betted]
    if h_reach:
        s = "placeholder could" if len(h_reach) == 1 else "placeholders could"
        if not assume:
            parts.append(f"{len(h_reach)} {s} lead to one (assumptive exploration off)")
        elif not exp:
            parts.append(f"{len(h_reach)} {s} lead to one, none expected to be {c}")
    elif holders:
        parts.append(f"{len(holders)} placeholders are not reachable")
    else:
        parts.append("no placeholder is left to explore")
    novel_reach = [n for n in view.novel if n in reach]
    if novel_reach and not any(n in reach for n in goal_answers(view, c, costs)):
        parts.append(f"{len(novel_reach)} novel places, but a person is not expected to name {c} there")
    return "; ".join(parts)


def solve_flat(
    view: PlanningView,
    goal: str | Goal,
    *,
    planner: str = DEFAULT_PLANNER,
    timeout: float | None = 60.0,
    costs: CostModel = CostModel(),
    assume: bool = True,
    validate: bool | str = "auto",
    search: str | None = None,
    route: str = "auto",
    keep_pddl: bool = False,
    prune: bool = True,
) -> PlanResult:
    """Plan a goal on the whole view with one place-level problem.

    Args:
        view: the planning view.
        goal: the goal (text or :class:`~dashkb.planning.goals.Goal`).
        planner: a unified-planning one-shot planner name (:func:`installed_planners`).
        timeout: [s] the planner's time limit (None: none).
        costs: the cost model.
        assume: plan with the placeholders' expected categories (assumptive exploration).
        validate: ``True``, ``False`` or ``"auto"`` (problems of at most
            :data:`VALIDATE_MAX_NODES` nodes).
        search: a Fast Downward search configuration replacing :data:`FD_SEARCH`.
        route: ``"auto"``, ``"direct"`` or ``"up"`` (see :func:`run_planner`).
        keep_pddl: keep the problem text in the result.
        prune: see :func:`~dashkb.planning.problems.place_facts`.

    Returns:
        The :class:`PlanResult`; expected outcomes (unsolvable, timeout, planner not installed)
        are statuses, not exceptions.

    Raises:
        InvalidInputError: the goal is malformed or names a node not in the view, or an
            argument is out of range.
    """
    goal = parse_goal(goal)
    t0 = time.perf_counter()
    facts = place_facts(view, goal, costs, assume=assume, prune=prune)
    text = pddl_from_facts(facts) if (keep_pddl or (planner in FD_SEARCH and route != "up")) else None
    cached_flag = False
    t1 = time.perf_counter()
    if not facts.goals:  # nothing left to do, or nothing of it reachable (left_out: unsolvable)
        run = PlannerRun(PlanStatus.UNSOLVABLE if facts.left_out else PlanStatus.SOLVED, ())
    else:
        run, cached_flag = _cached_run(facts, planner, timeout, search, route, text)
    t2 = time.perf_counter()
    timings = {"problem_s": t1 - t0, "planner_s": t2 - t1}
    if cached_flag:
        timings["cached"] = 1.0
    installed = installed_planners() if run.status is PlanStatus.PLANNER_NOT_INSTALLED else ()
    if run.status is not PlanStatus.SOLVED:
        reason = run.reason
        if run.status is PlanStatus.UNSOLVABLE:
            reason = diagnose(view, goal, costs, assume=assume)
        timings["total_s"] = time.perf_counter() - t0
        return PlanResult(run.status, goal, planner, reason, installed=installed, timings=timings,
                          pddl=text if keep_pddl else None, left_out=facts.left_out)
    steps = plan_steps_from_lines(run.lines, facts)
    places, paths, explored, assumptions, asked = plan_summary(steps)
    do_validate = validate is True or (validate == "auto" and view.n_nodes <= VALIDATE_MAX_NODES)
    validated = None
    if do_validate:
        t3 = time.perf_counter()
        validated = validate_plan(facts, steps)
        timings["validate_s"] = time.perf_counter() - t3
    timings["total_s"] = time.perf_counter() - t0
    reason = "; ".join(x for x in (bets_text(assumptions, asked, view), left_out_reason(view, goal, facts.left_out)) if x)
    return PlanResult(PlanStatus.SOLVED, goal, planner, reason, steps=tuple(steps),
                      cost=sum(s.cost for s in steps), places=(view.robot, *places), paths=paths,
                      explored=explored, assumptions=assumptions, asked=asked, validated=validated,
                      timings=timings, pddl=text if keep_pddl else None, left_out=facts.left_out)
