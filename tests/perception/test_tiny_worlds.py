"""The tiny named worlds: their known answers hold on their map cells."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from dashkb.errors import WorldNotFoundError
from dashkb.perception.maps import FREE, OCCUPIED, UNKNOWN
from dashkb.perception.tiny_worlds import TINY_WORLDS, tiny_world

sys.path.insert(0, str(Path(__file__).parent))
from _map_checks import cell_of, robot_fits, room_mask  # noqa: E402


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
