"""What the loop explores when it has no plan, and what it expects at the frontier.

* :func:`expectations_from_window`: the categories the DGSM expects at placeholders, from
  their partial polar grids in the perceptual window (the planner's assumptive actions);
* :func:`nearest_placeholder_steps`: plain frontier exploration, the moves to the nearest
  reachable placeholder, room-aware (``avoid``) and doors-first (``prefer``);
* :func:`closed_room_places`: the places of rooms recognised as another room category.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from dashkb.errors import InvalidInputError
from dashkb.perception.maps import UNKNOWN
from dashkb.perception.polar import polar_grid_from_occupancy_map
from dashkb.perception.sensors import Pose2D
from dashkb.planning.bets import CONNECTOR_CATEGORIES
from dashkb.planning.costs import CostModel
from dashkb.planning.solve import PlanStep
from dashkb.planning.view import PlanningView, category_key, node_name

__all__ = ["expectations_from_window", "nearest_placeholder_steps", "closed_room_places", "CONNECTOR_CATEGORIES"]


def expectations_from_window(model, window, points: Mapping[int, Iterable[float]], classes, *,
                             temperature: float = 1.0) -> dict:
    """The categories the DGSM expects at points of the perceptual window (placeholders).

    Each point's polar grid is computed in the window
    (:func:`~dashkb.perception.polar.polar_grid_from_occupancy_map`, visibility on, heading 0,
    as for places), and the DGSM's posterior is taken with the UNKNOWN cells marginalised
    (``mask = cells == UNKNOWN``) and tempered by ``temperature`` (the default models' is fitted
    on their training places, ``info["temperature"]``: the DGSM's own posterior is nearly
    one-hot, so that an expectation would be 0 or 1 and the planner's ``-log P`` costs meaningless).

    Args:
        model: a fitted DGSM (``predict_proba(grids, mask=, temperature=)``).
        window: the perceptual window (OccupancyMap).
        points: node id -> (x, y) [m].
        classes: the category key of each of the model's columns.
        temperature: T > 0 of temperature scaling (1: the model's own posterior).

    Returns:
        node id -> (category key -> P).
    """
    ids = [int(k) for k in points]
    if not ids:
        return {}
    grids = np.stack([polar_grid_from_occupancy_map(window, Pose2D(float(x), float(y), 0.0)).cells
                      for x, y in (tuple(points[k]) for k in ids)])
    proba = np.asarray(model.predict_proba(grids, mask=grids == UNKNOWN, temperature=temperature), dtype=float)
    keys = [category_key(str(c)) for c in classes]
    out = {}
    for n, row in zip(ids, proba):
        row = np.clip(row, 0.0, 1.0)
        s = row.sum()
        if s > 1.0:
            row = row / s
        out[n] = {k: float(p) for k, p in zip(keys, row)}
    return out


def nearest_placeholder_steps(view: PlanningView, costs: CostModel = CostModel(), *,
                              avoid: Iterable[int] = (), prefer: Iterable[int] = (),
                              prefer_margin_m: float = 0.0) -> list[PlanStep]:
    """Plain frontier exploration: the moves to the nearest reachable placeholder (shortest
    path length [m] over known paths, through places only), ending with its ``explore``; []
    when no placeholder is reachable.

    ``avoid``: places whose placeholders are explored only when no other placeholder is
    reachable (the loop's room-aware frontier, :func:`closed_room_places`). ``prefer``:
    placeholders taken instead of the nearest one when at most ``prefer_margin_m`` [m] farther
    (the loop's doors-first frontier); ties go to the smaller node id.

    Examples:
        >>> from dashkb.planning.view import planning_view
        >>> v = planning_view(places={0: (0, 0), 1: (0.8, 0)}, placeholders={2: (1.6, 0), 3: (0, 2.4)},
        ...                   paths=[(0, 1, 1.0), (1, 2, 0.9), (0, 3, 0.9)], robot=0)
        >>> [str(s) for s in nearest_placeholder_steps(v)]
        ['(move n0 n1)', '(explore n1 n2)']
        >>> [str(s) for s in nearest_placeholder_steps(v, prefer=[3], prefer_margin_m=1.0)]
        ['(explore n0 n3)']
    """
    if view.n_placeholders == 0 or view.n_paths == 0:
        return []
    margin = float(prefer_margin_m)
    if not (math.isfinite(margin) and margin >= 0):
        raise InvalidInputError(f"prefer_margin_m must be finite and >= 0 [m], got {prefer_margin_m!r}")
    n = view.n_nodes
    ph = view.placeholder
    ei = np.searchsorted(view.nodes, view.edges[:, 0])
    ej = np.searchsorted(view.nodes, view.edges[:, 1])
    length = np.maximum(view.length_m, 1e-6)
    pp = ~ph[ei] & ~ph[ej]
    adj = coo_matrix((length[pp], (ei[pp], ej[pp])), shape=(n, n)).tocsr()
    start = view.index(view.robot)
    dist, pred = dijkstra(adj, directed=False, indices=start, return_predecessors=True)
    avoid = {int(v) for v in avoid}
    prefer = {int(v) for v in prefer}
    # every reachable (distance, placeholder, through place), placeholder by placeholder its shortest
    reach: dict[int, tuple[float, int]] = {}
    for a, b, d in zip(ei.tolist(), ej.tolist(), length.tolist()):
        if ph[a] == ph[b]:
            continue
        q, h = (b, a) if ph[a] else (a, b)
        tot = float(dist[q] + d)
        hid = int(view.nodes[h])
        if np.isfinite(tot) and (hid not in reach or (tot, q) < reach[hid]):
            reach[hid] = (tot, q)

    def _best(ids):
        return min(((reach[h][0], h) for h in ids), default=None)

    best = None
    for skip in ((True, False) if avoid else (False,)):
        cands = [h for h, (_, q) in reach.items() if not (skip and int(view.nodes[q]) in avoid)]
        best = _best(cands)
        if best is not None:
            liked = _best([h for h in cands if h in prefer])
            if liked is not None and liked[0] <= best[0] + margin:
                best = liked
            break
    if best is None:
        return []
    h = best[1]
    q = reach[h][1]
    chain = [q]
    while chain[-1] != start:
        chain.append(int(pred[chain[-1]]))
    nodes = [int(view.nodes[i]) for i in chain[::-1]] + [h]
    cost_of = {}
    for (a, b), p, ln in zip(view.edges.tolist(), view.probability.tolist(), view.length_m.tolist()):
        cost_of[(a, b)] = cost_of[(b, a)] = costs.path(p, ln)
    steps = []
    for a, b in zip(nodes[:-1], nodes[1:]):
        act = "explore" if b == h else "move"
        steps.append(PlanStep(act, (node_name(a), node_name(b)), int(cost_of.get((a, b), 0)), a, b, b))
    return steps


def closed_room_places(view: PlanningView, category: str, *, min_probability: float = 0.5,
                       connectors: Iterable[str] = CONNECTOR_CATEGORIES, novel_closed: bool = False) -> set[int]:
    """The places of rooms that cannot be of ``category``: rooms of the semantic layer that are
    not novel and whose most likely category is another room category (not a connector such
    as a corridor or a doorway) with probability at least ``min_probability``; with
    ``novel_closed`` (for a category the DGSM knows: a novel room is of none of them), the
    novel rooms too.

    The loop's room-aware frontier explores their placeholders last: a room the robot already
    recognises as a large office (or as none of the known categories) extends into more of
    the same, not into a room of the goal's category; the corridors and doorways lead on.

    Examples:
        >>> from dashkb.planning.view import RoomFacts, planning_view
        >>> v = planning_view(places={0: (0, 0), 1: (0.8, 0), 2: (1.6, 0)}, paths=[(0, 1, 1.0), (1, 2, 1.0)], robot=0,
        ...                   rooms=[RoomFacts(0, (0, 1), {"large_office": 0.9}), RoomFacts(2, (2,), {"corridor": 0.8})])
        >>> sorted(closed_room_places(v, "meeting_room"))
        [0, 1]
    """
    conn = set(connectors) | {category}
    out: set[int] = set()
    for r in view.rooms:
        if r.novel:
            if novel_closed:
                out.update(int(v) for v in r.places)
            continue
        if not r.categories:
            continue
        top, p = max(r.categories.items(), key=lambda kv: kv[1])
        if top not in conn and p >= min_probability:
            out.update(int(v) for v in r.places)
    return out
