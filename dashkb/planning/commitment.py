"""The bets' part of the plan-and-explore loop (:class:`~dashkb.planning.explore.ExploreLoop`
inherits it): the room prior of the bets, the commitment to a planner's plan and the count of
its decisions (every move or question counts as a decision of its plan's source, under
either policy).

Under ``ExploreConfig.policy = "bets"`` a find goal's plan is kept after each move while it
stays within ``ExploreConfig.commit_margin_nats`` of the cheapest plan in the new view
(:func:`~dashkb.planning.changes.plan_outpriced`; a ``commit`` event per check, its CPU time in
``commit_cpu_s``), as FF-Replan executes its plan until an outcome contradicts it. A bet on a
category the DGSM does not know holds the ask's cost, so it is settled by asking where it ends.

Under either policy the loop plans only on the placeholders that no wall the robot has seen
separates from it (:meth:`BetsLoop._out_of_reach`: reachable in its own map with the unseen
space free; the others wait until the map has a way there), so that it does not walk across
the map to find out at a placeholder outside the building.
"""

from __future__ import annotations

import math

import numpy as np

from dashkb.planning.bets import CONNECTOR_CATEGORIES, novelty_rate, room_prior_for_bets
from dashkb.planning.changes import plan_outpriced
from dashkb.planning.motion import reachable_in_own_map
from dashkb.planning.policy import cpu_seconds, unknown_find_goal
from dashkb.planning.problems import place_facts
from dashkb.planning.solve import PlanStep

__all__ = ["BetsLoop"]


class BetsLoop:
    """Methods of :class:`~dashkb.planning.explore.ExploreLoop` for the bets (see the module
    docstring); they read the loop's state (``config``, ``goal``, ``kb``, ``plan_steps``, ...)."""

    def _room_prior(self) -> dict[str, float]:
        """P(category | a room not yet seen) for the bets (:func:`~dashkb.planning.bets.room_prior_for_bets`),
        with P(novel) the novelty rate of the robot's places (:func:`~dashkb.planning.bets.novelty_rate`)."""
        if not (self.config.expectations and self.config.policy == "bets"
                and self.goal.kind in ("find-place", "find-room")):
            return {}
        sem = self.kb.semantics
        flags = [s.novel for s in (sem.get(p) for p in self.kb.topology.places()) if s is not None]
        return room_prior_for_bets(self.model, self._classes(), novelty_rate(sum(map(bool, flags)), len(flags)))

    def _monitored(self) -> bool:
        """Whether the loop commits to the current plan (the bets, a find goal, a planner's plan;
        ``ExploreConfig.commit_margin_nats``): priced after each move while a move is left, its
        bet checked where it ends."""
        c = self.config
        return (c.policy == "bets" and c.commit_margin_nats is not None and self.plan_source == "planner"
                and self.goal.kind in ("find-place", "find-room"))

    def _plan_outpriced(self) -> list[str]:
        """The remaining plan priced in the new view against the cheapest plan there; a reason to
        replan when it costs more by over the margin (a ``commit`` event either way)."""
        c = self.config
        c0 = cpu_seconds()
        self._update_expectations()
        facts = place_facts(self._view(), self.goal, c.costs, assume=c.expectations)
        left, best, why = plan_outpriced(facts, self.plan_steps, tail=self._plan_tail,
                                         margin=c.costs.scale * c.commit_margin_nats)
        if best is not None:
            self.commit_cpu_s.append(cpu_seconds() - c0)
            self._event({"event": "commit", "step": self.steps, "remaining_cost": None if math.isinf(left) else left,
                         "best_cost": None if math.isinf(best) else best, "replan": bool(why),
                         "cpu_s": round(self.commit_cpu_s[-1], 4)})
        return why

    def _next_step(self) -> PlanStep:
        """Pop the plan's next step; a kept plan's next move or question is a decision of the
        plan's source (the plan's first is counted by its planning call)."""
        step = self.plan_steps.pop(0)
        self._kept = None
        if not self._fresh and step.action in ("move", "explore", "ask-person"):
            self._keep_decision()
        self._fresh = False
        return step

    def _with_decision(self, ev: dict) -> dict:
        """An ``action`` / ``ask`` event with the ``decision`` it counted as, if any."""
        return {**ev, "decision": self._kept} if self._kept else ev

    def _keep_decision(self) -> None:
        """Count the next action of the current plan as a decision of its source (the action's
        event names it: ``decision``)."""
        self._kept = "planner" if self.plan_source == "planner" else "fallback"
        self.decisions[self._kept] += 1

    def _settled_by_asking(self, step: PlanStep) -> bool:
        """Whether an ``assume-category`` bet is settled by asking where the robot stands: the
        goal's category is one the DGSM does not know (its bet's cost holds ``ask_cost``), a
        person may be asked, and no answer naming a room covers the place (it was not asked,
        and it is not in the room or the ``answer_hops`` of an answer naming a room category:
        ``PlanningView.named``; there the bet's gate already holds the answer, and a person would
        name the same room again). An answer naming a corridor does not stop the question: the
        robot may have stepped through a door."""
        here = self.kb.topology.current_place
        if not (step.action == "assume-category" and self.config.ask_person and here is not None
                and int(here) not in self.asked and unknown_find_goal(self.goal, self._classes())):
            return False
        return self._view().named.get(int(here), "corridor") in CONNECTOR_CATEGORIES

    def _aims(self, node: int) -> list[np.ndarray]:
        """The points a drive to a node aims at: a little inside the node's lattice cell (towards
        its lattice point), so that a few centimetres of localisation error do not land the robot
        in the next cell; the node itself when the robot's map has no way to that point."""
        g = self.kb.topology.graph
        target = np.array(g.nodes[node]["xy"], dtype=float)
        off = self.kb.topology.lattice.point_of([g.nodes[node]["lattice"]])[0] - target
        dist = float(np.hypot(*off))
        return [target + min(0.15, dist) * off / dist, target] if dist > 1e-9 else [target]

    def _out_of_reach(self) -> set[tuple[int, int]]:
        """The paths of the placeholders a drive from where the robot stands would not reach in its
        own map even through the space it has not seen (:func:`~dashkb.planning.motion.reachable_in_own_map`
        with ``unknown_free``: a wall it has seen is in the way, as for a placeholder outside the
        building): the view leaves them out until the map has a way there. Computed once per scan
        and topology change."""
        key = (len(self.mapper.trajectory), self.kb.topology.graph.number_of_nodes(), self.kb.topology.current_place)
        if self._reach_key != key:
            g = self.kb.topology.graph
            holders = [int(n) for n, k in g.nodes(data="kind") if k == "placeholder"]
            reach = reachable_in_own_map(self.mapper, {h: self._aims(h) for h in holders}, self.config.robot_radius,
                                         unknown_free=True)
            gone = [] if reach is None else [h for h in holders if h not in reach]
            self._reach_edges = {(min(h, int(q)), max(h, int(q))) for h in gone for q in g.neighbors(h)}
            self._reach_key = key
        return self._reach_edges
