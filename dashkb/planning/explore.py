"""The plan-and-explore loop: a simulated robot plans on its knowledge base, acts, observes, replans.

One run (:class:`ExploreLoop`, or :func:`explore`):

1. **Start.** The robot (the simulator on the world's *true* map) starts at a start pose
   (:func:`default_start_pose`: a generated or tiny world's ``meta["start_pose"]``; on a COLD
   floor the far end of the corridor) and turns once in place, so that the mapping loop
   (:class:`~dashkb.abox.mapping.Mapper`) has a first perceptual window, a first place and the
   placeholders around it. The first place's grid and semantics are then recomputed from the
   window (the mapping loop made them from the first scan, half of the view unseen).
2. **Plan** with the current knowledge base (:func:`loop_view`, then
   :func:`~dashkb.planning.solve.solve_flat`, or :func:`~dashkb.planning.hierarchy.solve_hierarchical`
   refining only the first room-level segment from
   :data:`~dashkb.planning.hierarchy.HIERARCHY_MIN_NODES` nodes on). With semantic
   expectations on, each placeholder carries the categories the DGSM expects there
   (:func:`expectations_from_window`: the DGSM on the placeholder's partial polar grid in the
   current perceptual window, UNKNOWN cells marginalised, the posterior calibrated by the
   model's temperature), which the planner uses as assumptive actions (cost ``-log P``). When
   no plan exists but placeholders remain reachable (expectations off, or none reaches the
   planner's threshold), the robot explores the nearest reachable placeholder (plain frontier
   exploration, :func:`nearest_placeholder_steps`); with expectations on, that frontier is
   room-aware: the placeholders of rooms recognised as another room category or as novel
   (:func:`closed_room_places`) come last, and doors first: a placeholder expected to be a
   doorway is taken instead of the nearest one when at most ``ExploreConfig.door_margin_m``
   farther. Expected categories below
   ``ExploreConfig.min_expectation`` are not given to the planner. For a goal category the
   DGSM does not know (``ExploreConfig.ask_unknown_goal``), the robot may ask a person at any
   place no answer covers yet, and explores the placeholders of rooms a person named as
   another category last.
   A relaxed reachability test (:func:`goal_achievable`) proves most such cases unsolvable
   without calling the planner.
3. **Act.** The plan's steps are executed one at a time. A ``move`` / ``explore`` drives to the
   step's node along a grid path computed in the robot's *own* map (the SLAM map, UNKNOWN
   blocked, :func:`~dashkb.perception.simulator.grid_path`), from where the robot believes it
   is; the simulator drives that path, relative to the robot's true pose, in the true world.
   When the true world blocks it (the path crosses a cell that is not FREE in the true map),
   the robot stops ``stop_margin_m`` before that point and the action has failed. Every scan
   and odometry reading goes to the mapping loop. ``recognise-*`` and ``assume-category``
   check the goal where the robot stands; ``ask-person`` asks the simulated person (the
   world's room annotation at the robot's true position, :func:`person_answer`).
4. **Replan** when the knowledge base changed in a way that matters (:func:`kb_changes`: new
   placeholders or places, a path of the remaining plan removed or its probability changed by at least
   ``replan_probability_change``, a node of the remaining plan gone, the semantics of a place
   of the remaining plan changed), when an action failed, when a bet did not hold, or when the
   plan ran out; until the goal holds (:func:`goal_holds`) or nothing is left to explore. When
   the robot goes back and forth (its last 8 places are at most 3 distinct ones: each new
   placeholder flipping the plan), new nodes stop triggering replans until the plan runs out.
   For an ``explore`` goal the robot commits to the plan's first placeholder
   (``ExploreConfig.explore_commit``): the plan is cut after its first ``explore`` action,
   new nodes do not trigger a replan on the way (a replan follows at the placeholder anyway),
   and only a failure or a change on the way to it does. Each such plan ends with a placeholder
   explored or gone, so, with ``TopologyParams.max_drops`` (``ExploreConfig.explore_max_drops``),
   the run ends.

Statuses (:class:`ExploreResult`): ``"succeeded"`` (the goal holds; for ``explore``: no
reachable placeholder is left), ``"explored_all"`` (nothing left to explore and the goal does
not hold), ``"failed"`` with a reason (step, distance or time limit, planner not installed or
crashed, the goal names a node that does not exist). None of these raise.

**Goals hold** as the planner's actions require: ``at:N`` the robot is at N; ``find-place:C``
the robot's place has top category C and is not novel, or a person named C there;
``find-room:C`` the robot's place is in a room (of the semantic layer) whose top category is C
and that is not novel, or a person named C there; ``explore`` no reachable placeholder is
left; ``ask`` every reachable novel place has been asked (``ask:N``: N has). So that the
planner's ``recognise-*`` actions mean the same, the loop's planning view keeps a category C
of a goal only for places and rooms whose top category it is (:func:`loop_view`). When a find
goal first holds at a place on the robot's own recognition, the robot looks around there
(``ExploreConfig.confirm_look_around``), the place's grid and semantics are recomputed, and
the run ends only if the goal still holds (a ``confirm`` event in the log); otherwise it replans.

**Novel places** (the semantic layer's novelty flag) carry the knowledge base's
human-interaction affordance (``dash:HumanInteractionAffordance``, the ``novel_places``
query) and the planning view's ``ask-person`` action; the result lists them
(``novel_places``, ``ask_affordances``). A place a person was asked about is not asked again,
nor are the novel places of the same room.

The ``dashkb explore``, ``dashkb plan`` and ``dashkb demo`` jobs are :func:`run_explore`,
:func:`run_plan` and :func:`run_demo`.

Examples:
    >>> from dashkb.perception.generated import tiny_world
    >>> default_start_pose(tiny_world("corridor")).as_tuple()
    (0.7, 1.1, 0.0)
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from dashkb.errors import InvalidInputError, NoPathError
from dashkb.perception.io import json_default
from dashkb.planning.costs import CostModel
from dashkb.planning.goals import Goal, parse_goal
from dashkb.planning.solve import DEFAULT_PLANNER, PlanResult, PlanStatus, PlanStep
from dashkb.planning.view import PlanningView, category_key, node_name, planning_view_from_kb

__all__ = [
    "ExploreConfig",
    "ExploreResult",
    "ExploreLoop",
    "SimulatedRobot",
    "explore",
    "default_start_pose",
    "corridor_end_pose",
    "corridor_poses",
    "expectations_from_window",
    "loop_view",
    "answered_places",
    "goal_holds",
    "goal_true",
    "true_outcome",
    "goal_achievable",
    "nearest_placeholder_steps",
    "closed_room_places",
    "CONNECTOR_CATEGORIES",
    "kb_changes",
    "person_answer",
    "free_prefix",
    "run_explore",
    "run_plan",
    "run_demo",
    "STATUSES",
]

#: The statuses of a run.
STATUSES = ("succeeded", "explored_all", "failed")

_EPS = 1e-4  # [m] the length of the stub segments that set the robot's heading in the simulator

#: [m] how far the robot may step straight to the nearest cell with clearance in its own map
#: when its estimated position has none (the true world still checks the step).
ESCAPE_M = 0.6


def _mapping_config_default():
    """The mapping loop's defaults, except for two settings of the particle filter:

    * it processes a scan after 0.5 rad of turning (GMapping's default) rather than 0.25 rad:
      the robot turns in place towards every next node, and a place is reached by travelling
      (0.25 m stays);
    * a beam with no return marks nothing free (``no_return_free_range = 0``; GMapping, too,
      skips readings beyond the laser's range). The simulated laser's no-returns are its
      dropouts (1 % of the beams, whatever they hit), not open space: marked free for 5 m,
      each one drew a spoke of free cells through the wall behind it, and after a turn in
      place the rooms on either side of a corridor looked open, with placeholders and
      peripersonal grids made on those spokes. On COLD floor 5 (``find-room:small_office``)
      this made the robot explore the corridor's northern end first in both settings, and
      took each run about 2 min; without the spokes neither goes north, and a run takes
      0.5 to 1 min.
    """
    from dashkb.abox.mapping import MappingConfig

    m = MappingConfig()
    return replace(m, slam=replace(m.slam, angular_update=0.5, no_return_free_range=0.0))


def _laser_default():
    from dashkb.perception.simulator import LaserConfig

    return LaserConfig()


def _odometry_default():
    from dashkb.perception.simulator import OdometryNoise

    return OdometryNoise()


@dataclass(frozen=True)
class ExploreConfig:
    """Parameters of the plan-and-explore loop.

    Attributes:
        planner: the unified-planning planner (``fast-downward`` by default).
        expectations: plan with the placeholders' expected categories (assumptive exploration);
            False: plain nearest-placeholder exploration whenever the goal is not known to be
            reachable.
        method: ``"auto"`` (hierarchical from ``HIERARCHY_MIN_NODES`` nodes on), ``"flat"`` or
            ``"hierarchical"``.
        plan_timeout_s: [s] the planner's time limit per call; a call that times out falls
            back to frontier exploration for that step.
        costs: the planner's cost model.
        max_steps: executed move / explore actions before the run fails ("step limit").
        max_distance_m: [m] travel before the run fails (None: no limit).
        max_wall_s: [s] wall time before the run fails (None: no limit).
        replan_on_new_nodes: replan when new places or placeholders appear (the default).
        replan_probability_change: replan when a path of the remaining plan changes its
            navigability probability by at least this much.
        look_around: [rad] the turn in place at the start (2 pi: once round).
        robot_radius: [m] the disc the grid paths in the robot's map keep clear.
        stop_margin_m: [m] the robot stops this far before the first blocked point of a path.
        laser, odometry_noise, speed, turn_rate, scan_rate, odom_rate: the simulated robot
            (:func:`~dashkb.perception.simulator.simulate_drive`).
        mapping: the mapping loop's parameters (SLAM particles, topology); default
            :class:`~dashkb.abox.mapping.MappingConfig` with ``angular_update`` 0.5 rad.
        ask_person: let the simulated person answer ``ask-person`` actions (False: asking is
            taken out of the planning view).
        answer_hops: a person's answer also covers the novel places this many paths from the
            asked place (and those of its semantic room): they are not asked again.
        ask_unknown_goal: for a ``find-place`` / ``find-room`` goal of a category the DGSM does
            not know (a meeting room for a model of offices), any place not yet covered by an
            answer may be asked about, not only the novel ones: the robot cannot recognise
            such a category itself, and its novelty flag alone misses rooms whose geometry the
            model finds ordinary. With expectations on, the placeholders of places a person
            named as another category are explored last (room-aware frontier).
        min_expectation: a placeholder's expected category is given to the planner only when
            its calibrated probability reaches this (default 0.5: a bet that holds more often
            than not). Weaker bets lead the robot into rooms it has little reason to expect
            the goal in, where plain frontier exploration follows the corridor: on COLD floor
            5 (``find-room:small_office`` from the far end of the corridor, measured before the
            no-return fix of the loop's map) the robot travelled 110 m at 0.3 (139 m at the
            planner's own 0.05 without the room-aware frontier) and 55.7 m at 0.5 or 0.6, as
            the nearest frontier did: no bet reached 0.5 before the frontier came to the office.
        explore_search: the Fast Downward search for ``explore`` goals (None: the planner's
            default). Exploring every placeholder is a travelling-salesman problem: weighted
            A* timed out (60 s) on COLD floor 7 with 25 placeholders, and the loop replans
            after most steps anyway, so the default is greedy best-first search on FF.
        explore_commit: for an ``explore`` goal, execute the plan only to its first
            placeholder, then replan; new nodes on the way do not trigger a replan. Without
            it, each replan of the whole tour (the planner's tours differ from call to call)
            sent the robot another way: on COLD floor 7 it went back and forth near its
            start for 200 actions while placeholders came and went elsewhere. With it (and
            ``explore_max_drops``) the floor-7 run explores everything: 1,067 actions, 940 m.
        explore_max_drops: for an ``explore`` goal, the mapping loop's
            ``TopologyParams.max_drops`` when its own is None: a lattice cell whose placeholder
            was dropped this many times gets none again, so that placeholders that appear and
            vanish in a cluttered room (the SLAM map around chairs and tables changes from one
            view to the next) do not hold the goal open for ever. Find goals keep every cell
            open: on the demo floor, closing cells after two drops took the robot 224 actions
            and more to the meeting room, against 94 with them open.
        confirm_look_around: [rad] before a ``find-place`` / ``find-room`` goal counts as
            reached on the robot's own recognition, the robot turns this far in place (once
            round by default) and the place's peripersonal grid and semantics are recomputed
            from the window; the goal must still hold (0: no check). A place is first
            classified from what the robot saw on its way in (the laser covers 180 degrees),
            while the DGSM was trained on complete views; on COLD floor 5 a place just inside
            the door of a large office was taken for a small office on that first view.
        door_margin_m: [m] the doors-first frontier: for a find goal of a room or place
            category the DGSM knows, with expectations on and no plan, the robot explores a
            placeholder the DGSM expects to be a doorway (P >= ``min_expectation``) instead of
            the nearest placeholder when it is at most this much farther (0: plain nearest).
            Rooms are entered through doors; along a corridor the nearest placeholder is as
            often the next corridor cell, which leads on past the doors. 5 m is half the
            perceptual window, chosen before measuring.
    """

    planner: str = DEFAULT_PLANNER
    expectations: bool = True
    method: str = "auto"
    plan_timeout_s: float = 60.0
    costs: CostModel = CostModel()
    max_steps: int = 2000
    max_distance_m: float | None = None
    max_wall_s: float | None = None
    replan_on_new_nodes: bool = True
    replan_probability_change: float = 0.3
    look_around: float = 2 * math.pi
    robot_radius: float = 0.2
    stop_margin_m: float = 0.2
    laser: object = field(default_factory=_laser_default)
    odometry_noise: object = field(default_factory=_odometry_default)
    speed: float = 0.5
    turn_rate: float = 1.0
    scan_rate: float = 10.0
    odom_rate: float = 20.0
    mapping: object = field(default_factory=_mapping_config_default)
    ask_person: bool = True
    answer_hops: int = 2
    ask_unknown_goal: bool = True
    explore_search: str | None = "let(h,ff(),lazy_greedy([h],preferred=[h]))"
    min_expectation: float = 0.5
    explore_commit: bool = True
    explore_max_drops: int | None = 2
    confirm_look_around: float = 2 * math.pi
    door_margin_m: float = 5.0

    def __post_init__(self) -> None:
        if self.method not in ("auto", "flat", "hierarchical"):
            raise InvalidInputError(f"ExploreConfig.method must be 'auto', 'flat' or 'hierarchical', got {self.method!r}")
        if int(self.max_steps) < 1:
            raise InvalidInputError(f"ExploreConfig.max_steps must be >= 1, got {self.max_steps!r}")
        for name in ("plan_timeout_s", "speed", "turn_rate", "scan_rate", "odom_rate"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InvalidInputError(f"ExploreConfig.{name} must be a finite number > 0, got {v!r}")
        if self.explore_max_drops is not None and not (isinstance(self.explore_max_drops, int)
                                                       and self.explore_max_drops >= 1):
            raise InvalidInputError(f"ExploreConfig.explore_max_drops must be an int >= 1 or None, got "
                                    f"{self.explore_max_drops!r}")
        if not (isinstance(self.door_margin_m, (int, float)) and math.isfinite(self.door_margin_m)
                and self.door_margin_m >= 0):
            raise InvalidInputError(f"ExploreConfig.door_margin_m must be finite and >= 0 [m], got {self.door_margin_m!r}")
        if not (isinstance(self.confirm_look_around, (int, float)) and math.isfinite(self.confirm_look_around)
                and self.confirm_look_around >= 0):
            raise InvalidInputError(f"ExploreConfig.confirm_look_around must be finite and >= 0 [rad], got "
                                    f"{self.confirm_look_around!r}")
        if not (isinstance(self.min_expectation, (int, float)) and 0.0 <= self.min_expectation < 1.0):
            raise InvalidInputError(f"ExploreConfig.min_expectation must be in [0, 1), got {self.min_expectation!r}")
        for name in ("max_distance_m", "max_wall_s"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise InvalidInputError(f"ExploreConfig.{name} must be > 0 or None, got {v!r}")
        for name in ("robot_radius", "stop_margin_m", "look_around"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise InvalidInputError(f"ExploreConfig.{name} must be finite and >= 0, got {v!r}")
        if not (0 < self.replan_probability_change <= 1):
            raise InvalidInputError(f"ExploreConfig.replan_probability_change must be in (0, 1], got "
                                    f"{self.replan_probability_change!r}")


@dataclass(frozen=True)
class ExploreResult:
    """The outcome of a plan-and-explore run.

    Attributes:
        status: ``"succeeded"``, ``"explored_all"`` or ``"failed"`` (:data:`STATUSES`).
        reason: why the run ended, in words.
        goal: the goal.
        distance_m: [m] the distance the robot travelled (true poses).
        steps: move / explore actions executed.
        replans: plans made after the first, one per trigger (by the planner, or the frontier
            choice when there is no plan).
        planning_s: [s] the time of each planning call (the relaxed test, the problem and the
            planner; not the writing of the problem file), in order.
        planner_calls: planning calls that ran the planner (the others were proved unsolvable
            by :func:`goal_achievable`).
        places, placeholders: counts in the final knowledge base.
        novel_places: ids of the novel places.
        ask_affordances: per novel place, ``{"place", "affordance"}`` (the IRI of its
            human-interaction affordance in the RDF view, or None) and ``"in_view"`` (the
            planning view offers ``ask-person`` there).
        asked: ``(place, answer)`` of the questions asked (answer None: the person did not know).
        failed_actions: actions that failed (the true world blocked the path, no path in the
            robot's map, the node not reached).
        trajectory: (K, 3) the SLAM poses [m, m, rad] of the processed scans.
        true_trajectory: (M, 2) the robot's true positions [m] (one per message).
        events: the log of plans, actions and answers (dicts, as written to ``plans.jsonl``).
        wall_s: [s] wall time of the run.
        kb: the final knowledge base.
        expectations: placeholder id -> category -> P, the last expectations computed.
    """

    status: str
    reason: str
    goal: Goal
    distance_m: float
    steps: int
    replans: int
    planning_s: tuple[float, ...]
    planner_calls: int
    places: int
    placeholders: int
    novel_places: tuple[int, ...]
    ask_affordances: tuple[dict, ...]
    asked: tuple[tuple[int, str | None], ...]
    failed_actions: int
    trajectory: np.ndarray
    true_trajectory: np.ndarray
    events: tuple[dict, ...]
    wall_s: float
    kb: object = None
    expectations: Mapping = field(default_factory=dict)

    @property
    def succeeded(self) -> bool:
        return self.status == "succeeded"

    def to_dict(self) -> dict:
        """The JSON summary (the keys ``dashkb explore --json`` writes, without the run's paths)."""
        ps = list(self.planning_s)
        return {
            "status": self.status,
            "reason": self.reason,
            "goal": str(self.goal),
            "distance_m": round(float(self.distance_m), 3),
            "replans": int(self.replans),
            "planning_s": {"mean": float(np.mean(ps)) if ps else None, "max": float(np.max(ps)) if ps else None,
                           "n": len(ps), "total": float(np.sum(ps)) if ps else 0.0},
            "planner_calls": int(self.planner_calls),
            "places": int(self.places),
            "placeholders": int(self.placeholders),
            "novel_places": [int(v) for v in self.novel_places],
            "ask_affordances": [dict(a) for a in self.ask_affordances],
            "asked": [{"place": int(p), "answer": a} for p, a in self.asked],
            "steps": int(self.steps),
            "failed_actions": int(self.failed_actions),
            "wall_s": round(float(self.wall_s), 3),
        }


# ---------------------------------------------------------------------------------------------
# start poses
# ---------------------------------------------------------------------------------------------

def default_start_pose(world):
    """The start pose of a run in a world: ``meta["start_pose"]`` when the world has one
    (generated and tiny worlds), else :func:`corridor_end_pose` (COLD floors).

    Raises:
        InvalidInputError: the world has neither a start pose nor a corridor (give a start).
    """
    from dashkb.perception.sensors import Pose2D

    sp = world.meta.get("start_pose") if isinstance(world.meta, dict) else None
    if sp is not None:
        return sp if isinstance(sp, Pose2D) else Pose2D(*[float(v) for v in sp])
    return corridor_end_pose(world)


def _corridor_cells(world, clearance_m: float):
    """The free cells of a world's corridor with ``clearance_m`` to the walls, on its long axis.

    Returns ``(xy (N, 2) [m], clearance (N,) [m], axis (2,), s (N,) [m])``: the cells' centres,
    their distance to the nearest non-free cell, the corridor's principal axis (a fixed sign)
    and each cell's coordinate along it about the centroid.

    Raises:
        InvalidInputError: the world has no corridor room, or no free cell in it with the clearance.
    """
    from matplotlib.path import Path as MplPath
    from scipy import ndimage

    from dashkb.perception.maps import FREE

    rooms = [r for r in world.rooms if r.code == "CR"]
    if not rooms:
        raise InvalidInputError(f"world {world.name!r} has no start pose and no corridor (CR) room: give a start "
                                f"pose (--start X Y)")
    room = max(rooms, key=lambda r: r.area)
    m = world.map
    x0, y0 = room.polygon.min(axis=0)
    x1, y1 = room.polygon.max(axis=0)
    pad = clearance_m + 2 * m.resolution
    crop = m.crop(x0 - pad, y0 - pad, x1 + pad, y1 + pad)
    dist = ndimage.distance_transform_edt(crop.cells == FREE) * crop.resolution
    rr, cc = np.nonzero(dist >= clearance_m)
    xy = crop.world_from_cell(rr, cc).reshape(-1, 2)
    inside = MplPath(room.polygon).contains_points(xy) if rr.size else np.zeros(0, dtype=bool)
    if not inside.any():
        raise InvalidInputError(f"corridor {room.id} of {world.name!r} has no free cell {clearance_m} m from the walls")
    xy, d = xy[inside], dist[rr[inside], cc[inside]]
    c = xy.mean(axis=0)
    w, v = np.linalg.eigh(np.cov((xy - c).T))
    axis = v[:, int(np.argmax(w))]
    axis = axis if (axis[0], axis[1]) > (0.0, 0.0) else -axis  # a fixed sign: deterministic
    return xy, d, axis, (xy - c) @ axis


def _pose_in_band(xy, d, axis, far, lo: float, hi: float, sign: float):
    """The cell farthest from the walls among those with ``lo <= far <= hi``, heading along
    ``-sign * axis`` (or None when the band is empty)."""
    from dashkb.perception.sensors import Pose2D

    band = (far >= lo) & (far <= hi)
    if not band.any():
        return None
    k = int(np.flatnonzero(band)[np.argmax(d[band])])
    return Pose2D(float(xy[k, 0]), float(xy[k, 1]), math.atan2(-sign * axis[1], -sign * axis[0]))


def corridor_end_pose(world, *, clearance_m: float = 0.35, end_band_m: float = 1.0):
    """The far end of a world's corridor, chosen from the map and the corridor polygon only.

    The corridor is the largest room of code ``CR``. Its free cells with at least
    ``clearance_m`` to the nearest non-free cell are projected on their principal axis (the
    corridor's long axis) about their mean (the centroid); of the two ends, the one farther from
    the centroid is chosen (ties: the end in the positive axis direction), and in the band of
    ``end_band_m`` [m] at that end, the cell farthest from the walls. The heading points back
    along the axis, into the corridor. Deterministic; it does not look at any goal.

    Raises:
        InvalidInputError: the world has no corridor room, or no free cell in it with the clearance.
    """
    xy, d, axis, s = _corridor_cells(world, clearance_m)
    sign = 1.0 if s.max() >= -s.min() else -1.0
    far = sign * s
    return _pose_in_band(xy, d, axis, far, far.max() - end_band_m, far.max(), sign)


def corridor_poses(world, n: int, *, clearance_m: float = 0.35, band_m: float = 1.0) -> list:
    """``n`` start poses spread evenly along a world's corridor, from the far end
    (:func:`corridor_end_pose`, the first) to the other end: along the long axis at ``n``
    evenly spaced positions, in a band of ``band_m`` [m] around each, the cell farthest from
    the walls; headings point from the far end towards the other. Positions whose band holds no
    cell are left out. Deterministic; it does not look at any goal.

    Raises:
        InvalidInputError: ``n < 1``, or the world has no corridor (see :func:`corridor_end_pose`).
    """
    if not (isinstance(n, int) and n >= 1):
        raise InvalidInputError(f"n must be an int >= 1, got {n!r}")
    xy, d, axis, s = _corridor_cells(world, clearance_m)
    sign = 1.0 if s.max() >= -s.min() else -1.0
    far = sign * s
    hi, lo = far.max(), far.min() + band_m
    out = []
    for t in ([0.0] if n == 1 else np.linspace(0.0, 1.0, n)):
        top = hi - t * (hi - lo)
        p = _pose_in_band(xy, d, axis, far, top - band_m, top, sign)
        if p is not None:
            out.append(p)
    return out


# ---------------------------------------------------------------------------------------------
# the simulated robot
# ---------------------------------------------------------------------------------------------

def free_prefix(path_xy: np.ndarray, true_map, *, margin_m: float = 0.2) -> tuple[np.ndarray, bool]:
    """The part of a path (K, 2) [m] a robot can drive in the true map.

    The path is sampled every half cell; at the first sample whose cell is not FREE, the
    robot stops ``margin_m`` before it (its bumper). Returns ``(prefix, blocked)``: the prefix
    (at least the start point) and whether the path was cut.

    Examples:
        >>> from dashkb.perception.maps import OccupancyMap
        >>> cells = np.zeros((10, 40), np.uint8); cells[:, 30:] = 1     # a wall at x = 3 m
        >>> pre, blocked = free_prefix(np.array([[0.5, 0.5], [3.5, 0.5]]), OccupancyMap(cells, 0.1))
        >>> blocked, pre[-1].round(2).tolist()
        (True, [2.8, 0.5])
    """
    from dashkb.perception.maps import FREE

    pts = np.asarray(path_xy, dtype=float).reshape(-1, 2)
    if len(pts) < 2:
        return pts, False
    step = 0.5 * true_map.resolution
    seg = np.diff(pts, axis=0)
    lengths = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    total = float(cum[-1])
    if total <= 0:
        return pts[:1], False
    s = np.arange(0.0, total + step, step)
    s[-1] = min(s[-1], total)
    i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    f = np.where(lengths[i] > 0, (s - cum[i]) / np.maximum(lengths[i], 1e-12), 0.0)
    samples = pts[i] + f[:, None] * seg[i]
    bad = np.flatnonzero(true_map.state_at(samples) != FREE)
    if bad.size == 0:
        return pts, False
    stop = max(0.0, float(s[bad[0]]) - margin_m)
    keep = cum < stop
    j = int(np.clip(np.searchsorted(cum, stop, side="right") - 1, 0, len(seg) - 1))
    end = pts[j] + (stop - cum[j]) / max(lengths[j], 1e-12) * seg[j] if lengths[j] > 0 else pts[j]
    prefix = np.vstack([pts[keep], end[None]])
    return prefix, True


class SimulatedRobot:
    """The simulated robot of the loop: a laser and odometry driving through the true map.

    Each drive is one :func:`~dashkb.perception.simulator.simulate_drive` call; the odometry
    is chained from drive to drive (its frame is the world's at the start and drifts by
    ``odometry_noise``, never jumping), and every drive starts with the robot's current
    heading (a stub segment of 0.1 mm), so that the filter sees one continuous motion.

    Args:
        true_map: the world's map (:class:`~dashkb.perception.maps.OccupancyMap`).
        start: the start pose (Pose2D).
        config: the loop's :class:`ExploreConfig` (laser, odometry noise, speeds, rates).
        rng: randomness of the sensors.
    """

    def __init__(self, true_map, start, config: ExploreConfig = ExploreConfig(),
                 rng: np.random.Generator | int | None = None):
        from dashkb.perception.sensors import Pose2D

        self.config = config
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        self.pose = start if isinstance(start, Pose2D) else Pose2D(*[float(v) for v in start])
        self.odom = self.pose
        self.time = 0.0
        self.distance_m = 0.0
        self.positions: list[tuple[float, float]] = [(self.pose.x, self.pose.y)]
        self.set_map(true_map)

    def set_map(self, true_map) -> None:
        """Change the true world (a door closes): later drives and scans use this map."""
        from dashkb.perception.maps import FREE
        from dashkb.perception.raycast import distance_field_from_map

        self.map = true_map
        self.field = distance_field_from_map(true_map, "obstacle")
        if true_map.state_at(np.array([[self.pose.x, self.pose.y]]))[0] != FREE:
            raise InvalidInputError(f"the robot's position ({self.pose.x:.2f}, {self.pose.y:.2f}) m is not in free "
                                    f"space of the map {true_map.name or ''}".rstrip())

    def _drive(self, waypoints: np.ndarray) -> Iterator:
        from dashkb.perception.sensors import Odometry, Pose2D
        from dashkb.perception.simulator import simulate_drive

        c = self.config
        h = self.pose.theta
        d = np.array([math.cos(h), math.sin(h)])
        p0 = np.array([self.pose.x, self.pose.y])
        wps = [p0 - _EPS * d, p0]
        for p in np.asarray(waypoints, dtype=float).reshape(-1, 2):
            if np.hypot(*(p - wps[-1])) > 1e-9:
                wps.append(p)
        wps = np.array(wps)
        leg_start = Pose2D(float(wps[0, 0]), float(wps[0, 1]), h)
        to_odom = self.odom.compose(leg_start.inverse())
        stream = simulate_drive(self.map, wps, laser=c.laser, odometry_noise=c.odometry_noise, speed=c.speed,
                                scan_rate=c.scan_rate, odom_rate=c.odom_rate, turn_rate=c.turn_rate,
                                rng=self.rng, field=self.field, start_time=self.time + 1.0 / c.odom_rate)
        for msg in stream:
            if isinstance(msg, Odometry):
                msg = Odometry(msg.timestamp, to_odom.compose(msg.pose), reference_pose=msg.reference_pose)
                self.odom = msg.pose
            ref = msg.reference_pose
            if ref is not None:
                step = math.hypot(ref.x - self.pose.x, ref.y - self.pose.y)
                if step > 0:
                    self.distance_m += step
                    self.positions.append((ref.x, ref.y))
                self.pose = ref
            self.time = msg.timestamp
            yield msg

    def turn(self, angle: float) -> Iterator:
        """Turn in place by ``angle`` [rad] (counter-clockwise), in quarter turns at most; yields
        the messages."""
        n = max(1, int(math.ceil(abs(angle) / (math.pi / 2) - 1e-9)))
        step = angle / n
        p = np.array([self.pose.x, self.pose.y])
        pts = []
        h = self.pose.theta
        for k in range(1, n + 1):
            a = h + k * step
            p = p + _EPS * np.array([math.cos(a), math.sin(a)])
            pts.append(p)
        return self._drive(np.array(pts))

    def follow(self, path_xy: np.ndarray) -> tuple[Iterator, bool]:
        """Drive a path (K, 2) [m] in the true world, cut where the true map blocks it
        (:func:`free_prefix`). Returns ``(messages, blocked)``."""
        prefix, blocked = free_prefix(path_xy, self.map, margin_m=self.config.stop_margin_m)
        return self._drive(prefix[1:] if len(prefix) > 1 else prefix), blocked


# ---------------------------------------------------------------------------------------------
# knowledge for the planner
# ---------------------------------------------------------------------------------------------

def expectations_from_window(model, window, points: Mapping[int, Iterable[float]], classes, *,
                             temperature: float = 1.0) -> dict:
    """The categories the DGSM expects at points of the perceptual window (placeholders).

    Each point's polar grid is computed in the window
    (:func:`~dashkb.perception.polar.polar_grid_from_occupancy_map`, visibility on, heading 0,
    as for places), and the DGSM's posterior is taken with the UNKNOWN cells marginalised
    (``mask = cells == UNKNOWN``) and tempered by ``temperature`` (the default models' is fitted
    on their training places, ``info["temperature"]``: the DGSM's own posterior is nearly
    one-hot, so that an expectation would be 0 or 1 and the planner's ``-log P`` costs meaningless).

    Args:
        model: a fitted DGSM (``predict_proba(grids, mask=, temperature=)``).
        window: the perceptual window (OccupancyMap).
        points: node id -> (x, y) [m].
        classes: the category key of each of the model's columns.
        temperature: T > 0 of temperature scaling (1: the model's own posterior).

    Returns:
        node id -> (category key -> P).
    """
    from dashkb.perception.maps import UNKNOWN
    from dashkb.perception.polar import polar_grid_from_occupancy_map
    from dashkb.perception.sensors import Pose2D

    ids = [int(k) for k in points]
    if not ids:
        return {}
    grids = np.stack([polar_grid_from_occupancy_map(window, Pose2D(float(x), float(y), 0.0)).cells
                      for x, y in (tuple(points[k]) for k in ids)])
    proba = np.asarray(model.predict_proba(grids, mask=grids == UNKNOWN, temperature=temperature), dtype=float)
    keys = [category_key(str(c)) for c in classes]
    out = {}
    for n, row in zip(ids, proba):
        row = np.clip(row, 0.0, 1.0)
        s = row.sum()
        if s > 1.0:
            row = row / s
        out[n] = {k: float(p) for k, p in zip(keys, row)}
    return out


def _room_of(rooms, place: int):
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
        r = _room_of(rooms, p)
        if r is not None:
            out.update(r.places)
        frontier = {p}
        for _ in range(max(0, int(hops))):
            frontier = {q for f in frontier for q in nbrs.get(f, ())} - out
            out.update(frontier)
    return out


def loop_view(kb, goal: str | Goal, *, expectations: Mapping | None = None, blocked: Iterable = (),
              asked: Mapping[int, str | None] | None = None, ask_person: bool = True,
              rooms=None, answer_hops: int = 2, ask_all: bool = False) -> PlanningView:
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
            from dashkb.planning.view import default_novel_answers

            changes["novel_answers"] = default_novel_answers()
    elif view.novel:
        if not ask_person:
            changes["novel"] = frozenset()
        elif asked:
            gone = answered_places(view, asked, rooms, hops=answer_hops)
            changes["novel"] = frozenset(v for v in view.novel if v not in gone)
    view = replace(view, **changes) if changes else view
    reach = view.reachable()
    if len(reach) < view.n_nodes:  # plan on the robot's connected part (unreachable goals make no plan)
        from dashkb.planning.view import restrict_view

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
    r = _room_of(kb.rooms() if rooms is None else rooms, here)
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
    if any(v in reach for v in view.novel) and view.novel_answers.get(c, 0.0) >= minp:
        return True
    if assume and any(h in reach and d.get(c, 0.0) >= minp for h, d in view.expectations.items()):
        return True
    if goal.kind == "find-place":
        return any(p in reach and p not in view.novel and d.get(c, 0.0) >= mink for p, d in view.categories.items())
    return any(r.categories.get(c, 0.0) >= mink and any(p in reach for p in r.places) for r in view.rooms)


def nearest_placeholder_steps(view: PlanningView, costs: CostModel = CostModel(), *,
                              avoid: Iterable[int] = (), prefer: Iterable[int] = (),
                              prefer_margin_m: float = 0.0) -> list[PlanStep]:
    """Plain frontier exploration: the moves to the nearest reachable placeholder (shortest
    path length [m] over known paths, through places only), ending with its ``explore``; []
    when no placeholder is reachable.

    ``avoid``: places whose placeholders are explored only when no other placeholder is
    reachable (the loop's room-aware frontier, :func:`closed_room_places`). ``prefer``:
    placeholders taken instead of the nearest one when at most ``prefer_margin_m`` [m] farther
    (the loop's doors-first frontier); ties go to the smaller node id.

    Examples:
        >>> from dashkb.planning.view import planning_view
        >>> v = planning_view(places={0: (0, 0), 1: (0.8, 0)}, placeholders={2: (1.6, 0), 3: (0, 2.4)},
        ...                   paths=[(0, 1, 1.0), (1, 2, 0.9), (0, 3, 0.9)], robot=0)
        >>> [str(s) for s in nearest_placeholder_steps(v)]
        ['(move n0 n1)', '(explore n1 n2)']
        >>> [str(s) for s in nearest_placeholder_steps(v, prefer=[3], prefer_margin_m=1.0)]
        ['(explore n0 n3)']
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    if view.n_placeholders == 0 or view.n_paths == 0:
        return []
    margin = float(prefer_margin_m)
    if not (math.isfinite(margin) and margin >= 0):
        raise InvalidInputError(f"prefer_margin_m must be finite and >= 0 [m], got {prefer_margin_m!r}")
    n = view.n_nodes
    ph = view.placeholder
    ei = np.searchsorted(view.nodes, view.edges[:, 0])
    ej = np.searchsorted(view.nodes, view.edges[:, 1])
    length = np.maximum(view.length_m, 1e-6)
    pp = ~ph[ei] & ~ph[ej]
    adj = coo_matrix((length[pp], (ei[pp], ej[pp])), shape=(n, n)).tocsr()
    start = view.index(view.robot)
    dist, pred = dijkstra(adj, directed=False, indices=start, return_predecessors=True)
    avoid = {int(v) for v in avoid}
    prefer = {int(v) for v in prefer}
    # every reachable (distance, placeholder, through place), placeholder by placeholder its shortest
    reach: dict[int, tuple[float, int]] = {}
    for a, b, d in zip(ei.tolist(), ej.tolist(), length.tolist()):
        if ph[a] == ph[b]:
            continue
        q, h = (b, a) if ph[a] else (a, b)
        tot = float(dist[q] + d)
        hid = int(view.nodes[h])
        if np.isfinite(tot) and (hid not in reach or (tot, q) < reach[hid]):
            reach[hid] = (tot, q)

    def _best(ids):
        return min(((reach[h][0], h) for h in ids), default=None)

    best = None
    for skip in ((True, False) if avoid else (False,)):
        cands = [h for h, (_, q) in reach.items() if not (skip and int(view.nodes[q]) in avoid)]
        best = _best(cands)
        if best is not None:
            liked = _best([h for h in cands if h in prefer])
            if liked is not None and liked[0] <= best[0] + margin:
                best = liked
            break
    if best is None:
        return []
    h = best[1]
    q = reach[h][1]
    chain = [q]
    while chain[-1] != start:
        chain.append(int(pred[chain[-1]]))
    nodes = [int(view.nodes[i]) for i in chain[::-1]] + [h]
    cost_of = {}
    for (a, b), p, ln in zip(view.edges.tolist(), view.probability.tolist(), view.length_m.tolist()):
        cost_of[(a, b)] = cost_of[(b, a)] = costs.path(p, ln)
    steps = []
    for a, b in zip(nodes[:-1], nodes[1:]):
        act = "explore" if b == h else "move"
        steps.append(PlanStep(act, (node_name(a), node_name(b)), int(cost_of.get((a, b), 0)), a, b, b))
    return steps


#: Categories that connect rooms: their places' placeholders lead on to other rooms.
CONNECTOR_CATEGORIES = frozenset({"corridor", "doorway"})


def closed_room_places(view: PlanningView, category: str, *, min_probability: float = 0.5,
                       connectors: Iterable[str] = CONNECTOR_CATEGORIES, novel_closed: bool = False) -> set[int]:
    """The places of rooms that cannot be of ``category``: rooms of the semantic layer that are
    not novel and whose most likely category is another room category (not a connector such
    as a corridor or a doorway) with probability at least ``min_probability``; with
    ``novel_closed`` (for a category the DGSM knows: a novel room is of none of them), the
    novel rooms too.

    The loop's room-aware frontier explores their placeholders last: a room the robot already
    recognises as a large office (or as none of the known categories) extends into more of
    the same, not into a room of the goal's category; the corridors and doorways lead on.

    Examples:
        >>> from dashkb.planning.view import RoomFacts, planning_view
        >>> v = planning_view(places={0: (0, 0), 1: (0.8, 0), 2: (1.6, 0)}, paths=[(0, 1, 1.0), (1, 2, 1.0)], robot=0,
        ...                   rooms=[RoomFacts(0, (0, 1), {"large_office": 0.9}), RoomFacts(2, (2,), {"corridor": 0.8})])
        >>> sorted(closed_room_places(v, "meeting_room"))
        [0, 1]
    """
    conn = set(connectors) | {category}
    out: set[int] = set()
    for r in view.rooms:
        if r.novel:
            if novel_closed:
                out.update(int(v) for v in r.places)
            continue
        if not r.categories:
            continue
        top, p = max(r.categories.items(), key=lambda kv: kv[1])
        if top not in conn and p >= min_probability:
            out.update(int(v) for v in r.places)
    return out


@dataclass(frozen=True)
class _Snapshot:
    kinds: dict
    paths: dict
    semantics: dict


def _snapshot(kb) -> _Snapshot:
    g = kb.topology.graph
    sem = kb.semantics
    kinds = {int(n): d["kind"] for n, d in g.nodes(data=True)}
    paths = {(min(a, b), max(a, b)): float(d["probability"]) for a, b, d in g.edges(data=True)}
    tops = {}
    for p in sem.places():
        s = sem.get(p)
        tops[int(p)] = (int(np.argmax(s.probabilities)), bool(s.novel))
    return _Snapshot(kinds, paths, tops)


def kb_changes(before: _Snapshot, kb, remaining: Iterable[PlanStep] = (), *, target: int | None = None,
               probability_change: float = 0.3, new_nodes: bool = True) -> list[str]:
    """What changed in the knowledge base since a snapshot that matters to a plan (see the
    module docstring); [] when nothing did. ``target`` is the node the last action went to
    (its promotion from placeholder to place is expected). Paths count when the remaining
    plan uses them (a path removed elsewhere leaves the plan as good as it was)."""
    after = _snapshot(kb)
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
    if sem_changed:
        out.append(f"semantics of plan places changed: {', '.join(node_name(n) for n in sorted(sem_changed))}")
    return out


def person_answer(world, xy) -> str | None:
    """What the simulated person says a place is: the category of the world's room annotation
    at a true position (x, y) [m], as the planner names it: the DGSM class key for a known
    class (``small_office`` for ``1PO``), else its label as a category key (``meeting_room``
    for ``MR``); None where no room is annotated or the code is not in the ontology."""
    from dashkb.tbox.ontology import categories

    room = world.room_at(np.asarray(xy, dtype=float).reshape(1, 2))[0]
    if room is None:
        return None
    cat = categories().get(room.code)
    if cat is None:
        return None
    return cat.dgsm_class if cat.dgsm_class is not None else category_key(cat.label)


# ---------------------------------------------------------------------------------------------
# the loop
# ---------------------------------------------------------------------------------------------

class ExploreLoop:
    """One plan-and-explore run (see the module docstring).

    Args:
        world: the :class:`~dashkb.perception.world.World` (its map is the true map).
        goal: the goal (``at:PLACE``, ``find-place:CAT``, ``find-room:CAT``, ``explore``, ``ask``).
        model: a fitted DGSM.
        start: the start pose (Pose2D or (x, y[, theta])); default :func:`default_start_pose`.
        config: the loop's parameters.
        rng: randomness of the sensors and the particle filter.
        novelty_threshold: see :class:`~dashkb.abox.mapping.Mapper`.
        temperature: temperature scaling of the expected categories at placeholders (see
            :func:`expectations_from_window`; the default models' ``info["temperature"]``).
        kb_id: the knowledge base's id.
        pddl_dir: write every problem given to the planner there (``NNN-problem.pddl``, the
            domain files beside them).
        log_path: append every event to this JSON-lines file.
        before_action: called as ``before_action(loop, step)`` before each move or
            exploration (tests close doors with :meth:`set_true_map`).
        progress: show a progress bar on stderr.
        observers: callables, each called as ``observer(event, loop)`` with every event (the
            dict logged to ``log_path``), in order (e.g. :class:`~dashkb.planning.recording.LoopTap`,
            which records or streams the run).
    """

    def __init__(self, world, goal: str | Goal, model, *, start=None, config: ExploreConfig = ExploreConfig(),
                 rng: np.random.Generator | int | None = 0, novelty_threshold: float | None = None,
                 temperature: float = 1.0, kb_id: str = "explore", pddl_dir: str | os.PathLike | None = None,
                 log_path: str | os.PathLike | None = None,
                 before_action: Callable[[ExploreLoop, PlanStep], None] | None = None, progress: bool = False,
                 observers: Iterable[Callable[[dict, ExploreLoop], None]] = ()):
        from dashkb.abox.mapping import Mapper
        from dashkb.perception.sensors import Pose2D

        if not isinstance(config, ExploreConfig):
            raise InvalidInputError(f"config must be an ExploreConfig, got {type(config).__name__}")
        self.world = world
        self.goal = parse_goal(goal)
        self.model = model
        self.config = config
        if not (isinstance(temperature, (int, float)) and math.isfinite(temperature) and temperature > 0):
            raise InvalidInputError(f"temperature must be a finite number > 0, got {temperature!r}")
        self.temperature = float(temperature)
        g = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        if start is None:
            start = default_start_pose(world)
        elif not isinstance(start, Pose2D):
            v = [float(x) for x in start]
            if len(v) not in (2, 3):
                raise InvalidInputError(f"start must be (x, y) or (x, y, theta), got {start!r}")
            start = Pose2D(*v) if len(v) == 3 else Pose2D(v[0], v[1], 0.0)
        self.start = start
        self.robot = SimulatedRobot(world.map, start, config, rng=g.integers(2**63))
        mapping = config.mapping
        if self.goal.kind == "explore" and mapping.topology.max_drops is None and config.explore_max_drops is not None:
            mapping = replace(mapping, topology=replace(mapping.topology, max_drops=config.explore_max_drops))
        self.mapper = Mapper(model, config=mapping, kb_id=kb_id, rng=int(g.integers(2**31)),
                             novelty_threshold=novelty_threshold)
        self.pddl_dir = Path(pddl_dir) if pddl_dir is not None else None
        self.log_path = Path(log_path) if log_path is not None else None
        self.before_action = before_action
        self.progress = progress
        self.observers = list(observers)
        self.expectations: dict[int, dict[str, float]] = {}
        self.blocked: set[tuple[int, int]] = set()
        self.attempts: dict[tuple[int, int], int] = {}
        self.asked: dict[int, str | None] = {}
        self.events: list[dict] = []
        self.planning_s: list[float] = []
        self.planner_calls = 0
        self.plans = 0
        self.steps = 0
        self.failed_actions = 0
        self.plan_steps: list[PlanStep] = []
        self.plan_source = ""
        self._t0 = time.perf_counter()
        self._stuck = 0
        self._recent: list[int] = []
        self._confirmed: set[int] = set()
        self._log_file = None
        self._domains_written: set[str] = set()

    # -- set-up and helpers ------------------------------------------------------------------
    @property
    def kb(self):
        return self.mapper.kb

    def set_true_map(self, true_map) -> None:
        """Change the true world from now on (e.g. a door closes); the robot's map does not know."""
        self.robot.set_map(true_map)
        self._event({"event": "world_changed", "map": true_map.name})

    def _event(self, ev: dict) -> None:
        ev = {"t": round(time.perf_counter() - self._t0, 3), **ev}
        self.events.append(ev)
        if self.log_path is not None:
            if self._log_file is None:
                self.log_path.parent.mkdir(parents=True, exist_ok=True)
                self._log_file = open(self.log_path, "w", encoding="utf-8")  # noqa: SIM115 - closed in run()
            self._log_file.write(json.dumps(ev, default=json_default) + "\n")
            self._log_file.flush()
        for observer in self.observers:
            observer(ev, self)

    def _feed(self, messages) -> int:
        n = 0
        for msg in messages:
            if self.mapper.feed(msg) is not None:
                n += 1
        return n

    def _classes(self):
        return self.mapper.classes

    def _update_expectations(self) -> None:
        kb = self.kb
        g = kb.topology.graph
        holders = {n: d["xy"] for n, d in g.nodes(data=True) if d["kind"] == "placeholder"}
        self.expectations = {k: v for k, v in self.expectations.items() if k in holders}
        if not self.config.expectations or self.mapper.layer is None:
            return
        # the planner reads expectations for find goals of a category the DGSM knows only
        if not self._known_find_goal():
            return
        new = self._window_expectations(holders)
        lo = self.config.min_expectation
        self.expectations.update({n: {k: p for k, p in d.items() if p >= lo} for n, d in new.items()})

    def _window_expectations(self, holders: Mapping[int, tuple]) -> dict:
        """The calibrated expectations (node -> category key -> P, before
        ``min_expectation``) at the placeholders inside the current perceptual window."""
        window = self.mapper.layer.window
        x0, x1, y0, y1 = window.extent
        inside = {n: xy for n, xy in holders.items() if x0 <= xy[0] <= x1 and y0 <= xy[1] <= y1}
        return expectations_from_window(self.model, window, inside, self._classes(), temperature=self.temperature)

    def _view(self, rooms=None) -> PlanningView:
        return loop_view(self.kb, self.goal, expectations=self.expectations if self.config.expectations else {},
                         blocked=self.blocked, asked=self.asked, ask_person=self.config.ask_person, rooms=rooms,
                         answer_hops=self.config.answer_hops, ask_all=self._ask_all())

    def _known_find_goal(self) -> bool:
        """Whether the goal is a find goal of a category the DGSM knows."""
        return self.goal.kind in ("find-place", "find-room") and not self._goal_unknown_to_model()

    def _goal_unknown_to_model(self) -> bool:
        """Whether the goal is a find goal of a category the DGSM does not know."""
        return (self.goal.kind in ("find-place", "find-room")
                and self.goal.category not in {category_key(str(k)) for k in self._classes()})

    def _committing(self) -> bool:
        """Whether plans are cut after their first placeholder (an explore goal)."""
        return self.config.explore_commit and self.goal.kind == "explore"

    def _ask_all(self) -> bool:
        return bool(self.config.ask_unknown_goal and self.config.ask_person and self._goal_unknown_to_model())

    def _limits(self) -> str | None:
        c = self.config
        if self.steps >= c.max_steps:
            return f"step limit: {self.steps} actions executed (max_steps={c.max_steps})"
        if c.max_distance_m is not None and self.robot.distance_m >= c.max_distance_m:
            return f"distance limit: {self.robot.distance_m:.1f} m travelled (max_distance_m={c.max_distance_m:g})"
        if c.max_wall_s is not None and time.perf_counter() - self._t0 >= c.max_wall_s:
            return f"time limit: {time.perf_counter() - self._t0:.0f} s (max_wall_s={c.max_wall_s:g})"
        return None

    def _write_problem(self, view: PlanningView, res: PlanResult | None, hierarchical: bool) -> str | None:
        if self.pddl_dir is None:
            return None
        from dashkb.perception.io import atomic_write_text
        from dashkb.planning.problems import domain_path, pddl_from_facts, pddl_problem_text

        self.pddl_dir.mkdir(parents=True, exist_ok=True)
        for level in (("places", "rooms") if hierarchical else ("places",)):
            if level not in self._domains_written:
                shutil.copyfile(domain_path(level), self.pddl_dir / f"domain-{level}.pddl")
                self._domains_written.add(level)
        k = self.planner_calls
        name = f"{k:03d}-problem.pddl"
        text = res.pddl if (res is not None and res.pddl) else pddl_problem_text(
            view, self.goal, self.config.costs, assume=self.config.expectations)
        atomic_write_text(self.pddl_dir / name, text)
        if hierarchical:
            from dashkb.planning.hierarchy import room_facts, room_graph_from_view

            try:
                rf = room_facts(view, room_graph_from_view(view, self.config.costs), self.goal, self.config.costs,
                                assume=self.config.expectations)
                atomic_write_text(self.pddl_dir / f"{k:03d}-rooms-problem.pddl", pddl_from_facts(rf))
            except InvalidInputError:
                pass
        return name

    # -- planning ----------------------------------------------------------------------------
    def _plan(self, view: PlanningView, why: list[str]) -> str | None:
        """Plan (or choose a frontier); set ``plan_steps``. Returns a failure reason or None."""
        from dashkb.planning.hierarchy import HIERARCHY_MIN_NODES, solve_hierarchical
        from dashkb.planning.solve import solve_flat

        c = self.config
        self.plans += 1
        t0 = time.perf_counter()
        ev: dict = {"event": "plan", "index": self.plans - 1, "step": self.steps, "why": why,
                    "nodes": view.n_nodes, "places": view.n_places, "placeholders": view.n_placeholders,
                    "robot": view.robot}
        if self.goal.node is not None and self.goal.node not in view:
            self.planning_s.append(time.perf_counter() - t0)
            ev.update(status="unsolvable", source="none", reason=f"node {self.goal.node} is not in the knowledge base")
            self._event(ev)
            return f"the goal {self.goal} names node {self.goal.node}, which the knowledge base does not hold"
        res = None
        search = c.explore_search if (self.goal.kind == "explore" and c.planner == "fast-downward") else None
        if goal_achievable(view, self.goal, c.costs, assume=c.expectations):
            method = c.method
            if method == "auto":
                method = "hierarchical" if view.n_nodes >= HIERARCHY_MIN_NODES else "flat"
            if method == "hierarchical":
                res = solve_hierarchical(view, self.goal, planner=c.planner, timeout=c.plan_timeout_s,
                                         costs=c.costs, assume=c.expectations, validate=False, max_segments=1,
                                         search=search)
            else:
                res = solve_flat(view, self.goal, planner=c.planner, timeout=c.plan_timeout_s, costs=c.costs,
                                 assume=c.expectations, validate=False, keep_pddl=self.pddl_dir is not None,
                                 search=search)
            self.planner_calls += 1
            dt = time.perf_counter() - t0
            ev["method"] = method
            ev["problem"] = self._write_problem(view, res, method == "hierarchical")
        else:
            dt = time.perf_counter() - t0
        self.planning_s.append(dt)
        ev["planning_s"] = round(dt, 4)
        if res is not None:
            ev.update(status=res.status.value, planner=res.planner, reason=res.reason, cost=res.cost,
                      actions=list(res.actions), assumptions=[list(a) for a in res.assumptions],
                      asked=[list(a) for a in res.asked], timings={k: round(v, 4) for k, v in res.timings.items()})
            if res.status in (PlanStatus.PLANNER_NOT_INSTALLED, PlanStatus.ERROR):
                ev["source"] = "none"
                self._event(ev)
                return f"planner {c.planner}: {res.status.value}: {res.reason}"
            if res.solved:
                steps = list(res.steps)
                if self._committing():
                    first = next((i for i, st in enumerate(steps) if st.action == "explore"), None)
                    if first is not None and first + 1 < len(steps):
                        ev["committed"] = first + 1
                        steps = steps[:first + 1]
                if res.unrefined:
                    ev["unrefined"] = [str(s) for s in res.unrefined]
                ev["source"] = "planner"
                self.plan_steps = steps
                self.plan_source = "planner"
                self._event(ev)
                return None
        else:
            ev.update(status="unsolvable", reason="no action reachable achieves the goal (relaxed test)",
                      source="relaxed")
        # no plan: frontier exploration; room-aware (recognised rooms of other categories last)
        # when the goal's category is one the DGSM does not know and expectations are on
        avoid: set[int] = set()
        if c.expectations and self._known_find_goal():
            avoid = closed_room_places(view, self.goal.category, novel_closed=True)
            ev["avoided_places"] = len(avoid)
        elif c.expectations and self._goal_unknown_to_model():
            # rooms the DGSM recognises as another category; when the robot asks anywhere, only
            # what a person named (the DGSM may take a room of the goal for a known one)
            avoid = set() if self._ask_all() else closed_room_places(view, self.goal.category)
            # a person named another room category (not a connector: corridors lead on to rooms)
            named = [q for q, a in self.asked.items()
                     if a is not None and a != self.goal.category and a not in CONNECTOR_CATEGORIES]
            avoid |= answered_places(view, named, view.rooms, hops=c.answer_hops)
            ev["avoided_places"] = len(avoid)
        prefer = self._door_placeholders() if c.door_margin_m > 0 else set()
        if prefer:
            ev["door_placeholders"] = len(prefer)
        steps = nearest_placeholder_steps(view, c.costs, avoid=avoid, prefer=prefer, prefer_margin_m=c.door_margin_m)
        ev["frontier"] = [str(s) for s in steps]
        ev["source"] = "frontier" if steps else "none"
        self.plan_steps = steps
        self.plan_source = "frontier"
        self._event(ev)
        return None

    # -- acting ------------------------------------------------------------------------------
    def _grid_path(self, aims: list[np.ndarray]) -> tuple[np.ndarray | None, bool]:
        """A path in the robot's own map (the SLAM map around it, UNKNOWN blocked), from its
        estimated pose to the first of the points [m] it reaches, with the robot's radius,
        else with half of it. Returns ``(path, stuck)``: the path or None, and whether the
        robot is stuck: its own position lacks the clearance at both radii and no traversable
        cell lies within ``ESCAPE_M`` (when one does, the path starts with the straight step to
        it; the true world still checks that step). A robot that can get clear but finds no
        way to the points is not stuck: the way, not its position, is the problem. When no
        point has the clearance itself, the path ends at the clear cell nearest to the first
        point, at most the topological layer's snap distance from it
        (:attr:`~dashkb.abox.placement.PlacementParams.snap_radius_m`), as the layer's
        navigability reaches a node whose point lies in a wall's clearance.
        """
        from dashkb.perception.occupancy import occupancy_map_from_log_odds
        from dashkb.perception.simulator import grid_path, path_grid_from_map

        pose = self.mapper.slam.best_pose()
        a = np.array([pose.x, pose.y])
        pts = np.vstack([a[None]] + [np.asarray(p, dtype=float)[None] for p in aims])
        lo = pts.min(axis=0) - 2.0
        hi = pts.max(axis=0) + 2.0
        own = occupancy_map_from_log_odds(self.mapper.slam.best_crop(lo[0], lo[1], hi[0], hi[1]), name="slam")
        snap = self.mapper.config.topology.placement.snap_radius_m
        stuck = True
        for radius in (self.config.robot_radius, 0.5 * self.config.robot_radius):
            pg = path_grid_from_map(own, robot_radius=radius, resolution=0.1)
            start, prefix = a, None
            s = pg.node_at(a)
            if s < 0:
                s = pg.nearest_node(a, ESCAPE_M)
                if s < 0:
                    continue
                start, prefix = pg.centres([s])[0], a
            stuck = False
            goals = list(aims)
            if all(pg.node_at(p) < 0 for p in aims):
                # the clear cell nearest to the node, as the layer's navigability snaps to it
                near = pg.nearest_node(aims[0], snap, component=int(pg.component[s])) if snap > 0 else -1
                goals = [pg.centres([near])[0]] if near >= 0 else []
            for goal_xy in goals:
                try:
                    path = grid_path(pg, start, goal_xy)
                except NoPathError:
                    continue
                return (np.vstack([prefix[None], path]) if prefix is not None else path), stuck
        return None, stuck

    def _door_placeholders(self) -> set[int]:
        """The placeholders whose expected category is a doorway (the doors-first frontier; the
        loop holds expectations only for a find goal of a category the DGSM knows, with
        expectations on), unless the goal is a connector itself."""
        if self.goal.category in CONNECTOR_CATEGORIES:
            return set()
        return {int(n) for n, d in self.expectations.items() if d and max(d, key=d.get) == "doorway"}

    def _confirm_needed(self) -> bool:
        """Whether a find goal that holds here rests on a recognition not yet confirmed by a
        look around (``ExploreConfig.confirm_look_around``; a person's answer needs none)."""
        here = self.kb.topology.current_place
        return (self.config.confirm_look_around > 0 and self.goal.kind in ("find-place", "find-room")
                and here is not None and here not in self._confirmed and self.asked.get(here) != self.goal.category)

    def _confirm(self) -> bool:
        """Look around at the current place (one turn of ``confirm_look_around``), recompute its
        grid and semantics from the window, and log a ``confirm`` event. Returns whether the
        goal still holds."""
        kb = self.kb
        here = int(kb.topology.current_place)
        before = kb.semantics.top_class(here) if kb.semantics.get(here) is not None else None
        self._feed(self.robot.turn(self.config.confirm_look_around))
        here2 = kb.topology.current_place
        self._confirmed.add(here)
        if here2 is not None:
            self._confirmed.add(int(here2))
            self._refresh_place(int(here2))
        rooms = kb.rooms()
        holds = goal_holds(kb, self.goal, self._view(rooms), asked=self.asked, rooms=rooms)
        after = kb.semantics.top_class(here2) if here2 is not None and kb.semantics.get(here2) is not None else None
        self._event({"event": "confirm", "step": self.steps, "place": here, "before": before, "after": after,
                     "holds": bool(holds)})
        return holds

    def _refresh_place(self, place: int) -> None:
        """Recompute a place's peripersonal grid and semantics from the current window (as the
        mapping loop computes them, :class:`~dashkb.abox.mapping.Mapper`). Used for the start
        place after the look-around: the mapping loop made it from the first scan, when half
        of the robot's surroundings were still unseen."""
        if self.mapper.layer is None or place not in self.kb.topology.graph:
            return
        self.mapper.anchor_places([place])

    def _settle(self) -> None:
        """At the end of a drive, make the mapping loop see where the robot stopped: the filter
        processes a scan only after ``linear_update`` of travel or ``angular_update`` of
        turning, so when the last processed pose is more than 5 cm behind, the robot turns in
        place by ``angular_update`` + 0.15 rad (it looks about on arrival)."""
        slam = self.mapper.slam
        if not self.mapper.trajectory:
            return
        last = self.mapper.trajectory[-1]
        now = slam.best_pose()
        if math.hypot(now.x - last[0], now.y - last[1]) > 0.05:
            self._feed(self.robot.turn(max(slam.config.angular_update, 1e-3) + 0.15))

    def _move(self, step: PlanStep) -> str:
        """Drive to a step's target. Returns the outcome: ``ok``, ``blocked`` (by the true
        world), ``no_path`` (in the robot's map), ``stuck`` (no clearance around the robot in
        its map and no cell with it near), ``not_reached``, ``gone``."""
        from dashkb.perception.sensors import Pose2D

        kb = self.kb
        g = kb.topology.graph
        if step.target not in g:
            return "gone"
        target = np.array(g.nodes[step.target]["xy"], dtype=float)
        # aim a little inside the node's lattice cell (towards its lattice point), so that a
        # few centimetres of localisation error do not land the robot in the next cell; the
        # node itself when the robot's map has no way to that point
        lattice_point = kb.topology.lattice.point_of([g.nodes[step.target]["lattice"]])[0]
        off = lattice_point - target
        dist = float(np.hypot(*off))
        aims = [target + min(0.15, dist) * off / dist, target] if dist > 1e-9 else [target]
        path, stuck = self._grid_path(aims)
        if path is None:
            return "stuck" if stuck else "no_path"
        est = self.mapper.slam.best_pose()
        true = self.robot.pose
        # the path relative to where the robot believes it is, driven from where it truly is
        rel = Pose2D(est.x, est.y, est.theta).inverse().transform_points(path)
        true_path = Pose2D(true.x, true.y, true.theta).transform_points(rel)
        msgs, blocked = self.robot.follow(true_path)
        self._feed(msgs)
        self._settle()
        if blocked:
            return "blocked"
        here = kb.topology.current_place
        return "ok" if here == step.target else "not_reached"

    def _ask(self, step: PlanStep) -> str | None:
        answer = person_answer(self.world, (self.robot.pose.x, self.robot.pose.y))
        place = self.kb.topology.current_place
        self.asked[int(place if place is not None else step.node)] = answer
        self._event({"event": "ask", "step": self.steps, "place": place, "planned_place": step.node,
                     "hoping_for": step.category, "answer": answer})
        return answer

    # -- the run -----------------------------------------------------------------------------
    def _finish(self, status: str, reason: str, bar) -> ExploreResult:
        kb = self.kb
        kb.flush()
        novel = sorted(int(p) for p in kb.semantics.places() if kb.semantics.get(p).novel
                       and kb.topology.graph.nodes[p]["kind"] == "place")
        aff = {}
        try:
            for row in kb.novel_places().to_dicts():
                aff[int(row["place"])] = row.get("affordance")
        except Exception:  # noqa: BLE001 - the report must not fail on a query
            aff = {}
        view = None
        try:
            view = planning_view_from_kb(kb)
        except InvalidInputError:
            pass
        affordances = tuple({"place": p, "affordance": (str(aff[p]) if aff.get(p) is not None else None),
                             "in_view": bool(view is not None and p in view.novel and view.novel_answers)}
                            for p in novel)
        kb.set_metadata("explore", {"goal": str(self.goal), "status": status, "reason": reason,
                                    "asked": {str(k): v for k, v in self.asked.items()},
                                    "blocked": [list(e) for e in sorted(self.blocked)]})
        kb.set_metadata("expectations", {str(k): v for k, v in self.expectations.items()})
        ev = {"event": "end", "status": status, "reason": reason, "steps": self.steps,
              "distance_m": round(self.robot.distance_m, 3), "plans": self.plans, "replans": max(0, self.plans - 1)}
        self._event(ev)
        if bar is not None:
            bar.close()
        if self._log_file is not None:
            self._log_file.close()
            self._log_file = None
        traj = np.array(self.mapper.trajectory).reshape(-1, 3)
        return ExploreResult(
            status=status, reason=reason, goal=self.goal, distance_m=float(self.robot.distance_m), steps=self.steps,
            replans=max(0, self.plans - 1), planning_s=tuple(self.planning_s), planner_calls=self.planner_calls,
            places=len(kb.topology.places()), placeholders=len(kb.topology.placeholders()),
            novel_places=tuple(novel), ask_affordances=affordances, asked=tuple(self.asked.items()),
            failed_actions=self.failed_actions, trajectory=traj,
            true_trajectory=np.array(self.robot.positions, dtype=float).reshape(-1, 2), events=tuple(self.events),
            wall_s=time.perf_counter() - self._t0, kb=kb, expectations=dict(self.expectations))

    def run(self) -> ExploreResult:
        """Run the loop to its end and return the result (expected outcomes are statuses)."""
        from tqdm import tqdm

        c = self.config
        self._t0 = time.perf_counter()
        bar = tqdm(total=c.max_steps, unit="action", desc=f"explore {self.goal}",
                   disable=None if self.progress else True, leave=False)
        try:
            return self._run(bar)
        finally:
            if self._log_file is not None:
                self._log_file.close()
                self._log_file = None

    def _run(self, bar) -> ExploreResult:
        c = self.config
        self._event({"event": "start", "world": self.world.name, "goal": str(self.goal),
                     "start": list(self.start.as_tuple()), "planner": c.planner, "expectations": c.expectations})
        self._feed(self.robot.turn(c.look_around) if c.look_around > 0 else self.robot.turn(1e-3))
        if self.kb is None or self.kb.topology.current_place is None:
            return self._finish("failed", "the mapping loop made no place at the start (no scan processed)", bar)
        self._refresh_place(self.kb.topology.current_place)
        why = ["start"]
        need_plan = True
        while True:
            rooms = self.kb.rooms()
            if need_plan:
                self._update_expectations()
            view = self._view(rooms)
            if goal_holds(self.kb, self.goal, view, asked=self.asked, rooms=rooms):
                if self._confirm_needed():
                    if not self._confirm():
                        need_plan, why = True, [f"{self.goal} did not hold at "
                                                f"{node_name(self.kb.topology.current_place)} after looking around"]
                    continue
                if self.goal.kind == "explore":
                    return self._finish("succeeded", "nothing left to explore: no reachable placeholder", bar)
                return self._finish("succeeded", f"the goal {self.goal} holds at "
                                    f"{node_name(self.kb.topology.current_place)}", bar)
            limit = self._limits()
            if limit:
                return self._finish("failed", limit, bar)
            if need_plan or not self.plan_steps:
                if not need_plan:
                    why = ["the plan ran out"]
                failure = self._plan(view, why)
                if failure:
                    return self._finish("failed", failure, bar)
                need_plan = False
                if not self.plan_steps:
                    reach = view.reachable()
                    left = [int(h) for h in view.placeholders() if int(h) in reach]
                    if not left:
                        return self._finish("explored_all", f"nothing left to explore and the goal {self.goal} "
                                            f"does not hold", bar)
                    return self._finish("failed", "no plan and no frontier step although placeholders remain", bar)
            step = self.plan_steps.pop(0)
            before = _snapshot(self.kb)
            if step.action in ("move", "explore"):
                outcome = self._execute_move(step, view)
                bar.update(1)
                bar.set_postfix(places=len(self.kb.topology.places()), dist=f"{self.robot.distance_m:.0f}m",
                                plans=self.plans, refresh=False)
                if outcome == "stuck":
                    self._stuck += 1
                    if self._stuck >= 3:
                        return self._finish("failed", "the robot is stuck: its own map shows no clearance "
                                            f"around it ({self._stuck} tries, looking about between them)", bar)
                    self._feed(self.robot.turn(math.pi / 2))  # look about: the map around may clear
                else:
                    self._stuck = 0
                if outcome != "ok":
                    need_plan, why = True, [f"action {step} failed: {outcome}"]
                    continue
                here = self.kb.topology.current_place
                if here is not None:
                    self._recent.append(int(here))
                    del self._recent[:-8]
                # going back and forth (the last 8 places are at most 3): new nodes no longer
                # trigger a replan until the plan runs out; a failure or a gone node still does
                dithering = len(self._recent) == 8 and len(set(self._recent)) <= 3
                changes = kb_changes(before, self.kb, self.plan_steps, target=step.target,
                                     probability_change=c.replan_probability_change,
                                     new_nodes=c.replan_on_new_nodes and not dithering and not self._committing())
                if dithering and not changes:
                    self._recent.clear()
                if changes:
                    need_plan, why = True, changes
                continue
            if step.action == "ask-person":
                answer = self._ask(step)
                if self.goal.kind in ("find-place", "find-room") and answer == self.goal.category:
                    continue  # the goal holds (checked at the top)
                if self.goal.kind == "ask":
                    continue
                need_plan, why = True, [f"the person at {node_name(step.node)} said {answer!r}, "
                                        f"not {step.category!r}"]
                continue
            # recognise-place, recognise-room, assume-category: the goal is checked at the top
            rooms = self.kb.rooms()
            if not goal_holds(self.kb, self.goal, self._view(rooms), asked=self.asked, rooms=rooms):
                what = "assumption" if step.action == "assume-category" else "recognition"
                need_plan, why = True, [f"{what} {step} did not hold"]
                self._event({"event": "bet_failed", "step": self.steps, "action": str(step)})

    def _execute_move(self, step: PlanStep, view: PlanningView) -> str:
        if self.before_action is not None:
            self.before_action(self, step)
        kb = self.kb
        here = kb.topology.current_place
        t0 = time.perf_counter()
        d0 = self.robot.distance_m
        outcome = self._move(step)
        self.steps += 1
        edge = (min(step.source, step.target), max(step.source, step.target)) if step.source is not None else None
        if outcome != "ok":
            self.failed_actions += 1
            if edge is not None:
                self.attempts[edge] = self.attempts.get(edge, 0) + 1
                # the true world blocked it: the robot stops trying that path; its own map has
                # no way there, or it did not reach the node: after the second time
                if outcome == "stuck":
                    self.attempts[edge] -= 1  # the robot's position, not the path, was the problem
                elif outcome == "blocked" or self.attempts[edge] >= 2:
                    self.blocked.add(edge)
        self._event({"event": "action", "step": self.steps, "action": str(step), "from": here,
                     "outcome": outcome, "at": kb.topology.current_place,
                     "distance_m": round(self.robot.distance_m - d0, 3),
                     "true_pose": [round(v, 3) for v in self.robot.pose.as_tuple()],
                     "seconds": round(time.perf_counter() - t0, 3)})
        return outcome


def explore(world, goal: str | Goal, model, **kwargs) -> ExploreResult:
    """Run one plan-and-explore loop (:class:`ExploreLoop` arguments) and return its result."""
    return ExploreLoop(world, goal, model, **kwargs).run()


# ---------------------------------------------------------------------------------------------
# the jobs: dashkb explore, dashkb plan, dashkb demo
# ---------------------------------------------------------------------------------------------

def _load_model(world_name: str, model_path, data_dir, cache_dir, progress: bool, training: str = "auto"):
    if model_path is not None:
        from dashkb.tbox.dgsm import DGSM

        model = DGSM.load(model_path)
        info = {"path": str(model_path)}
        # the info beside it: MODEL.meta.json (`dashkb train`) or MODEL.json (a default-model entry)
        for meta in (Path(str(model_path) + ".meta.json"), Path(model_path).with_suffix(".json")):
            if meta.is_file():
                try:
                    info.update({k: v for k, v in json.loads(meta.read_text()).items()
                                 if isinstance(v, (str, int, float, bool))})
                except json.JSONDecodeError:
                    pass
                info["path"] = str(model_path)
                break
        thr = getattr(model, "novelty_threshold_", None)
        if thr is not None:
            info["novelty_threshold"] = float(thr)
        return model, info
    from dashkb.tbox.models import default_model

    return default_model(world_name, training=training, data_dir=data_dir, cache_dir=cache_dir, progress=progress)


def _one_run(world, goal, model, info, out: Path, *, config: ExploreConfig, start, seed: int, progress: bool,
             title: str, novelty_threshold, observers=()) -> tuple[ExploreResult, dict]:
    from dashkb.abox.mapping import draw_knowledge

    out.mkdir(parents=True, exist_ok=True)
    loop = ExploreLoop(world, goal, model, start=start, config=config, rng=seed, novelty_threshold=novelty_threshold,
                       temperature=float(info.get("temperature", 1.0)),
                       kb_id=_kb_id(f"{world.name}-explore"), pddl_dir=out / "pddl", log_path=out / "plans.jsonl",
                       progress=progress, observers=observers)
    res = loop.run()
    kb = res.kb
    kb.set_metadata("source", world.name)
    kb.set_metadata("model", {k: v for k, v in info.items() if isinstance(v, (str, int, float, bool))})
    kb_dir = kb.save(out / "kb")
    fig = draw_knowledge(kb, out / "knowledge.png", world=world, trajectory=res.trajectory,
                         title=f"{title}: {res.status}, {res.distance_m:.1f} m, {res.replans} replans")
    summary = res.to_dict()
    summary.update({
        "world": world.name,
        "start": list(loop.start.as_tuple()),
        "planner": config.planner,
        "expectations": config.expectations,
        "kb": str(kb_dir),
        "figures": [str(fig)],
        "pddl": str(out / "pddl"),
        "plans_log": str(out / "plans.jsonl"),
        "problems_written": loop.planner_calls,
    })
    summary.update(true_outcome(world, goal, res))
    return res, summary


def true_outcome(world, goal: str | Goal, res: ExploreResult) -> dict:
    """A run's end checked against the world's annotation: ``{"final_true_room": the annotated
    room at the robot's last true position (id, code, category) or None, "goal_true":
    :func:`goal_true`}``."""
    room = _true_room(world, res.true_trajectory[-1] if len(res.true_trajectory) else None)
    return {"final_true_room": room, "goal_true": goal_true(goal, res.status, room)}


def goal_true(goal: str | Goal, status: str, true_room: dict | None) -> bool | None:
    """Whether a find goal's success holds in the world's annotation: the run succeeded and
    the annotated room where the robot stopped is of the goal's category (a doorway is not its
    room). False for a success in a room of another category (the DGSM took it for the goal's,
    and its novelty flag missed it) and for a run that did not succeed; None for goals that
    are not ``find-place`` / ``find-room`` and where the robot stopped outside every annotated
    room.

    Examples:
        >>> goal_true("find-room:small_office", "succeeded", {"id": "7-WS-1", "code": "WS", "category": "workshop"})
        False
        >>> goal_true("find-room:small_office", "succeeded", {"id": "5-1PO-2", "code": "1PO", "category": "small_office"})
        True
    """
    g = parse_goal(goal)
    if g.kind not in ("find-place", "find-room"):
        return None
    if status != "succeeded":
        return False
    if true_room is None:
        return None
    return true_room.get("category") == g.category


def _true_room(world, xy) -> dict | None:
    """The world's annotated room at a true position (for checking a run's end against the
    ground truth): id, code and the category as the planner names it."""
    if xy is None:
        return None
    room = world.room_at(np.asarray(xy, dtype=float).reshape(1, 2))[0]
    if room is None:
        return None
    return {"id": room.id, "code": room.code, "category": person_answer(world, xy)}


def run_explore(*, world: str, goal: str, out_dir: str | os.PathLike, planner: str = DEFAULT_PLANNER,
                expectations: bool = True, start=None, model_path=None, data_dir=None, cache_dir=None,
                seed: int = 0, max_steps: int | None = None, compare: bool = False, particles: int | None = None,
                progress: bool = True, training: str = "auto", config: ExploreConfig | None = None,
                novelty_threshold: float | None = None, observers=()) -> dict:
    """The ``dashkb explore`` job: the loop on a world, its figures, knowledge base, PDDL problems
    and log written under ``out_dir``; returns the JSON summary. ``observers``: see
    :class:`ExploreLoop` (the first run's only, not the ``compare`` run's).

    With ``compare`` the same world, start and goal also run with plain nearest-placeholder
    exploration (semantic expectations off) under ``out_dir/nearest``; the summary's
    ``compare`` holds both distances.
    """
    from dashkb.perception.world import world_from_name

    t0 = time.perf_counter()
    goal_v = parse_goal(goal)
    out = Path(out_dir)
    w = world_from_name(world, data_dir=data_dir)
    model, info = _load_model(world, model_path, data_dir, cache_dir, progress, training)
    threshold = novelty_threshold if novelty_threshold is not None else info.get("novelty_threshold")
    if threshold is None:
        threshold = getattr(model, "novelty_threshold_", None)
    cfg = config or ExploreConfig()
    changes = {"planner": planner, "expectations": bool(expectations)}
    if max_steps is not None:
        changes["max_steps"] = int(max_steps)
    if particles is not None:
        changes["mapping"] = replace(cfg.mapping, slam=replace(cfg.mapping.slam, particles=int(particles)))
    cfg = replace(cfg, **changes)
    start_pose = default_start_pose(w) if start is None else start
    res, summary = _one_run(w, goal_v, model, info, out, config=cfg, start=start_pose, seed=seed, progress=progress,
                            title=f"{w.name} {goal_v}", novelty_threshold=threshold, observers=observers)
    summary["model"] = {k: v for k, v in info.items() if isinstance(v, (str, int, float, bool))}
    summary["novelty_threshold"] = threshold
    if compare:
        other = replace(cfg, expectations=not cfg.expectations)
        res2, s2 = _one_run(w, goal_v, model, info, out / ("nearest" if cfg.expectations else "expectations"),
                            config=other, start=start_pose, seed=seed, progress=progress,
                            title=f"{w.name} {goal_v} ({'expectations' if other.expectations else 'nearest placeholder'})",
                            novelty_threshold=threshold)
        sem, near = (summary, s2) if cfg.expectations else (s2, summary)
        summary["compare"] = {
            "expectations": {k: sem[k] for k in ("status", "reason", "distance_m", "replans", "steps", "planning_s",
                                                  "final_true_room", "goal_true")},
            "nearest_placeholder": {k: near[k] for k in ("status", "reason", "distance_m", "replans", "steps",
                                                          "planning_s", "final_true_room", "goal_true")},
            "distance_ratio": (sem["distance_m"] / near["distance_m"]) if near["distance_m"] else None,
            "out": s2["kb"].rsplit("/kb", 1)[0],
        }
        summary["figures"] += s2["figures"]
    summary["wall_s"] = round(time.perf_counter() - t0, 3)
    return summary


def run_plan(kb_path, goal: str, *, planner: str = DEFAULT_PLANNER, pddl_out=None, robot: int | None = None,
             method: str = "auto", expectations: bool = True, timeout: float | None = 60.0) -> tuple[PlanResult, dict]:
    """The ``dashkb plan`` job: one problem on a saved knowledge base.

    The view is the knowledge base's (its current place is the robot's, unless ``robot``), with
    the expectations a plan-and-explore run stored in its metadata (``expectations``) when
    ``expectations`` is on. The domain and problem PDDL go to ``pddl_out`` (``domain.pddl``,
    ``problem.pddl``). Returns the result and the JSON summary.
    """
    from dashkb.abox.kb import KnowledgeBase
    from dashkb.perception.io import atomic_write_text
    from dashkb.planning.hierarchy import plan as plan_fn
    from dashkb.planning.problems import domain_path, pddl_problem_text

    kb = KnowledgeBase.load(kb_path, verify_rdf=False)
    goal_v = parse_goal(goal)
    exp = {}
    if expectations:
        exp = {int(k): dict(v) for k, v in (kb.metadata.get("expectations") or {}).items()}
    holders = set(kb.topology.placeholders())
    exp = {k: v for k, v in exp.items() if k in holders}
    kwargs = {} if robot is None else {"robot": int(robot)}
    view = planning_view_from_kb(kb, expectations=exp, **kwargs)
    extra = {"keep_pddl": True} if method == "flat" or (method == "auto" and view.n_nodes < 400) else {}
    res = plan_fn(view, goal_v, method=method, planner=planner, timeout=timeout, assume=expectations, **extra)
    summary = {"kb": str(kb_path), "nodes": view.n_nodes, "places": view.n_places,
               "placeholders": view.n_placeholders, "paths": view.n_paths, "robot": view.robot,
               "expectations": len(exp), **res.to_dict()}
    if pddl_out is not None:
        d = Path(pddl_out)
        d.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(domain_path("places"), d / "domain.pddl")
        text = res.pddl or pddl_problem_text(view, goal_v, assume=expectations)
        atomic_write_text(d / "problem.pddl", text)
        summary["pddl"] = {"domain": str(d / "domain.pddl"), "problem": str(d / "problem.pddl")}
    return res, summary


def run_demo(out_dir: str | os.PathLike = "demo-out", *, world: str = "generated:0",
             goal: str = "find-room:meeting_room", data_dir=None, cache_dir=None, seed: int = 0,
             progress: bool = True, max_steps: int = 400) -> dict:
    """The main job (``dashkb demo``, ``make demo``): the plan-and-explore loop from scratch on a
    generated office floor (default ``generated:0``), finding a meeting room, with the default
    DGSM (generated worlds are modelled on generated training floors, trained on first use
    and cached; COLD floors on the other floors); figures, knowledge base, PDDL problems, the
    log and ``summary.json`` under ``out_dir``."""
    t0 = time.perf_counter()
    training = "generated" if not world.startswith("cold:") else "auto"
    summary = run_explore(world=world, goal=goal, out_dir=out_dir, data_dir=data_dir, cache_dir=cache_dir, seed=seed,
                          max_steps=max_steps, progress=progress, training=training)
    summary["wall_s"] = round(time.perf_counter() - t0, 3)
    from dashkb.perception.io import atomic_write_text

    atomic_write_text(Path(out_dir) / "summary.json", json.dumps(summary, indent=2, default=json_default) + "\n")
    return summary


def _kb_id(name: str) -> str:
    import re

    return re.sub(r"[^A-Za-z0-9._-]", "-", name) or "kb"
