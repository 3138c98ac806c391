"""Generated office floors (dashkb.perception.generated) and the tiny named worlds
(dashkb.perception.tiny_worlds), checked against their map cells."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pytest
from scipy import ndimage

from dashkb.errors import InvalidInputError, WorldNotFoundError
from dashkb.perception.generated import FLOOR_AREA_RANGE, LARGE_OFFICE_CODES, generated_office_floor
from dashkb.perception.maps import FREE, OCCUPIED, UNKNOWN
from dashkb.perception.tiny_worlds import TINY_WORLDS, tiny_world
from dashkb.perception.world import room_code_from_id, world_from_name

SEEDS = range(20)
ROBOT_RADIUS = 0.2


@lru_cache(maxsize=None)
def floor(seed: int, resolution: float = 0.05):
    return generated_office_floor(seed, resolution=resolution)


def cell_centres(m):
    h, w = m.shape
    rr, cc = np.mgrid[0:h, 0:w]
    return m.world_from_cell(rr.ravel(), cc.ravel()).reshape(h, w, 2)


def room_mask(m, room):
    """Cells of map m whose centres lie inside the room's polygon."""
    x0, y0 = room.polygon.min(axis=0)
    x1, y1 = room.polygon.max(axis=0)
    mask = np.zeros(m.shape, dtype=bool)
    r0, c0 = (int(v) for v in np.ravel(m.cell_from_world(np.array([[x0, y0]]))))
    r1, c1 = (int(v) + 1 for v in np.ravel(m.cell_from_world(np.array([[x1, y1]]))))
    r0, c0 = max(r0, 0), max(c0, 0)
    rr, cc = np.mgrid[r0:r1, c0:c1]
    pts = m.world_from_cell(rr.ravel(), cc.ravel())
    mask[rr.ravel(), cc.ravel()] = room.contains(pts)
    return mask


def robot_fits(m, radius=ROBOT_RADIUS):
    return ndimage.distance_transform_edt(m.cells == FREE) > radius / m.resolution


def cell_of(m, xy):
    r, c = m.cell_from_world(np.asarray(xy, dtype=float).reshape(1, 2))
    return int(r[0]), int(c[0])


# --------------------------------------------------------------------------------------------
# generated floors
# --------------------------------------------------------------------------------------------
def test_same_seed_same_floor():
    a = generated_office_floor(7, resolution=0.05)
    b = generated_office_floor(7, resolution=0.05)
    assert np.array_equal(a.map.cells, b.map.cells)
    assert a.map.origin == b.map.origin
    assert [r.id for r in a.rooms] == [r.id for r in b.rooms]
    assert all(np.array_equal(p.polygon, q.polygon) for p, q in zip(a.rooms, b.rooms))
    assert a.meta["doorways"] == b.meta["doorways"]
    assert np.array_equal(a.meta["route"], b.meta["route"])
    assert a.meta["start_pose"] == b.meta["start_pose"]


def test_different_seeds_differ():
    sigs = set()
    for seed in range(8):
        w = floor(seed)
        sigs.add((w.map.shape, w.map.cells.tobytes(), tuple(r.id for r in w.rooms)))
    assert len(sigs) == 8
    assert {floor(s).meta["layout"] for s in SEEDS} == {"straight", "L", "T"}


def test_layout_does_not_depend_on_resolution():
    fine = generated_office_floor(2, resolution=0.02)
    coarse = floor(2)
    assert [r.id for r in fine.rooms] == [r.id for r in coarse.rooms]
    assert all(np.allclose(p.polygon, q.polygon) for p, q in zip(fine.rooms, coarse.rooms))
    assert fine.meta["floor_area_m2"] == pytest.approx(coarse.meta["floor_area_m2"], rel=0.02)


@pytest.mark.parametrize("seed", SEEDS)
def test_floor_area_in_range(seed):
    w = floor(seed)
    m = w.map
    area = (m.cells != UNKNOWN).sum() * m.resolution**2
    assert w.meta["floor_area_m2"] == pytest.approx(area)
    lo, hi = FLOOR_AREA_RANGE
    assert lo <= area <= hi, (seed, area)


@pytest.mark.parametrize("seed", SEEDS)
def test_every_code_present_with_realistic_sizes(seed):
    w = floor(seed)
    codes = [r.code for r in w.rooms]
    assert codes.count("CR") == 1
    assert codes.count("EV") == 1
    for code in ("1PO", "MR", "KT", "DW"):
        assert code in codes, (seed, code)
    assert any(c in LARGE_OFFICE_CODES for c in codes)
    n_rooms = sum(c not in ("CR", "DW") for c in codes)
    assert codes.count("DW") == n_rooms == len(w.meta["doorways"])
    for r in w.rooms:
        if r.code == "1PO":
            assert 8.0 - 0.2 <= r.area <= 14.0 + 0.2, (r.id, r.area)
        elif r.code in LARGE_OFFICE_CODES:
            assert 15.0 - 0.2 <= r.area <= 30.0 + 0.2, (r.id, r.area)
    by_id = {r.id: r for r in w.rooms}
    for d in w.meta["doorways"]:
        # like COLD: the polygon as wide as the opening, about 0.7-1.3 m deep across the wall
        extent = by_id[d["id"]].polygon.max(axis=0) - by_id[d["id"]].polygon.min(axis=0)
        across = abs(float(np.dot(extent, d["normal"])))
        wide = float(np.dot(extent, np.abs(d["normal"][::-1])))
        assert wide == pytest.approx(d["width"])
        assert 0.7 <= across <= 1.3, (d["id"], across)
    corridor = w.rooms_by_code("CR")[0]
    assert corridor.area > 20.0


def test_room_ids_follow_cold():
    w = generated_office_floor(4, resolution=0.05, floor=6)
    ids = [r.id for r in w.rooms]
    assert len(set(ids)) == len(ids)
    for r in w.rooms:
        assert r.id.startswith("6-")
        assert room_code_from_id(r.id) == r.code
        assert int(r.id.rsplit("-", 1)[1]) >= 1


@pytest.mark.parametrize("seed", range(6))
def test_outside_unknown_inside_closed(seed):
    m = floor(seed).map
    cells = m.cells
    # the border is outside the building
    assert (cells[0] == UNKNOWN).all() and (cells[-1] == UNKNOWN).all()
    assert (cells[:, 0] == UNKNOWN).all() and (cells[:, -1] == UNKNOWN).all()
    # every UNKNOWN cell is outside: connected to the border
    lab, n = ndimage.label(cells == UNKNOWN)
    border = set(np.unique(np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]]))) - {0}
    assert set(range(1, n + 1)) <= border
    # walls close the building: no free cell touches an unknown one (8-neighbourhood)
    near_unknown = ndimage.binary_dilation(cells == UNKNOWN, structure=np.ones((3, 3), bool))
    assert not (near_unknown & (cells == FREE)).any()


@pytest.mark.parametrize("seed", range(6))
def test_rooms_do_not_overlap_and_are_mostly_free(seed):
    w = floor(seed)
    m = w.map
    total = np.zeros(m.shape, dtype=np.int32)
    for r in w.rooms:
        mask = room_mask(m, r)
        if r.code == "DW":
            continue
        total += mask
        free = (m.cells[mask] == FREE).mean()
        assert free >= 0.6, (r.id, free)
        if r.code == "EV":
            assert free == 1.0
    assert total.max() == 1


@pytest.mark.parametrize("seed", range(6))
def test_furniture_is_drawn(seed):
    w = floor(seed)
    m = w.map
    occupied = {}
    for r in w.rooms:
        if r.code not in ("DW", "CR"):
            occupied[r.id] = (m.cells[room_mask(m, r)] == OCCUPIED).mean()
    offices = [v for k, v in occupied.items() if room_code_from_id(k) in ("1PO",) + LARGE_OFFICE_CODES]
    assert np.mean([v > 0.03 for v in offices]) >= 0.8
    for r in w.rooms_by_code("MR"):
        # the big table stands in the middle of the room
        cx, cy = r.polygon.mean(axis=0)
        near = np.array([[cx + dx, cy + dy] for dx in (-0.5, 0, 0.5) for dy in (-0.5, 0, 0.5)])
        assert (m.state_at(near) == OCCUPIED).any(), r.id
    for r in w.rooms_by_code("KT"):
        assert occupied[r.id] > 0.05


@pytest.mark.parametrize("seed", range(8))
def test_doorways_are_openings_in_walls(seed):
    w = floor(seed)
    m = w.map
    by_id = {r.id: r for r in w.rooms}
    corridor = w.rooms_by_code("CR")[0]
    res = m.resolution
    for d in w.meta["doorways"]:
        dw = by_id[d["id"]]
        room = by_id[d["room"]]
        c = np.array(d["centre"])
        n = np.array(d["normal"])
        along = np.array([-n[1], n[0]])
        half, t = d["width"] / 2, d["wall_thickness"]
        assert 0.8 - 1e-9 <= d["width"] <= 1.0 + 1e-9
        assert 0.1 - 1e-9 <= t <= 0.2 + 1e-9
        assert dw.contains(c[None])[0]
        # the opening is free across the whole wall; the wall beside it is occupied
        across = np.linspace(-t / 2 + res, t / 2 - res, 5)
        for s in np.linspace(-half + res, half - res, 9):
            pts = c + s * along + across[:, None] * n
            assert (m.state_at(pts) == FREE).all(), (d["id"], s)
        for s in (half + 0.5 * res + 0.04, -half - 0.5 * res - 0.04):
            pts = c + s * along + across[:, None] * n
            assert (m.state_at(pts) == OCCUPIED).all(), (d["id"], s)
        # the doorway polygon straddles the wall: it reaches into the corridor and the room
        inside = c + n * (t / 2 + 0.2)
        outside = c - n * (t / 2 + 0.2)
        assert room.contains(inside[None])[0] and dw.contains(inside[None])[0]
        assert corridor.contains(outside[None])[0] and dw.contains(outside[None])[0]
    assert np.allclose(w.meta["door_centres"], [d["centre"] for d in w.meta["doorways"]])


@pytest.mark.parametrize("seed", SEEDS)
def test_every_room_reachable_from_the_corridor(seed):
    w = floor(seed)
    m = w.map
    fits = robot_fits(m)
    lab, _ = ndimage.label(fits)
    start = w.meta["start_pose"]
    assert w.rooms_by_code("CR")[0].contains(np.array([[start.x, start.y]]))[0]
    main = lab[cell_of(m, (start.x, start.y))]
    assert main != 0
    for r in w.rooms:
        if r.code == "DW":
            continue
        mask = room_mask(m, r)
        room_fits = fits & mask
        assert room_fits.sum() > 0, r.id
        reached = (lab[room_fits] == main).mean()
        assert reached >= 0.85, (seed, r.id, reached)
    # every route waypoint is where the robot fits, in the start's component
    for xy in w.meta["route"]:
        assert lab[cell_of(m, xy)] == main, (seed, xy)


def test_route_visits_every_room():
    w = floor(1)
    rooms = [r for r in w.rooms if r.code not in ("CR", "DW")]
    visited = {rm.id for rm in w.room_at(w.meta["route"]) if rm is not None}
    assert {r.id for r in rooms} <= visited


def test_rooms_reachable_at_fine_resolution():
    w = generated_office_floor(3)  # the default 0.02 m cells
    assert w.map.resolution == 0.02
    lab, _ = ndimage.label(robot_fits(w.map))
    s = w.meta["start_pose"]
    main = lab[cell_of(w.map, (s.x, s.y))]
    for xy in w.meta["route"]:
        assert lab[cell_of(w.map, xy)] == main


def test_world_from_name_resolves_generated_and_tiny():
    a = world_from_name("generated:3")
    b = generated_office_floor(3)
    assert a.name == "generated:3"
    assert np.array_equal(a.map.cells, b.map.cells)
    assert world_from_name("generated").meta["seed"] == 0
    assert world_from_name("tiny:pillar").meta["known"]["pillar"] == (2.9, 1.9, 3.5, 2.5)
    with pytest.raises(WorldNotFoundError, match="empty_room"):
        world_from_name("tiny:nope")


@pytest.mark.parametrize(
    "kwargs",
    [{"seed": -1}, {"seed": 1.5}, {"seed": "3"}, {"seed": True}, {"seed": 0, "resolution": 0.0},
     {"seed": 0, "resolution": 0.5}, {"seed": 0, "robot_radius": -0.1}],
)
def test_generated_rejects_bad_input(kwargs):
    seed = kwargs.pop("seed")
    with pytest.raises(InvalidInputError):
        generated_office_floor(seed, **kwargs)


# --------------------------------------------------------------------------------------------
# tiny worlds: the known answers hold on the maps
# --------------------------------------------------------------------------------------------
def first_hit(m, x, y, heading, max_range=30.0, step=0.0005):
    """Distance [m] along a heading to the first non-free point (brute force)."""
    d = np.arange(0.0, max_range, step)
    pts = np.stack([x + d * math.cos(heading), y + d * math.sin(heading)], axis=1)
    blocked = np.flatnonzero(m.state_at(pts) != FREE)
    return float(d[blocked[0]]) if len(blocked) else math.inf


def line_clear(m, a, b, step=0.002):
    a, b = np.asarray(a, float), np.asarray(b, float)
    n = max(2, int(np.linalg.norm(b - a) / step))
    pts = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
    return bool((m.state_at(pts) == FREE).all())


def test_tiny_catalogue():
    required = {"empty_room", "corridor", "two_rooms", "pillar", "wall_behind", "blocked_door", "l_corridor"}
    assert required <= set(TINY_WORLDS)
    assert all(isinstance(v, str) and v for v in TINY_WORLDS.values())
    with pytest.raises(WorldNotFoundError) as err:
        tiny_world("no_such_world")
    for name in required:
        assert name in str(err.value)


@pytest.mark.parametrize("name", sorted(TINY_WORLDS))
def test_tiny_world_basics(name):
    w = tiny_world(name)
    m = w.map
    assert w.name == f"tiny:{name}"
    assert m.resolution in (0.02, 0.05)
    x0, x1, y0, y1 = m.extent
    assert max(x1 - x0, y1 - y0) <= 12.0
    assert (m.cells[0] == UNKNOWN).all() and (m.cells[:, -1] == UNKNOWN).all()
    s = w.meta["start_pose"]
    assert m.state_at(np.array([[s.x, s.y]]))[0] == FREE
    known = w.meta["known"]
    assert sum(r.code != "DW" for r in w.rooms) == known["n_rooms"]
    assert any(r.contains(np.array([[s.x, s.y]]))[0] for r in w.rooms)


@pytest.mark.parametrize("name", sorted(TINY_WORLDS))
def test_tiny_ranges_from_start(name):
    w = tiny_world(name)
    s = w.meta["start_pose"]
    for heading, dist in w.meta["known"]["ranges_from_start"]:
        got = first_hit(w.map, s.x, s.y, heading)
        assert got == pytest.approx(dist, abs=0.002), (name, heading)


@pytest.mark.parametrize("name", sorted(TINY_WORLDS))
def test_tiny_visible_and_hidden_points(name):
    w = tiny_world(name)
    s = (w.meta["start_pose"].x, w.meta["start_pose"].y)
    known = w.meta["known"]
    for p in known["visible_from_start"]:
        assert line_clear(w.map, s, p), (name, p)
    for p in known["hidden_from_start"]:
        assert w.map.state_at(np.array([p]))[0] == FREE, (name, p)
        assert not line_clear(w.map, s, p), (name, p)


@pytest.mark.parametrize("name", [n for n in sorted(TINY_WORLDS) if "path_exists" in tiny_world(n).meta["known"]])
def test_tiny_paths(name):
    w = tiny_world(name)
    known = w.meta["known"]
    s = w.meta["start_pose"]
    lab, _ = ndimage.label(robot_fits(w.map))
    a, b = lab[cell_of(w.map, (s.x, s.y))], lab[cell_of(w.map, known["goal"])]
    assert a != 0 and b != 0
    assert (a == b) == known["path_exists"]
    if not known["path_exists"]:
        # not even a point robot gets through
        free_lab, _ = ndimage.label(w.map.cells == FREE)
        assert free_lab[cell_of(w.map, (s.x, s.y))] != free_lab[cell_of(w.map, known["goal"])]


@pytest.mark.parametrize("name", [n for n in sorted(TINY_WORLDS) if "door_centre" in tiny_world(n).meta["known"]])
def test_tiny_doors(name):
    w = tiny_world(name)
    known = w.meta["known"]
    (d,) = w.meta["doorways"]
    assert d["centre"] == known["door_centre"] and d["width"] == known["door_width"]
    c = np.array(d["centre"])
    n = np.array(d["normal"])
    along = np.array([-n[1], n[0]])
    half = d["width"] / 2
    st = lambda s: w.map.state_at((c + s * along)[None])[0]  # noqa: E731
    assert st(0.0) == FREE and st(half - 0.01) == FREE and st(-half + 0.01) == FREE
    assert st(half + 0.01) == OCCUPIED and st(-half - 0.01) == OCCUPIED
    dw = next(r for r in w.rooms if r.id == d["id"])
    assert dw.code == "DW" and dw.contains(c[None])[0]


def test_tiny_empty_room_counts():
    w = tiny_world("empty_room")
    known = w.meta["known"]
    assert (w.map.cells == FREE).sum() == known["free_cells"]
    assert w.rooms[0].area == pytest.approx(known["area_m2"])
    # every free cell is visible from the start (a convex room)
    s = w.meta["start_pose"]
    rows, cols = np.nonzero(w.map.cells == FREE)
    pts = w.map.world_from_cell(rows, cols)[::97]
    assert all(line_clear(w.map, (s.x, s.y), p, step=0.01) for p in pts)


def test_tiny_pillar_shadow():
    w = tiny_world("pillar")
    known = w.meta["known"]
    s = w.meta["start_pose"]
    x0, y0, x1, y1 = known["pillar"]
    xs, ys = np.meshgrid(np.linspace(x0 + 0.01, x1 - 0.01, 7), np.linspace(y0 + 0.01, y1 - 0.01, 7))
    inside = np.stack([xs.ravel(), ys.ravel()], axis=1)
    assert (w.map.state_at(inside) == OCCUPIED).all()
    half = known["shadow_half_angle"]
    for frac, hidden in ((0.0, True), (0.5, True), (-0.9, True), (1.15, False), (-1.15, False)):
        a = frac * half
        p = (s.x + 4.5 * math.cos(a), s.y + 4.5 * math.sin(a))
        assert line_clear(w.map, (s.x, s.y), p) != hidden, frac


def test_tiny_wall_behind_hides_the_other_room():
    w = tiny_world("wall_behind")
    m = w.map
    other = next(r for r in w.rooms if r.id == w.meta["known"]["hidden_room"])
    s = w.meta["start_pose"]
    rows, cols = np.nonzero(room_mask(m, other) & (m.cells == FREE))
    pts = m.world_from_cell(rows, cols)[::53]
    assert len(pts) > 50
    assert not any(line_clear(m, (s.x, s.y), p, step=0.01) for p in pts)


def test_tiny_blocked_door_obstacle():
    w = tiny_world("blocked_door")
    x0, y0, x1, y1 = w.meta["known"]["obstacle"]
    pts = np.array([[x, y] for x in np.linspace(x0 + 0.01, x1 - 0.01, 5) for y in np.linspace(y0 + 0.01, y1 - 0.01, 9)])
    assert (w.map.state_at(pts) == OCCUPIED).all()


def test_tiny_shortest_paths():
    # two_rooms: the straight segment through the doorway is clear, so it is the shortest path
    w = tiny_world("two_rooms")
    s, g = w.meta["start_pose"], w.meta["known"]["goal"]
    assert line_clear(w.map, (s.x, s.y), g)
    assert math.dist((s.x, s.y), g) == pytest.approx(w.meta["known"]["shortest_path_length"])
    # l_corridor: blocked straight line; both legs via the inner corner are clear
    w = tiny_world("l_corridor")
    k = w.meta["known"]
    s = w.meta["start_pose"]
    cx, cy = k["inner_corner"]
    assert not line_clear(w.map, (s.x, s.y), k["goal"])
    eps = 0.03
    assert line_clear(w.map, (s.x, s.y), (cx + eps, cy - eps))
    assert line_clear(w.map, (cx + eps, cy - eps), k["goal"])
    length = math.dist((s.x, s.y), (cx, cy)) + math.dist((cx, cy), k["goal"])
    assert length == pytest.approx(k["shortest_path_length"])
    assert (w.map.cells[cell_of(w.map, (cx - 0.03, cy + 0.03))] != FREE)


def test_tiny_corridor_width():
    for name in ("corridor", "l_corridor"):
        w = tiny_world(name)
        s = w.meta["start_pose"]
        across = first_hit(w.map, s.x, s.y, math.pi / 2) + first_hit(w.map, s.x, s.y, -math.pi / 2)
        assert across == pytest.approx(w.meta["known"]["width"], abs=0.002)


def test_tiny_worlds_are_fresh_objects():
    a = tiny_world("two_rooms")
    a.meta["known"]["goal"] = (0.0, 0.0)
    assert tiny_world("two_rooms").meta["known"]["goal"] == (5.8, 1.7)


def test_unfurnished_floor_has_empty_rooms():
    w = generated_office_floor(5, resolution=0.05, furniture=False)
    furnished = floor(5)
    assert [r.id for r in w.rooms] == [r.id for r in furnished.rooms]
    for r in w.rooms:
        assert (w.map.cells[room_mask(w.map, r)] == FREE).all(), r.id
    assert (furnished.map.cells == OCCUPIED).sum() > (w.map.cells == OCCUPIED).sum()
