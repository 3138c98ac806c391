"""Generated office floors, checked against their map cells."""

from __future__ import annotations

import sys
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from dashkb.errors import InvalidInputError, WorldNotFoundError
from dashkb.perception.generated import FLOOR_AREA_RANGE, LARGE_OFFICE_CODES, generated_office_floor
from dashkb.perception.maps import FREE, OCCUPIED, UNKNOWN
from dashkb.perception.world import room_code_from_id, world_from_name

sys.path.insert(0, str(Path(__file__).parent))
from _map_checks import cell_of, robot_fits, room_mask  # noqa: E402

SEEDS = range(20)


@lru_cache(maxsize=None)
def floor(seed: int, resolution: float = 0.05):
    return generated_office_floor(seed, resolution=resolution)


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


def test_unfurnished_floor_has_empty_rooms():
    w = generated_office_floor(5, resolution=0.05, furniture=False)
    furnished = floor(5)
    assert [r.id for r in w.rooms] == [r.id for r in furnished.rooms]
    for r in w.rooms:
        assert (w.map.cells[room_mask(w.map, r)] == FREE).all(), r.id
    assert (furnished.map.cells == OCCUPIED).sum() > (w.map.cells == OCCUPIED).sum()
