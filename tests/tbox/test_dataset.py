import io
import json

import numpy as np
import pytest

from dashkb.errors import DataNotFoundError, FileFormatError, InvalidInputError
from dashkb.perception.io import default_data_dir
from dashkb.perception.maps import FREE, OCCUPIED, UNKNOWN, save_map_yaml
from dashkb.perception.polar import polar_grid_from_occupancy_map, ring_edges
from dashkb.perception.tiny_worlds import tiny_world
from dashkb.tbox.dataset import (
    FORMAT_VERSION,
    PlaceDataset,
    build_cold_place_dataset,
    dataset_counts,
    leave_one_floor_out,
    load_dataset,
    save_dataset,
)

# the known classes of NOTES.md, written out by hand (the ontology must agree)
EXPECTED_CLASS = {"CR": "corridor", "DW": "doorway", "1PO": "small_office", "2PO": "large_office",
                  "MPO": "large_office", "LO": "large_office", "PRO": "large_office"}


def _synthetic(n=6):
    rng = np.random.default_rng(0)
    codes = np.array(["CR", "DW", "1PO", "MR", "UN", "2PO"] * (n // 6 + 1))[:n]
    classes = np.array([EXPECTED_CLASS.get(c, "") for c in codes])
    return PlaceDataset(
        cells=rng.integers(0, 3, (n, 56, 21)).astype(np.uint8),
        ring_edges=ring_edges(),
        heading=0.0,
        poses=rng.normal(size=(n, 2)),
        floors=np.array(["4", "5", "6", "7", "4", "5"] * (n // 6 + 1))[:n],
        sequences=np.array([f"floor{f}_x" for f in ["4", "5", "6", "7", "4", "5"] * (n // 6 + 1)])[:n],
        node_ids=np.arange(n) * 3,
        room_ids=np.array([f"4-{c}-1" for c in codes]),
        codes=codes,
        categories=np.array(["corridor", "doorway", "one-person office", "meeting room", "unknown",
                             "two-person office"] * (n // 6 + 1))[:n],
        classes=classes,
        class_names=("corridor", "doorway", "small_office", "large_office"),
        building="Stockholm",
        params={"visibility": {"max_range": 5.1}},
    )


def _rewrite(src, dst, **changes):
    """Copy a dataset file, replacing (or with None, dropping) some of its arrays."""
    with np.load(src, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    for k, v in changes.items():
        if v is None:
            arrays.pop(k)
        else:
            arrays[k] = v
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    dst.write_bytes(buf.getvalue())
    return dst


def test_save_load_round_trip(tmp_path):
    ds = _synthetic(12)
    path = save_dataset(ds, tmp_path / "d.npz")
    back = load_dataset(path)
    assert len(back) == 12
    for name in ("cells", "ring_edges", "poses", "floors", "sequences", "node_ids", "room_ids", "codes",
                 "categories", "classes"):
        np.testing.assert_array_equal(getattr(back, name), getattr(ds, name))
    assert back.class_names == ds.class_names and back.building == "Stockholm"
    assert back.params == ds.params and back.heading == 0.0
    np.testing.assert_array_equal(back.labels, [0, 1, 2, -1, -1, 3] * 2)
    np.testing.assert_array_equal(back.is_novel, [False, False, False, True, False, False] * 2)
    np.testing.assert_array_equal(back.is_unlabelled, [False, False, False, False, True, False] * 2)
    assert back.index_of("floor7_x", 9) == 3
    np.testing.assert_array_equal(back.polar_grid(2).cells, ds.cells[2])


def test_loader_refuses_wrong_version_format_or_shape(tmp_path):
    good = save_dataset(_synthetic(), tmp_path / "good.npz")
    bad = tmp_path / "bad.npz"
    with pytest.raises(FileFormatError, match=r"field 'version' is 2.*version 1"):
        load_dataset(_rewrite(good, bad, version=np.array(FORMAT_VERSION + 1)))
    with pytest.raises(FileFormatError, match=r"field 'format'"):
        load_dataset(_rewrite(good, bad, format=np.array("something.else")))
    with pytest.raises(FileFormatError, match=r"field 'cells'.*\(N, 56, 21\)"):
        load_dataset(_rewrite(good, bad, cells=np.zeros((6, 56, 20), np.uint8)))
    with pytest.raises(FileFormatError, match=r"field 'cells'.*uint8"):
        load_dataset(_rewrite(good, bad, cells=np.zeros((6, 56, 21), np.int16)))
    with pytest.raises(FileFormatError, match=r"field 'node_ids'.*\(6,\)"):
        load_dataset(_rewrite(good, bad, node_ids=np.arange(5)))
    with pytest.raises(FileFormatError, match=r"field 'poses'.*\(6, 2\)"):
        load_dataset(_rewrite(good, bad, poses=np.zeros((6, 3))))
    with pytest.raises(FileFormatError, match=r"field 'floors' is missing"):
        load_dataset(_rewrite(good, bad, floors=None))
    with pytest.raises(FileFormatError, match=r"bad\.npz"):
        load_dataset(_rewrite(good, bad, codes=np.arange(6)))
    bad.write_bytes(b"not a zip file")
    with pytest.raises(FileFormatError, match="not a .npz"):
        load_dataset(bad)
    with pytest.raises(DataNotFoundError):
        load_dataset(tmp_path / "absent.npz")


def test_dataset_validation():
    ds = _synthetic()
    with pytest.raises(InvalidInputError, match="node_ids"):
        PlaceDataset(**{**_fields(ds), "node_ids": np.arange(5)})
    with pytest.raises(InvalidInputError, match="class_names"):
        PlaceDataset(**{**_fields(ds), "classes": np.array(["kitchen"] * 6)})
    # the ring edges follow the polar grids' rule (one check, perception.polar.check_ring_edges)
    with pytest.raises(InvalidInputError, match=r"PlaceDataset.ring_edges must have shape"):
        PlaceDataset(**{**_fields(ds), "ring_edges": ds.ring_edges[:-1]})
    with pytest.raises(InvalidInputError, match="PlaceDataset.ring_edges must be finite, >= 0 and strictly"):
        PlaceDataset(**{**_fields(ds), "ring_edges": ds.ring_edges[::-1].copy()})


def _fields(ds):
    return {k: getattr(ds, k) for k in ("cells", "ring_edges", "heading", "poses", "floors", "sequences",
                                        "node_ids", "room_ids", "codes", "categories", "classes",
                                        "class_names", "building", "params")}


def test_leave_one_floor_out():
    ds = _synthetic(24)
    splits = leave_one_floor_out(ds)
    assert [f for _, _, f in splits] == ["4", "5", "6", "7"]
    for train, test, floor in splits:
        assert set(ds.floors[test]) == {floor}
        assert floor not in set(ds.floors[train])
        assert sorted(np.concatenate([train, test]).tolist()) == list(range(24))
    only = leave_one_floor_out(ds, floors=["4", "5"])
    assert len(only) == 2 and set(ds.floors[only[0][0]]) == {"5"}
    with pytest.raises(InvalidInputError, match="floors"):
        leave_one_floor_out(ds, floors=["4", "9"])


def _mini_building(tmp_path):
    """A COLD-style building 'Mini' with one floor (the tiny world wall_behind) and one sequence."""
    world = tiny_world("wall_behind")
    root = tmp_path / "cold"
    fdir = root / "groundtruth" / "Mini" / "floor1"
    fdir.mkdir(parents=True)
    save_map_yaml(world.map, fdir / "map.yaml")
    rooms = {}
    for r in world.rooms:
        pts = r.polygon.tolist()
        rooms[r.id] = {"outline": [[[*pts[k], 0.0], [*pts[(k + 1) % len(pts)], 0.0]] for k in range(len(pts))]}
    (fdir / "labels.json").write_text(json.dumps({"rooms": rooms}))
    sdir = root / "topomaps" / "Mini" / "floor1_test"
    sdir.mkdir(parents=True)
    nodes = [(0, 0, 2.2, 1.7, "1PO", "1-1PO-1"), (1, 1, 3.0, 1.7, "1PO", "1-1PO-1"),
             (2, 0, 5.9, 1.7, "MR", "1-MR-1"), (5, 0, 1.0, 1.0, "UN", "0-UN-0")]
    empty = " ".join(f"-1 -1.0 {k}" for k in range(8))
    (sdir / "nodes.dat").write_text("".join(
        f"{i} {flag} {x} {y} {x} {y} {x} {y} {code} 1.0 {empty}\n" for i, flag, x, y, code, _ in nodes))
    (sdir / "rooms.dat").write_text("".join(f"{i} {room}\n" for i, _, _, _, _, room in nodes))
    return root, world


def test_any_building_laid_out_like_cold(tmp_path):
    root, world = _mini_building(tmp_path)
    ds = build_cold_place_dataset(root, "mini")
    assert ds.building == "Mini" and len(ds) == 3          # the placeholder is not a place
    assert ds.node_ids.tolist() == [0, 2, 5]
    assert ds.codes.tolist() == ["1PO", "MR", "UN"]
    assert ds.classes.tolist() == ["small_office", "", ""]
    assert ds.categories.tolist() == ["one-person office", "meeting room", "unknown"]
    assert ds.is_novel.tolist() == [False, True, False] and ds.is_unlabelled.tolist() == [False, False, True]
    assert ds.floors.tolist() == ["1"] * 3 and set(ds.sequences.tolist()) == {"floor1_test"}
    direct = polar_grid_from_occupancy_map(world.map, (2.2, 1.7), heading=0.0)
    np.testing.assert_array_equal(ds.cells[0], direct.cells)
    # the room behind the wall (column 0 = +x, beyond the wall at 2.0-2.2 m) is unknown
    e = ring_edges()
    beyond = np.flatnonzero(e[:-1] > 2.3)
    assert (ds.cells[0, 0, beyond] == UNKNOWN).all()
    assert (ds.cells[0, 28, :int(np.searchsorted(e, 1.8))] == FREE).all()
    counts = dataset_counts(ds)
    assert counts["places"] == 3 and counts["by_floor"] == {"1": {"1PO": 1, "MR": 1, "UN": 1}}
    assert counts["by_class"] == {"small_office": 1, "novel": 1, "unlabelled": 1}
    with pytest.raises(DataNotFoundError, match="nope"):
        build_cold_place_dataset(root, "Mini", sequences=["nope"])


def _cold_root():
    root = default_data_dir() / "cold-graphspn"
    if not (root / "topomaps" / "Stockholm" / "floor4_cloudy_a1" / "nodes.dat").is_file():
        pytest.skip("COLD-Stockholm data absent")
    return root


def test_small_real_build_has_the_right_labels(tmp_path):
    from dashkb.perception.cold import load_topomap

    root = _cold_root()
    ds = build_cold_place_dataset(root, sequences=["floor4_cloudy_a1"], max_places_per_sequence=15)
    topo = load_topomap(root / "topomaps" / "Stockholm" / "floor4_cloudy_a1")
    rows = np.flatnonzero(~topo.placeholder)[:15]
    assert len(ds) == 15
    np.testing.assert_array_equal(ds.node_ids, topo.node_ids[rows])
    np.testing.assert_array_equal(ds.codes, topo.codes[rows])
    np.testing.assert_array_equal(ds.room_ids, topo.room_ids[rows])
    np.testing.assert_allclose(ds.poses, topo.poses[rows])
    assert ds.classes.tolist() == [EXPECTED_CLASS.get(c, "") for c in topo.codes[rows]]
    assert set(ds.floors.tolist()) == {"4"}
    assert {"corridor", "doorway"} <= set(ds.classes.tolist())
    # every grid sees something free and something occupied, and hides something
    for g in ds.cells:
        assert (g == FREE).any() and (g == OCCUPIED).any() and (g == UNKNOWN).any()
    back = load_dataset(save_dataset(ds, tmp_path / "real.npz"))
    np.testing.assert_array_equal(back.cells, ds.cells)
    assert back.codes.tolist() == ds.codes.tolist()


def test_cli_dataset_cold_and_show_place(tmp_path, capsys):
    from dashkb.cli import main

    root, _ = _mini_building(tmp_path)
    out, js = tmp_path / "mini.npz", tmp_path / "mini.json"
    assert main(["dataset", "cold", "--data", str(root), "--building", "Mini", "--out", str(out),
                 "--json", str(js)]) == 0
    text = capsys.readouterr().out
    assert "3 places" in text and "small_office" in text
    payload = json.loads(js.read_text())
    assert payload["places"] == 3
    from tests.cli_docs import assert_json_documented

    assert_json_documented("dataset cold", payload)
    assert payload["by_floor"] == {"1": {"1PO": 1, "MR": 1, "UN": 1}}
    assert payload["by_category"] == {"1PO": 1, "MR": 1, "UN": 1}
    assert len(load_dataset(out)) == 3
    png = tmp_path / "place.png"
    assert main(["show", "place", "--dataset", str(out), "--sequence", "floor1_test", "--node", "2",
                 "--data", str(root), "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["show", "place", "--dataset", str(out), "--index", "7", "--data", str(root),
                 "--out", str(png)]) == 2
    assert "out of range" in capsys.readouterr().err
