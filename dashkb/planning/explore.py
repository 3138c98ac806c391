"""The plan-and-explore loop: a robot plans on its knowledge base, acts, observes, replans.

The loop (:class:`ExploreLoop`) owns no robot: each ``loop.step(observations)`` takes the
scans, odometry and command outcome since the last call and returns the next command
(:mod:`~dashkb.planning.protocols`), or the :class:`ExploreResult` when the run is over;
``loop.run(robot, person)`` alternates observing and acting for a robot and a person that
implement the protocols. A simulated run (:func:`dashkb.simulation.explore`) goes through the
same ``step``. One run:

1. **Start.** The robot turns once in place (``ExploreConfig.look_around``), so that the
   mapping loop (:class:`~dashkb.abox.mapping.Mapper`) has a first perceptual window, a first
   place and the placeholders around it; the first place's grid and semantics are then
   recomputed from the window (the mapping loop made them from the first scan).
2. **Plan** with the current knowledge base (:func:`~dashkb.planning.goal_tests.loop_view`,
   :func:`~dashkb.planning.policy.choose_steps`): the planner, flat or hierarchical, with the
   DGSM's expected categories at placeholders as assumptive actions (cost ``-ln P``; at least
   ``ExploreConfig.min_expectation``, :func:`~dashkb.planning.frontier.expectations_from_window`);
   when there is no plan but placeholders remain reachable, the nearest reachable placeholder
   (room-aware and doors first with expectations on). With ``ExploreConfig.policy = "bets"``
   every placeholder is a bet of the planner instead (:mod:`~dashkb.planning.bets`), and the
   frontier covers planner errors and timeouts only. For a goal category the DGSM does not
   know (``ExploreConfig.ask_unknown_goal``), the robot may ask a person at any place no
   answer covers yet.
3. **Act.** The plan's steps are executed one at a time. A ``move`` / ``explore`` becomes a
   :class:`~dashkb.planning.protocols.FollowPath` along a grid path in the robot's *own* map
   (:func:`~dashkb.planning.motion.path_in_own_map`), given in the robot's body frame; the
   robot reports it reached, blocked or failed. ``recognise-*`` and ``assume-*`` check
   the goal where the robot stands; ``ask-person`` becomes an
   :class:`~dashkb.planning.protocols.AskPerson` whose answer is stored with who gave it.
4. **Replan** when the knowledge base changed in a way that matters
   (:func:`~dashkb.planning.changes.kb_changes`), when an action failed, when a bet did not
   hold, or when the plan ran out; until the goal holds
   (:func:`~dashkb.planning.goal_tests.goal_holds`) or nothing is left to explore. When the
   robot goes back and forth (its last 8 places are at most 3 distinct ones), new nodes stop
   triggering replans until the plan runs out. For an ``explore`` goal the robot commits to the
   plan's first placeholder (``ExploreConfig.explore_commit``); under the bets, to a find goal's
   plan (:mod:`~dashkb.planning.commitment`). Each move or question is a decision (``decisions``).

Statuses (:class:`ExploreResult`): ``"succeeded"``, ``"explored_all"`` (nothing left to
explore, the goal does not hold), ``"failed"`` with a reason (a limit, the planner, a goal
node that does not exist); none raise. A find goal that holds on the robot's own recognition
is confirmed by a look around (``ExploreConfig.confirm_look_around``, a ``confirm`` event).
Every event goes through one sink, :meth:`ExploreLoop._event`: ``events`` and the log.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Generator, Iterable, Iterator, Mapping
from dataclasses import replace
from pathlib import Path

import numpy as np

from dashkb.abox.kb import KnowledgeBase
from dashkb.abox.mapping import Mapper, MappingConfig, draw_knowledge
from dashkb.errors import InvalidInputError
from dashkb.perception.io import json_default, progress_bar
from dashkb.perception.sensors import Pose2D
from dashkb.planning.changes import kb_changes, kb_snapshot
from dashkb.planning.commitment import BetsLoop
from dashkb.planning.frontier import expectations_from_window
from dashkb.planning.goal_tests import goal_holds, loop_view
from dashkb.planning.goals import Goal, parse_goal
from dashkb.planning.loop_config import ExploreConfig, loop_mapping_config
from dashkb.planning.motion import path_in_own_map
from dashkb.planning.person import question_about
from dashkb.planning.loop_result import STATUSES, ExploreResult, Travel, novel_places_and_affordances
from dashkb.planning.policy import ProblemFiles, ask_all, choose_steps, known_find_goal
from dashkb.planning.protocols import (Answer, AskPerson, Command, FollowPath, Observations, Person, Question, Robot,
                                       Turn, execute)
from dashkb.planning.solve import PlanResult, PlanStep
from dashkb.planning.view import PlanningView, node_name

__all__ = ["ExploreLoop", "ExploreResult", "STATUSES"]


# ---------------------------------------------------------------------------------------------
# the loop
# ---------------------------------------------------------------------------------------------

class ExploreLoop(BetsLoop):
    """One plan-and-explore run (see the module docstring).

    Args:
        goal: the goal (``at:PLACE``, ``find-place:CAT``, ``find-room:CAT``, ``explore``, ``ask``).
        model: a fitted DGSM.
        config: the loop's policy, limits and planner.
        mapping: the mapping loop's parameters (default :func:`~dashkb.planning.loop_config.loop_mapping_config`).
        rng: randomness of the particle filter.
        novelty_threshold: see :class:`~dashkb.abox.mapping.Mapper` (None: every place is ordinary).
        temperature: temperature scaling of the expected categories at placeholders (see
            :func:`~dashkb.planning.frontier.expectations_from_window`; the default models'
            ``info["temperature"]``).
        kb_id: the knowledge base's id.
        pddl_dir: write every problem given to the planner there (``NNN-problem.pddl``, the
            domain files beside them).
        log_path: append every event to this JSON-lines file.
        figure_dir: draw the knowledge base into this folder for every question to a person
            (``ask-NNN.png``, its path in the question).
        before_action: called as ``before_action(loop, step)`` before each move or exploration
            (tests change the simulated world there).
        progress: show a progress bar on stderr.
        start: the robot's true start pose when it is known (a simulation): the start of the
            true trajectory and of the distance, and the log's ``start``.
        log_info: more fields for the log's ``start`` event (e.g. ``{"world": name}``).
        observers: callables, each called as ``observer(event, loop)`` with every event (the
            dict logged to ``log_path``), in order (e.g. :class:`~dashkb.planning.recording.LoopTap`,
            which records or streams the run).
    """

    def __init__(self, goal: str | Goal, model, *, config: ExploreConfig = ExploreConfig(),
                 mapping: MappingConfig | None = None, rng: np.random.Generator | int | None = 0,
                 novelty_threshold: float | None = None, temperature: float = 1.0, kb_id: str = "explore",
                 pddl_dir: str | os.PathLike | None = None, log_path: str | os.PathLike | None = None,
                 figure_dir: str | os.PathLike | None = None,
                 before_action: Callable[[ExploreLoop, PlanStep], None] | None = None, progress: bool = False,
                 start: Pose2D | None = None, log_info: Mapping | None = None,
                 observers: Iterable[Callable[[dict, ExploreLoop], None]] = ()):
        if not isinstance(config, ExploreConfig):
            raise InvalidInputError(f"config must be an ExploreConfig, got {type(config).__name__}")
        mapping = loop_mapping_config() if mapping is None else mapping
        if not isinstance(mapping, MappingConfig):
            raise InvalidInputError(f"mapping must be a MappingConfig, got {type(mapping).__name__}")
        if start is not None and not isinstance(start, Pose2D):
            raise InvalidInputError(f"start must be a Pose2D or None, got {type(start).__name__}")
        self.goal = parse_goal(goal)
        self.model = model
        self.config = config
        if not (isinstance(temperature, (int, float)) and math.isfinite(temperature) and temperature > 0):
            raise InvalidInputError(f"temperature must be a finite number > 0, got {temperature!r}")
        self.temperature = float(temperature)
        g = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        if self.goal.kind == "explore" and mapping.topology.max_drops is None and config.explore_max_drops is not None:
            mapping = replace(mapping, topology=replace(mapping.topology, max_drops=config.explore_max_drops))
        self.mapper = Mapper(model, config=mapping, kb_id=kb_id, rng=int(g.integers(2**31)),
                             novelty_threshold=novelty_threshold)
        self.start = start
        self.log_info = dict(log_info or {})
        self.pddl_dir = Path(pddl_dir) if pddl_dir is not None else None
        self.log_path = Path(log_path) if log_path is not None else None
        self.figure_dir = Path(figure_dir) if figure_dir is not None else None
        self.before_action = before_action
        self.progress = progress
        self.observers = list(observers)
        self.expectations: dict[int, dict[str, float]] = {}
        self.blocked: set[tuple[int, int]] = set()
        self.attempts: dict[tuple[int, int], int] = {}
        self._reach_key, self._reach_edges = None, set()
        self.asked: dict[int, str | None] = {}
        self.answers: list[dict] = []
        self.events: list[dict] = []
        self.planning_s: list[float] = []
        self.planning_cpu_s: list[float] = []
        self.commit_cpu_s: list[float] = []
        self.planner_calls = 0
        self.decisions = {"planner": 0, "fallback": 0}
        self.fallback_for: dict[str, int] = {}
        self.plans = 0
        self.steps = 0
        self.failed_actions = 0
        self.plan_steps: list[PlanStep] = []
        self.plan_source = ""
        self._plan_tail = 0.0
        self._fresh = False
        self._kept: str | None = None
        self.result: ExploreResult | None = None
        self.travel = Travel(start)
        self._t0 = time.perf_counter()
        self._stuck = 0
        self._recent: list[int] = []
        self._confirmed: set[int] = set()
        self._log_file = None
        self._problems = ProblemFiles(self.pddl_dir) if self.pddl_dir is not None else None
        self._gen: Generator[Command, Observations, ExploreResult] | None = None
        self._pending: Command | None = None
        self._bar = None
        self._last_reason = ""

    # -- the step API ------------------------------------------------------------------------
    def step(self, observations: Observations | None = None) -> Command | ExploreResult:
        """Take what happened since the last call and return the next command, or the result
        when the run is over (then every later call returns it too).

        ``observations.messages`` go to the mapping loop. After a robot command (FollowPath,
        Turn), ``observations.outcome`` says it ended; without one the command is still under
        way and the same command is returned (the loop never waits for the robot). After an
        AskPerson, ``observations.answer`` carries the answer; without one the question is
        returned again. The first call (no command yet) may carry the first messages.

        Raises:
            InvalidInputError: ``observations`` is not an :class:`~dashkb.planning.protocols.Observations`.
        """
        obs = Observations() if observations is None else observations
        if not isinstance(obs, Observations):
            raise InvalidInputError(f"step takes Observations, got {type(obs).__name__}")
        if self.result is not None:
            return self.result
        self._take(obs.messages)
        pending = self._pending
        if pending is not None:
            done = obs.answer is not None if isinstance(pending, AskPerson) else obs.outcome is not None
            if not done:
                return pending
        try:
            if self._gen is None:
                self._t0 = time.perf_counter()
                self._bar = progress_bar(self.config.max_steps, unit="action", desc=f"explore {self.goal}",
                                         enabled=self.progress)
                self._gen = self._run()
                cmd = next(self._gen)
            else:
                cmd = self._gen.send(obs)
        except StopIteration as stop:
            self.result = stop.value
            self._pending = None
            self._close()
            return self.result
        except BaseException:
            self._close()
            raise
        self._pending = cmd
        return cmd

    def run(self, robot, person=None) -> ExploreResult:
        """Run the loop to its end with a robot (:class:`~dashkb.planning.protocols.Robot`) and
        a person (:class:`~dashkb.planning.protocols.Person`), alternating observe and act
        through :meth:`step`; the robot is stopped at the end.

        Raises:
            InvalidInputError: the loop has already started, the robot or the person does not
                fit its protocol, or ``config.ask_person`` is on and no person is given.
        """
        if self._gen is not None or self.result is not None:
            raise InvalidInputError("run: this loop has already started (a loop runs once)")
        if not isinstance(robot, Robot):
            raise InvalidInputError(f"run: robot must have observe(), follow_path(poses), turn(angle) and stop(); "
                                    f"{type(robot).__name__} has not")
        if person is None and self.config.ask_person:
            raise InvalidInputError("run: ExploreConfig.ask_person is on but no person was given (pass a person, "
                                    "or ExploreConfig(ask_person=False))")
        if person is not None and not isinstance(person, Person):
            raise InvalidInputError(f"run: person must have a name and ask(question); {type(person).__name__} has not")
        obs = Observations(tuple(robot.observe()))
        try:
            while True:
                out = self.step(obs)
                if isinstance(out, ExploreResult):
                    robot.stop()
                    return out
                if isinstance(out, AskPerson):
                    obs = Observations(answer=Answer(person.ask(out.question), str(person.name)))
                else:
                    outcome = execute(robot, out)
                    obs = Observations(tuple(robot.observe()), outcome)
        finally:
            self._close()

    def _command(self, cmd: Command) -> Generator[Command, Observations, Observations]:
        """Give a command (the messages are already fed by :meth:`step`); returns the observations."""
        obs = yield cmd
        return obs

    def _take(self, messages) -> None:
        """Feed messages to the mapping loop; keep the travel (true poses, odometry)."""
        for msg in messages:
            self.mapper.feed(msg)
            self.travel.add(msg)

    @property
    def distance_m(self) -> float:
        """[m] the distance travelled (:attr:`~dashkb.planning.loop_result.Travel.distance_m`)."""
        return self.travel.distance_m

    def _close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        if self._log_file is not None:
            self._log_file.close()
            self._log_file = None

    # -- set-up and helpers ------------------------------------------------------------------
    @property
    def kb(self) -> KnowledgeBase | None:
        return self.mapper.kb

    def _event(self, ev: dict) -> None:
        """The one event sink: every event of the run goes to ``events`` and the log file."""
        ev = {"t": round(time.perf_counter() - self._t0, 3), **ev}
        self.events.append(ev)
        if self.log_path is not None:
            if self._log_file is None:
                self.log_path.parent.mkdir(parents=True, exist_ok=True)
                self._log_file = open(self.log_path, "w", encoding="utf-8")  # noqa: SIM115 - closed in _close()
            self._log_file.write(json.dumps(ev, default=json_default) + "\n")
            self._log_file.flush()
        for observer in self.observers:
            observer(ev, self)

    def _classes(self):
        return self.mapper.classes

    def _update_expectations(self) -> None:
        kb = self.kb
        g = kb.topology.graph
        holders = {n: d["xy"] for n, d in g.nodes(data=True) if d["kind"] == "placeholder"}
        self.expectations = {k: v for k, v in self.expectations.items() if k in holders}
        if not self.config.expectations or self.mapper.layer is None:
            return
        if self.config.policy == "bets":
            # every find goal: the planner bets on the goal's category at each placeholder, and
            # on a door to a room of it (planning.bets), from the DGSM's whole expectation
            if self.goal.kind in ("find-place", "find-room"):
                self.expectations.update(self._window_expectations(holders))
            return
        # the frontier policy: the planner reads expectations for find goals of a category the
        # DGSM knows only, from min_expectation on
        if not known_find_goal(self.goal, self._classes()):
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
                         blocked=self.blocked | self._out_of_reach(), asked=self.asked, ask_person=self.config.ask_person, rooms=rooms,
                         answer_hops=self.config.answer_hops, ask_all=ask_all(self.goal, self.config, self._classes()),
                         room_prior=self._room_prior())

    def _committing(self) -> bool:
        """Whether plans are cut after their first placeholder (an explore goal)."""
        return self.config.explore_commit and self.goal.kind == "explore"

    def _limits(self) -> str | None:
        c = self.config
        if self.steps >= c.max_steps:
            return f"step limit: {self.steps} actions executed (max_steps={c.max_steps})"
        if c.max_distance_m is not None and self.distance_m >= c.max_distance_m:
            return f"distance limit: {self.distance_m:.1f} m travelled (max_distance_m={c.max_distance_m:g})"
        if c.max_wall_s is not None and time.perf_counter() - self._t0 >= c.max_wall_s:
            return f"time limit: {time.perf_counter() - self._t0:.0f} s (max_wall_s={c.max_wall_s:g})"
        return None

    def _write_problem(self, view: PlanningView, res: PlanResult | None, hierarchical: bool) -> str | None:
        """Count a planner call; write its problem into ``pddl_dir`` (:class:`~dashkb.planning.policy.ProblemFiles`)."""
        self.planner_calls += 1
        if self._problems is None:
            return None
        return self._problems.write(self.planner_calls, view, res, self.goal, self.config, hierarchical)

    # -- planning ----------------------------------------------------------------------------
    def _plan(self, view: PlanningView, why: list[str]) -> str | None:
        """Plan (or choose a frontier; :func:`~dashkb.planning.policy.choose_steps`), set
        ``plan_steps`` and log the ``plan`` event. Returns a failure reason or None."""
        self.plans += 1
        ev: dict = {"event": "plan", "index": self.plans - 1, "step": self.steps, "why": why,
                    "nodes": view.n_nodes, "places": view.n_places, "placeholders": view.n_placeholders,
                    "robot": view.robot}
        choice = choose_steps(view, self.goal, self.config, ev, classes=self._classes(),
                              expectations=self.expectations, asked=self.asked, committing=self._committing(),
                              keep_pddl=self.pddl_dir is not None, on_planned=self._write_problem)
        self.planning_s.append(choice.planning_s)
        self.planning_cpu_s.append(choice.planning_cpu_s)
        if choice.failure is None:
            self.plan_steps = choice.steps
            self.plan_source = choice.source
            self._plan_tail = choice.tail_cost
            self._fresh = True
        if choice.decision is not None:
            self.decisions[choice.decision] += 1
            ev["decision"] = choice.decision
            if choice.decision == "fallback":
                why = str(ev.get("fallback_for", "unknown"))
                self.fallback_for[why] = self.fallback_for.get(why, 0) + 1
        self._event(ev)
        return choice.failure

    # -- acting ------------------------------------------------------------------------------
    def _confirm_needed(self) -> bool:
        """Whether a find goal that holds here rests on a recognition not yet confirmed by a
        look around (``ExploreConfig.confirm_look_around``; a person's answer needs none)."""
        here = self.kb.topology.current_place
        return (self.config.confirm_look_around > 0 and self.goal.kind in ("find-place", "find-room")
                and here is not None and here not in self._confirmed and self.asked.get(here) != self.goal.category)

    def _confirm(self) -> Iterator[Command]:
        """Look around at the current place (one turn of ``confirm_look_around``), recompute its
        grid and semantics from the window, and log a ``confirm`` event. A generator (the turn is a
        command); returns whether the goal still holds."""
        kb = self.kb
        here = int(kb.topology.current_place)
        before = kb.semantics.top_class(here) if kb.semantics.get(here) is not None else None
        yield from self._command(Turn(self.config.confirm_look_around))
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

    def _settle(self) -> Iterator[Command]:
        """At the end of a drive, when the filter's last processed pose is more than 5 cm behind,
        turn in place by ``angular_update`` + 0.15 rad, so that the mapping loop sees where the
        robot stopped."""
        slam = self.mapper.slam
        if not self.mapper.trajectory:
            return
        last = self.mapper.trajectory[-1]
        now = slam.best_pose()
        if math.hypot(now.x - last[0], now.y - last[1]) > 0.05:
            yield from self._command(Turn(max(slam.config.angular_update, 1e-3) + 0.15))

    def _move(self, step: PlanStep) -> Iterator[Command]:
        """Drive to a step's target. Returns the outcome: ``ok``, ``blocked`` (by the true
        world), ``no_path`` (in the robot's map), ``stuck`` (no clearance around the robot in
        its map and no cell with it near), ``not_reached``, ``failed`` (the robot's own
        reason), ``gone``."""
        kb = self.kb
        if step.target not in kb.topology.graph:
            return "gone"
        path, stuck = path_in_own_map(self.mapper, self._aims(step.target), self.config.robot_radius)
        if path is None:
            return "stuck" if stuck else "no_path"
        est = self.mapper.slam.best_pose()
        # the path relative to where the robot believes it is (its body frame now)
        rel = Pose2D(est.x, est.y, est.theta).inverse().transform_points(path)
        obs = yield from self._command(FollowPath.from_points(rel))
        yield from self._settle()
        if obs.outcome.status in ("blocked", "failed"):
            self._last_reason = obs.outcome.reason
            return obs.outcome.status
        here = kb.topology.current_place
        return "ok" if here == step.target else "not_reached"

    def _question(self, place: int, step: PlanStep) -> Question:
        """The question about a place, with a figure of the knowledge base when ``figure_dir`` is set."""
        figure = None
        if self.figure_dir is not None:
            figure = draw_knowledge(self.kb, self.figure_dir / f"ask-{len(self.answers):03d}.png",
                                    background=self.mapper.global_map(),
                                    trajectory=np.array(self.mapper.trajectory).reshape(-1, 3), title=f"what is n{place}?")
        return question_about(self.kb, place, self._classes(), hoping_for=step.category, figure=figure)

    def _ask(self, step: PlanStep) -> Generator[Command, Observations, str | None]:
        place = self.kb.topology.current_place
        pid = int(place if place is not None else step.node)
        obs = yield from self._command(AskPerson(self._question(pid, step)))
        answer, who = obs.answer.category, obs.answer.who
        self.asked[pid] = answer
        self.answers.append({"place": pid, "answer": answer, "who": who, "step": self.steps})
        self.kb.set_metadata("answers", list(self.answers))
        ev = {"event": "ask", "step": self.steps, "place": place, "planned_place": step.node,
              "hoping_for": step.category, "answer": answer, "who": who}
        self._event(self._with_decision(ev))
        return answer

    # -- the run -----------------------------------------------------------------------------
    def _finish(self, status: str, reason: str) -> ExploreResult:
        kb = self.kb
        kb.flush()
        novel, affordances = novel_places_and_affordances(kb)
        kb.set_metadata("explore", {"goal": str(self.goal), "status": status, "reason": reason,
                                    "asked": {str(k): v for k, v in self.asked.items()},
                                    "blocked": [list(e) for e in sorted(self.blocked)]})
        kb.set_metadata("answers", list(self.answers))
        kb.set_metadata("expectations", {str(k): v for k, v in self.expectations.items()})
        ev = {"event": "end", "status": status, "reason": reason, "steps": self.steps,
              "distance_m": round(self.distance_m, 3), "plans": self.plans, "replans": max(0, self.plans - 1)}
        self._event(ev)
        self._close()
        traj = np.array(self.mapper.trajectory).reshape(-1, 3)
        return ExploreResult(
            status=status, reason=reason, goal=self.goal, distance_m=float(self.distance_m), steps=self.steps,
            replans=max(0, self.plans - 1), planning_s=tuple(self.planning_s),
            planning_cpu_s=tuple(self.planning_cpu_s), commit_cpu_s=tuple(self.commit_cpu_s),
            planner_calls=self.planner_calls,
            decisions=dict(self.decisions), fallback_for=dict(self.fallback_for), places=len(kb.topology.places()), placeholders=len(kb.topology.placeholders()),
            novel_places=tuple(novel), ask_affordances=affordances, asked=tuple(self.asked.items()),
            failed_actions=self.failed_actions, trajectory=traj,
            true_trajectory=np.array(self.travel.true_positions, dtype=float).reshape(-1, 2), events=tuple(self.events),
            wall_s=time.perf_counter() - self._t0, kb=kb, expectations=dict(self.expectations),
            answers=tuple(self.answers))

    def _run(self) -> Generator[Command, Observations, ExploreResult]:
        c = self.config
        self._event({"event": "start", **self.log_info, "goal": str(self.goal),
                     "start": list(self.start.as_tuple()) if self.start is not None else None, "planner": c.planner,
                     "expectations": c.expectations})
        yield from self._command(Turn(c.look_around if c.look_around > 0 else 1e-3))
        if self.kb is None or self.kb.topology.current_place is None:
            return self._finish("failed", "the mapping loop made no place at the start (no scan processed)")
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
                    if not (yield from self._confirm()):
                        need_plan, why = True, [f"{self.goal} did not hold at "
                                                f"{node_name(self.kb.topology.current_place)} after looking around"]
                    continue
                if self.goal.kind == "explore":
                    return self._finish("succeeded", "nothing left to explore: no reachable placeholder")
                return self._finish("succeeded", f"the goal {self.goal} holds at "
                                    f"{node_name(self.kb.topology.current_place)}")
            limit = self._limits()
            if limit:
                return self._finish("failed", limit)
            if need_plan or not self.plan_steps:
                if not need_plan:
                    why = ["the plan ran out"]
                failure = self._plan(view, why)
                if failure:
                    return self._finish("failed", failure)
                need_plan = False
                if not self.plan_steps:
                    reach = view.reachable()
                    left = [int(h) for h in view.placeholders() if int(h) in reach]
                    if not left:
                        return self._finish("explored_all", f"nothing left to explore and the goal {self.goal} "
                                            f"does not hold")
                    return self._finish("failed", "no plan and no frontier step although placeholders remain")
            step = self._next_step()
            before = kb_snapshot(self.kb)
            if step.action in ("move", "explore"):
                outcome = yield from self._execute_move(step)
                self._bar.update(1)
                self._bar.set_postfix(places=len(self.kb.topology.places()), dist=f"{self.distance_m:.0f}m",
                                      plans=self.plans, refresh=False)
                if outcome == "stuck":
                    self._stuck += 1
                    if self._stuck >= 3:
                        return self._finish("failed", "the robot is stuck: its own map shows no clearance "
                                            f"around it ({self._stuck} tries, looking about between them)")
                    yield from self._command(Turn(math.pi / 2))  # look about: the map around may clear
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
                monitored = self._monitored()
                changes = kb_changes(before, self.kb, self.plan_steps, target=step.target,
                                     probability_change=c.replan_probability_change,
                                     new_nodes=(c.replan_on_new_nodes and not dithering and not self._committing()
                                                and not monitored), semantics=not monitored)
                if monitored and not changes and any(s.action in ("move", "explore") for s in self.plan_steps):
                    changes = self._plan_outpriced()
                if dithering and not changes:
                    self._recent.clear()
                if changes:
                    need_plan, why = True, changes
                continue
            if step.action == "ask-person":
                answer = yield from self._ask(step)
                if self.goal.kind in ("find-place", "find-room") and answer == self.goal.category:
                    continue  # the goal holds (checked at the top)
                if self.goal.kind == "ask":
                    continue
                need_plan, why = True, [f"the person at {node_name(step.node)} said {answer!r}, "
                                        f"not {step.category!r}"]
                continue
            # recognise-place, recognise-room, assume-category, assume-beyond: the goal is checked at the top
            if self._settled_by_asking(step):  # the question the bet's cost holds: the plan's decision
                self._keep_decision()
                answer = yield from self._ask(step)
                if answer == self.goal.category:
                    continue  # the goal holds (checked at the top)
            rooms = self.kb.rooms()
            if not goal_holds(self.kb, self.goal, self._view(rooms), asked=self.asked, rooms=rooms):
                what = "assumption" if step.action in ("assume-category", "assume-beyond") else "recognition"
                need_plan, why = True, [f"{what} {step} did not hold"]
                self._event({"event": "bet_failed", "step": self.steps, "action": str(step)})

    def _execute_move(self, step: PlanStep) -> Iterator[Command]:
        if self.before_action is not None:
            self.before_action(self, step)
        kb = self.kb
        here = kb.topology.current_place
        t0 = time.perf_counter()
        d0 = self.distance_m
        self._last_reason = ""
        outcome = yield from self._move(step)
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
        ev = {"event": "action", "step": self.steps, "action": str(step), "from": here, "outcome": outcome,
              "at": kb.topology.current_place, "distance_m": round(self.distance_m - d0, 3),
              "true_pose": [round(v, 3) for v in self.travel.truth.as_tuple()] if self.travel.truth is not None else None,
              "seconds": round(time.perf_counter() - t0, 3)}
        if self._last_reason:
            ev["reason"] = self._last_reason
        self._event(self._with_decision(ev))
        return outcome
