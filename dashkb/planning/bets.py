"""The bets of assumptive exploration: what a placeholder promises for a goal category.

Exploration is planned as in Dora (Hanheide et al. 2017), determinised as in FF-Replan (every
outcome of an observation an action of its own, at cost ``-ln P``): at a placeholder ``n``
the planner may bet that the goal's category ``C`` is found

* **at** ``n`` (``assume-category``, ``domains/places.pddl``), with
  ``P_at = P(C | n) * g(n)``;
* **beyond** ``n`` (``assume-beyond``): ``n`` is a doorway into a room not yet seen and that
  room is of ``C``, ``P_beyond = P(doorway | n) * P(C | a room) * d(n)``; this is how doorways
  are preferred: through ``P(doorway | n)`` in the costs. ``d(n)``, the **door gate**
  (:func:`door_gates`), is the probability that the space ``n`` is reached from is a
  connector: a door off a corridor leads into a room, a door out of a room back to the
  connectors it was entered from. It is ``P(corridor) + P(doorway)`` of the posterior of the
  semantic room of the places ``n`` hangs from (the DGSM tells a room from a connector for any
  goal category), 1 for a place in no room (a doorway place), and a fact where a person's
  answer covers the place: 1 for a connector, 0 for a room category. So inside a room a person
  named as another room category neither bet is placed (the frontier policy's rule that
  answered rooms are explored last), and inside a room the DGSM recognises as a room its
  doorway-like placeholders do not hold the robot there.

The two outcomes are disjoint, each priced by its own probability. The terms:

* ``P(c | n)``: the DGSM's expectation at the placeholder (its partial peripersonal grid, the
  unknown cells marginalised; :func:`~dashkb.planning.frontier.expectations_from_window`);
  each term taken from it (``P(C | n)``, ``P(a room | n)``, ``P(doorway | n)``) counts as at
  least the cost model's ``min_probability`` (:func:`placeholder_bets`): below it a partial
  grid's tempered expectation is noise, and it would rank the placeholders instead of travel;
* for a category the DGSM does not know, ``P(C | n) = P(a room | n) * P(C | a room)``: the
  DGSM cannot tell such a category from the geometry, but it can tell a room from a connector,
  so ``P(a room | n)`` is the mass of its expectation off the connectors (:func:`room_mass`) and
  ``P(C | a room) = P(novel) * prior(C | novel)``, with ``P(novel)`` the novelty rate of the
  robot's own places (:func:`novelty_rate`, the rule of succession over the semantic layer's
  novelty flags) and ``prior(C | novel)`` uniform over the ontology's room categories the
  model does not know (:func:`~dashkb.planning.view.default_novel_answers`, the same prior a
  person's answer has);
* **asking at a seen place** ``q`` (``ask-person``) for such a category is priced by the DGSM's
  evidence at ``q`` itself, not by the prior of unexplored space: ``P(C | q) = P(a room | q's
  own grid) * P(C | a room)`` (:func:`answer_probabilities`), so a corridor the DGSM recognises
  is a poor place to ask, and a room-like place a good one;
* ``P(C | a room)`` (``PlanningView.room_prior``, :func:`room_prior_for_bets`): a room not yet
  seen is novel with ``P(novel)``, else of a known room category in the proportions the DGSM
  learned (its class priors without the connectors, :func:`learned_room_prior`);
* ``g(n)``, the **room gate**: a placeholder hanging from a place of a semantic room ``r``
  extends ``r``, so a room recognised as another category makes the bet expensive through
  its posterior: ``g = 1 - sum of P(X | r)`` over the room categories ``X`` other than ``C``
  and the connectors (corridors and doorways lead on); a novel room is none of the known
  categories (``g = 0`` for a known ``C``, 1 for an unknown one); for an unknown ``C`` the
  posterior over the DGSM's own categories is no evidence (``g = 1``); a room a person named is
  a fact (P = 1, :func:`~dashkb.planning.goal_tests.with_named_places`), and so is every place
  an answer covers (``PlanningView.named``): ``g = 1`` where a person named ``C``, else 0, a
  connector too (the space a placeholder extends there is the named corridor or doorway; a
  room beyond it is the bet through a door, which only another room category's name gates);
  no room: ``g = 1``. The largest gate over the places the
  placeholder hangs from counts.

These are the bets of a view with a room prior (the loop's ``ExploreConfig.policy = "bets"``,
:func:`goal_bets`); without one, the planner bets on the DGSM's expectation as it is. A bet on a
category the DGSM does not know is settled only by a person's answer: the cost of
either bet adds the cost model's ``ask_cost``, as asking at a place does. Bets on the goal's category are stated down to the cost model's
``min_bet_probability`` (one or two facts per placeholder, so the problem grows linearly with
the frontier): a plan exists while any placeholder is reachable, and the frontier of
:mod:`~dashkb.planning.frontier` is only the fallback for planner errors and timeouts.

Examples:
    >>> from dashkb.planning.view import planning_view
    >>> v = planning_view(places={0: (0, 0)}, placeholders={1: (0.8, 0), 2: (0, 0.8)},
    ...                   paths=[(0, 1, 0.9), (0, 2, 0.9)], robot=0,
    ...                   expectations={1: {"doorway": 0.5, "small_office": 0.1, "corridor": 0.4},
    ...                                 2: {"doorway": 0.0, "small_office": 0.3, "corridor": 0.7}},
    ...                   room_prior={"small_office": 0.4, "meeting_room": 0.02})
    >>> {n: tuple(round(p, 3) for p in b) for n, b in placeholder_bets(v, "small_office").items()}
    {1: (0.1, 0.2), 2: (0.3, 0.0)}
    >>> {n: tuple(round(p, 3) for p in b) for n, b in placeholder_bets(v, "meeting_room").items()}
    {1: (0.002, 0.01), 2: (0.006, 0.0)}
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np

from dashkb.errors import InvalidInputError
from dashkb.planning.view import PlanningView, category_key, default_novel_answers

__all__ = ["CONNECTOR_CATEGORIES", "goal_bets", "placeholder_bets", "answer_probabilities", "goal_answers", "known_to_dgsm",
           "room_gates", "door_gates", "room_mass", "learned_room_prior", "novelty_rate", "room_prior_for_bets"]

#: Categories that connect rooms: their places' placeholders lead on to other rooms.
CONNECTOR_CATEGORIES = frozenset({"corridor", "doorway"})


def known_to_dgsm(view: PlanningView, category: str) -> bool:
    """Whether the DGSM knows a category: it is one of the categories of the placeholders'
    expectations (the DGSM gives each of its classes), or of the places' distributions when
    no placeholder has an expectation."""
    for d in view.expectations.values():
        return category in d
    return any(category in d for d in view.categories.values())


def room_mass(dist: Mapping[str, float] | None) -> float:
    """P(a room | the DGSM's distribution at a node): ``1 - P(corridor) - P(doorway)`` (the
    connectors, :data:`CONNECTOR_CATEGORIES`); 1 for a node without a distribution.

    Examples:
        >>> round(room_mass({"corridor": 0.7, "doorway": 0.1, "small_office": 0.2}), 6), room_mass(None)
        (0.2, 1.0)
    """
    if not dist:
        return 1.0
    return min(1.0, max(0.0, 1.0 - sum(float(dist.get(c, 0.0)) for c in CONNECTOR_CATEGORIES)))


def _hanging_max(view: PlanningView, gate_of_place: Mapping[int, float]) -> dict[int, float]:
    """Per placeholder, the largest gate of the places it hangs from (1 for a place without
    one, and for a placeholder that hangs from no place)."""
    out = {int(h): 0.0 for h in view.placeholders()}
    hang = {h: False for h in out}
    for a, b in view.edges.tolist():
        for h, q in ((a, b), (b, a)):
            if h in out and q not in out:
                out[h] = max(out[h], gate_of_place.get(q, 1.0))
                hang[h] = True
    return {h: (g if hang[h] else 1.0) for h, g in out.items()}


def door_gates(view: PlanningView, connectors: Iterable[str] = CONNECTOR_CATEGORIES) -> dict[int, float]:
    """The door gate ``d(n)`` of every placeholder (see the module docstring): the largest,
    over the places it hangs from, of P(a connector) for the place's semantic room, or a
    person's answer there (1 for a connector, 0 for a room category).

    Examples:
        >>> from dashkb.planning.view import RoomFacts, planning_view
        >>> v = planning_view(places={0: (0, 0), 1: (0.8, 0)}, placeholders={2: (0, 0.8), 3: (0.8, 0.8)},
        ...                   paths=[(0, 1, 0.9), (0, 2, 0.9), (1, 3, 0.9)], robot=0,
        ...                   rooms=[RoomFacts(0, (0,), {"corridor": 0.9, "small_office": 0.1}),
        ...                          RoomFacts(1, (1,), {"large_office": 0.8, "corridor": 0.2})])
        >>> {n: round(g, 6) for n, g in door_gates(v).items()}
        {2: 0.9, 3: 0.2}
    """
    conn = set(connectors)
    gate_of_place = {}
    for r in view.rooms:
        g = min(1.0, max(0.0, sum(p for c, p in r.categories.items() if c in conn)))
        for p in r.places:
            gate_of_place[int(p)] = g
    for q, a in view.named.items():  # a person's answer is a fact for the places it covers
        gate_of_place[int(q)] = 1.0 if a in conn else 0.0
    return _hanging_max(view, gate_of_place)


def room_gates(view: PlanningView, category: str, connectors: Iterable[str] = CONNECTOR_CATEGORIES) -> dict[int, float]:
    """The room gate ``g(n)`` of every placeholder (see the module docstring)."""
    known = known_to_dgsm(view, category)
    conn = set(connectors) | {category}
    gate_of_room = {}
    for r in view.rooms:
        if r.novel:
            g = 0.0 if known else 1.0
        elif known or r.named:
            g = 1.0 - sum(p for c, p in r.categories.items() if c not in conn)
        else:  # the DGSM's posterior over its own categories says nothing against one it does not know
            g = 1.0
        for p in r.places:
            gate_of_room[int(p)] = min(1.0, max(0.0, g))
    for q, a in view.named.items():  # a person's answer is a fact for the places it covers
        gate_of_room[int(q)] = 1.0 if a == category else 0.0
    return _hanging_max(view, gate_of_room)


def placeholder_bets(view: PlanningView, category: str, floor: float = 0.0) -> dict[int, tuple[float, float]]:
    """Placeholder -> ``(P_at, P_beyond)`` for a goal category (see the module docstring).

    ``floor``: each of the DGSM's terms at the placeholder counts as at least this: its
    expectation ``P(C | n)`` of a category it knows, ``P(a room | n)`` for one it does not, and
    ``P(doorway | n)`` (:func:`goal_bets` gives the cost model's ``min_probability``: below it the
    tempered expectation of a partial grid is no evidence, and bets of 1e-5 and 1e-4, 2.3 nats or
    9 m of travel apart, would rank the placeholders by noise); the gates and the room prior
    still apply."""
    known = known_to_dgsm(view, category)
    gates = room_gates(view, category)
    doors = door_gates(view)
    prior = float(view.room_prior.get(category, 0.0))
    out = {}
    for h in view.placeholders().tolist():
        d = view.expectations.get(h, {})
        p_at = (max(float(d.get(category, 0.0)), floor) if known else max(room_mass(d), floor) * prior) * gates[h]
        p_door = max(float(d.get("doorway", 0.0)), floor)
        p_beyond = p_door * prior * doors[h] if category not in CONNECTOR_CATEGORIES else 0.0
        out[int(h)] = (min(1.0, p_at), min(1.0, p_beyond))
    return out


def answer_probabilities(view: PlanningView, category: str) -> dict[int, float]:
    """Novel place -> P(a person asked there names ``category``).

    Without a room prior (the ``"frontier"`` policy): ``novel_answers[category]`` at every novel
    place. With one (``"bets"``), for a category the DGSM does not know, the DGSM's evidence at
    the place: ``P(a room | its own grid) * P(C | a room)``, the room mass of the place's
    category distribution (:func:`room_mass`) times :attr:`~dashkb.planning.view.PlanningView.room_prior`,
    the price of a placeholder's bet on the same space seen from outside (a corridor the DGSM
    recognises is a poor place to ask for a meeting room). A category the DGSM knows is not asked
    for under the bets: its posterior at a seen place is the place's own recognition.

    Examples:
        >>> from dashkb.planning.view import planning_view
        >>> v = planning_view(places={0: (0, 0), 1: (0.8, 0)}, paths=[(0, 1, 0.9)], robot=0, novel=[0, 1],
        ...                   categories={0: {"corridor": 0.9, "small_office": 0.1},
        ...                               1: {"corridor": 0.2, "small_office": 0.8}},
        ...                   novel_answers={"meeting_room": 0.5, "kitchen": 0.5},
        ...                   room_prior={"small_office": 0.9, "meeting_room": 0.05, "kitchen": 0.05})
        >>> {n: round(p, 3) for n, p in answer_probabilities(v, "meeting_room").items()}
        {0: 0.005, 1: 0.04}
    """
    if not view.room_prior:
        p = float(view.novel_answers.get(category, 0.0))
        return {int(v): p for v in sorted(view.novel)}
    if known_to_dgsm(view, category):
        return {}
    prior = float(view.room_prior.get(category, 0.0))
    return {int(v): min(1.0, room_mass(view.categories.get(v)) * prior) for v in sorted(view.novel)}


def goal_bets(view: PlanningView, category: str, costs) -> list[tuple[int, str, str, float, int]]:
    """The facts of the placeholders' bets on a goal category: ``(placeholder, predicate,
    cost function, P, extra cost)``.

    A view with a :attr:`~dashkb.planning.view.PlanningView.room_prior` (the loop's
    ``policy="bets"``) gets both bets of the module docstring from the cost model's
    ``min_bet_probability`` on (the expectation of a known category floored at its
    ``min_probability``, :func:`placeholder_bets`), and a placeholder whose bets are both below it (a room gate of
    0: inside a room a person named, a novel room for a known category) the bet at it at
    ``min_bet_probability``, the last resort (explored last, nearest first); a view without a
    room prior the DGSM's expectation of the category as it is, ``expected-category`` from
    ``min_probability`` on (the ``"frontier"`` policy).
    """
    if not view.room_prior:
        return [(int(h), "expected-category", "assume-cost", float(d[category]), 0)
                for h, d in sorted(view.expectations.items())
                if d.get(category, 0.0) >= costs.min_probability]
    extra = 0 if known_to_dgsm(view, category) else int(costs.ask_cost)
    lo = costs.min_bet_probability
    out = []
    for h, (p_at, p_beyond) in sorted(placeholder_bets(view, category, costs.min_probability).items()):
        if p_at >= lo or p_beyond < lo:  # the last resort: a placeholder's bet is at least ``lo``
            out.append((h, "expected-category", "assume-cost", max(p_at, lo), extra))
        if p_beyond >= lo:
            out.append((h, "expected-beyond", "beyond-cost", p_beyond, extra))
    return out


def goal_answers(view: PlanningView, category: str, costs) -> dict[int, float]:
    """Novel place -> P(a person names ``category`` there) for the places where it gives a fact
    (:func:`answer_probabilities`): from the cost model's ``min_bet_probability`` on for a view
    with a room prior (the bets), from ``min_probability`` on without one."""
    lo = costs.min_bet_probability if view.room_prior else costs.min_probability
    return {v: p for v, p in answer_probabilities(view, category).items() if p >= lo}


def learned_room_prior(model, classes) -> dict[str, float]:
    """P(category | a room) for the room categories the DGSM knows (its classes without the
    connectors, :data:`CONNECTOR_CATEGORIES`): the model's learned class priors (``class_prior_``,
    the training frequencies) renormalised over them; uniform for a model without priors.

    Examples:
        >>> class M:
        ...     class_prior_ = [0.5, 0.1, 0.3, 0.1]
        >>> p = learned_room_prior(M(), ["corridor", "doorway", "small_office", "large_office"])
        >>> {k: round(v, 6) for k, v in p.items()}
        {'small_office': 0.75, 'large_office': 0.25}
    """
    keys = [category_key(str(c)) for c in classes]
    pri = getattr(model, "class_prior_", None)
    pri = np.ones(len(keys)) if pri is None else np.asarray(pri, dtype=float).reshape(-1)
    if pri.size != len(keys):
        raise InvalidInputError(f"the model has {pri.size} class priors for {len(keys)} classes")
    rooms = {k: float(p) for k, p in zip(keys, pri) if k not in CONNECTOR_CATEGORIES and p > 0}
    total = sum(rooms.values())
    return {k: p / total for k, p in rooms.items()} if total > 0 else {}


def novelty_rate(n_novel: int, n_places: int) -> float:
    """P(novel | a place), the rule of succession over the robot's places: ``(k + 1) / (n + 2)``
    for ``k`` novel places of ``n`` (1/2 before any place).

    Examples:
        >>> novelty_rate(0, 0), novelty_rate(3, 28)
        (0.5, 0.13333333333333333)
    """
    if n_novel < 0 or n_places < n_novel:
        raise InvalidInputError(f"novelty_rate needs 0 <= novel <= places, got {n_novel} of {n_places}")
    return (n_novel + 1) / (n_places + 2)


def room_prior_for_bets(model, classes, p_novel: float, novel_prior: Mapping[str, float] | None = None) -> dict[str, float]:
    """P(category | a room not yet seen): novel with ``p_novel`` (then of a category of
    ``novel_prior``, default :func:`~dashkb.planning.view.default_novel_answers`), else of a known
    room category in the DGSM's learned proportions (:func:`learned_room_prior`).

    Examples:
        >>> class M:
        ...     class_prior_ = [0.5, 0.1, 0.3, 0.1]
        >>> p = room_prior_for_bets(M(), ["corridor", "doorway", "small_office", "large_office"], 0.2,
        ...                         {"kitchen": 0.5, "lab": 0.5})
        >>> {k: round(v, 6) for k, v in p.items()}
        {'small_office': 0.6, 'large_office': 0.2, 'kitchen': 0.1, 'lab': 0.1}
    """
    if not (0.0 <= p_novel <= 1.0):
        raise InvalidInputError(f"p_novel must be in [0, 1], got {p_novel!r}")
    known = learned_room_prior(model, classes)
    novel = default_novel_answers() if novel_prior is None else dict(novel_prior)
    out = {k: (1.0 - p_novel) * p for k, p in known.items()}
    for k, p in novel.items():
        if k not in out:
            out[k] = p_novel * float(p)
    return out
