"""Problem adapters: a planning view and a goal -> facts -> PDDL text or a unified-planning Problem.

The action schemas are in ``domains/places.pddl`` (place level) and ``domains/rooms.pddl``
(room level); an adapter only states facts. :func:`place_facts` derives them from a
:class:`~dashkb.planning.view.PlanningView` once; two writers serialise them:

* :func:`pddl_from_facts`, the **fast writer**: one line per fact, in time linear in the number
  of facts. unified-planning's ``PDDLWriter`` computes ``Problem.initial_values``, which grounds
  every fluent over every tuple of objects (``path`` over all node pairs): quadratic, about
  130-180 s for 1,600 places. The fast writer never enumerates what is false.
* :func:`problem_from_facts`: a unified-planning ``Problem`` on the domain parsed from its file
  (for the engines unified-planning runs, for its validator, and to check the fast writer:
  ``PDDLWriter`` on this Problem writes the same facts as the fast writer, up to order, see
  :func:`pddl_problem_signature`).

Facts per goal (``prune=True``, the default, leaves out facts no action towards the goal
reads; the plans are the same):

* always: ``(at robot)``, ``(explored place)``, ``(placeholder node)``, and both directions of
  every path with its ``path-cost``;
* ``find-place``: ``(of-category n c)`` + ``category-cost`` for the categories of P >= the
  cost model's ``min_known_probability`` (novel places: none); ``find-room``:
  ``(in-room n r)``, ``(room-category r c)`` + ``room-cost`` (the same threshold); both: the
  placeholders' bets on the goal's category (unless ``assume=False``;
  :func:`~dashkb.planning.bets.goal_bets`), ``(expected-category n c)`` + ``assume-cost`` and,
  for a view with a room prior, ``(expected-beyond n c)`` + ``beyond-cost``, and ``(novel n)``, ``(novel-answer c)`` + ``answer-cost``, for P >= ``min_probability``;
* ``ask``: the novel places and the answers.

``explore`` and ``ask`` mean the *reachable* placeholders and novel places: those not connected
to the robot by known paths are left out of the goal (:func:`unreachable_targets`, listed in
``ProblemFacts.left_out`` and in a plan's ``left_out``), so that there is a plan while anything
is reachable.

Examples:
    >>> from dashkb.planning.view import planning_view
    >>> v = planning_view(places={0: (0, 0), 1: (0.8, 0)}, paths=[(0, 1, 1.0, 0.8)], robot=0)
    >>> print(pddl_problem_text(v, "at:1"))  # doctest: +NORMALIZE_WHITESPACE
    (define (problem dash-at-1)
     (:domain dash-places)
     (:objects
       n0 n1 - node
     )
     (:init
      (at n0)
      (explored n0)
      (explored n1)
      (path n0 n1)
      (path n1 n0)
      (= (path-cost n0 n1) 20)
      (= (path-cost n1 n0) 20)
      (= (total-cost) 0)
     )
     (:goal (and
       (at n1)
     ))
     (:metric minimize (total-cost))
    )
    <BLANKLINE>
"""

from __future__ import annotations

import functools
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from dashkb.errors import InvalidInputError
from dashkb.planning.bets import goal_answers, goal_bets
from dashkb.planning.costs import CostModel
from dashkb.planning.goals import Goal, parse_goal
from dashkb.planning.view import PlanningView, node_name

__all__ = [
    "ProblemFacts",
    "unreachable_targets",
    "domains_dir",
    "domain_path",
    "place_facts",
    "pddl_from_facts",
    "pddl_problem_text",
    "problem_from_facts",
    "problem_from_view",
    "pddl_problem_signature",
]

_DOMAINS = {"places": ("places.pddl", "dash-places"), "rooms": ("rooms.pddl", "dash-rooms")}


def domains_dir() -> Path:
    """The repository's ``domains/`` folder."""
    return Path(__file__).resolve().parents[2] / "domains"


def domain_path(level: str = "places") -> Path:
    """The PDDL domain file of a level: ``"places"`` or ``"rooms"``."""
    if level not in _DOMAINS:
        raise InvalidInputError(f"level must be one of {sorted(_DOMAINS)}, got {level!r}")
    return domains_dir() / _DOMAINS[level][0]


@dataclass(frozen=True)
class ProblemFacts:
    """The facts of one planning problem, ready for a writer.

    Attributes:
        domain: the PDDL domain name (``dash-places`` or ``dash-rooms``).
        name: the problem name.
        objects: type name -> object names, in writing order.
        atoms: true ground atoms ``(predicate, arg, ...)``.
        values: ground numeric values ``((function, arg, ...), value)`` (integers).
        goals: goal atoms (a conjunction; empty: the goal holds already).
        costs: whether the problem minimises action costs (False: plan length, for planners
            without action costs; ``values`` is then empty).
        left_out: node ids of an ``explore`` / ``ask`` goal's targets left out of the goal
            because the robot cannot reach them (:func:`unreachable_targets`).
    """

    domain: str
    name: str
    objects: dict[str, list[str]]
    atoms: list[tuple[str, ...]]
    values: list[tuple[tuple[str, ...], int]]
    goals: list[tuple[str, ...]]
    costs: bool = True
    value_of: dict = field(default=None, repr=False, compare=False)
    left_out: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if self.value_of is None:
            object.__setattr__(self, "value_of", dict(self.values))

    @property
    def n_facts(self) -> int:
        return len(self.atoms) + len(self.values)

    @property
    def level(self) -> str:
        return "rooms" if self.domain == "dash-rooms" else "places"


def _problem_name(goal: Goal) -> str:
    return "dash-" + re.sub(r"[^a-z0-9-]+", "-", str(goal).lower()).strip("-")


def unreachable_targets(view: PlanningView, goal: str | Goal, reach: set[int] | None = None) -> tuple[int, ...]:
    """The targets of an ``explore`` goal (placeholders) or an ``ask`` goal (novel places) that
    the robot cannot reach over known paths, sorted; ``()`` for every other goal.

    Args:
        view: the planning view.
        goal: the goal.
        reach: :meth:`PlanningView.reachable` of the view, when known.

    Examples:
        >>> from dashkb.planning.view import planning_view
        >>> v = planning_view(places={0: (0, 0)}, placeholders={1: (0.8, 0), 2: (5, 5)},
        ...                   paths=[(0, 1, 0.9)], robot=0)
        >>> unreachable_targets(v, "explore"), unreachable_targets(v, "at:1")
        ((2,), ())
    """
    goal = parse_goal(goal)
    if goal.kind == "explore":
        targets = [int(h) for h in view.placeholders()]
    elif goal.kind == "ask" and goal.node is None:
        targets = sorted(int(v) for v in view.novel)
    else:
        return ()
    if not targets:
        return ()
    reach = view.reachable() if reach is None else reach
    return tuple(sorted(t for t in targets if t not in reach))


def place_facts(view: PlanningView, goal: str | Goal, costs: CostModel = CostModel(), *,
                assume: bool = True, prune: bool = True, with_costs: bool = True) -> ProblemFacts:
    """The place-level facts (``domains/places.pddl``) of a view and a goal.

    Args:
        view: the planning view.
        goal: a goal (see :mod:`dashkb.planning.goals`).
        costs: the cost model (see :mod:`dashkb.planning.costs`).
        assume: state the placeholders' expected categories (the assumptive actions);
            False plans as if the DGSM expected nothing at placeholders.
        prune: leave out facts no action towards the goal reads (see the module docstring).
        with_costs: state action costs (False for planners without them: plan length).

    Raises:
        InvalidInputError: an ``at`` or ``ask:PLACE`` goal names a node not in the view.
    """
    goal = parse_goal(goal)
    if goal.node is not None and goal.node not in view:
        raise InvalidInputError(f"goal {goal}: node {goal.node} is not in the planning view "
                                f"({view.n_places} places, {view.n_placeholders} placeholders)")
    kind = goal.kind
    left_out = unreachable_targets(view, goal)
    semantic_place = not prune or kind == "find-place"
    semantic_room = not prune or kind == "find-room"
    gaps = not prune or kind in ("find-place", "find-room")
    asking = not prune or kind in ("find-place", "find-room", "ask")
    minp, mink = costs.min_probability, costs.min_known_probability

    names = [node_name(v) for v in view.nodes.tolist()]
    atoms: list[tuple[str, ...]] = [("at", node_name(view.robot))]
    values: list[tuple[tuple[str, ...], int]] = []
    ph = view.placeholder.tolist()
    atoms.extend(("explored", nm) for nm, h in zip(names, ph) if not h)
    atoms.extend(("placeholder", nm) for nm, h in zip(names, ph) if h)
    pc = costs.paths(view.probability, view.length_m).tolist() if view.n_paths else []
    for (a, b), c in zip(view.edges.tolist(), pc):
        na, nb = node_name(a), node_name(b)
        atoms.append(("path", na, nb))
        atoms.append(("path", nb, na))
        if with_costs:
            values.append((("path-cost", na, nb), c))
            values.append((("path-cost", nb, na), c))
    cats: set[str] = set()
    rooms: list[str] = []

    def stated(pred: str, fn: str, args: tuple[str, ...], p: float, extra: int = 0) -> None:
        atoms.append((pred, *args))
        if with_costs:
            values.append(((fn, *args), extra + costs.probability(p)))

    if semantic_place:
        for node in sorted(view.categories):
            if node in view.novel:
                continue
            for c, p in sorted(view.categories[node].items()):
                if p >= mink:
                    cats.add(c)
                    stated("of-category", "category-cost", (node_name(node), c), p)
    if semantic_room:
        for r in view.rooms:
            rn = f"r{r.id}"
            kept = [(c, p) for c, p in sorted(r.categories.items()) if p >= mink]
            if not kept or not r.places:
                continue
            rooms.append(rn)
            atoms.extend(("in-room", node_name(p), rn) for p in r.places)
            for c, p in kept:
                cats.add(c)
                stated("room-category", "room-cost", (rn, c), p)
    if gaps and assume:
        target = goal.category if kind in ("find-place", "find-room") else None
        if not prune:  # the other categories' expectations, as the DGSM gives them
            for node in sorted(view.expectations):
                for c, p in sorted(view.expectations[node].items()):
                    if p >= minp and c != target:
                        cats.add(c)
                        stated("expected-category", "assume-cost", (node_name(node), c), p)
        if target is not None:
            for node, pred, fn, p, extra in goal_bets(view, target, costs):
                cats.add(target)
                stated(pred, fn, (node_name(node), target), p, extra=extra)
    if asking and view.novel:
        atoms.extend(("novel", node_name(v)) for v in sorted(view.novel))
        target = goal.category if (prune and kind in ("find-place", "find-room")) else None
        for c in sorted(view.novel_answers):
            if target is not None and c != target:
                continue  # only the goal's category answers towards a find goal
            for v, p in goal_answers(view, c, costs).items():
                cats.add(c)
                stated("novel-answer", "answer-cost", (node_name(v), c), p, extra=int(costs.ask_cost))

    if kind == "at":
        goals = [("at", node_name(goal.node))]
    elif kind == "find-place":
        goals = [("found-place", goal.category)]
        cats.add(goal.category)
    elif kind == "find-room":
        goals = [("found-room", goal.category)]
        cats.add(goal.category)
    elif kind == "explore":
        lost = set(left_out)
        goals = [("explored", node_name(v)) for v, h in zip(view.nodes.tolist(), ph) if h and v not in lost]
    elif goal.node is not None:  # ask:PLACE
        goals = [("asked", node_name(goal.node))]
    else:
        goals = [("asked", node_name(v)) for v in sorted(view.novel) if v not in set(left_out)]
    objects = {"node": names}
    if cats:
        objects["category"] = sorted(cats)
    if rooms:
        objects["room"] = rooms
    return ProblemFacts("dash-places", _problem_name(goal), objects, atoms, values, goals, with_costs,
                        left_out=left_out)


def _atom(t: tuple[str, ...]) -> str:
    return "(" + " ".join(t) + ")"


def pddl_from_facts(facts: ProblemFacts) -> str:
    """The fast writer: PDDL problem text of the facts, one line per fact (linear time)."""
    out = [f"(define (problem {facts.name})", f" (:domain {facts.domain})", " (:objects"]
    for t, objs in facts.objects.items():
        if objs:
            out.append(f"   {' '.join(objs)} - {t}")
    out.append(" )")
    out.append(" (:init")
    for a in facts.atoms:
        out.append("  " + _atom(a))
    for key, v in facts.values:
        out.append(f"  (= {_atom(key)} {int(v)})")
    if facts.costs:
        out.append("  (= (total-cost) 0)")
    out.append(" )")
    out.append(" (:goal (and")
    out.extend("   " + _atom(g) for g in facts.goals)
    out.append(" ))")
    if facts.costs:
        out.append(" (:metric minimize (total-cost))")
    out.append(")")
    return "\n".join(out) + "\n"


def pddl_problem_text(view: PlanningView, goal: str | Goal, costs: CostModel = CostModel(), **kwargs) -> str:
    """PDDL problem text (for ``domains/places.pddl``) of a view and a goal, by the fast writer.

    Keyword arguments go to :func:`place_facts`.
    """
    return pddl_from_facts(place_facts(view, goal, costs, **kwargs))


@functools.lru_cache(maxsize=4)
def _template(path: str, domain_name: str, mtime: float):
    """The domain parsed by unified-planning with a stub problem that minimises total-cost
    (so that the reader turns the total-cost increases into the action-cost metric)."""
    # unified-planning is imported where a Problem is asked for, never at import: it is heavy
    # (seconds), and the Fast Downward route of the planning package needs none of it
    from unified_planning.io import PDDLReader

    stub = (f"(define (problem stub) (:domain {domain_name}) (:init (= (total-cost) 0)) (:goal (and)) "
            f"(:metric minimize (total-cost)))")
    return PDDLReader().parse_problem_string(Path(path).read_text(), stub)


def problem_from_facts(facts: ProblemFacts):
    """A unified-planning ``Problem`` on the facts' domain (parsed from ``domains/``).

    Without costs (``facts.costs`` False) the Problem has no quality metric and no numeric
    values: the form planners without action costs (pyperplan) accept.
    """
    from unified_planning.model import Object

    path = domain_path(facts.level)
    tpl = _template(str(path), facts.domain, path.stat().st_mtime)
    problem = tpl.clone()
    problem.name = facts.name
    if not facts.costs:
        problem.clear_quality_metrics()
    objs = {}
    for t, names in facts.objects.items():
        ut = problem.user_type(t)
        for nm in names:
            o = Object(nm, ut)
            objs[nm] = o
        problem.add_objects([objs[nm] for nm in names])
    fluents = {f.name: f for f in problem.fluents}
    em = problem.environment.expression_manager
    try:
        for a in facts.atoms:
            problem.set_initial_value(fluents[a[0]](*(objs[x] for x in a[1:])), True)
        if facts.costs:
            for key, v in facts.values:
                problem.set_initial_value(fluents[key[0]](*(objs[x] for x in key[1:])), em.Int(int(v)))
        for g in facts.goals:
            problem.add_goal(fluents[g[0]](*(objs[x] for x in g[1:])))
    except KeyError as e:
        raise InvalidInputError(f"fact names {e.args[0]!r}, which is not a predicate, function or object of "
                                f"{facts.domain}") from None
    return problem


def problem_from_view(view: PlanningView, goal: str | Goal, costs: CostModel = CostModel(), **kwargs):
    """A unified-planning ``Problem`` of a view and a goal (keyword arguments: :func:`place_facts`)."""
    return problem_from_facts(place_facts(view, goal, costs, **kwargs))


_TOKEN = re.compile(r"\(|\)|[^\s()]+")


def _sexpr(text: str):
    text = re.sub(r";[^\n]*", "", text)
    stack: list[list] = [[]]
    for tok in _TOKEN.findall(text):
        if tok == "(":
            stack.append([])
        elif tok == ")":
            if len(stack) < 2:
                raise InvalidInputError("unbalanced parentheses in PDDL text")
            done = stack.pop()
            stack[-1].append(done)
        else:
            stack[-1].append(tok.lower())
    if len(stack) != 1 or len(stack[0]) != 1:
        raise InvalidInputError("PDDL text must hold exactly one balanced (define ...)")
    return stack[0][0]


def _flat(x) -> str:
    return "(" + " ".join(_flat(y) for y in x) + ")" if isinstance(x, list) else x


def pddl_problem_signature(text: str) -> dict:
    """A PDDL problem's content, independent of order, layout and names of problem and domain.

    Returns:
        ``{"objects": {(name, type)}, "init": Counter of facts, "goal": Counter of goal atoms,
        "metric": str or None}``: two texts state the same problem when these are equal.
    """
    tree = _sexpr(text)
    if not (isinstance(tree, list) and tree and tree[0] == "define"):
        raise InvalidInputError("not a PDDL (define ...) form")
    out = {"objects": set(), "init": Counter(), "goal": Counter(), "metric": None}
    for sec in tree[1:]:
        if not isinstance(sec, list) or not sec:
            continue
        head = sec[0]
        if head == ":objects":
            pending = []
            items = sec[1:]
            i = 0
            while i < len(items):
                if items[i] == "-":
                    out["objects"].update((nm, items[i + 1]) for nm in pending)
                    pending = []
                    i += 2
                else:
                    pending.append(items[i])
                    i += 1
            out["objects"].update((nm, "object") for nm in pending)
        elif head == ":init":
            out["init"].update(_flat(f) for f in sec[1:])
        elif head == ":goal":
            g = sec[1] if len(sec) > 1 else []
            atoms = g[1:] if isinstance(g, list) and g and g[0] == "and" else [g]
            out["goal"].update(_flat(a) for a in atoms if a != [])
        elif head == ":metric":
            out["metric"] = " ".join(_flat(x) for x in sec[1:])
    return out
