"""Planning on the knowledge base: problems, real planners, the hierarchy.

* :mod:`~dashkb.planning.view`: the planning view (the facts a planner needs) from the layers
  or the knowledge base;
* :mod:`~dashkb.planning.goals`: the goal syntax (``at:PLACE``, ``find-place:CAT``,
  ``find-room:CAT``, ``explore``, ``ask``);
* :mod:`~dashkb.planning.costs`: action costs from probabilities and distances;
* :mod:`~dashkb.planning.problems`: view + goal -> facts -> PDDL text (the fast writer) or a
  unified-planning Problem, for the domains in ``domains/``;
* :mod:`~dashkb.planning.solve`: flat planning through unified-planning's engines, results
  with a status, validation;
* :mod:`~dashkb.planning.rooms`: regions, doors and the room-level problem;
* :mod:`~dashkb.planning.hierarchy`: room-level plans refined room by room, grid-level paths,
  and :func:`plan`, the entry for a plan-and-explore loop;
* :mod:`~dashkb.planning.synthetic`: office-like views for tests and benchmarks.

The plan-and-explore loop, in modules of their own:

* :mod:`~dashkb.planning.explore`: the loop (:class:`~dashkb.planning.explore.ExploreLoop`:
  ``step(observations) -> command | result``, ``run(robot, person)``);
* :mod:`~dashkb.planning.protocols`: what it needs from a robot and a person, the commands,
  outcomes, questions and answers;
* :mod:`~dashkb.planning.loop_config`: its policy, limits and planner;
* :mod:`~dashkb.planning.policy`: a plan, else a frontier step;
* :mod:`~dashkb.planning.goal_tests`: the loop's view and its goal tests;
* :mod:`~dashkb.planning.frontier`: expectations at placeholders and the frontier;
* :mod:`~dashkb.planning.changes`: knowledge-base change detection;
* :mod:`~dashkb.planning.motion`: paths in the robot's own map;
* :mod:`~dashkb.planning.person`: the answers a person may give, a person at the terminal;
* :mod:`~dashkb.planning.loop_result`: the result and the robot's travel.

A simulated run and the CLI jobs sit above planning: :mod:`dashkb.simulation`, :mod:`dashkb.jobs`.

Importing this package imports neither unified-planning nor a planner: they are loaded when a
plan is asked for (the Fast Downward route needs neither).
"""

from dashkb.planning.goals import Goal, parse_goal
from dashkb.planning.hierarchy import plan, solve_hierarchical
from dashkb.planning.solve import PlanResult, PlanStatus, PlanStep, installed_planners, solve_flat
from dashkb.planning.view import (PlanningView, RoomFacts, planning_view, planning_view_from_kb,
                                  planning_view_from_layers)

__all__ = [
    "Goal",
    "parse_goal",
    "plan",
    "solve_flat",
    "solve_hierarchical",
    "PlanResult",
    "PlanStatus",
    "PlanStep",
    "installed_planners",
    "PlanningView",
    "RoomFacts",
    "planning_view",
    "planning_view_from_kb",
    "planning_view_from_layers",
]
