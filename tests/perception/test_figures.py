"""Map figures: draw_world and `dashkb show map`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from dashkb.perception.figures import PALETTE, code_colours, draw_world, label_point
from dashkb.perception.maps import FREE, OCCUPIED, UNKNOWN, OccupancyMap, save_map_yaml
from dashkb.perception.world import Room, World


def _small_world() -> World:
    # 8 m x 5 m at 0.05 m/cell: walls around, a wall at x = 4 with a door gap, unknown strip on top
    res = 0.05
    cells = np.full((100, 160), FREE, np.uint8)
    cells[[0, -1], :] = OCCUPIED
    cells[:, [0, -1]] = OCCUPIED
    cells[:, 80] = OCCUPIED
    cells[40:60, 80] = FREE
    cells[90:, :] = UNKNOWN
    grid = OccupancyMap(cells, res, (0.0, 0.0), name="small")
    rooms = (
        Room("1-1PO-1", "1PO", np.array([[0, 0], [4, 0], [4, 4.5], [0, 4.5]])),
        Room("1-MR-1", "MR", np.array([[4, 0], [8, 0], [8, 4.5], [4, 4.5]])),
        Room("1-DW-1", "DW", np.array([[3.8, 2.0], [4.2, 2.0], [4.2, 3.0], [3.8, 3.0]])),
    )
    return World("small-world", grid, rooms)


def _png_pixels(path: Path) -> np.ndarray:
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


def test_draw_world_writes_a_png_of_the_expected_size(tmp_path):
    out = draw_world(_small_world(), tmp_path / "sub" / "w.png", figsize=(6.0, 4.0), dpi=50)
    assert out == tmp_path / "sub" / "w.png" and out.is_file()
    with Image.open(out) as im:
        assert im.format == "PNG" and im.size == (300, 200)
    px = _png_pixels(out)
    # the map shows: some pure black (walls) and white (free) pixels, and the doorway red
    assert (px == 0).all(axis=-1).any() and (px == 255).all(axis=-1).any()
    red = np.array([0xE4, 0x1A, 0x1C])
    assert (np.abs(px.astype(int) - red).sum(axis=-1) < 60).any()
    assert not list(tmp_path.glob("sub/.*.tmp"))  # atomic write left no temporary file


def test_draw_world_default_size_and_no_labels(tmp_path):
    w = _small_world()
    out = draw_world(w, tmp_path / "a.png", dpi=40)
    with Image.open(out) as im:
        # view = rooms + 1.5 m margin = 11 m x 7.5 m -> 11 in x 7.5 in map, + 2.6 in legend, + 0.7 in title
        assert im.size == (round((11 + 2.6) * 40), round((11 * 7.5 / 11 + 0.7) * 40))
    out2 = draw_world(w, tmp_path / "b.png", labels=False, dpi=40)
    with Image.open(out2) as im:
        assert im.size == (round(11 * 40), round((7.5 + 0.7) * 40))


def test_draw_world_into_given_axes_and_label_of(tmp_path):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5, 5), dpi=30)
    ax = fig.add_subplot()
    seen = []

    def label_of(room):
        seen.append(room.id)
        return f"room {room.id}"

    out = draw_world(_small_world(), tmp_path / "c.png", ax=ax, label_of=label_of, dpi=30)
    assert out.is_file() and ax.get_title() == "small-world"
    texts = sorted(t.get_text() for t in ax.texts)
    assert texts == ["room 1-1PO-1", "room 1-MR-1"]  # doorways are named by the legend
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend == ["room 1-1PO-1", "room 1-MR-1", "room 1-DW-1"]
    assert set(seen) == {"1-1PO-1", "1-MR-1", "1-DW-1"}
    x0, x1 = ax.get_xlim()
    assert (x0, x1) == pytest.approx((-1.5, 9.5))


def test_code_colours_stable_and_distinct():
    a = code_colours(["CR", "1PO", "2PO", "MR", "DW"])
    b = code_colours(["MR", "CR", "DW", "2PO", "1PO", "KT"])
    assert len(set(a.values())) == 5
    assert a["DW"] == b["DW"] == "#e41a1c"
    assert all(a[c] == b[c] for c in ("CR", "1PO", "2PO", "MR"))  # no clash, so the same colour
    many = code_colours([f"C{i}" for i in range(len(PALETTE))])
    assert sorted(many.values()) == sorted(PALETTE)  # probing uses every slot once


def test_label_point_inside_an_l_shape():
    ell = np.array([[0, 0], [6, 0], [6, 1], [1, 1], [1, 6], [0, 6]], float)
    p = label_point(ell)
    from matplotlib.path import Path as MplPath

    assert MplPath(ell).contains_point(p)
    assert not MplPath(np.array([[1, 1], [6, 1], [6, 6], [1, 6]])).contains_point(p)  # the vertex mean (2.33, 2.33) is outside the L


def test_cli_show_map_on_a_map_yaml(tmp_path):
    from dashkb.cli import main

    w = _small_world()
    yaml_path = save_map_yaml(w.map, tmp_path / "floor" / "map.yaml")
    seg = lambda a, b: [[a[0], a[1], 0.0], [b[0], b[1], 0.0]]  # noqa: E731
    rooms = {}
    for r in w.rooms:
        pts = r.polygon.tolist()
        rooms[r.id] = {"outline": [seg(pts[i], pts[(i + 1) % len(pts)]) for i in range(len(pts))]}
    (yaml_path.parent / "labels.json").write_text(json.dumps({"rooms": rooms}))
    out = tmp_path / "map.png"
    assert main(["show", "map", str(yaml_path), "--out", str(out)]) == 0
    with Image.open(out) as im:
        assert im.format == "PNG" and im.size[0] > 500 and im.size[1] > 300
    assert main(["show", "map", str(tmp_path / "nope.yaml"), "--out", str(out)]) == 2


def test_cli_show_map_names_rooms_from_the_ontology(tmp_path, monkeypatch):
    import dashkb.perception.figures as figures
    from dashkb.cli import main

    w = _small_world()
    yaml_path = save_map_yaml(w.map, tmp_path / "map.yaml")
    seg = lambda a, b: [[a[0], a[1], 0.0], [b[0], b[1], 0.0]]  # noqa: E731
    pts = w.rooms[0].polygon.tolist()
    (tmp_path / "labels.json").write_text(json.dumps({"rooms": {
        "1-1PO-1": {"outline": [seg(pts[i], pts[(i + 1) % 4]) for i in range(4)]},
        "1-ZZ-1": {"outline": [seg(pts[i], pts[(i + 1) % 4]) for i in range(4)]}}}))
    got = {}

    def fake_draw_world(world, out, *, labels=True, label_of=None, **kw):
        got.update({r.id: label_of(r) for r in world.rooms}, labels=labels)
        return Path(out)

    monkeypatch.setattr(figures, "draw_world", fake_draw_world)
    assert main(["show", "map", str(yaml_path), "--out", str(tmp_path / "x.png"), "--no-labels"]) == 0
    assert got == {"1-1PO-1": "one-person office (1PO)", "1-ZZ-1": "ZZ", "labels": False}
