"""Hierarchical planning: a room-level plan, refined room by room to place-level plans, with the
grid-level path of every move.

DASH's layers map onto a decomposition of the planning problem: the global planner works on the
topological and semantic layers; local behaviour on the lower ones. Here:

1. **Regions** (:func:`~dashkb.planning.rooms.room_graph_from_view`): the places are partitioned into regions: the
   semantic layer's rooms (each connected part of one), cut into connected slabs when larger
   than ``max_region_places`` places or deeper than ``max_region_hops`` paths (a long
   corridor becomes pieces of about 8 m), and the connected groups of
   places that belong to no room (places without semantics yet); groups of fewer than
   ``merge_below`` places (doorways, one-place rooms) join a neighbouring region. A placeholder
   belongs to the region of the place it hangs from by its cheapest path. Each pair of
   adjacent regions gets one **door**: the crossing path ``(u, v)`` minimising
   travel(centre(a), u) + path-cost(u, v) + travel(v, centre(b)), where a region's centre is
   its place nearest its mean position and travel is the straight-line distance [m] times the
   median path cost per metre of the view's paths.
2. **Room-level plan** (``domains/rooms.pddl``): the regions and their doors, with costs
   estimated from the centres (see the domain file), and the goal lifted to regions
   (``at:PLACE`` -> be in its region; ``find-*`` -> the region-level recognise / assume / ask
   actions; ``explore`` -> explore from every region with placeholders; ``ask`` -> ask in
   every region with novel places). Solved by the same real planner.
3. **Refinement**, one place-level problem per room-level action, on that region's nodes
   only (:func:`~dashkb.planning.view.restrict_view`): ``go a b`` -> reach the door's far
   place ``v`` from the current place within ``a``; the goal action of a region -> the goal
   restricted to the region; consecutive ``go``s through slabs of one room make one problem
   (room by room). The refined plans are concatenated; their costs add up. When
   every segment's start is known in advance (a chain of ``go``s and one goal action), the
   segments are planned concurrently (``workers`` planner processes). A segment with no plan
   (a region not connected inside) falls back to one flat plan for the rest of the goal.
4. **Grid level** (:func:`grid_paths`): each move's path on the occupancy grid, by the
   topological layer's shortest-path search over the suitability potential (Dijkstra, i.e.
   A* with a zero heuristic, :func:`dashkb.abox.placement.navigability`) in a crop around
   the move's two ends.

The top-level entry for a plan-and-explore loop is :func:`plan`: a knowledge base or planning
view and a goal -> a :class:`~dashkb.planning.solve.PlanResult` (status, steps, places, paths).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace

import numpy as np

from dashkb.abox.placement import PlacementParams, navigability
from dashkb.errors import InvalidInputError
from dashkb.planning.costs import CostModel
from dashkb.planning.goals import Goal, parse_goal
from dashkb.planning.problems import place_facts, unreachable_targets
from dashkb.planning.solve import (
    DEFAULT_PLANNER,
    VALIDATE_MAX_NODES,
    PlannerRun,
    PlanResult,
    PlanStatus,
    PlanStep,
    bets_text,
    plan_steps_from_lines,
    plan_summary,
    diagnose,
    installed_planners,
    left_out_reason,
    run_planner,
    solve_flat,
    validate_plan,
)
from dashkb.planning.rooms import RoomGraph, room_graph_from_view, room_problem
from dashkb.planning.view import PlanningView, planning_view_from_kb, restrict_view

__all__ = [
    "solve_hierarchical",
    "grid_paths",
    "plan",
    "HIERARCHY_MIN_NODES",
]

#: plan(method="auto") plans hierarchically from this many nodes on.
HIERARCHY_MIN_NODES = 400


@dataclass(frozen=True)
class _Segment:
    steps: tuple[PlanStep, ...]
    nodes: tuple[int, ...]
    goal: Goal
    start: int | None  # None: where the previous segment ends


def _segments(view: PlanningView, graph: RoomGraph, doors, goal: Goal, room_steps) -> list[_Segment]:
    """One place-level problem per room: consecutive ``go`` steps through regions of one
    semantic room (pieces of a corridor) make one segment."""
    regions = graph.regions
    segs: list[_Segment] = []
    start: int | None = view.robot
    for s in room_steps:
        a = int(s.args[0][1:])
        if s.action == "go":
            b = int(s.args[1][1:])
            u, v = doors[(a, b)]
            prev = segs[-1] if segs else None
            room = regions[a].room
            if (prev is not None and prev.steps[-1].action == "go" and room is not None
                    and regions[int(prev.steps[-1].args[0][1:])].room == room):
                nodes = tuple(x for x in prev.nodes if x != prev.goal.node) + regions[a].nodes + (v,)
                segs[-1] = _Segment(prev.steps + (s,), nodes, Goal("at", node=v), prev.start)
            else:
                segs.append(_Segment((s,), regions[a].nodes + (v,), Goal("at", node=v), start))
            start = v
            continue
        g = Goal("explore") if s.action == "explore-from" else goal
        segs.append(_Segment((s,), regions[a].nodes, g, start))
        start = None
    if goal.kind == "at":
        r = graph.region_of[goal.node]
        segs.append(_Segment((), regions[r].nodes, goal, start))
    return segs


def _merge(view: PlanningView, goal: Goal, planner: str, parts: list[PlanResult], room_steps, timings,
           reason: str = "") -> PlanResult:
    steps = tuple(s for p in parts for s in p.steps)
    places, paths, explored, assumptions, asked = plan_summary(steps)
    text = "; ".join(x for x in (reason, bets_text(assumptions, asked, view)) if x)
    return PlanResult(PlanStatus.SOLVED, goal, planner, text, steps=steps, cost=sum(s.cost for s in steps),
                      places=(view.robot, *places), paths=paths, explored=explored, assumptions=assumptions,
                      asked=asked, timings=timings, room_steps=tuple(room_steps),
                      segments=tuple(len(p.steps) for p in parts))


def _n_targets(view: PlanningView, goal: Goal) -> int:
    return view.n_placeholders if goal.kind == "explore" else len(view.novel)


def solve_hierarchical(
    view: PlanningView,
    goal: str | Goal,
    *,
    planner: str = DEFAULT_PLANNER,
    timeout: float | None = 60.0,
    costs: CostModel = CostModel(),
    assume: bool = True,
    max_region_places: int = 150,
    max_region_hops: int = 10,
    workers: int = 2,
    grid=None,
    search: str | None = None,
    room_graph: RoomGraph | None = None,
    validate: bool | str = "auto",
    max_segments: int | None = None,
) -> PlanResult:
    """Plan a goal hierarchically (see the module docstring).

    Args:
        view: the planning view.
        goal: the goal.
        planner: the unified-planning planner for both levels.
        timeout: [s] the time limit for the whole plan (None: none).
        costs: the cost model.
        assume: plan with the placeholders' expected categories (assumptive exploration).
        max_region_places, max_region_hops: see :func:`room_graph_from_view`.
        workers: planner processes run at once for segments whose start is known.
        grid: an :class:`~dashkb.perception.maps.OccupancyMap` (the global or perceptual grid):
            when given, the result's ``grid_paths`` hold each move's grid-level path.
        search: a Fast Downward search configuration (see :func:`solve_flat`).
        room_graph: a precomputed :func:`room_graph_from_view` of this view.
        validate: check the refined plan, as one place-level plan of the whole view, with
            unified-planning's validator: ``True``, ``False`` or ``"auto"`` (views of at most
            :data:`~dashkb.planning.solve.VALIDATE_MAX_NODES` nodes).
        max_segments: refine only the first this many place-level segments (None: all), for
            a loop that executes the start of a plan and replans: the result's ``unrefined``
            holds the room-level steps left, and its ``cost`` is the refined part's.

    Returns:
        A :class:`~dashkb.planning.solve.PlanResult` with ``room_steps`` (the room-level plan)
        and ``segments`` (place-level steps per room-level action); ``timings`` has
        ``rooms_s`` (regions, room-level problem and plan), ``refine_s`` and ``total_s``.
    """
    goal = parse_goal(goal)
    t0 = time.perf_counter()
    if goal.node is not None and goal.node not in view:
        raise InvalidInputError(f"goal {goal}: node {goal.node} is not in the planning view")
    if int(workers) < 1:
        raise InvalidInputError(f"workers must be >= 1, got {workers!r}")
    left_out = unreachable_targets(view, goal)
    if left_out:  # explore / ask: plan for the reachable targets on the robot's connected part
        if len(left_out) < _n_targets(view, goal):
            part = restrict_view(view, sorted(view.reachable()))
            res = solve_hierarchical(part, goal, planner=planner, timeout=timeout, costs=costs, assume=assume,
                                     max_region_places=max_region_places, max_region_hops=max_region_hops,
                                     workers=workers, grid=grid, search=search, validate=validate,
                                     max_segments=max_segments)
            if res.solved:
                extra = left_out_reason(view, goal, left_out)
                res = replace(res, reason="; ".join(x for x in (res.reason, extra) if x))
            return replace(res, left_out=left_out)
        # nothing of it reachable: unsolvable, with the reason and the targets left out
        return solve_flat(view, goal, planner=planner, timeout=timeout, costs=costs, assume=assume, search=search)
    graph = room_graph if room_graph is not None else room_graph_from_view(
        view, costs, max_region_places=max_region_places, max_region_hops=max_region_hops)
    if goal.node is not None and goal.node not in graph.region_of:
        return solve_flat(view, goal, planner=planner, timeout=timeout, costs=costs, assume=assume,
                          search=search)
    facts, doors = room_problem(view, graph, goal, costs, assume=assume)
    t1 = time.perf_counter()
    if facts.goals:
        run = run_planner(facts, planner, timeout=timeout, search=search)
    else:
        run = PlannerRun(PlanStatus.SOLVED, ())
    t2 = time.perf_counter()
    timings = {"problem_s": t1 - t0, "rooms_s": t2 - t0}
    if run.status is not PlanStatus.SOLVED:
        reason = run.reason
        if run.status is PlanStatus.UNSOLVABLE:
            reason = diagnose(view, goal, costs, assume=assume)
        timings["total_s"] = time.perf_counter() - t0
        installed = installed_planners() if run.status is PlanStatus.PLANNER_NOT_INSTALLED else ()
        return PlanResult(run.status, goal, planner, reason, installed=installed, timings=timings)
    room_steps = plan_steps_from_lines(run.lines, facts)
    segs = _segments(view, graph, doors, goal, room_steps)
    n_segments = len(segs)
    if max_segments is not None:
        if int(max_segments) < 1:
            raise InvalidInputError(f"max_segments must be >= 1 or None, got {max_segments!r}")
        unrefined = tuple(x for seg in segs[int(max_segments):] for x in seg.steps)
        segs = segs[:int(max_segments)]
    else:
        unrefined = ()

    def remaining() -> float | None:
        return None if timeout is None else max(0.5, timeout - (time.perf_counter() - t0))

    def solve_segment(seg: _Segment, start: int, explored: set[int]) -> PlanResult:
        sub = restrict_view(view, seg.nodes, robot=start, explored=explored)
        return solve_flat(sub, seg.goal, planner=planner, timeout=remaining(), costs=costs,
                          assume=assume, validate=False, search=search)

    parts: list[PlanResult] = []
    explored: set[int] = set()
    current = view.robot
    reason = ""
    known_starts = all(s.start is not None for s in segs)
    if known_starts and workers > 1 and len(segs) > 1:
        with ThreadPoolExecutor(max_workers=int(workers)) as pool:
            results = list(pool.map(lambda s: solve_segment(s, s.start, set()), segs))
    else:
        results = None
    for k, seg in enumerate(segs):
        res = results[k] if results is not None else solve_segment(seg, current, explored)
        if res.status is PlanStatus.TIMEOUT:
            timings["total_s"] = time.perf_counter() - t0
            return PlanResult(PlanStatus.TIMEOUT, goal, planner, res.reason, timings=timings,
                              room_steps=tuple(room_steps))
        if not res.solved:
            # fall back to one flat plan for the rest of the goal from here
            what = " ".join(str(x) for x in seg.steps) if seg.steps else f"the final {seg.goal}"
            sub = restrict_view(view, view.nodes.tolist(), robot=current, explored=explored)
            rest = solve_flat(sub, goal, planner=planner, timeout=remaining(), costs=costs,
                              assume=assume, validate=False, search=search)
            if not rest.solved:
                timings["total_s"] = time.perf_counter() - t0
                return replace(rest, goal=goal, timings=timings, room_steps=tuple(room_steps))
            parts.append(rest)
            reason = f"refining {what} failed ({res.status}: {res.reason}); the rest was planned flat"
            break
        parts.append(res)
        for s in res.steps:
            if s.action == "explore":
                explored.add(s.target)
        if res.places:
            current = res.places[-1]
    timings["refine_s"] = time.perf_counter() - t2
    timings["planner_s"] = sum(p.timings.get("planner_s", 0.0) for p in parts) + (t2 - t1)
    timings["total_s"] = time.perf_counter() - t0
    complete = len(segs) == n_segments or reason != ""   # a flat fallback plans the rest
    out = replace(_merge(view, goal, planner, parts, room_steps, timings, reason), unrefined=unrefined,
                  complete=complete)
    if complete and (validate is True or (validate == "auto" and view.n_nodes <= VALIDATE_MAX_NODES)):
        t3 = time.perf_counter()
        ok = validate_plan(place_facts(view, goal, costs, assume=assume), out.steps)
        timings["validate_s"] = time.perf_counter() - t3
        out = replace(out, validated=ok)
    if grid is not None:
        out = replace(out, grid_paths=tuple(grid_paths(out.steps, view, grid)))
    return out


def grid_paths(steps, view: PlanningView, grid, params=None, *, margin_m: float = 1.5) -> list[np.ndarray]:
    """The grid-level path (K, 2) [m] of every move or exploration step.

    Each path is the shortest path over the grid's suitability potential between the step's two
    nodes (:func:`dashkb.abox.placement.navigability`), searched in the part of the grid within
    ``margin_m`` of the two ends; an empty (0, 2) array when the grid has none there.

    Args:
        steps: plan steps (:class:`~dashkb.planning.solve.PlanStep`); steps that do not move
            are skipped.
        view: the view the plan is on (node positions).
        grid: an :class:`~dashkb.perception.maps.OccupancyMap`.
        params: :class:`~dashkb.abox.placement.PlacementParams` (default: the defaults).
        margin_m: [m] the crop margin around the two ends.
    """
    params = params or PlacementParams()
    out = []
    for s in steps:
        if s.action not in ("move", "explore"):
            continue
        a, b = view.position(s.source), view.position(s.target)
        lo = np.minimum(a, b) - margin_m
        hi = np.maximum(a, b) + margin_m
        crop = grid.crop(float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
        nav = navigability(crop, a, [b], params)[0]
        out.append(nav.path_xy)
    return out


def plan(source, goal: str | Goal, *, method: str = "auto", planner: str = DEFAULT_PLANNER,
         timeout: float | None = 60.0, costs: CostModel = CostModel(), assume: bool = True,
         expectations: Mapping[int, Mapping[str, float]] | None = None, **kwargs) -> PlanResult:
    """Plan a goal from a knowledge base or a planning view: the entry for a plan-and-explore loop.

    Args:
        source: a :class:`~dashkb.planning.view.PlanningView`, or a knowledge base (converted by
            :func:`~dashkb.planning.view.planning_view_from_kb`).
        goal: the goal (``at:PLACE``, ``find-place:CAT``, ``find-room:CAT``, ``explore``, ``ask``).
        method: ``"flat"``, ``"hierarchical"`` or ``"auto"`` (hierarchical from
            :data:`HIERARCHY_MIN_NODES` nodes on).
        planner, timeout, costs, assume: see :func:`~dashkb.planning.solve.solve_flat`.
        expectations: for a knowledge base: the DGSM's expected categories per placeholder
            (see :func:`~dashkb.planning.view.planning_view_from_kb`).
        **kwargs: passed to :func:`solve_flat` or :func:`solve_hierarchical`.

    Returns:
        The :class:`~dashkb.planning.solve.PlanResult`: ``status``, ``steps``, ``places`` (the
        nodes the robot goes through), ``paths``, ``explored``, ``assumptions``, ``asked``.
    """
    view = source if isinstance(source, PlanningView) else planning_view_from_kb(source, expectations=expectations)
    if method not in ("auto", "flat", "hierarchical"):
        raise InvalidInputError(f"method must be 'auto', 'flat' or 'hierarchical', got {method!r}")
    if method == "auto":
        method = "hierarchical" if view.n_nodes >= HIERARCHY_MIN_NODES else "flat"
    fn = solve_hierarchical if method == "hierarchical" else solve_flat
    return fn(view, goal, planner=planner, timeout=timeout, costs=costs, assume=assume, **kwargs)

