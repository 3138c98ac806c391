import math
import warnings

import numpy as np
import pytest

from dashkb.errors import InvalidInputError
from dashkb.perception.io import default_data_dir
from dashkb.perception.maps import FREE, OCCUPIED, UNKNOWN, OccupancyMap, load_map_yaml
from dashkb.perception.raycast import DistanceField, cast_rays, cast_rays_batch, distance_field_from_map

RES = 0.05


def _box_map():
    """A 10 m x 8 m map, walls of 2 cells on the inside faces x = 1.0, 9.0; y = 0.5, 7.5."""
    cells = np.zeros((160, 200), np.uint8)
    cells[:, 18:20] = OCCUPIED    # x in [0.9, 1.0): inner face x = 1.0
    cells[:, 180:182] = OCCUPIED  # x in [9.0, 9.1): inner face x = 9.0
    cells[8:10, :] = OCCUPIED     # y in [0.4, 0.5): inner face y = 0.5
    cells[150:152, :] = OCCUPIED  # y in [7.5, 7.6): inner face y = 7.5
    return OccupancyMap(cells, RES, (0.0, 0.0))


def _expected_box_range(o, a):
    """Distance from o along angle a to the first inner face of the box (exact geometry)."""
    dx, dy = math.cos(a), math.sin(a)
    best = math.inf
    for face, d, p in ((1.0, dx, o[0]), (9.0, dx, o[0]), (0.5, dy, o[1]), (7.5, dy, o[1])):
        if abs(d) > 1e-15:
            t = (face - p) / d
            if t > 0:
                best = min(best, t)
    return best


def test_beams_to_walls_at_known_distances_all_angles():
    grid = _box_map()
    field = distance_field_from_map(grid)
    origin = (3.013, 4.771)  # not on a cell boundary
    angles = np.concatenate([np.linspace(-math.pi, math.pi, 721, endpoint=False),
                             [0.0, math.pi / 2, math.pi, -math.pi / 2, math.pi / 4, 3 * math.pi / 4,
                              -math.pi / 4, -3 * math.pi / 4]])
    r = cast_rays(field, origin, angles, 30.0)
    expected = np.array([_expected_box_range(origin, a) for a in angles])
    np.testing.assert_allclose(r, expected, rtol=0, atol=1e-9)
    # hand-computed: straight right 9.0 - 3.013; up 7.5 - 4.771; diagonal to the right wall
    # (y at x = 9.0 is 4.771 + 5.987 = 10.758 > 7.5, so the top wall comes first)
    right, up, diag = cast_rays(field, origin, [0.0, math.pi / 2, math.pi / 4], 30.0)
    assert right == pytest.approx(5.987, abs=1e-9)
    assert up == pytest.approx(2.729, abs=1e-9)
    assert diag == pytest.approx(2.729 * math.sqrt(2), abs=1e-9)


def test_diagonal_beam_to_a_wall_at_a_known_distance():
    cells = np.zeros((100, 100), np.uint8)
    cells[:, 60] = OCCUPIED  # x in [3.0, 3.05)
    field = distance_field_from_map(OccupancyMap(cells, RES))
    for deg in (0.0, 15.0, 30.0, 45.0, -45.0, -30.0, 40.0):
        a = math.radians(deg)
        (r,) = cast_rays(field, (1.0, 2.5), [a], 20.0)
        assert r == pytest.approx(2.0 / math.cos(a), abs=1e-9), deg


def test_max_range_and_leaving_the_map_give_no_return():
    grid = OccupancyMap(np.zeros((100, 100), np.uint8), RES)  # 5 m x 5 m, all free
    field = distance_field_from_map(grid)
    # beams that stop at max range inside the map
    r = cast_rays(field, (2.5, 2.5), np.linspace(-math.pi, math.pi, 16, endpoint=False), 2.0)
    assert np.isinf(r).all()
    # beams that leave the map
    r = cast_rays(field, (2.5, 2.5), np.linspace(-math.pi, math.pi, 16, endpoint=False), 30.0)
    assert np.isinf(r).all()
    # a wall just beyond max range is no return; just within, a return
    cells = np.zeros((100, 100), np.uint8)
    cells[:, 90] = OCCUPIED  # face x = 4.5
    f2 = distance_field_from_map(OccupancyMap(cells, RES))
    assert np.isinf(cast_rays(f2, (0.5, 2.5), [0.0], 3.99))[0]
    assert cast_rays(f2, (0.5, 2.5), [0.0], 4.01)[0] == pytest.approx(4.0, abs=1e-9)


def test_unknown_cells_as_obstacle_no_return_or_free():
    cells = np.zeros((40, 100), np.uint8)
    cells[:, 40:42] = UNKNOWN   # face x = 2.0
    cells[:, 80] = OCCUPIED     # face x = 4.0
    grid = OccupancyMap(cells, RES)
    o = (0.5, 1.0)
    assert cast_rays(grid, o, [0.0], 10.0, unknown="obstacle")[0] == pytest.approx(1.5, abs=1e-9)
    assert np.isinf(cast_rays(grid, o, [0.0], 10.0, unknown="no_return")[0])
    assert cast_rays(grid, o, [0.0], 10.0, unknown="free")[0] == pytest.approx(3.5, abs=1e-9)
    # a field carries its mode
    f = distance_field_from_map(grid, "free")
    assert f.unknown == "free" and cast_rays(f, o, [0.0], 10.0)[0] == pytest.approx(3.5, abs=1e-9)
    # from inside the unknown strip: obstacle -> 0, no_return -> inf, free -> the wall
    inside = (2.02, 1.0)
    assert cast_rays(grid, inside, [0.0], 10.0, unknown="obstacle")[0] == 0.0
    assert np.isinf(cast_rays(grid, inside, [0.0], 10.0, unknown="no_return")[0])
    assert cast_rays(grid, inside, [0.0], 10.0, unknown="free")[0] == pytest.approx(4.0 - 2.02, abs=1e-9)


def test_origin_in_a_wall_or_off_the_map():
    cells = np.zeros((40, 40), np.uint8)
    cells[10, 10] = OCCUPIED
    grid = OccupancyMap(cells, RES)
    assert cast_rays(grid, (0.52, 0.52), [0.0, 1.0], 5.0).tolist() == [0.0, 0.0]
    assert np.isinf(cast_rays(grid, (-1.0, 0.5), [0.0], 50.0)).all()


def test_free_mode_ray_from_outside_the_occupied_window():
    # In "free" mode the field covers only the occupied cells' bounding box: rays starting
    # outside it must still find the wall (exactly), and rays missing it have no return.
    cells = np.full((100, 100), UNKNOWN, np.uint8)
    cells[40:60, 70] = OCCUPIED  # x in [3.5, 3.55), y in [2.0, 3.0)
    f = distance_field_from_map(OccupancyMap(cells, RES), "free")
    assert f.distance.shape == (20, 1) and f.offset == (40, 70)
    assert cast_rays(f, (0.3, 2.5), [0.0], 10.0)[0] == pytest.approx(3.2, abs=1e-9)
    assert cast_rays(f, (4.9, 2.5), [math.pi], 10.0)[0] == pytest.approx(4.9 - 3.55, abs=1e-9)
    assert np.isinf(cast_rays(f, (0.3, 0.5), [0.0], 10.0)[0])


def _reference_range(cells, res, o, a, max_range, mode):
    """Brute force: visit every cell along the ray (exact traversal), no distance field."""
    h, w = cells.shape
    px, py = o[0] / res, o[1] / res
    dx, dy = math.cos(a), math.sin(a)
    cx, cy = math.floor(px), math.floor(py)
    if not (0 <= cx < w and 0 <= cy < h):
        return math.inf
    tnx = (cx + 1 - px) / dx if dx > 0 else (cx - px) / dx if dx < 0 else math.inf
    tny = (cy + 1 - py) / dy if dy > 0 else (cy - py) / dy if dy < 0 else math.inf
    tdx = abs(1 / dx) if dx else math.inf
    tdy = abs(1 / dy) if dy else math.inf
    t = 0.0
    while True:
        s = cells[cy, cx]
        if s == OCCUPIED or (s == UNKNOWN and mode != "free"):
            return math.inf if (s == UNKNOWN and mode == "no_return") else t * res
        if tnx < tny:
            cx += 1 if dx > 0 else -1
            t, tnx = tnx, tnx + tdx
        else:
            cy += 1 if dy > 0 else -1
            t, tny = tny, tny + tdy
        if t * res >= max_range or not (0 <= cx < w and 0 <= cy < h):
            return math.inf


@pytest.mark.parametrize("mode", ["obstacle", "no_return", "free"])
def test_matches_brute_force_traversal_on_random_maps(mode):
    rng = np.random.default_rng(7)
    for trial in range(6):
        h, w = rng.integers(30, 140, 2)
        u = rng.random((h, w))
        cells = np.zeros((h, w), np.uint8)
        cells[u < 0.01] = OCCUPIED
        cells[(u >= 0.01) & (u < 0.02)] = UNKNOWN
        if trial == 0:  # a few obstacles only: long sphere-traced stretches
            cells[:] = FREE
            cells[rng.integers(0, h, 3), rng.integers(0, w, 3)] = OCCUPIED
        grid = OccupancyMap(cells, RES)
        field = distance_field_from_map(grid, mode)
        poses = rng.uniform([-0.2, -0.2, -4], [w * RES + 0.2, h * RES + 0.2, 4], (12, 3))
        angles = np.concatenate([[0.0, math.pi / 2, math.pi, math.pi / 4], rng.uniform(-4, 4, 30)])
        max_range = float(rng.uniform(1.0, 8.0))
        got = cast_rays_batch(field, poses, angles, max_range)
        for i, p in enumerate(poses):
            for j, a in enumerate(angles):
                ref = _reference_range(cells, RES, p[:2], p[2] + a, max_range, mode)
                if math.isinf(ref):
                    assert math.isinf(got[i, j]), (trial, p, a)
                else:
                    assert got[i, j] == pytest.approx(ref, abs=1e-9), (trial, p, a)


def test_batch_equals_single_casts():
    grid = _box_map()
    field = distance_field_from_map(grid)
    angles = np.linspace(-math.pi / 2, math.pi / 2, 181)
    poses = np.array([[2.0, 2.0, 0.3], [8.5, 7.0, -2.0], [5.0, 4.0, math.pi]])
    batch = cast_rays_batch(field, poses, angles, 30.0)
    for p, row in zip(poses, batch):
        np.testing.assert_allclose(row, cast_rays(field, p[:2], p[2] + angles, 30.0), rtol=0, atol=1e-12)


def test_distance_field_is_float32_read_only_and_cropped():
    cells = np.full((300, 400), UNKNOWN, np.uint8)
    cells[100:150, 200:260] = FREE
    field = distance_field_from_map(OccupancyMap(cells, RES))
    assert isinstance(field, DistanceField)
    assert field.distance.dtype == np.float32 and not field.distance.flags.writeable
    assert field.offset == (99, 199) and field.distance.shape == (52, 62)
    assert field.nbytes == 52 * 62 * 4
    # distance [cells] from a cell centre to the nearest obstacle cell centre
    assert field.distance[1, 1] == 1.0 and field.distance[0, 0] == 0.0
    assert field.distance[26, 30] == pytest.approx(25.0)


def test_no_free_or_no_obstacle_maps():
    all_unknown = OccupancyMap(np.full((10, 10), UNKNOWN, np.uint8), RES)
    assert cast_rays(all_unknown, (0.25, 0.25), [0.0], 5.0).tolist() == [0.0]
    all_free = OccupancyMap(np.zeros((10, 10), np.uint8), RES)
    assert np.isinf(cast_rays(all_free, (0.25, 0.25), [0.0, 2.0], 5.0, unknown="free")).all()


def test_input_validation_names_the_value():
    grid = _box_map()
    with pytest.raises(InvalidInputError, match="origin_xy"):
        cast_rays(grid, (1.0, 2.0, 3.0), [0.0], 5.0)
    with pytest.raises(InvalidInputError, match="angles_world must be one-dimensional"):
        cast_rays(grid, (2.0, 2.0), np.zeros((2, 2)), 5.0)
    with pytest.raises(InvalidInputError, match="max_range"):
        cast_rays(grid, (2.0, 2.0), [0.0], 0.0)
    with pytest.raises(InvalidInputError, match=r"poses must have shape \(P, 3\)"):
        cast_rays_batch(grid, np.zeros((4, 2)), [0.0], 5.0)
    with pytest.raises(InvalidInputError, match="unknown must be one of"):
        distance_field_from_map(grid, "maybe")
    with pytest.raises(InvalidInputError, match="OccupancyMap or a DistanceField"):
        cast_rays(np.zeros((3, 3)), (0.0, 0.0), [0.0], 1.0)


def test_real_cold_floor_matches_brute_force():
    yaml = default_data_dir() / "cold-graphspn" / "groundtruth" / "Stockholm" / "floor5" / "map.yaml"
    if not yaml.is_file():
        pytest.skip(f"COLD floor 5 map absent ({yaml})")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # map.yaml names map.pgm; map.png is used
        grid = load_map_yaml(yaml)
    field = distance_field_from_map(grid)
    assert field.distance.dtype == np.float32
    assert field.nbytes < grid.cells.size * 4 / 2  # the window is well under half the map
    rng = np.random.default_rng(3)
    rows, cols = np.nonzero(field.distance >= 15)  # free cells at least 0.3 m from the walls
    pick = rng.choice(rows.size, 8, replace=False)
    xy = grid.world_from_cell(rows[pick] + field.offset[0], cols[pick] + field.offset[1])
    angles = rng.uniform(-math.pi, math.pi, 20)
    got = cast_rays_batch(field, np.column_stack([xy, np.zeros(8)]), angles, 30.0)
    shifted = grid.cells  # the reference works in the map's own frame
    for i, p in enumerate(xy):
        for j, a in enumerate(angles):
            local = (p[0] - grid.origin[0], p[1] - grid.origin[1])
            ref = _reference_range(shifted, grid.resolution, local, a, 30.0, "obstacle")
            assert (math.isinf(ref) and math.isinf(got[i, j])) or got[i, j] == pytest.approx(ref, abs=1e-9)
    assert np.isfinite(got).mean() > 0.9  # inside the building almost every beam hits a wall
