"""Lattice, greedy MPE of placeholders, and navigability on tiny grids."""

import math

import numpy as np
import pytest

from dashkb.abox.placement import Lattice, PlacementParams, mpe_placeholders, navigability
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
