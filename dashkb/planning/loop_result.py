"""The result of a plan-and-explore run (:class:`ExploreResult`), the robot's travel
(:class:`Travel`) and the report of novel places.

Examples:
    >>> STATUSES
    ('succeeded', 'explored_all', 'failed')
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import math

import numpy as np

from dashkb.abox.kb import KnowledgeBase
from dashkb.errors import InvalidInputError
from dashkb.perception.sensors import LaserScan, Odometry, Pose2D
from dashkb.planning.goals import Goal
from dashkb.planning.view import planning_view_from_kb

__all__ = ["ExploreResult", "STATUSES", "Travel", "novel_places_and_affordances"]

#: The statuses of a run.
STATUSES = ("succeeded", "explored_all", "failed")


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
        planning_cpu_s: [s] the CPU time of each planning call (the loop's process and the
            planner processes), in order.
        planner_calls: planning calls that ran the planner (the others were proved unsolvable
            by :func:`goal_achievable`).
        decisions: ``{"planner": n, "fallback": n}``: the choices of steps made from a
            planner's plan and from the frontier fallback (``decision`` of the ``plan`` events).
        commit_cpu_s: [s] CPU time of each check of a committed plan (the bets' execution
            monitoring, :func:`~dashkb.planning.changes.best_plan_cost`), in order.
        fallback_for: why the fallback was taken, counted: ``relaxed`` (the relaxed test found
            the goal unreachable under the model, no planner ran) or the planner's status
            (``unsolvable``, ``timeout``).
        places, placeholders: counts in the final knowledge base.
        novel_places: ids of the novel places.
        ask_affordances: per novel place, ``{"place", "affordance"}`` (the IRI of its
            human-interaction affordance in the RDF view, or None) and ``"in_view"`` (the
            planning view offers ``ask-person`` there).
        asked: ``(place, answer)`` of the questions asked (answer None: the person did not know).
        answers: per question ``{"place", "answer", "who", "step"}`` (also in the knowledge base's
            metadata ``answers``).
        failed_actions: actions that failed (the true world blocked the path, no path in the
            robot's map, the node not reached).
        trajectory: (K, 3) the SLAM poses [m, m, rad] of the processed scans.
        true_trajectory: (M, 2) the robot's true positions [m] (one per message that moved it;
            from the messages' ``reference_pose``: empty for a robot that gives none).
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
    kb: KnowledgeBase | None = None
    expectations: Mapping = field(default_factory=dict)
    answers: tuple[dict, ...] = ()
    decisions: Mapping = field(default_factory=lambda: {"planner": 0, "fallback": 0})
    fallback_for: Mapping = field(default_factory=dict)
    planning_cpu_s: tuple[float, ...] = ()
    commit_cpu_s: tuple[float, ...] = ()

    @property
    def succeeded(self) -> bool:
        return self.status == "succeeded"

    def to_dict(self) -> dict:
        """The JSON summary (the keys ``dashkb explore --json`` writes, without the run's paths)."""
        ps, cs = list(self.planning_s), list(self.planning_cpu_s)
        who = {int(a["place"]): a["who"] for a in self.answers}
        return {
            "status": self.status,
            "reason": self.reason,
            "goal": str(self.goal),
            "distance_m": round(float(self.distance_m), 3),
            "replans": int(self.replans),
            "planning_s": {"mean": float(np.mean(ps)) if ps else None, "max": float(np.max(ps)) if ps else None,
                           "n": len(ps), "total": float(np.sum(ps)) if ps else 0.0},
            "planning_cpu_s": {"mean": float(np.mean(cs)) if cs else None, "max": float(np.max(cs)) if cs else None,
                               "n": len(cs), "total": float(np.sum(cs)) if cs else 0.0},
            "commit_cpu_s": {"n": len(self.commit_cpu_s), "total": float(np.sum(self.commit_cpu_s))
                             if self.commit_cpu_s else 0.0},
            "planner_calls": int(self.planner_calls),
            "decisions": {"planner": int(self.decisions.get("planner", 0)),
                          "fallback": int(self.decisions.get("fallback", 0))},
            "fallback_for": {str(k): int(v) for k, v in sorted(self.fallback_for.items())},
            "places": int(self.places),
            "placeholders": int(self.placeholders),
            "novel_places": [int(v) for v in self.novel_places],
            "ask_affordances": [dict(a) for a in self.ask_affordances],
            "asked": [{"place": int(p), "answer": a, "who": who.get(int(p))} for p, a in self.asked],
            "steps": int(self.steps),
            "failed_actions": int(self.failed_actions),
            "wall_s": round(float(self.wall_s), 3),
        }


def novel_places_and_affordances(kb: KnowledgeBase) -> tuple[list[int], tuple[dict, ...]]:
    """The novel places of a knowledge base (sorted ids) and, per novel place, ``{"place",
    "affordance"}`` (the IRI of its human-interaction affordance in the RDF view, or None) and
    ``"in_view"`` (the planning view offers ``ask-person`` there)."""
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
    return novel, affordances


class Travel:
    """The distance a robot travelled and its true trajectory, from the messages it sends.

    The true pose is a message's ``reference_pose`` (a simulator's ground truth; never given to
    the mapping); the distance is along the true poses when the robot gives them, else along
    its odometry.

    Args:
        start: the true start pose, when known.
    """

    def __init__(self, start: Pose2D | None = None):
        self.truth: Pose2D | None = start
        self.true_positions: list[tuple[float, float]] = [(start.x, start.y)] if start is not None else []
        self.true_m = 0.0
        self.odometry_m = 0.0
        self._odom: Pose2D | None = None

    def add(self, msg: LaserScan | Odometry) -> None:
        ref = msg.reference_pose
        if ref is not None:
            if self.truth is None:
                self.true_positions.append((ref.x, ref.y))
            else:
                step = math.hypot(ref.x - self.truth.x, ref.y - self.truth.y)
                if step > 0:
                    self.true_m += step
                    self.true_positions.append((ref.x, ref.y))
            self.truth = ref
        if isinstance(msg, Odometry):
            if self._odom is not None:
                self.odometry_m += math.hypot(msg.pose.x - self._odom.x, msg.pose.y - self._odom.y)
            self._odom = msg.pose

    @property
    def distance_m(self) -> float:
        """[m] along the true poses when known, else along the odometry."""
        return self.true_m if self.truth is not None else self.odometry_m
