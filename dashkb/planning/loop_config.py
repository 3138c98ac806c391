"""The loop's configuration: its policy, its limits and its planner (:class:`ExploreConfig`),
and the mapping loop's defaults for it (:func:`loop_mapping_config`).

The simulated robot's settings (laser, odometry, speeds, rates) are the simulator's own
(:class:`~dashkb.perception.simulated_robot.SimulatorConfig`); the mapping loop's are
:class:`~dashkb.abox.mapping.MappingConfig`, given to the loop beside this one.

Examples:
    >>> ExploreConfig().robot_radius, loop_mapping_config().slam.angular_update
    (0.2, 0.5)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from dashkb.abox.mapping import MappingConfig
from dashkb.errors import InvalidInputError
from dashkb.perception.sensors import ROBOT_RADIUS_M
from dashkb.planning.costs import CostModel
from dashkb.planning.solve import DEFAULT_PLANNER

__all__ = ["POLICIES", "ExploreConfig", "loop_mapping_config"]

#: The loop's policies (:attr:`ExploreConfig.policy`).
POLICIES = ("bets", "frontier")


def loop_mapping_config() -> MappingConfig:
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

    and one of the topological layer: nodes stay where they were made
    (``follow_corrections = False``). The loop drives to a node's position and knows which
    place it reached by the lattice cell of its estimated position
    (:meth:`~dashkb.abox.topological.TopologicalLayer.update`); a node that follows a SLAM
    correction keeps its cell but not its position
    (:meth:`~dashkb.abox.topological.TopologicalLayer.move_node`), and the paths of the plan
    under way move with it. On COLD floor 5 (``find-room:small_office``, from the corridor's
    far end) the runs with the nodes following ended ``explored_all`` and at the action limit,
    and find the office without (``docs/decisions/0016-16-loop-nodes-stay.md``, which also
    has the demo, shorter with them). A map built from a log (``dashkb build``), whose nodes
    nobody drives to, keeps following.
    """
    m = MappingConfig()
    return replace(m, slam=replace(m.slam, angular_update=0.5, no_return_free_range=0.0), follow_corrections=False)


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
        robot_radius: [m] the disc the grid paths in the robot's map keep clear (the
            package's one robot radius, :data:`~dashkb.perception.sensors.ROBOT_RADIUS_M`).
        ask_person: let a person answer ``ask-person`` actions (False: asking is taken out of
            the planning view).
        answer_hops: a person's answer also covers the novel places this many paths from the
            asked place (and those of its semantic room): they are not asked again.
        ask_unknown_goal: for a ``find-place`` / ``find-room`` goal of a category the DGSM does
            not know (a meeting room for a model of offices), any place not yet covered by an
            answer may be asked about, not only the novel ones: the robot cannot recognise
            such a category itself, and its novelty flag alone misses rooms whose geometry the
            model finds ordinary. With expectations on, the placeholders of places a person
            named as another category are explored last (room-aware frontier).
        min_expectation: (``policy="frontier"``) a placeholder's expected category is given to the planner only when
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
        bets_search: the Fast Downward search for the other goals under ``policy="bets"`` (None:
            the planner's default): A* on LM-cut, the cheapest plan. The default weighted A*
            (w = 2, FF) returns plans up to twice the cheapest, and the bets' costs differ by tens
            of units among hundreds (a unit of travel is 4 cm): on a corridor with a room-like
            placeholder two paths away it asked a person where the DGSM sees a corridor
            (cost 1,123) instead of betting on the room (816).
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
        door_margin_m: [m] (``policy="frontier"``) the doors-first frontier: for a find goal of a room or place
            category the DGSM knows, with expectations on and no plan, the robot explores a
            placeholder the DGSM expects to be a doorway (P >= ``min_expectation``) instead of
            the nearest placeholder when it is at most this much farther (0: plain nearest).
            Rooms are entered through doors; along a corridor the nearest placeholder is as
            often the next corridor cell, which leads on past the doors. 5 m is half the
            perceptual window, chosen before measuring.
        commit_margin_nats: (``policy="bets"``, find goals) the loop commits to the planner's
            plan: new nodes and changed semantics do not trigger a replan; after each move the
            remaining plan is priced in the new view (:func:`~dashkb.planning.changes.plan_cost`)
            and the loop replans only when it costs more than the cheapest plan there
            (:func:`~dashkb.planning.changes.best_plan_cost`) by more than this many nats
            (times ``costs.scale``), or when a bet, a path or a person's answer contradicts it.
            ln 2: another plan must be twice as likely to hold, or about 2.8 m shorter, before
            the robot turns from its plan (chosen before measuring). Replanning after every new
            node flipped between bets of nearly equal cost (None: that old behaviour).
        policy: how the loop decides where to explore. ``"bets"`` (the default): the planner
            decides every step; for a find goal each placeholder carries the bets on the goal's
            category, at it and through a door (:mod:`~dashkb.planning.bets`, from the DGSM's
            whole expectation, ``min_expectation`` and ``door_margin_m`` unused), and the
            frontier is a fallback for planner errors and timeouts only; the loop commits to
            the planner's plan (``commit_margin_nats``). ``"frontier"``: expectations from
            ``min_expectation`` on, for a category the DGSM knows only; without a plan, the
            room-aware, doors-first frontier (the heuristic the bets replaced; kept for
            comparison). At 89dc291 on COLD floor 5 (``find-room:small_office``, 5 starts x
            2 seeds, ``benchmarks/explore_starts.py --bets``) the bets find the office in 10 of
            10 runs at a mean of 19.4 m, with every decision the planner's (the frontier
            policy: 10 of 10 at 31.6 m); on the demo floor (``find-room:meeting_room``, a
            category the shipped model does not know) they travel 143.7 m with 199 of 199
            decisions the planner's, the frontier policy 70.5 m with 15 of 105
            (``docs/decisions/0020-16-bets-the-default.md``).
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
    robot_radius: float = ROBOT_RADIUS_M
    ask_person: bool = True
    answer_hops: int = 2
    ask_unknown_goal: bool = True
    explore_search: str | None = "let(h,ff(),lazy_greedy([h],preferred=[h]))"
    bets_search: str | None = "astar(lmcut())"
    min_expectation: float = 0.5
    explore_commit: bool = True
    explore_max_drops: int | None = 2
    confirm_look_around: float = 2 * math.pi
    door_margin_m: float = 5.0
    commit_margin_nats: float | None = math.log(2)
    policy: str = "bets"

    def __post_init__(self) -> None:
        if self.method not in ("auto", "flat", "hierarchical"):
            raise InvalidInputError(f"ExploreConfig.method must be 'auto', 'flat' or 'hierarchical', got {self.method!r}")
        if self.policy not in POLICIES:
            raise InvalidInputError(f"ExploreConfig.policy must be 'bets' or 'frontier', got {self.policy!r}")
        if int(self.max_steps) < 1:
            raise InvalidInputError(f"ExploreConfig.max_steps must be >= 1, got {self.max_steps!r}")
        for name in ("plan_timeout_s",):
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
        for name in ("robot_radius", "look_around"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise InvalidInputError(f"ExploreConfig.{name} must be finite and >= 0, got {v!r}")
        if self.commit_margin_nats is not None and not (isinstance(self.commit_margin_nats, (int, float))
                                                        and math.isfinite(self.commit_margin_nats)
                                                        and self.commit_margin_nats >= 0):
            raise InvalidInputError(f"ExploreConfig.commit_margin_nats must be finite and >= 0 or None, got "
                                    f"{self.commit_margin_nats!r}")
        if not (0 < self.replan_probability_change <= 1):
            raise InvalidInputError(f"ExploreConfig.replan_probability_change must be in (0, 1], got "
                                    f"{self.replan_probability_change!r}")
