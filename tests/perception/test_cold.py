"""COLD annotations: labels.json rooms, floors as worlds, topological maps (real files)."""

from __future__ import annotations

import json
import re
import shutil
import warnings
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from dashkb.errors import DataNotFoundError, FileFormatError, WorldNotFoundError
from dashkb.perception.cold import (
    UNASSIGNED_ROOM,
    TopoMap,
    cold_floor_world,
    floor_from_sequence_name,
    list_topomaps,
    load_room_labels,
    load_topomap,
)
from dashkb.perception.io import default_data_dir
from dashkb.perception.maps import FREE, save_map_yaml, OccupancyMap

# Room counts per floor (len(json["rooms"]) of each labels.json) and the totals of SOURCE.md.
ROOMS_PER_FLOOR = {"4": 18, "5": 20, "6": 28, "7": 27}
DOORWAYS_PER_FLOOR = {"4": 8, "5": 9, "6": 13, "7": 13}
TOTAL_NODES = 5966
TOTAL_PLACEHOLDERS = 1299
NUM_SEQUENCES = 42


def _cold_root() -> Path:
    root = default_data_dir() / "cold-graphspn"
    if not (root / "groundtruth" / "Stockholm").is_dir() or not (root / "topomaps" / "Stockholm").is_dir():
        pytest.skip(f"COLD data folder {root} absent")
    return root


@pytest.fixture(scope="module")
def cold_root() -> Path:
    return _cold_root()


@pytest.fixture(scope="module")
def worlds(cold_root):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the map.pgm -> map.png fallback; tested on its own below
        return {f: cold_floor_world(cold_root, "stockholm", f) for f in ROOMS_PER_FLOOR}


@pytest.fixture(scope="module")
def topomaps(cold_root) -> dict[str, TopoMap]:
    return {name: load_topomap(path) for name, path in list_topomaps(cold_root, "stockholm").items()}


# -- labels.json ----------------------------------------------------------------------------

def test_labels_of_every_floor_load_with_their_room_counts(cold_root):
    for floor, count in ROOMS_PER_FLOOR.items():
        path = cold_root / "groundtruth" / "Stockholm" / f"floor{floor}" / "labels.json"
        rooms = load_room_labels(path)
        raw = json.loads(path.read_text())["rooms"]
        assert len(rooms) == count == len(raw)
        assert [r.id for r in rooms] == list(raw)  # file order
        assert sum(r.code == "DW" for r in rooms) == DOORWAYS_PER_FLOOR[floor]
        for r in rooms:
            assert r.code == r.id.split("-")[1]
            assert r.id.split("-")[0] in (floor, "0")
            # vertices are the segment start points, in order
            starts = np.array([seg[0][:2] for seg in raw[r.id]["outline"]])
            np.testing.assert_array_equal(r.polygon, starts)
            assert r.area > 0.3  # every room, even a doorway, is more than a sliver


def test_labels_known_room(cold_root):
    rooms = {r.id: r for r in load_room_labels(cold_root / "groundtruth/Stockholm/floor5/labels.json")}
    r = rooms["5-1PO-1"]
    # 4 segments starting at these corners (the file's first point of each segment)
    np.testing.assert_allclose(r.polygon, [[-9.02, 2.40], [-9.04, 0.04], [-4.04, -0.04], [-4.04, 2.40]], atol=1e-9)
    assert r.area == pytest.approx(0.5 * abs(
        (-9.02 * 0.04 - -9.04 * 2.40) + (-9.04 * -0.04 - -4.04 * 0.04)
        + (-4.04 * 2.40 - -4.04 * -0.04) + (-4.04 * 2.40 - -9.02 * 2.40)), rel=1e-9)


def _seg(a, b):
    return [[a[0], a[1], 0], [b[0], b[1], 0]]


def _write_labels(tmp_path: Path, rooms: dict) -> Path:
    p = tmp_path / "labels.json"
    p.write_text(json.dumps({"rooms": rooms}))
    return p


def test_labels_broken_chain_names_file_and_room(tmp_path):
    square = [_seg((0, 0), (2, 0)), _seg((2, 0), (2, 2)), _seg((2.5, 2), (0, 2)), _seg((0, 2), (0, 0))]
    p = _write_labels(tmp_path, {"4-1PO-1": {"outline": square}})
    with pytest.raises(FileFormatError) as exc:
        load_room_labels(p)
    msg = str(exc.value)
    assert msg.startswith(f"{p}: room '4-1PO-1': segment 1 ends at (2.000, 2.000) but segment 2 starts at (2.500, 2.000) "
                          "(0.500 m apart, more than 0.2 m): the segments do not chain")
    assert "do not chain" in msg and exc.value.path == str(p)


def test_labels_unclosed_outline_names_room(tmp_path):
    open_poly = [_seg((0, 0), (2, 0)), _seg((2, 0), (2, 2)), _seg((2, 2), (0, 2)), _seg((0, 2), (0, 1))]
    p = _write_labels(tmp_path, {"4-CR-1": {"outline": open_poly}})
    with pytest.raises(FileFormatError, match=r"room '4-CR-1': the outline does not close: the last segment "
                                              r"ends at \(0\.000, 1\.000\), 1\.000 m from the first vertex \(0\.000, 0\.000\) \(more than 0\.2 m\)$"):
        load_room_labels(p)


def test_labels_small_closing_gap_is_accepted_and_tol_is_honoured(tmp_path):
    # like the real files: the closing click misses the first vertex by 0.05 m
    poly = [_seg((0, 0), (2, 0)), _seg((2, 0), (2, 2)), _seg((2, 2), (0, 2)), _seg((0, 2), (0, 0.05))]
    p = _write_labels(tmp_path, {"4-KT-1": {"outline": poly}})
    (room,) = load_room_labels(p)
    assert room.code == "KT" and room.area == pytest.approx(4.0)
    with pytest.raises(FileFormatError, match="does not close"):
        load_room_labels(p, tol=0.01)


@pytest.mark.parametrize("content, pattern", [
    ("{not json", r"not valid JSON"),
    (json.dumps({"places": {}}), r'expected an object \{"rooms"'),
    (json.dumps({"rooms": {"4-1PO-1": {}}}), r"room '4-1PO-1': missing field 'outline'"),
    (json.dumps({"rooms": {"badid": {"outline": []}}}), r"room id 'badid' is not of the form"),
    (json.dumps({"rooms": {"4-1PO-1": {"outline": [[[0, 0, 0], [1, 0, 0]]]}}}),
     r"room '4-1PO-1': 'outline' must be a list of >= 3 segments, got 1"),
    (json.dumps({"rooms": {"4-1PO-1": {"outline": [[[0, 0, 0], [1, 0, 0]], [[1, 0, 0], ["a", 1, 0]],
                                                   [[1, 1, 0], [0, 0, 0]]]}}}),
     r"room '4-1PO-1': segment 1 must be \[\[x1, y1, z1\], \[x2, y2, z2\]\] of numbers"),
    (json.dumps({"rooms": {"4-1PO-1": {"outline": [_seg((0, 0), (1, 0)), _seg((1, 0), (2, 0)),
                                                   _seg((2, 0), (0, 0))]}}}),
     r"room '4-1PO-1': the outline encloses no area"),
])
def test_labels_malformed_files(tmp_path, content, pattern):
    p = tmp_path / "labels.json"
    p.write_text(content)
    with pytest.raises(FileFormatError, match=re.escape(str(p)) + r".*" + pattern):
        load_room_labels(p)


# -- floors as worlds -----------------------------------------------------------------------

def test_floor_world_every_floor(worlds):
    for floor, w in worlds.items():
        assert w.name == f"cold:stockholm-{floor}"
        assert len(w.rooms) == ROOMS_PER_FLOOR[floor]
        assert w.meta["building"] == "Stockholm" and w.meta["floor"] == floor
        assert w.map.resolution == pytest.approx(0.02)
    # SOURCE.md: floor4 is 3360 x 4160 px with origin (-33.0, -39.4)
    m4 = worlds["4"].map
    assert m4.shape == (4160, 3360) and m4.origin == pytest.approx((-33.0, -39.4))


def test_floor_world_accepts_folder_name_and_case(cold_root):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        w = cold_floor_world(cold_root, "STOCKHOLM", "floor5", name="mine")
    assert w.name == "mine" and w.meta["floor"] == "5" and len(w.rooms) == 20


def test_floor_world_sibling_image_fallback_warns(cold_root):
    with pytest.warns(UserWarning, match=r"image 'map.pgm' does not exist; using map.png beside it"):
        cold_floor_world(cold_root, "stockholm", 7)


def test_missing_floor_lists_the_floors(cold_root):
    with pytest.raises(WorldNotFoundError) as exc:
        cold_floor_world(cold_root, "stockholm", "9")
    assert str(exc.value).startswith("COLD Stockholm has no floor '9'; floors there: 4, 5, 6, 7 (folders "
                                     "floor4, floor5, floor6, floor7 in ")


def test_missing_building_lists_the_buildings(cold_root):
    with pytest.raises(WorldNotFoundError, match=r"COLD building 'freiburg' is not in .*groundtruth; "
                                                 r"buildings there: Stockholm$"):
        cold_floor_world(cold_root, "freiburg", "1")
    with pytest.raises(WorldNotFoundError, match=r"buildings there: Stockholm$"):
        list_topomaps(cold_root, "saarbrucken")


def test_missing_data_folder(tmp_path):
    with pytest.raises(WorldNotFoundError, match=r"no COLD groundtruth folder .*use --data DIR"):
        cold_floor_world(tmp_path, "stockholm", "5")


def test_floor_world_on_a_building_of_my_own(tmp_path):
    # any building laid out as groundtruth/<B>/floor<N>/ works, with a map.yaml naming its image
    fdir = tmp_path / "groundtruth" / "Lab" / "floor2"
    fdir.mkdir(parents=True)
    save_map_yaml(OccupancyMap(np.zeros((50, 100), np.uint8), 0.1, (-1.0, -2.0)), fdir / "map.yaml")
    sq = [_seg((0, 0), (2, 0)), _seg((2, 0), (2, 1)), _seg((2, 1), (0, 1)), _seg((0, 1), (0, 0))]
    (fdir / "labels.json").write_text(json.dumps({"rooms": {"2-MR-1": {"outline": sq}}}))
    w = cold_floor_world(tmp_path, "lab", 2)
    assert w.name == "cold:lab-2" and w.map.shape == (50, 100)
    assert [(r.id, r.code) for r in w.rooms] == [("2-MR-1", "MR")]


# -- topological maps -----------------------------------------------------------------------

def test_every_topomap_loads_with_the_totals_of_source_md(topomaps):
    assert len(topomaps) == NUM_SEQUENCES
    assert sum(len(m) for m in topomaps.values()) == TOTAL_NODES
    assert sum(m.num_placeholders for m in topomaps.values()) == TOTAL_PLACEHOLDERS
    floors = Counter(m.floor for m in topomaps.values())
    assert floors == {"4": 8, "5": 8, "6": 18, "7": 8}
    for name, m in topomaps.items():
        assert m.name == name
        n = len(m)
        assert m.poses.shape == m.vscan_poses.shape == m.anchor_poses.shape == (n, 2)
        assert m.neighbors.shape == m.weights.shape == m.views.shape == (n, 8)
        none = m.neighbors < 0
        assert (m.views[none] == -1).all() and (m.weights[none] == -1.0).all()
        assert ((m.views[~none] >= 0) & (m.views[~none] < 8)).all()
        # every neighbour is a node; room ids agree with the nodes' codes
        assert (m.index_from_id(m.neighbors[~none]) >= 0).all()
        assert all(r.split("-")[1] == c for r, c in zip(m.room_ids, m.codes))


def test_topomap_first_node_of_floor4_cloudy_a1(topomaps):
    m = topomaps["floor4_cloudy_a1"]
    assert len(m) == 122 and m.num_placeholders == 31
    # nodes.dat line 1 and rooms.dat line 1
    assert m.node_ids[0] == 0 and not m.placeholder[0] and m.codes[0] == "EV" and m.room_ids[0] == "0-EV-1"
    np.testing.assert_allclose(m.poses[0], [-1.0000007152557373, -0.20000087618827678])
    np.testing.assert_allclose(m.vscan_poses[0], [-1.02578472831012, -0.0978514562228012])
    assert m.timestamps[0] == pytest.approx(1205846275.606268)
    assert m.neighbors[0].tolist() == [1, 2, -1, -1, -1, -1, -1, -1]
    assert m.views[0].tolist() == [1, 4, -1, -1, -1, -1, -1, -1]
    np.testing.assert_allclose(m.weights[0, :2], [0.4724099636077881, 0.47999998927116394])
    assert m.edge_list()[:2] == [(0, 1, 0.4724099636077881, 1), (0, 2, 0.47999998927116394, 4)]


def test_topomap_edge_lists(topomaps):
    total_directed = total_one_sided = 0
    for m in topomaps.values():
        directed = m.edge_list()
        assert len(directed) == int((m.neighbors >= 0).sum())
        stored = {(a, b) for a, b, _, _ in directed}
        und = m.undirected_edges()
        pairs = [(u, v) for u, v, _ in und]
        assert all(u < v for u, v in pairs) and pairs == sorted(set(pairs))
        assert set(pairs) == {(min(a, b), max(a, b)) for a, b in stored}
        total_directed += len(directed)
        total_one_sided += sum((b, a) not in stored for a, b in stored)
    # about 98 % of the edges are stored from both ends (SOURCE.md)
    assert total_directed == 20432 and total_one_sided == 476


def test_topomap_category_counts(topomaps):
    counts: Counter = Counter()
    for m in topomaps.values():
        counts.update(m.category_counts())
    assert sum(counts.values()) == TOTAL_NODES
    assert counts["CR"] == 1156 and counts["DW"] == 436 and counts["1PO"] == 647 and counts["UN"] == 49


@pytest.mark.parametrize("seq", ["floor4_cloudy_a1", "floor7_cloudy_a1"])
def test_nodes_lie_in_their_rooms_and_on_free_cells(topomaps, worlds, seq):
    m = topomaps[seq]
    w = worlds[m.floor]
    rooms = {r.id: r for r in w.rooms}
    has_polygon = np.array([rid in rooms for rid in m.room_ids])
    # SOURCE.md: 120 and 190 nodes have a polygon; the others are '0-UN-0'
    assert int(has_polygon.sum()) == {"floor4_cloudy_a1": 120, "floor7_cloudy_a1": 190}[seq]
    assert set(m.room_ids[~has_polygon]) <= {UNASSIGNED_ROOM}
    idx = np.flatnonzero(has_polygon)
    assert all(rooms[m.room_ids[i]].contains(m.poses[i])[0] for i in idx)
    found = w.room_at(m.poses[idx])
    assert [r.id for r in found] == list(m.room_ids[idx])
    assert (w.map.state_at(m.poses) == FREE).all()


def test_every_sequence_lies_on_its_floor(topomaps, worlds):
    # the same frame check over all 42 sequences: a wrong floor or frame would fail it
    for m in topomaps.values():
        w = worlds[m.floor]
        assert (w.map.state_at(m.poses) == FREE).all(), m.name
        rooms = {r.id: r for r in w.rooms}
        idx = [i for i, rid in enumerate(m.room_ids) if rid in rooms]
        assert all(rooms[m.room_ids[i]].contains(m.poses[i])[0] for i in idx), m.name


def test_list_topomaps_names_and_any_building(cold_root, tmp_path):
    seqs = list_topomaps(cold_root, "Stockholm")
    assert list(seqs) == sorted(seqs) and "floor6_base_cloudy_a1" in seqs
    assert seqs["floor4_night_b"] == cold_root / "topomaps" / "Stockholm" / "floor4_night_b"
    # another building: sequences named as their folders, folders without nodes.dat ignored
    bdir = tmp_path / "topomaps" / "Freiburg"
    shutil.copytree(seqs["floor4_cloudy_a1"], bdir / "seq1_cloudy1", ignore=shutil.ignore_patterns("*.png"))
    (bdir / "notes").mkdir()
    got = list_topomaps(tmp_path, "freiburg")
    assert list(got) == ["seq1_cloudy1"]
    m = load_topomap(got["seq1_cloudy1"])
    assert m.name == "seq1_cloudy1" and m.floor is None and len(m) == 122


def test_floor_from_sequence_name():
    assert floor_from_sequence_name("floor6_base_cloudy_a1") == "6"
    assert floor_from_sequence_name("floor7_night_c") == "7"
    assert floor_from_sequence_name("seq2_sunny") is None


def _copy_seq(cold_root: Path, tmp_path: Path, name="floor4_cloudy_a1") -> Path:
    dst = tmp_path / name
    shutil.copytree(cold_root / "topomaps" / "Stockholm" / name, dst, ignore=shutil.ignore_patterns("*.png"))
    for f in dst.iterdir():
        f.chmod(0o644)
    return dst


def _replace_line(path: Path, lineno: int, new: str) -> str:
    lines = path.read_text().splitlines()
    old = lines[lineno - 1]
    lines[lineno - 1] = new
    path.write_text("\n".join(lines) + "\n")
    return old


def test_malformed_nodes_line_exact_error(cold_root, tmp_path):
    seq = _copy_seq(cold_root, tmp_path)
    nodes = seq / "nodes.dat"
    old = _replace_line(nodes, 5, "4 0 1.0 2.0")
    with pytest.raises(FileFormatError) as exc:
        load_topomap(seq)
    assert str(exc.value) == f"{nodes}:5: expected 34 fields, got 4"
    assert exc.value.path == str(nodes) and exc.value.line == 5

    fields = old.split()
    fields[3] = "abc"
    _replace_line(nodes, 5, " ".join(fields))
    with pytest.raises(FileFormatError) as exc:
        load_topomap(seq)
    assert str(exc.value) == f"{nodes}:5: field 3 (pose): expected a number, got 'abc'"


@pytest.mark.parametrize("edit, message", [
    (lambda f: f.__setitem__(1, "2"), "field 1 (placeholder flag): must be 0 or 1, got 2"),
    (lambda f: f.__setitem__(2, "nan"), "field 2 (pose): expected a finite number, got 'nan'"),
    (lambda f: f.__setitem__(12, "9"), "field 12 (view index of slot 0): must be in 0..7, got 9"),
    (lambda f: f.__setitem__(10, "9999"), "field 10 (neighbour id of slot 0): 9999 is not a node of this map"),
    (lambda f: f.__setitem__(0, "3"), "node id 3 already defined on line 4"),
])
def test_malformed_nodes_fields(cold_root, tmp_path, edit, message):
    seq = _copy_seq(cold_root, tmp_path)
    nodes = seq / "nodes.dat"
    lines = nodes.read_text().splitlines()
    fields = lines[5].split()  # line 6: node 5, which has a neighbour in slot 0
    assert fields[10] != "-1"
    edit(fields)
    _replace_line(nodes, 6, " ".join(fields))
    with pytest.raises(FileFormatError) as exc:
        load_topomap(seq)
    assert str(exc.value) == f"{nodes}:6: {message}"


def test_rooms_dat_errors_and_absence(cold_root, tmp_path):
    seq = _copy_seq(cold_root, tmp_path)
    rooms = seq / "rooms.dat"
    _replace_line(rooms, 3, "2 4-DW-6 extra")
    with pytest.raises(FileFormatError, match=re.escape(f"{rooms}:3: expected 2 fields (node_id room_id), got 3")):
        load_topomap(seq)
    _replace_line(rooms, 3, "777 4-DW-6")
    with pytest.raises(FileFormatError, match=re.escape(f"{rooms}:3: node 777 is not in nodes.dat")):
        load_topomap(seq)
    # a node that rooms.dat does not list gets 0-UN-0; so do all when rooms.dat is absent
    lines = rooms.read_text().splitlines()
    rooms.write_text("\n".join(lines[:2] + lines[3:]) + "\n")
    m = load_topomap(seq)
    assert m.room_ids[2] == UNASSIGNED_ROOM and m.room_ids[3] == "4-CR-1"
    rooms.unlink()
    assert set(load_topomap(seq).room_ids) == {UNASSIGNED_ROOM}


def test_missing_topomap_folder(tmp_path):
    with pytest.raises(DataNotFoundError, match="nodes.dat is missing"):
        load_topomap(tmp_path / "nothing")
