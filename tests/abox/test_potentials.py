"""Placeholder potentials on tiny grids with hand-computed values."""

import math

import numpy as np
import pytest

from dashkb.abox.potentials import (
    PotentialParams,
    obstacle_distance,
    phi_neighbourhood,
    phi_obstacle,
    phi_passage,
    phi_suitability,
    phi_voronoi,
    voronoi_mask,
)
from dashkb.errors import InvalidInputError
from dashkb.perception.maps import FREE, OCCUPIED, UNKNOWN, OccupancyMap


def _corridor(width_cells=9, length=30, res=0.1):
    """Walls on rows 0 and width+1, free between: a corridor along x."""
    cells = np.zeros((width_cells + 2, length), np.uint8)
    cells[0, :] = OCCUPIED
    cells[-1, :] = OCCUPIED
    return OccupancyMap(cells, res)


def test_phi_obstacle_hand_values():
    g = _corridor()
    p = PotentialParams(robot_radius=0.2, alpha=5.0)
    phi = phi_obstacle(g, p)
    # row 1 is 0.1 m from the wall (< r), row 2 is 0.2 m (= r: 1 - exp(0) = 0), row 5 is 0.5 m
    assert phi[1, 10] == 0.0
    assert phi[2, 10] == pytest.approx(0.0)
    assert phi[3, 10] == pytest.approx(1 - math.exp(-5 * 0.1))
    assert phi[5, 10] == pytest.approx(1 - math.exp(-5 * 0.3))


def test_obstacle_distance_free_world_is_inf():
    g = OccupancyMap(np.zeros((3, 3), np.uint8), 0.1)
    assert np.isinf(obstacle_distance(g)).all()
    assert (phi_obstacle(g) == 1.0).all()


def test_voronoi_of_a_corridor_is_its_centre_line():
    g = _corridor(width_cells=9)
    on = voronoi_mask(g, PotentialParams(voronoi_min_separation=0.4))
    rows = np.flatnonzero(on[:, 15])
    # walls at rows 0 and 10: the centre row 5 is equidistant (ties may mark row 4 or 6 too)
    assert 5 in rows and set(rows) <= {4, 5, 6}
    v = phi_voronoi(g, PotentialParams(gamma=2.0))
    assert v[5, 15] == pytest.approx(1.0)
    # row 2 lies at least 0.2 m from the centre line
    assert v[2, 15] <= math.exp(-2.0 * 0.2) + 1e-9


def test_phi_passage_is_high_in_a_door_and_low_in_open_space():
    res = 0.05
    cells = np.zeros((120, 120), np.uint8)
    cells[:, 60] = OCCUPIED          # a wall across the room
    cells[51:69, 60] = FREE          # a door 0.9 m wide in it
    g = OccupancyMap(cells, res)
    p = PotentialParams(door_width=0.9)
    phi = phi_passage(g, p)
    door = phi[60, 60]
    open_space = phi[60, 20]          # 2 m from the wall
    assert open_space == 0.0
    assert door == pytest.approx(1.0, abs=0.12)
    # 0.7 m in front of the door the disk holds only the door's edges: less than in the door
    assert phi[60, 46] < door
    # a thick wall saturates to 1 as well: the value does not depend on wall thickness beyond 1
    thick = cells.copy(); thick[:, 59:62] = OCCUPIED; thick[51:69, 59:62] = FREE
    assert phi_passage(OccupancyMap(thick, res), p)[60, 60] == pytest.approx(1.0)


def test_suitability_zero_off_free_cells_and_combination_rule():
    g = _corridor()
    cells = g.cells.copy()
    cells[5, 3] = UNKNOWN
    g2 = OccupancyMap(cells, g.resolution)
    p = PotentialParams()
    phi = phi_suitability(g2, p)
    assert phi[5, 3] == 0.0 and phi[0, 5] == 0.0
    o, v, pp = phi_obstacle(g2, p), phi_voronoi(g2, p), phi_passage(g2, p)
    assert phi[5, 15] == pytest.approx(o[5, 15] * (v[5, 15] + pp[5, 15] - v[5, 15] * pp[5, 15]))
    assert 0.0 <= phi.min() and phi.max() <= 1.0


def test_phi_neighbourhood_peaks_at_d_n():
    p = PotentialParams(neighbour_distance=0.8, neighbour_sigma=0.2)
    pts = np.array([[0.0, 0.0], [0.8, 0.0], [0.4, 0.0], [2.0, 0.0]])
    phi = phi_neighbourhood(pts, np.array([[0.0, 0.0]]), p)
    assert phi[1] == pytest.approx(1.0)
    assert phi[0] == pytest.approx(math.exp(-(0.8**2) / (2 * 0.04)))
    assert phi[2] == pytest.approx(math.exp(-(0.4**2) / (2 * 0.04)))
    assert phi[1] > phi[2] > phi[0]
    # two places: the sum of both terms
    two = phi_neighbourhood(np.array([[0.8, 0.0]]), np.array([[0.0, 0.0], [1.6, 0.0]]), p)
    assert two[0] == pytest.approx(2.0)
    assert (phi_neighbourhood(pts, np.zeros((0, 2)), p) == 1.0).all()


def test_params_validation():
    with pytest.raises(InvalidInputError, match="robot_radius"):
        PotentialParams(robot_radius=-1)
    with pytest.raises(InvalidInputError, match="neighbour_sigma must be > 0"):
        PotentialParams(neighbour_sigma=0)


def test_fft_convolution_equals_direct_convolution():
    from scipy import ndimage

    from dashkb.abox.potentials import _convolve_same, _disk

    rng = np.random.default_rng(0)
    for shape, radius in (((57, 91), 7.3), ((40, 40), 18.0), ((5, 120), 3.0)):
        img = (rng.random(shape) < 0.2).astype(float)
        k = _disk(radius)
        assert (_convolve_same(img, k) == ndimage.convolve(img, k, mode="constant", cval=0.0)).all()
