"""The top of the planning hierarchy: regions of places and the room-level problem.

The places are partitioned into regions (:func:`room_graph_from_view`): the semantic layer's
rooms (each connected part of one), cut into connected slabs when larger than
``max_region_places`` places or deeper than ``max_region_hops`` paths, and the connected
groups of places that belong to no room; groups of fewer than ``merge_below`` places join a
neighbouring region. Each pair of adjacent regions gets one door (:class:`RoomGraph`). The
room-level problem (``domains/rooms.pddl``, :func:`room_facts`, :func:`room_problem`) lifts the
goal to regions; :mod:`~dashkb.planning.hierarchy` solves it and refines it room by room.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from dashkb.errors import InvalidInputError
from dashkb.planning.bets import goal_answers, goal_bets
from dashkb.planning.costs import CostModel
from dashkb.planning.goals import Goal, parse_goal
from dashkb.planning.problems import ProblemFacts
from dashkb.planning.view import PlanningView

__all__ = ["Region", "RoomGraph", "room_graph_from_view", "room_facts", "room_problem"]

@dataclass(frozen=True)
class Region:
    """A region of the room level (see the module docstring).

    Attributes:
        id: its index (object name ``a<id>``).
        places: its place ids.
        placeholders: the placeholder ids that hang from it.
        room: the semantic room it is (part of), or None (its main group belongs to no room).
        centre: its place nearest its mean position.
        rooms: every semantic room with places in it (small ones joined to it included).
    """

    id: int
    places: tuple[int, ...]
    placeholders: tuple[int, ...]
    room: int | None
    centre: int
    rooms: tuple[int, ...] = ()

    @property
    def nodes(self) -> tuple[int, ...]:
        return self.places + self.placeholders

    @property
    def name(self) -> str:
        return f"a{self.id}"


@dataclass(frozen=True)
class RoomGraph:
    """Regions, which region each node is in, and the doors between regions.

    Attributes:
        regions: the regions, by id.
        region_of: node id -> region id (placeholders that hang from no place: absent).
        doors: (a, b) -> (u, v): the path crossing from region a to region b (u in a).
        door_costs: (a, b) -> the estimated cost of going from a's centre to b's.
        crossings: (K, 5) int64 rows ``(a, b, u, v, path cost)``, a < b: every path from a
            place u of region a to a place v of region b.
        metre_rate: the median path cost per metre of path length over the view's paths:
            the rate of the travel estimates (cost units per metre of straight line).
    """

    regions: tuple[Region, ...]
    region_of: Mapping[int, int]
    doors: Mapping[tuple[int, int], tuple[int, int]]
    door_costs: Mapping[tuple[int, int], int]
    crossings: np.ndarray
    metre_rate: float


def _components(n: int, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    adj = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n)).tocsr()
    return connected_components(adj, directed=False)[1]


def _chunks(members: np.ndarray, rows: np.ndarray, cols: np.ndarray, n: int, size: int,
            hops: int) -> list[np.ndarray]:
    """Cut a connected set of node rows into connected slabs: by the hop distance from a
    pseudo-peripheral node (``hops`` levels per slab: across a corridor, slabs of about
    ``hops`` lattice steps along it), then slabs of more than ``size`` nodes by their order."""
    local = np.full(n, -1, dtype=np.int64)
    local[members] = np.arange(len(members))
    keep = (local[rows] >= 0) & (local[cols] >= 0)
    lr, lc = local[rows[keep]], local[cols[keep]]
    m = len(members)
    adj = coo_matrix((np.ones(len(lr)), (lr, lc)), shape=(m, m)).tocsr()
    level = dijkstra(adj, directed=False, indices=0, unweighted=True)
    far = int(np.argmax(np.where(np.isfinite(level), level, -1)))
    level = dijkstra(adj, directed=False, indices=far, unweighted=True)
    level = np.where(np.isfinite(level), level, 0).astype(np.int64)
    slab = level // max(1, hops)
    order = np.lexsort((np.arange(m), level))
    rank = np.empty(m, dtype=np.int64)
    for k in np.unique(slab):  # within a slab, cut by count along the distance order
        idx = order[slab[order] == k]
        rank[idx] = np.arange(len(idx)) // size
    piece_key = slab * (m + 1) + rank
    out = []
    for key in np.unique(piece_key):
        piece = np.flatnonzero(piece_key == key)
        index = np.full(m, -1, dtype=np.int64)
        index[piece] = np.arange(len(piece))
        sel = (piece_key[lr] == key) & (piece_key[lc] == key)
        labels = _components(len(piece), index[lr[sel]], index[lc[sel]])
        for lab in np.unique(labels):
            out.append(members[piece[labels == lab]])
    return out


def room_graph_from_view(view: PlanningView, costs: CostModel = CostModel(), *,
                         max_region_places: int = 150, max_region_hops: int = 10,
                         merge_below: int = 3) -> RoomGraph:
    """The regions and doors of a view (see the module docstring).

    Args:
        view: the planning view.
        costs: the cost model.
        max_region_places: rooms larger than this are cut into connected blocks.
        max_region_hops: rooms deeper than this many paths (from a peripheral place) are cut
            into slabs of this depth, so that centre-based estimates stay close (a corridor
            becomes pieces of about 8 m).
        merge_below: a group of fewer places (a doorway, which belongs to no room; a room of
            one or two places) joins the smallest neighbouring group that is not that small
            (the room a doorway opens into rather than the corridor), so that crossing it is
            not a room-level action of its own.
    """
    if int(max_region_places) < 1:
        raise InvalidInputError(f"max_region_places must be >= 1, got {max_region_places!r}")
    n = view.n_nodes
    ph = view.placeholder
    ei = np.searchsorted(view.nodes, view.edges[:, 0])
    ej = np.searchsorted(view.nodes, view.edges[:, 1])
    pcost = costs.paths(view.probability, view.length_m) if view.n_paths else np.zeros(0, dtype=np.int64)
    label = np.full(n, -1, dtype=np.int64)  # semantic room index + 1 (0: no room), placeholders -1
    for k, r in enumerate(view.rooms):
        label[np.searchsorted(view.nodes, np.asarray(r.places, dtype=np.int64))] = k + 1
    label[~ph & (label < 0)] = 0
    pp = ~ph[ei] & ~ph[ej]
    step = float(np.median(view.length_m)) if view.n_paths else 1.0  # [m] a typical path
    same = pp & (label[ei] == label[ej])
    comp = _components(n, ei[same], ej[same])
    place_rows = np.flatnonzero(~ph)
    sorted_rows = place_rows[np.argsort(comp[place_rows], kind="stable")]
    splits = np.flatnonzero(np.diff(comp[sorted_rows])) + 1
    groups = [g for g in np.split(sorted_rows, splits) if g.size]
    # small groups of no room (doorways) join their smallest neighbouring group
    group_row = np.full(n, -1, dtype=np.int64)
    for gid, g in enumerate(groups):
        group_row[g] = gid
    sizes = np.array([g.size for g in groups])
    target = np.arange(len(groups))
    cross_pp = pp & (group_row[ei] != group_row[ej])
    ci, cj = ei[cross_pp], ej[cross_pp]
    ga, gb = group_row[ci], group_row[cj]
    tiny = sizes < merge_below
    for gid in np.flatnonzero(tiny).tolist():
        nbrs = np.unique(np.concatenate([gb[ga == gid], ga[gb == gid]]))
        nbrs = nbrs[~tiny[nbrs]]
        if nbrs.size:
            target[gid] = int(nbrs[np.argmin(sizes[nbrs])])
    regions_rows: list[np.ndarray] = []
    rooms_of: list[tuple[int | None, tuple[int, ...]]] = []
    merged: dict[int, list[int]] = {}
    for gid in range(len(groups)):
        merged.setdefault(int(target[gid]), []).append(gid)
    for gid, parts in merged.items():
        lab = int(label[groups[gid][0]])
        room = view.rooms[lab - 1].id if lab > 0 else None
        main = groups[gid]
        extent = np.ptp(view.xy[main], axis=0).max() if main.size > 1 else 0.0
        if main.size > max_region_places or extent > max_region_hops * step:
            pieces = _chunks(main, ei[same], ej[same], n, int(max_region_places), int(max_region_hops))
        else:
            pieces = [main]
        for x in parts:
            if x == gid:
                continue
            # a small group (a doorway, a one-place room) joins the piece it touches
            touch = set(np.concatenate([cj[ga == x], ci[gb == x]]).tolist())
            k = next((i for i, piece in enumerate(pieces) if touch & set(piece.tolist())), 0)
            pieces[k] = np.concatenate([pieces[k], groups[x]])
        for piece in pieces:
            regions_rows.append(np.sort(piece))
            labs = [int(v) for v in np.unique(label[piece]) if v > 0]
            rooms = tuple(sorted({view.rooms[v - 1].id for v in labs}, key=lambda r: (r != room, r)))
            rooms_of.append((room, rooms))
    region_row = np.full(n, -1, dtype=np.int64)
    for rid, rows in enumerate(regions_rows):
        region_row[rows] = rid
    # placeholders: the region of the place they hang from by their cheapest path
    hp = ph[ei] ^ ph[ej]
    h = np.where(ph[ei], ei, ej)[hp]
    p = np.where(ph[ei], ej, ei)[hp]
    order = np.lexsort((pcost[hp], h))
    h, p = h[order], p[order]
    first = np.ones(len(h), dtype=bool)
    first[1:] = h[1:] != h[:-1]
    region_row[h[first]] = region_row[p[first]]
    holders: list[list[int]] = [[] for _ in regions_rows]
    for hh in h[first].tolist():
        holders[int(region_row[hh])].append(int(view.nodes[hh]))
    regions = []
    for rid, rows in enumerate(regions_rows):
        xy = view.xy[rows]
        c = rows[int(np.argmin(np.linalg.norm(xy - xy.mean(axis=0), axis=1)))]
        regions.append(Region(rid, tuple(int(v) for v in view.nodes[rows]), tuple(sorted(holders[rid])),
                              rooms_of[rid][0], int(view.nodes[c]), rooms_of[rid][1]))
    # the travel rate: path cost per metre, so that straight-line estimates match path costs
    rate = float(np.median(pcost / np.maximum(view.length_m, 1e-6))) if view.n_paths else costs.metre_cost
    rate = max(rate, costs.metre_cost)
    # every crossing path between two regions: (region a, region b, u in a, v in b, cost), a < b
    cross = pp & (region_row[ei] != region_row[ej])
    a, b, c = ei[cross], ej[cross], pcost[cross]
    ra, rb = region_row[a], region_row[b]
    flip = ra > rb
    crossings = np.stack([np.minimum(ra, rb), np.maximum(ra, rb), view.nodes[np.where(flip, b, a)],
                          view.nodes[np.where(flip, a, b)], c], axis=1).reshape(-1, 5).astype(np.int64)
    region_of = {int(view.nodes[i]): int(r) for i, r in enumerate(region_row.tolist()) if r >= 0}
    graph = RoomGraph(tuple(regions), region_of, {}, {}, crossings, rate)
    centres = view.xy[np.searchsorted(view.nodes, np.array([r.centre for r in regions], dtype=np.int64))]
    doors, door_costs = _choose_doors(view, graph, centres)
    return replace(graph, doors=doors, door_costs=door_costs)


def _travel(graph: RoomGraph, d) -> np.ndarray:
    return np.rint(graph.metre_rate * np.asarray(d, dtype=float)).astype(np.int64)


def _choose_doors(view: PlanningView, graph: RoomGraph, centre_xy: np.ndarray):
    """The cheapest crossing per pair of regions, seen from the regions' centres (R, 2) [m]."""
    doors: dict[tuple[int, int], tuple[int, int]] = {}
    door_costs: dict[tuple[int, int], int] = {}
    x = graph.crossings
    if x.shape[0] == 0:
        return doors, door_costs
    pu = view.xy[np.searchsorted(view.nodes, x[:, 2])]
    pv = view.xy[np.searchsorted(view.nodes, x[:, 3])]
    total = (_travel(graph, np.linalg.norm(pu - centre_xy[x[:, 0]], axis=1)) + x[:, 4]
             + _travel(graph, np.linalg.norm(pv - centre_xy[x[:, 1]], axis=1)))
    order = np.lexsort((total, x[:, 1], x[:, 0]))
    xs, ts = x[order], total[order]
    first = np.ones(len(xs), dtype=bool)
    first[1:] = (xs[1:, 0] != xs[:-1, 0]) | (xs[1:, 1] != xs[:-1, 1])
    for (a, b, u, v, _), t in zip(xs[first].tolist(), ts[first].tolist()):
        doors[(a, b)], doors[(b, a)] = (u, v), (v, u)
        door_costs[(a, b)] = door_costs[(b, a)] = max(1, int(t))
    return doors, door_costs


def room_facts(view: PlanningView, graph: RoomGraph, goal: str | Goal, costs: CostModel = CostModel(), *,
               assume: bool = True) -> ProblemFacts:
    """The room-level facts (``domains/rooms.pddl``) of a view, its room graph and a goal.

    The robot's region is seen from the robot's place rather than from its centre (its doors
    and the costs of what can be done in it).

    Raises:
        InvalidInputError: the goal names a node that is in no region.
    """
    return room_problem(view, graph, goal, costs, assume=assume)[0]


def _bet_costs(view: PlanningView, category: str, costs: CostModel):
    """(placeholder, cost) of the cheaper of its two bets on a category (the place-level
    ``assume-cost`` or ``beyond-cost``, :mod:`~dashkb.planning.bets`)."""
    best: dict[int, int] = {}
    for h, _, _, p, extra in goal_bets(view, category, costs):
        c = costs.probability(p) + extra
        best[h] = min(best.get(h, c), c)
    return list(best.items())


def room_problem(view: PlanningView, graph: RoomGraph, goal: str | Goal, costs: CostModel, *,
                  assume: bool = True):
    goal = parse_goal(goal)
    minp, mink = costs.min_probability, costs.min_known_probability
    regions = graph.regions
    names = [r.name for r in regions]
    robot_region = graph.region_of[view.robot]
    centre_xy = view.xy[np.searchsorted(view.nodes, np.array([r.centre for r in regions], dtype=np.int64))]
    centre_xy[robot_region] = view.position(view.robot)
    doors, door_costs = _choose_doors(view, graph, centre_xy)
    atoms: list[tuple[str, ...]] = [("in", names[robot_region])]
    values: list[tuple[tuple[str, ...], int]] = []
    for (a, b) in sorted(doors):
        atoms.append(("joined", names[a], names[b]))
        values.append((("door-cost", names[a], names[b]), door_costs[(a, b)]))
    cats: set[str] = set()

    n = view.n_nodes

    def best(r: Region, cost: np.ndarray) -> int | None:
        """min over the nodes of r with cost >= 0 of travel from r's centre + cost."""
        rows = np.searchsorted(view.nodes, np.asarray(r.places + r.placeholders, dtype=np.int64))
        cs = cost[rows]
        m = cs >= 0
        if not m.any():
            return None
        d = _travel(graph, np.linalg.norm(view.xy[rows[m]] - centre_xy[r.id], axis=1))
        return int((d + cs[m]).min())

    def node_costs(items) -> np.ndarray:
        out = np.full(n, -1, dtype=np.int64)
        for node, c in items:
            out[view.index(node)] = c
        return out

    kind = goal.kind
    room_by_id = {r.id: r for r in view.rooms}
    if kind in ("find-place", "find-room"):
        c = goal.category
        cats.add(c)
        known = node_costs((m, costs.probability(d[c])) for m, d in view.categories.items()
                           if m not in view.novel and d.get(c, 0.0) >= mink) if kind == "find-place" else None
        expected = node_costs(_bet_costs(view, c, costs)) if assume else None
        for r in regions:
            if kind == "find-room" and r.rooms:
                p = max(room_by_id[x].categories.get(c, 0.0) for x in r.rooms)
                if p >= mink:
                    atoms.append(("room-category", r.name, c))
                    values.append((("room-cost", r.name, c), costs.probability(p)))
            if known is not None and (v := best(r, known)) is not None:
                atoms.append(("place-category", r.name, c))
                values.append((("place-cost", r.name, c), v))
            if expected is not None and (v := best(r, expected)) is not None:
                atoms.append(("expects", r.name, c))
                values.append((("expect-cost", r.name, c), v))
    if kind in ("find-place", "find-room", "ask"):
        answers = {a: p for a, p in view.novel_answers.items() if p >= minp}
        if kind != "ask":
            answers = {a: p for a, p in answers.items() if a == goal.category}
        else:  # asking needs one answer; the likeliest is the cheapest
            answers = dict(sorted(answers.items(), key=lambda kv: -kv[1])[:1])
        if kind != "ask" and view.room_prior:  # the bets: the answer's probability is the place's
            answers = {goal.category: 1.0} if goal_answers(view, goal.category, costs) else {}
        wanted = None if not (kind == "ask" and goal.node is not None) else goal.node
        # per answer, the cost of asking at each novel place (answer-cost of places.pddl)
        ask_at = {a: node_costs((m, int(costs.ask_cost) + costs.probability(p))
                                for m, p in goal_answers(view, a, costs).items() if wanted is None or m == wanted)
                  for a in answers}
        for a in answers:
            atoms.append(("novel-answer", a))
            cats.add(a)
        for r in regions:
            has = False
            for a in answers:
                if (v := best(r, ask_at[a])) is None:
                    continue
                has = True
                values.append((("ask-cost", r.name, a), v))
            if has:
                atoms.append(("has-novel", r.name))
    if kind == "explore":
        for r in regions:
            if r.placeholders:
                rows = np.searchsorted(view.nodes, np.asarray(r.placeholders, dtype=np.int64))
                far = int(_travel(graph, np.linalg.norm(view.xy[rows] - centre_xy[r.id], axis=1)).max())
                atoms.append(("has-placeholders", r.name))
                values.append((("explore-cost", r.name), max(1, 2 * far)))
    if kind == "at":
        if goal.node not in graph.region_of:
            raise InvalidInputError(f"goal {goal}: node {goal.node} is in no region (a placeholder that hangs "
                                    f"from no place)")
        goals = [("in", names[graph.region_of[goal.node]])]
    elif kind == "find-place":
        goals = [("found-place", goal.category)]
    elif kind == "find-room":
        goals = [("found-room", goal.category)]
    elif kind == "explore":
        goals = [("explored-from", r.name) for r in regions if r.placeholders]
    elif goal.node is not None:
        if goal.node not in graph.region_of:
            raise InvalidInputError(f"goal {goal}: node {goal.node} is not in the view")
        goals = [("asked-in", names[graph.region_of[goal.node]])]
    else:
        goals = [("asked-in", r.name) for r in regions if any(n in view.novel for n in r.places)]
    objects = {"room": names}
    if cats:
        objects["category"] = sorted(cats)
    name = "dash-rooms-" + str(goal).replace(":", "-").replace("_", "-")
    return ProblemFacts("dash-rooms", name, objects, atoms, values, goals, True), doors
