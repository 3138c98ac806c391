"""The topological layer: places, placeholders, views and paths, grown from the perceptual layer.

The layer is a networkx graph with stable integer node ids (never reused). Node attributes:

* ``kind``: ``"place"`` (visited) or ``"placeholder"`` (a candidate place in unexplored space);
* ``xy``: position (x [m], y [m]) in the global frame;
* ``lattice``: the lattice index (i, j) the node is associated with (one node per lattice cell);
* ``created``: the update step at which it was added; ``visited``: the step it became a place
  (None for placeholders).

Edge (path) attributes: ``probability`` (navigability in [0, 1], from the accumulated potential),
``travelled`` (whether the robot went along it), ``length_m``, and ``views``: a dict node id ->
the view index (0..7) of that endpoint the path leaves through. Views are the 8 discrete headings
of a place, pointing from its lattice point to its 8 lattice neighbours (view k at k * 45 deg),
so a path between lattice neighbours is tied to exactly one view at each end.

One update (:meth:`TopologicalLayer.update`) takes the perceptual window and the robot
position: the robot's position becomes a place when it reaches a placeholder (or starts in a
cell with no node); placeholders are added by MPE of P(E | G) in the window and joined by
paths to the places in neighbouring lattice cells that can reach them; the probabilities of
paths inside the window are refreshed; the path just driven is marked travelled. When the
robot got to its new place across other lattice cells (a thinned log, a fast robot, a
corrected pose), every crossed cell on the straight segment gets a place (or its node is
used) and the chain is joined by travelled paths, which re-evaluation never removes: what the
robot drove stays one connected piece (:meth:`TopologicalLayer.components`) whatever the
potentials say.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import networkx as nx
import numpy as np

from dashkb.abox.placement import Lattice, PlacementParams, mpe_placeholders, navigability, navigation_graph
from dashkb.abox.potentials import phi_suitability
from dashkb.errors import InvalidInputError
from dashkb.perception.maps import OccupancyMap

__all__ = ["TopologyParams", "UpdateReport", "TopologicalLayer", "DRIVE_LINKS"]

_NEIGHBOURS = [(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)]
#: The ways a drive across lattice cells is linked (``TopologyParams.drive_links``).
DRIVE_LINKS = ("cells", "path")


@dataclass(frozen=True)
class TopologyParams:
    """Parameters of the topological layer.

    Attributes:
        placement: potentials and MPE / navigability parameters.
        lattice_spacing: [m] the lattice (0.8 m in the paper).
        reach_distance: [m] the robot has reached a placeholder when this close to it.
        window_margin: [m] nodes closer than this to the window's border are not re-evaluated
            (paths to them would be cut by the border).
        remove_after: a path not yet travelled is removed when this many consecutive
            re-evaluations find no way (1: at the first). With 2, a path is not lost to one
            noisy window (a cell of the SLAM map flickering at a door jamb), which would make
            the planner's view flicker with it. The counts are kept in
            ``graph.graph["path_misses"]`` (``"a,b"`` -> count, a < b) and saved with the graph.
        max_drops: a lattice cell whose placeholder was dropped (no path left to it) this many
            times gets no new placeholder again; the robot may still make a place there by
            going there. None: no limit. In cluttered rooms the SLAM map around a chair or a
            table changes from one view to the next, so a placeholder there is made, found
            unreachable, dropped and made again as the robot moves; an explore-everything
            goal then never runs out of placeholders. The counts are kept in
            ``graph.graph["dropped_cells"]`` (``"i,j"`` -> count) and saved with the graph.
        drive_links: how the place the robot left is joined to the one it reached when they
            are not lattice neighbours (:meth:`TopologicalLayer._link_drive`): ``"cells"``, a
            place in every lattice cell the straight segment crosses, joined by travelled
            paths between neighbours; ``"path"``, one travelled path between the two places,
            tied to the view nearest its direction at each end.
    """

    placement: PlacementParams = PlacementParams()
    lattice_spacing: float = 0.8
    reach_distance: float = 0.4
    window_margin: float = 0.3
    remove_after: int = 2
    max_drops: int | None = None
    drive_links: str = "cells"

    def __post_init__(self) -> None:
        if self.drive_links not in DRIVE_LINKS:
            raise InvalidInputError(f"TopologyParams.drive_links must be one of {DRIVE_LINKS}, got {self.drive_links!r}")
        if not self.reach_distance > 0:
            raise InvalidInputError(f"TopologyParams.reach_distance must be > 0, got {self.reach_distance!r}")
        if not (isinstance(self.remove_after, int) and self.remove_after >= 1):
            raise InvalidInputError(f"TopologyParams.remove_after must be an int >= 1, got {self.remove_after!r}")
        if self.max_drops is not None and not (isinstance(self.max_drops, int) and self.max_drops >= 1):
            raise InvalidInputError(f"TopologyParams.max_drops must be an int >= 1 or None, got {self.max_drops!r}")


@dataclass
class UpdateReport:
    """What one update changed: node ids added or promoted, paths added or removed."""

    new_places: list[int] = field(default_factory=list)
    new_placeholders: list[int] = field(default_factory=list)
    new_paths: list[tuple[int, int]] = field(default_factory=list)
    removed_paths: list[tuple[int, int]] = field(default_factory=list)
    removed_placeholders: list[int] = field(default_factory=list)
    current_place: int | None = None

    @property
    def changed(self) -> bool:
        return bool(self.new_places or self.new_placeholders or self.new_paths
                    or self.removed_paths or self.removed_placeholders)


class TopologicalLayer:
    """Places, placeholders and paths on a global lattice (see the module docstring).

    Args:
        origin: the lattice origin (x [m], y [m]), normally the robot's first position.
        params: layer parameters.
    """

    def __init__(self, origin: tuple[float, float] = (0.0, 0.0), params: TopologyParams = TopologyParams()):
        self.params = params
        self.lattice = Lattice(origin, params.lattice_spacing)
        self.graph = nx.Graph()
        self._next_id = 0
        self._by_lattice: dict[tuple[int, int], int] = {}
        self.step = 0
        self.current_place: int | None = None

    # -- queries ----------------------------------------------------------------------------
    def places(self) -> list[int]:
        return [n for n, d in self.graph.nodes(data=True) if d["kind"] == "place"]

    def placeholders(self) -> list[int]:
        return [n for n, d in self.graph.nodes(data=True) if d["kind"] == "placeholder"]

    def xy(self, node: int) -> np.ndarray:
        return np.array(self.graph.nodes[node]["xy"])

    def node_at_lattice(self, ij: tuple[int, int]) -> int | None:
        return self._by_lattice.get(tuple(ij))

    def drops(self, ij: tuple[int, int]) -> int:
        """How many times a placeholder was dropped from lattice cell ij."""
        return int(self.graph.graph.get("dropped_cells", {}).get(f"{int(ij[0])},{int(ij[1])}", 0))

    def closed_cells(self) -> set[tuple[int, int]]:
        """The lattice cells that get no new placeholder (dropped ``max_drops`` times)."""
        k = self.params.max_drops
        if k is None:
            return set()
        return {tuple(int(v) for v in key.split(",")) for key, n in self.graph.graph.get("dropped_cells", {}).items()
                if n >= k}

    def views(self, place: int) -> list[dict]:
        """The 8 views of a place: view index, the lattice neighbour it points to, the node
        there (or None) and the path through it (or None)."""
        ij = self.graph.nodes[place]["lattice"]
        out = []
        for k, (di, dj) in enumerate(_NEIGHBOURS):
            nb = (ij[0] + di, ij[1] + dj)
            node = self._by_lattice.get(nb)
            path = (place, node) if node is not None and self.graph.has_edge(place, node) else None
            out.append({"view": k, "lattice": nb, "node": node, "path": path})
        return out

    # -- mutation ---------------------------------------------------------------------------
    @property
    def next_id(self) -> int:
        """The id the next node gets (ids are never reused)."""
        return self._next_id

    def reindex(self, next_id: int) -> None:
        """Rebuild the lattice index from :attr:`graph` and set the next node id (after the
        graph was filled from a saved knowledge base)."""
        self._by_lattice = {tuple(d["lattice"]): int(n) for n, d in self.graph.nodes(data=True)}
        ids = [int(n) for n in self.graph]
        if ids and int(next_id) <= max(ids):
            raise InvalidInputError(f"next_id {next_id} must exceed every node id (largest {max(ids)})")
        self._next_id = int(next_id)

    def add_node(self, kind: str, xy, ij) -> int:
        """Add a ``"place"`` or ``"placeholder"`` at xy [m] in lattice cell ij; returns its id.
        The caller checks that the cell is free (:meth:`node_at_lattice`)."""
        nid = self._next_id
        self._next_id += 1
        ij = (int(ij[0]), int(ij[1]))
        self.graph.add_node(nid, kind=kind, xy=(float(xy[0]), float(xy[1])), lattice=ij,
                            created=self.step, visited=self.step if kind == "place" else None)
        self._by_lattice[ij] = nid
        return nid

    def add_path(self, a: int, b: int, probability: float, length_m: float) -> None:
        """Add the path a-b (neighbouring lattice cells; a travelled drive link may join
        farther ones) with its navigability probability and length [m], tied to the view of
        each end that points at the other (farther cells: the view nearest the direction), not
        travelled."""
        ia, ib = self.graph.nodes[a]["lattice"], self.graph.nodes[b]["lattice"]
        if self._neighbours_ij(ia, ib):
            views = {a: self.lattice.view_index(ia, ib), b: self.lattice.view_index(ib, ia)}
        else:
            d = np.subtract(ib, ia)
            k = int(round(np.degrees(np.arctan2(d[1], d[0])) / 45.0)) % 8
            views = {a: k, b: (k + 4) % 8}
        self.graph.add_edge(a, b, probability=float(probability), travelled=False,
                            length_m=float(length_m), views=views)

    def remove_path(self, a: int, b: int) -> None:
        """Remove the path a-b (and its count of failed re-evaluations)."""
        self.graph.remove_edge(a, b)
        self.graph.graph.get("path_misses", {}).pop(f"{min(a, b)},{max(a, b)}", None)

    def promote(self, placeholder: int) -> None:
        """Turn a placeholder into a place (the robot reached it)."""
        d = self.graph.nodes[placeholder]
        if d["kind"] != "placeholder":
            raise InvalidInputError(f"node {placeholder} is a {d['kind']}, not a placeholder")
        d["kind"] = "place"
        d["visited"] = self.step

    def update(self, window: OccupancyMap, robot_xy) -> UpdateReport:
        """One update of the layer from the perceptual window and the robot position [m]."""
        self.step += 1
        rep = UpdateReport()
        robot = np.asarray(robot_xy, dtype=float).reshape(2)
        p = self.params.placement
        phi = phi_suitability(window, p.potentials)
        nav_graph = navigation_graph(window, p, phi=phi)  # one graph, searched once per source place
        prev = self.current_place

        # 1. the robot's place: reaching a placeholder promotes it; an empty cell gets a place
        ij = tuple(int(v) for v in self.lattice.index_of(robot[None])[0])
        here = self._by_lattice.get(ij)
        if here is None:
            here = self.add_node("place", robot, ij)
            rep.new_places.append(here)
        elif self.graph.nodes[here]["kind"] == "placeholder":
            if np.linalg.norm(self.xy(here) - robot) <= self.params.reach_distance:
                self.promote(here)
                rep.new_places.append(here)
            else:
                here = self.current_place if self.current_place is not None else here
        if self.graph.nodes[here]["kind"] == "place":
            self.current_place = here
        rep.current_place = self.current_place
        if prev is not None and prev in self.graph and self.current_place is not None and prev != self.current_place:
            self._link_drive(prev, self.current_place, robot, rep)

        # 2. new placeholders by MPE in the window
        inside = self._nodes_inside(window)
        occupied = set(self._by_lattice) | self.closed_cells()
        existing = np.array([self.graph.nodes[n]["xy"] for n in inside]).reshape(-1, 2)
        cands = mpe_placeholders(window, self.lattice, occupied, existing, p, phi=phi)
        places_inside = [n for n in inside if self.graph.nodes[n]["kind"] == "place"]
        # navigability from each place to the candidates in neighbouring lattice cells, one
        # shortest-path search per place
        links: dict[int, list] = {i: [] for i in range(len(cands))}
        for q in places_inside:
            qij = self.graph.nodes[q]["lattice"]
            near = [i for i, c in enumerate(cands) if self._neighbours_ij(qij, c.lattice_index)]
            if not near:
                continue
            navs = navigability(window, self.xy(q), [cands[i].xy for i in near], p, graph=nav_graph)
            for i, nav in zip(near, navs):
                if nav.reachable:
                    links[i].append((q, nav))
        for i, c in enumerate(cands):
            if not links[i]:
                continue
            nid = self.add_node("placeholder", c.xy, c.lattice_index)
            rep.new_placeholders.append(nid)
            for q, nav in links[i]:
                self.add_path(q, nid, nav.probability, nav.length_m)
                rep.new_paths.append((q, nid))

        # 3. refresh paths inside the window, add paths between neighbouring places
        inside = self._nodes_inside(window)
        inside_set = set(inside)
        misses = self.graph.graph.setdefault("path_misses", {})  # failed re-evaluations in a row
        for q in [n for n in inside if self.graph.nodes[n]["kind"] == "place"]:
            qi, qj = self.graph.nodes[q]["lattice"]
            # each pair of places once (from the smaller id); placeholders from every place
            targets = [t for t in (self._by_lattice.get((qi + di, qj + dj)) for di, dj in _NEIGHBOURS)
                       if t is not None and t in inside_set
                       and (t > q or self.graph.nodes[t]["kind"] == "placeholder")]
            if not targets:
                continue
            navs = navigability(window, self.xy(q), [self.xy(t) for t in targets], p, graph=nav_graph)
            for t, nav in zip(targets, navs):
                has = self.graph.has_edge(q, t)
                key = f"{min(q, t)},{max(q, t)}"
                if nav.reachable:
                    misses.pop(key, None)
                    if has:
                        e = self.graph.edges[q, t]
                        if not e["travelled"]:
                            e["probability"] = nav.probability
                            e["length_m"] = nav.length_m
                    else:
                        self.add_path(q, t, nav.probability, nav.length_m)
                        rep.new_paths.append((q, t))
                elif has and not self.graph.edges[q, t]["travelled"]:
                    misses[key] = misses.get(key, 0) + 1
                    if misses[key] >= self.params.remove_after:
                        self.remove_path(q, t)
                        rep.removed_paths.append((q, t))
        # placeholders left without any path are dropped (their space turned out unreachable)
        for n in [n for n in self.placeholders() if self.graph.degree(n) == 0]:
            i, j = self.graph.nodes[n]["lattice"]
            dropped = self.graph.graph.setdefault("dropped_cells", {})
            dropped[f"{i},{j}"] = dropped.get(f"{i},{j}", 0) + 1
            self.remove_node(n)
            rep.removed_placeholders.append(n)
        return rep

    def move_node(self, n: int, xy) -> None:
        """Move a node to xy [m] (a SLAM correction of the pose it is anchored to). Its lattice
        cell, paths and views stay: they are its identity and its neighbourhood, which a
        correction moves along with it; so a moved node's xy may lie outside its cell."""
        x, y = (float(v) for v in np.asarray(xy, dtype=float).reshape(2))
        if not (np.isfinite(x) and np.isfinite(y)):
            raise InvalidInputError(f"node {n}: xy must be finite, got {(x, y)}")
        self.graph.nodes[n]["xy"] = (x, y)

    def remove_node(self, n: int) -> None:
        """Remove a node and its paths."""
        misses = self.graph.graph.get("path_misses", {})
        for m in list(self.graph.neighbors(n)):
            misses.pop(f"{min(n, m)},{max(n, m)}", None)
        ij = self.graph.nodes[n]["lattice"]
        self.graph.remove_node(n)
        if self._by_lattice.get(ij) == n:
            del self._by_lattice[ij]

    def drive_cells(self, a_xy, b_xy) -> list[tuple[int, int]]:
        """The lattice cells the straight segment from ``a_xy`` to ``b_xy`` [m] passes through,
        in order, each an 8-neighbour of the one before (sampled at a quarter of the spacing,
        so no cell is skipped: two samples less than a spacing apart lie in the same or
        neighbouring cells)."""
        a = np.asarray(a_xy, dtype=float).reshape(2)
        b = np.asarray(b_xy, dtype=float).reshape(2)
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / (0.25 * self.lattice.spacing))))
        pts = a + np.linspace(0.0, 1.0, n + 1)[:, None] * (b - a)
        cells: list[tuple[int, int]] = []
        for ij in self.lattice.index_of(pts):
            c = (int(ij[0]), int(ij[1]))
            if not cells or cells[-1] != c:
                cells.append(c)
        return cells

    def drive_nodes(self, robot_xy) -> list[int]:
        """The nodes in the cells between the current place and ``robot_xy`` (what an update
        at ``robot_xy`` may link or promote; the knowledge base tracks them)."""
        cp = self.current_place
        if cp is None or cp not in self.graph:
            return []
        a = self.xy(cp)
        ij = tuple(self.graph.nodes[cp]["lattice"])
        if tuple(int(v) for v in self.lattice.index_of(a[None])[0]) != ij:
            a = self.lattice.point_of([ij])[0]
        cells = self.drive_cells(a, robot_xy)
        return [n for n in (self._by_lattice.get(c) for c in cells) if n is not None]

    def _link_drive(self, prev: int, here: int, robot: np.ndarray, rep: UpdateReport) -> None:
        """Join the place the robot left (``prev``) to the one it is at (``here``) by travelled
        paths. Neighbouring cells: one path. Otherwise the robot crossed cells in between (a
        thinned log, a fast robot, a corrected pose): the straight segment from ``prev`` to the
        robot is walked through the lattice, each crossed cell's node is used (a placeholder
        there is promoted: the robot drove through its cell) or a place is made at the point of
        the segment nearest the cell's lattice point, and consecutive nodes are joined
        (``drive_links="cells"``); with ``drive_links="path"`` the two places are joined by
        one travelled path instead. Travelled paths are never removed by re-evaluation, so
        what the robot drove stays one connected piece whatever the potentials say."""
        chain = [prev]
        if not self._neighbours(prev, here) and self.params.drive_links == "cells":
            prev_ij = tuple(self.graph.nodes[prev]["lattice"])
            a = self.xy(prev)
            if tuple(int(v) for v in self.lattice.index_of(a[None])[0]) != prev_ij:  # a moved place
                a = self.lattice.point_of([prev_ij])[0]
            d = robot - a
            dd = float(d @ d)
            here_ij = tuple(self.graph.nodes[here]["lattice"])
            for c in self.drive_cells(a, robot):
                if c == prev_ij:
                    continue
                if c == here_ij:
                    break
                n = self._by_lattice.get(c)
                if n is None:
                    lp = self.lattice.point_of([c])[0]
                    u = 0.0 if dd == 0.0 else float(np.clip((lp - a) @ d / dd, 0.0, 1.0))
                    xy = a + u * d
                    if tuple(int(v) for v in self.lattice.index_of(xy[None])[0]) != c:
                        # the nearest point falls outside the cell: the cell centre's
                        # projection clipped back into the cell along the segment
                        pts = a + np.linspace(0.0, 1.0, 65)[:, None] * d
                        inside = np.flatnonzero((self.lattice.index_of(pts) == np.array(c)).all(axis=1))
                        xy = pts[inside[len(inside) // 2]] if len(inside) else lp
                    n = self.add_node("place", xy, c)
                    rep.new_places.append(n)
                elif self.graph.nodes[n]["kind"] == "placeholder":
                    self.promote(n)
                    rep.new_places.append(n)
                if n != chain[-1]:
                    chain.append(n)
        chain.append(here)
        for u, v in zip(chain[:-1], chain[1:]):
            if u == v:
                continue
            if self.graph.has_edge(u, v):
                self.graph.edges[u, v]["travelled"] = True
                continue
            self.add_path(u, v, 1.0, float(np.linalg.norm(self.xy(u) - self.xy(v))))
            self.graph.edges[u, v]["travelled"] = True
            rep.new_paths.append((u, v))

    def components(self) -> list[set[int]]:
        """The connected pieces of the place graph (places and the paths between places),
        largest first."""
        places = self.places()
        return sorted(nx.connected_components(self.graph.subgraph(places)), key=len, reverse=True) if places else []

    @staticmethod
    def _neighbours_ij(a, b) -> bool:
        return max(abs(a[0] - b[0]), abs(a[1] - b[1])) == 1

    def _neighbours(self, a: int, b: int) -> bool:
        return self._neighbours_ij(self.graph.nodes[a]["lattice"], self.graph.nodes[b]["lattice"])

    def _nodes_inside(self, window: OccupancyMap) -> list[int]:
        x0, x1, y0, y1 = window.extent
        m = self.params.window_margin
        out = []
        for n, d in self.graph.nodes(data=True):
            x, y = d["xy"]
            if x0 + m <= x <= x1 - m and y0 + m <= y <= y1 - m:
                out.append(n)
        return out
