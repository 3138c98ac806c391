"""The planners: which are installed, and running one on a problem within its time limit.

:func:`run_planner` runs the Fast Downward driver that ``up-fast-downward`` ships on the fast
writer's PDDL text, or any other installed unified-planning one-shot engine on the
unified-planning ``Problem``. An engine with a time limit runs in a child process in its own
process group, ended at the deadline (some engines, such as up_pyperplan, ignore their
timeout). Every outcome is a :class:`PlannerRun` with a :class:`PlanStatus`; nothing raises
but :func:`check_planner`, which refuses an unknown name before any work. The plans themselves
(steps, costs, validation) are :mod:`dashkb.planning.solve`'s.
"""

from __future__ import annotations

import enum
import importlib.util
import math
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

from dashkb.errors import InvalidInputError
from dashkb.planning.problems import ProblemFacts, domain_path, pddl_from_facts, problem_from_facts

__all__ = [
    "PlanStatus",
    "DEFAULT_PLANNER",
    "FD_SEARCH",
    "installed_planners",
    "fast_downward_driver",
    "PlannerRun",
    "run_planner",
    "check_planner",
]

DEFAULT_PLANNER = "fast-downward"

#: Fast Downward search configurations by planner name (no spaces: unified-planning's engine
#: splits its search option on whitespace).
FD_SEARCH = {
    "fast-downward": "let(h,ff(),eager_wastar([h],preferred=[h],w=2))",
    "fast-downward-opt": "astar(lmcut())",
}


class PlanStatus(str, enum.Enum):
    """The outcome of planning."""

    SOLVED = "solved"
    UNSOLVABLE = "unsolvable"
    TIMEOUT = "timeout"
    PLANNER_NOT_INSTALLED = "planner_not_installed"
    ERROR = "error"

    def __str__(self) -> str:
        return self.value


def installed_planners() -> tuple[str, ...]:
    """The one-shot planners unified-planning finds installed (by name)."""
    if importlib.util.find_spec("unified_planning") is None:
        return ()
    from unified_planning.environment import get_environment

    factory = get_environment().factory
    out = []
    for name in factory.engines:
        if "[" in name:
            continue
        try:
            if factory.engine(name).is_oneshot_planner():
                out.append(name)
        except Exception:  # an engine that fails to load is not installed in any useful sense
            continue
    return tuple(out)


def fast_downward_driver() -> Path | None:
    """The Fast Downward driver script shipped by ``up-fast-downward``, or None."""
    # located without importing the package (which imports unified-planning: seconds)
    spec = importlib.util.find_spec("up_fast_downward")
    if spec is None or not spec.submodule_search_locations:
        return None
    p = Path(list(spec.submodule_search_locations)[0]) / "downward" / "fast-downward.py"
    return p if p.is_file() else None


@dataclass(frozen=True)
class PlannerRun:
    """One planner run: its status, the plan's actions as PDDL strings (``(move n0 n1)``),
    the reason when there is no plan, and its wall-clock time [s]."""

    status: PlanStatus
    lines: tuple[str, ...] = ()
    reason: str = ""
    seconds: float = 0.0


def _kill(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    proc.wait()


def _run_fast_downward(facts: ProblemFacts, planner: str, timeout: float | None,
                       search: str | None, text: str | None = None) -> PlannerRun:
    driver = fast_downward_driver()
    if driver is None:
        return PlannerRun(PlanStatus.PLANNER_NOT_INSTALLED, reason="up-fast-downward is not installed")
    text = pddl_from_facts(facts) if text is None else text
    config = ["--search", search if search is not None else FD_SEARCH[planner]]
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="dashkb-fd-") as tmp:
        prob = Path(tmp) / "problem.pddl"
        prob.write_text(text)
        plan_file = Path(tmp) / "plan"
        cmd = [sys.executable, str(driver), "--plan-file", str(plan_file), "--log-level", "warning"]
        if timeout is not None:
            cmd += ["--overall-time-limit", f"{max(1, math.ceil(timeout))}s"]
        cmd += [str(domain_path(facts.level)), str(prob)] + config
        proc = subprocess.Popen(cmd, cwd=tmp, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                start_new_session=True)
        try:
            out, _ = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            _kill(proc)
            return PlannerRun(PlanStatus.TIMEOUT, reason=f"{planner} found no plan within {timeout:g} s",
                              seconds=time.perf_counter() - t0)
        seconds = time.perf_counter() - t0
        rc = proc.returncode
        if rc in (0, 1, 2, 3) and plan_file.is_file():
            lines = tuple(ln.strip() for ln in plan_file.read_text().splitlines()
                          if ln.strip() and not ln.strip().startswith(";"))
            return PlannerRun(PlanStatus.SOLVED, lines, seconds=seconds)
        if rc in (10, 11, 12):
            return PlannerRun(PlanStatus.UNSOLVABLE, reason="", seconds=seconds)
        # 21/23: out of time in translate/search; a component ended by the CPU-time limit the
        # driver sets (SIGXCPU, or SIGKILL at the hard limit) comes back as 256 - signal
        cpu_limit = {-signal.SIGXCPU, 256 - signal.SIGXCPU, -signal.SIGKILL, 256 - signal.SIGKILL}
        if rc in (21, 23) or (timeout is not None and rc in cpu_limit):
            return PlannerRun(PlanStatus.TIMEOUT, reason=f"{planner} found no plan within {timeout:g} s",
                              seconds=seconds)
        tail = " | ".join((out or "").strip().splitlines()[-5:])
        what = {20: "ran out of memory while translating", 22: "ran out of memory while searching",
                24: "ran out of memory while searching"}.get(rc, f"failed with exit code {rc}")
        return PlannerRun(PlanStatus.ERROR, reason=f"{planner} {what}: {tail}", seconds=seconds)


def _run_up(facts: ProblemFacts, planner: str, timeout: float | None, search: str | None) -> PlannerRun:
    """A unified-planning engine; with a time limit, in a child process ended at the deadline
    (some engines, up_pyperplan among them, ignore ``timeout``)."""
    if timeout is None:
        return _run_up_here(facts, planner, timeout, search)
    ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
    receive, send = ctx.Pipe(duplex=False)
    t0 = time.perf_counter()
    child = ctx.Process(target=_up_child, args=(send, facts, planner, timeout, search), daemon=True)
    child.start()
    send.close()
    try:
        answered = receive.poll(timeout + UP_DEADLINE_GRACE_S)
        outcome = receive.recv() if answered else None
    except EOFError:  # the child died without answering
        outcome = ("died", f"exit code {child.exitcode}")
    finally:
        receive.close()
        if child.is_alive():
            try:
                os.killpg(child.pid, signal.SIGKILL)  # the child and any planner process it started
            except (ProcessLookupError, PermissionError):
                child.kill()
        child.join()
    seconds = time.perf_counter() - t0
    if outcome is None:
        return PlannerRun(PlanStatus.TIMEOUT, reason=f"{planner} found no plan within {timeout:g} s "
                          "(ended at the deadline)", seconds=seconds)
    kind, value = outcome
    if kind == "run":
        return PlannerRun(value.status, value.lines, value.reason, seconds)
    if kind == "died":
        return PlannerRun(PlanStatus.ERROR, reason=f"{planner} ended without an answer ({value})", seconds=seconds)
    return PlannerRun(PlanStatus.ERROR, reason=f"{planner} failed: {value}", seconds=seconds)


#: [s] how long after its time limit a planner's child process may still hand back its answer.
UP_DEADLINE_GRACE_S = 0.25


def _up_child(conn, facts, planner, timeout, search) -> None:  # pragma: no cover - runs in the child
    os.setsid()  # its own process group: ended with every process it starts
    try:
        outcome = ("run", _run_up_here(facts, planner, timeout, search))
    except Exception as exc:  # noqa: BLE001 - reported to the parent as an ERROR status
        outcome = ("error", f"{type(exc).__name__}: {exc}")
    try:
        conn.send(outcome)
    finally:
        conn.close()
        os._exit(0)


def _run_up_here(facts: ProblemFacts, planner: str, timeout: float | None, search: str | None) -> PlannerRun:
    from unified_planning.engines import PlanGenerationResultStatus as S
    from unified_planning.environment import get_environment
    from unified_planning.shortcuts import OneshotPlanner

    costs = planner not in ("pyperplan", "pyperplan-opt")
    if not costs and facts.costs:
        facts = ProblemFacts(facts.domain, facts.name, facts.objects, facts.atoms, [], facts.goals, costs=False)
    problem = problem_from_facts(facts)
    env = get_environment()
    env.credits_stream = None
    params = None
    if planner == "fast-downward":  # the same search as the direct route (not LAMA-first)
        params = {"fast_downward_search_config": search if search is not None else FD_SEARCH[planner]}
    t0 = time.perf_counter()
    with warnings.catch_warnings(), open(os.devnull, "w") as sink:
        warnings.simplefilter("ignore")
        with OneshotPlanner(name=planner, params=params) as engine:
            engine.skip_checks = True
            res = engine.solve(problem, timeout=timeout, output_stream=sink)
    seconds = time.perf_counter() - t0
    if res.status in (S.SOLVED_SATISFICING, S.SOLVED_OPTIMALLY) and res.plan is not None:
        lines = tuple("(" + " ".join([a.action.name] + [str(p) for p in a.actual_parameters]) + ")"
                      for a in res.plan.actions)
        return PlannerRun(PlanStatus.SOLVED, lines, seconds=seconds)
    if res.status in (S.UNSOLVABLE_PROVEN, S.UNSOLVABLE_INCOMPLETELY):
        return PlannerRun(PlanStatus.UNSOLVABLE, seconds=seconds)
    if res.status == S.TIMEOUT:
        return PlannerRun(PlanStatus.TIMEOUT, reason=f"{planner} found no plan within {timeout:g} s", seconds=seconds)
    logs = " | ".join(m.message.strip()[-200:] for m in (res.log_messages or [])[-2:])
    return PlannerRun(PlanStatus.ERROR, reason=f"{planner} ended with {res.status.name}: {logs}", seconds=seconds)


def run_planner(facts: ProblemFacts, planner: str = DEFAULT_PLANNER, *, timeout: float | None = 60.0,
                search: str | None = None, route: str = "auto", text: str | None = None) -> PlannerRun:
    """Run a planner on problem facts (either level) and return its raw outcome.

    Args:
        facts: the problem (:func:`~dashkb.planning.problems.place_facts` or the room level's).
        planner: a unified-planning one-shot planner name.
        timeout: [s] the time limit (None: none).
        search: a Fast Downward search configuration (default :data:`FD_SEARCH`).
        route: ``"auto"`` (the direct driver for Fast Downward, unified-planning's engines
            otherwise), ``"direct"`` or ``"up"``.
        text: the facts' PDDL text if already written.

    Returns:
        A :class:`PlannerRun`; expected outcomes are its status, not exceptions.
    """
    if route not in ("auto", "direct", "up"):
        raise InvalidInputError(f"route must be 'auto', 'direct' or 'up', got {route!r}")
    if timeout is not None and not timeout > 0:
        raise InvalidInputError(f"timeout must be > 0 [s] or None, got {timeout!r}")
    if route == "direct" and planner not in FD_SEARCH:
        raise InvalidInputError(f"route='direct' is for {sorted(FD_SEARCH)}, not {planner!r}")
    direct = planner in FD_SEARCH and route in ("auto", "direct")
    # the direct route needs only the driver (importing unified-planning's engines takes seconds)
    if not (direct and fast_downward_driver() is not None):
        installed = installed_planners()
        if planner not in installed:
            return PlannerRun(PlanStatus.PLANNER_NOT_INSTALLED,
                        reason=f"planner {planner!r} is not installed; installed: {', '.join(installed) or 'none'}")
    if direct:
        return _run_fast_downward(facts, planner, timeout, search, text)
    return _run_up(facts, planner, timeout, search)


def check_planner(planner: str) -> None:
    """Raise InvalidInputError when no planner of this name is installed (a command checks its
    ``--planner`` before it starts; the solve functions report it as a status instead)."""
    if not isinstance(planner, str) or not planner:
        raise InvalidInputError(f"a planner name must be non-empty text, got {planner!r}")
    if planner in FD_SEARCH and fast_downward_driver() is not None:
        return
    installed = installed_planners()
    if planner not in installed:
        raise InvalidInputError(f"planner {planner!r} is not installed; installed: {', '.join(installed) or 'none'}")
