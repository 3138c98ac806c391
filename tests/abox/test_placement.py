"""Lattice, greedy MPE of placeholders, and navigability on tiny grids."""

import math

import numpy as np
import pytest

from dashkb.abox.placement import Lattice, PlacementParams, mpe_placeholders, navigability, navigation_graph
from dashkb.abox.potentials import PotentialParams, phi_suitability
from dashkb.errors import InvalidInputError
from dashkb.perception.maps import FREE, OCCUPIED, UNKNOWN, OccupancyMap


def _room(w_m=4.0, h_m=4.0, res=0.05):
    h, w = int(round(h_m / res)), int(round(w_m / res))
    cells = np.zeros((h, w), np.uint8)
    cells[0, :] = cells[-1, :] = OCCUPIED
    cells[:, 0] = cells[:, -1] = OCCUPIED
    return cells


def test_lattice_cells_are_squares_around_points():
    lat = Lattice((1.0, 1.0), 0.8)
    pts = lat.point_of([[0, 0], [2, -3]])
    assert np.allclose(pts, [[1.0, 1.0], [2.6, -1.4]])
    jitter = pts + np.array([[0.39, -0.39], [-0.39, 0.39]])
    assert lat.index_of(jitter).tolist() == [[0, 0], [2, -3]]
    with pytest.raises(InvalidInputError, match="not neighbours"):
        lat.view_index((0, 0), (2, 0))
    assert [lat.view_index((0, 0), d) for d in [(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)]] == list(range(8))


def test_one_placeholder_per_lattice_cell_and_spacing():
    g = OccupancyMap(_room(6.0, 6.0), 0.05)
    lat = Lattice((3.0, 3.0), 0.8)
    cands = mpe_placeholders(g, lat, set(), np.zeros((0, 2)))
    keys = [c.lattice_index for c in cands]
    assert len(keys) == len(set(keys)) and len(keys) > 4
    for c in cands:
        assert tuple(lat.index_of([c.xy])[0]) == c.lattice_index
    xy = np.array([c.xy for c in cands])
    d = np.linalg.norm(xy[:, None] - xy[None], axis=2) + np.eye(len(xy)) * 99
    # greedy MPE with phi_N and the separation floor keeps new places apart
    assert d.min() >= PlacementParams().min_separation
    # existing lattice cells are skipped
    taken = {keys[0]}
    again = mpe_placeholders(g, lat, taken, xy[:1])
    assert keys[0] not in [c.lattice_index for c in again]


def test_no_placeholder_in_unknown_or_near_walls():
    cells = _room(4.0, 4.0)
    cells[:, 40:] = UNKNOWN
    g = OccupancyMap(cells, 0.05)
    p = PlacementParams(potentials=PotentialParams(robot_radius=0.25))
    for c in mpe_placeholders(g, Lattice((1.0, 2.0)), set(), np.zeros((0, 2)), p):
        r, col = g.cell_from_world(np.array([c.xy]))
        assert g.cells[r[0], col[0]] == FREE
        assert 0.25 <= c.xy[0] <= 2.0 - 0.25 + 1e-9


def test_a_wall_blocks_a_path_and_a_door_lets_it_through():
    cells = _room(6.0, 3.0)
    cells[:, 60] = OCCUPIED  # wall splitting the room at x = 3 m
    g = OccupancyMap(cells, 0.05)
    start, goal = np.array([1.5, 1.5]), np.array([4.5, 1.5])
    blocked = navigability(g, start, [goal])[0]
    assert not blocked.reachable and blocked.probability == 0.0
    cells[21:39, 60] = FREE  # a 0.9 m door
    res = navigability(OccupancyMap(cells, 0.05), start, [goal])[0]
    assert res.reachable and 0.0 < res.probability < 1.0
    assert res.length_m == pytest.approx(3.0, abs=0.3)
    # the path goes through the door
    near_wall = res.path_xy[np.abs(res.path_xy[:, 0] - 3.025) < 0.03]
    assert len(near_wall) and (np.abs(near_wall[:, 1] - 1.5) < 0.45).all()


def test_probability_falls_with_worse_space():
    wide = OccupancyMap(_room(6.0, 3.0), 0.05)
    narrow_cells = _room(6.0, 3.0)
    narrow_cells[:, 60] = OCCUPIED
    narrow_cells[26:34, 60] = FREE  # a 0.4 m gap: phi_O is low there, the robot barely fits
    narrow = OccupancyMap(narrow_cells, 0.05)
    p = PlacementParams(potentials=PotentialParams(robot_radius=0.15), phi_floor=0.01)
    start, goal = [1.5, 1.5], [4.5, 1.5]
    a = navigability(wide, start, [goal], p)[0]
    b = navigability(narrow, start, [goal], p)[0]
    assert a.reachable and b.reachable
    assert a.probability > b.probability
    phi = phi_suitability(wide, p.potentials)
    cost = -np.log(np.maximum(phi, 1e-12))
    # the accumulated cost along the returned path bounds the probability from below
    rr, cc = wide.cell_from_world(a.path_xy)
    steps = np.linalg.norm(np.diff(a.path_xy, axis=0), axis=1)
    acc = float((0.5 * (cost[rr[:-1], cc[:-1]] + cost[rr[1:], cc[1:]]) * steps).sum())
    assert a.probability == pytest.approx(math.exp(-acc / p.length_scale), rel=1e-6)


def test_start_in_an_obstacle_is_unreachable():
    g = OccupancyMap(_room(), 0.05)
    r = navigability(g, [0.01, 0.01], [[2.0, 2.0]])[0]
    assert not r.reachable


def test_navigability_search_equals_full_dijkstra():
    """The early-stopping grid search gives scipy's full Dijkstra distances on the same graph."""
    import math

    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    from dashkb.abox._navigation_kernels import grid_dijkstra

    rng = np.random.default_rng(3)
    h, w, res = 23, 31, 0.05
    cost = rng.uniform(0.0, 3.0, (h, w))
    cost[rng.random((h, w)) < 0.25] = np.inf
    cost[0, 0] = 0.5
    src, dst, wt = [], [], []
    for r in range(h):
        for c in range(w):
            for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
                rr, cc = r + dr, c + dc
                if 0 <= rr < h and 0 <= cc < w and np.isfinite(cost[r, c]) and np.isfinite(cost[rr, cc]):
                    x = max(res * math.hypot(dr, dc) * 0.5 * (cost[r, c] + cost[rr, cc]), 1e-9)
                    src += [r * w + c, rr * w + cc]; dst += [rr * w + cc, r * w + c]; wt += [x, x]
    full = dijkstra(csr_matrix((wt, (src, dst)), shape=(h * w, h * w)), indices=0)
    goals = np.array([5 * w + 7, (h - 1) * w + w - 1, 12 * w + 20], dtype=np.int64)
    dist, pred = np.empty(h * w), np.empty(h * w, dtype=np.int64)
    settled = grid_dijkstra(np.ascontiguousarray(cost), res, 0, goals, dist, pred)
    for g in goals:
        assert dist[g] == pytest.approx(full[g], rel=1e-12) if np.isfinite(full[g]) else not np.isfinite(dist[g])
    # the search stopped early: it settled fewer cells than the start reaches
    assert settled <= np.isfinite(full).sum()
    # every settled distance is final
    done = np.isfinite(dist) & (dist <= max(dist[g] for g in goals if np.isfinite(dist[g])))
    assert np.allclose(dist[done], full[done])


def test_a_point_in_a_door_frames_clearance_snaps_to_the_nearest_traversable_cell():
    """A place whose point lies a few cm inside the robot-radius clearance of a door frame (the
    map refined after it was made) still has paths; with ``snap_m=0`` it has none."""
    cells = _room(6.0, 3.0)
    cells[:, 60] = OCCUPIED
    cells[21:39, 60] = FREE  # a 0.9 m door at x = 3.0 m, y in [1.05, 1.95)
    g = OccupancyMap(cells, 0.05)
    p = PlacementParams()
    cost = navigation_graph(g, p).cost
    # a point in the door, 0.10 m from the frame: inside the 0.25 m clearance
    start = np.array([3.025, 1.15])
    r, c = g.cell_from_world(start[None])
    assert not np.isfinite(cost[r[0], c[0]])
    goal = [4.5, 1.5]
    off = navigability(g, start, [goal], PlacementParams(snap_m=0.0))[0]
    assert not off.reachable
    on = navigability(g, start, [goal], p)[0]
    assert on.reachable and 0.0 < on.probability < 1.0
    # the search started at the nearest traversable cell, at most the robot radius away
    first = on.path_xy[0]
    assert np.linalg.norm(first - start) <= p.potentials.robot_radius + 1e-9
    rr, cc = g.cell_from_world(first[None])
    assert np.isfinite(cost[rr[0], cc[0]])
    # the goal snaps the same way: the reverse path exists too
    back = navigability(g, goal, [start], p)[0]
    assert back.reachable and back.probability == pytest.approx(on.probability, rel=0.05)


def test_a_snap_never_crosses_a_wall():
    """A point in a wall's clearance snaps to its own side: the other side's traversable cells
    are farther than the robot radius."""
    cells = _room(6.0, 3.0)
    cells[:, 60] = OCCUPIED  # a 0.05 m wall at x = 3.0 m, no door
    g = OccupancyMap(cells, 0.05)
    r = navigability(g, [2.9, 1.5], [[4.5, 1.5]])[0]
    assert not r.reachable
    here = navigability(g, [2.9, 1.5], [[1.5, 1.5]])[0]
    assert here.reachable
    assert PlacementParams().snap_radius_m == PotentialParams().robot_radius


def test_snap_m_is_validated():
    with pytest.raises(InvalidInputError, match="snap_m"):
        PlacementParams(snap_m=-0.1)
