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
* :mod:`~dashkb.planning.hierarchy`: room-level plans refined room by room, grid-level paths,
  and :func:`plan`, the entry for a plan-and-explore loop;
* :mod:`~dashkb.planning.synthetic`: office-like views for tests and benchmarks.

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
