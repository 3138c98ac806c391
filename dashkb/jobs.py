"""The jobs of the ``dashkb explore``, ``dashkb plan`` and ``dashkb demo`` commands.

* :func:`run_explore`: the loop in a simulated world (:func:`dashkb.simulation.simulated_loop`),
  its figures, knowledge base, PDDL problems and log; the person who answers is the simulated
  one, a person at the terminal (``ask="terminal"``) or nobody;
* :func:`run_plan`: one problem on a saved knowledge base;
* :func:`run_demo`: the main job, finding a meeting room on a generated office floor.

The model and the novelty threshold of a run (:func:`load_model`) are in its summary
(``model``, ``novelty_threshold``), and the CLI prints them.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import replace
from pathlib import Path

from dashkb.abox.kb import KnowledgeBase
from dashkb.abox.mapping import MappingConfig, draw_knowledge
from dashkb.abox.rdf import kb_id_from_name
from dashkb.errors import InvalidInputError
from dashkb.perception.io import atomic_write_text, json_default
from dashkb.perception.world import world_from_name
from dashkb.planning.explore import ExploreResult
from dashkb.planning.goal_tests import with_named_places
from dashkb.planning.goals import parse_goal
from dashkb.planning.hierarchy import plan as plan_fn
from dashkb.planning.loop_config import ExploreConfig, loop_mapping_config
from dashkb.planning.person import TerminalPerson
from dashkb.planning.problems import domain_path, pddl_problem_text
from dashkb.planning.solve import DEFAULT_PLANNER, PlanResult
from dashkb.planning.view import planning_view_from_kb
from dashkb.simulation import default_start_pose, simulated_loop, true_outcome
from dashkb.tbox.models import default_model, load_trained

__all__ = ["run_explore", "run_plan", "run_demo", "load_model", "ASK_MODES"]

#: Who answers the robot's questions in ``dashkb explore --ask``.
ASK_MODES = ("simulated", "terminal", "none")


def load_model(world_name: str, model_path, data_dir, cache_dir, progress: bool, training: str = "auto"):
    """The DGSM of a run and its info: ``model_path`` (a saved DGSM with the info beside it,
    :func:`~dashkb.tbox.models.load_trained`; ``source`` "file" unless that info says otherwise),
    else the default model for the world (:func:`~dashkb.tbox.models.default_model`)."""
    if model_path is not None:
        model, info = load_trained(model_path)
        thr = getattr(model, "novelty_threshold_", None)
        if thr is not None:  # the model's own threshold, as stored with its weights
            info["novelty_threshold"] = float(thr)
        return model, info
    return default_model(world_name, training=training, data_dir=data_dir, cache_dir=cache_dir, progress=progress)


def _one_run(world, goal, model, info, out: Path, *, config: ExploreConfig, mapping: MappingConfig, start, seed: int,
             progress: bool, title: str, novelty_threshold, ask: str, observers=()) -> tuple[ExploreResult, dict]:
    out.mkdir(parents=True, exist_ok=True)
    loop, robot, person = simulated_loop(
        world, goal, model, start=start, config=config, mapping=mapping, rng=seed,
        novelty_threshold=novelty_threshold, temperature=float(getattr(model, "temperature_", 1.0)),
        kb_id=kb_id_from_name(f"{world.name}-explore"), pddl_dir=out / "pddl", log_path=out / "plans.jsonl",
        progress=progress, figure_dir=out / "questions" if ask == "terminal" else None, observers=observers)
    res = loop.run(robot, TerminalPerson() if ask == "terminal" else person)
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
        "policy": config.policy,
        "ask": ask,
        "kb": str(kb_dir),
        "figures": [str(fig)],
        "pddl": str(out / "pddl"),
        "plans_log": str(out / "plans.jsonl"),
        "problems_written": loop.planner_calls,
    })
    summary.update(true_outcome(world, goal, res))
    return res, summary


def run_explore(*, world: str, goal: str, out_dir: str | os.PathLike, planner: str = DEFAULT_PLANNER,
                expectations: bool = True, start=None, model_path=None, data_dir=None, cache_dir=None,
                seed: int = 0, max_steps: int | None = None, compare: bool = False, particles: int | None = None,
                progress: bool = True, training: str = "auto", config: ExploreConfig | None = None,
                mapping: MappingConfig | None = None, novelty_threshold: float | None = None,
                ask: str = "simulated", observers=(), policy: str | None = None) -> dict:
    """The ``dashkb explore`` job: the loop on a world, its figures, knowledge base, PDDL problems
    and log written under ``out_dir``; returns the JSON summary. ``observers``: see
    :class:`~dashkb.planning.explore.ExploreLoop` (the first run's only, not the ``compare`` run's).

    With ``compare`` the same world, start and goal also run with plain nearest-placeholder
    exploration (semantic expectations off) under ``out_dir/nearest``; the summary's
    ``compare`` holds both distances. ``ask``: who answers the robot's questions,
    ``"simulated"`` (the world's annotation), ``"terminal"`` (a person at the terminal,
    :class:`~dashkb.planning.person.TerminalPerson`; a figure per question under
    ``out_dir/questions``) or ``"none"`` (no questions: ``ExploreConfig.ask_person`` off).
    ``policy``: ``ExploreConfig.policy`` (None: the config's).

    Raises:
        InvalidInputError: ``ask`` is none of those.
    """
    if ask not in ASK_MODES:
        raise InvalidInputError(f"ask must be one of {ASK_MODES}, got {ask!r}")
    t0 = time.perf_counter()
    goal_v = parse_goal(goal)
    out = Path(out_dir)
    w = world_from_name(world, data_dir=data_dir)
    model, info = load_model(world, model_path, data_dir, cache_dir, progress, training)
    threshold = novelty_threshold if novelty_threshold is not None else info.get("novelty_threshold")
    if threshold is None:
        threshold = getattr(model, "novelty_threshold_", None)
    cfg = config or ExploreConfig()
    changes = {"planner": planner, "expectations": bool(expectations)}
    if max_steps is not None:
        changes["max_steps"] = int(max_steps)
    if ask == "none":
        changes["ask_person"] = False
    if policy is not None:
        changes["policy"] = policy
    cfg = replace(cfg, **changes)
    mapping = loop_mapping_config() if mapping is None else mapping
    if particles is not None:
        mapping = replace(mapping, slam=replace(mapping.slam, particles=int(particles)))
    start_pose = default_start_pose(w) if start is None else start
    res, summary = _one_run(w, goal_v, model, info, out, config=cfg, mapping=mapping, start=start_pose, seed=seed,
                            progress=progress, title=f"{w.name} {goal_v}", novelty_threshold=threshold, ask=ask,
                            observers=observers)
    summary["model"] = {k: v for k, v in info.items() if isinstance(v, (str, int, float, bool))}
    summary["novelty_threshold"] = threshold
    if compare:
        other = replace(cfg, expectations=not cfg.expectations)
        res2, s2 = _one_run(w, goal_v, model, info, out / ("nearest" if cfg.expectations else "expectations"),
                            config=other, mapping=mapping, start=start_pose, seed=seed, progress=progress,
                            title=f"{w.name} {goal_v} ({'expectations' if other.expectations else 'nearest placeholder'})",
                            novelty_threshold=threshold, ask=ask)
        sem, near = (summary, s2) if cfg.expectations else (s2, summary)
        summary["compare"] = {
            "expectations": {k: sem[k] for k in ("status", "reason", "distance_m", "replans", "steps", "planning_s",
                                                  "decisions", "final_true_room", "goal_true")},
            "nearest_placeholder": {k: near[k] for k in ("status", "reason", "distance_m", "replans", "steps",
                                                          "planning_s", "decisions", "final_true_room", "goal_true")},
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
    ``expectations`` is on, and the answers a person gave in that run (``explore.asked``) as
    facts (:func:`~dashkb.planning.goal_tests.with_named_places`). The domain and problem PDDL go to ``pddl_out`` (``domain.pddl``,
    ``problem.pddl``). Returns the result and the JSON summary.
    """
    kb = KnowledgeBase.load(kb_path, verify_rdf=False)
    goal_v = parse_goal(goal)
    exp = {}
    if expectations:
        exp = {int(k): dict(v) for k, v in (kb.metadata.get("expectations") or {}).items()}
    holders = set(kb.topology.placeholders())
    exp = {k: v for k, v in exp.items() if k in holders}
    kwargs = {} if robot is None else {"robot": int(robot)}
    view = planning_view_from_kb(kb, expectations=exp, **kwargs)
    # what a person named during a run is a fact (the place and its room are of that category)
    asked = {int(k): v for k, v in ((kb.metadata.get("explore") or {}).get("asked") or {}).items()}
    view = with_named_places(view, asked)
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
             progress: bool = True, max_steps: int = 400, policy: str | None = None) -> dict:
    """The main job (``dashkb demo``, ``make demo``): the plan-and-explore loop from scratch on a
    generated office floor (default ``generated:0``), finding a meeting room, with the default
    DGSM (generated worlds are modelled on generated training floors, trained on first use
    and cached; COLD floors on the other floors); figures, knowledge base, PDDL problems, the
    log and ``summary.json`` under ``out_dir``."""
    t0 = time.perf_counter()
    training = "generated" if not world.startswith("cold:") else "auto"
    summary = run_explore(world=world, goal=goal, out_dir=out_dir, data_dir=data_dir, cache_dir=cache_dir, seed=seed,
                          max_steps=max_steps, progress=progress, training=training, policy=policy)
    summary["wall_s"] = round(time.perf_counter() - t0, 3)
    atomic_write_text(Path(out_dir) / "summary.json", json.dumps(summary, indent=2, default=json_default) + "\n")
    return summary

