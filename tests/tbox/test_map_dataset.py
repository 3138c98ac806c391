"""Place datasets from labelled maps (`dashkb dataset map`) and classes beyond the paper's four."""

import json
import shutil
import warnings

import numpy as np
import pytest

from dashkb.cli import main
from dashkb.errors import FileFormatError, InvalidInputError
from dashkb.perception.generated import generated_office_floor
from dashkb.perception.maps import save_map_yaml
from dashkb.perception.world import world_from_name
from dashkb.tbox.dataset import load_dataset, with_classes
from dashkb.tbox.map_dataset import (
    build_map_place_dataset,
    build_world_place_dataset,
    load_room_categories,
    world_from_labelled_map,
)
from dashkb.tbox.ontology import category_from_code

EXTRA_TTL = """@prefix dash: <https://dashkb.org/ontology#> .
@prefix rdfs: <http://www.w3.org/2000/01/rdf-schema#> .
@prefix skos: <http://www.w3.org/2004/02/skos/core#> .
dash:Cat_SRV a dash:RoomCategory ; skos:notation "SRV" ; rdfs:label "server room"@en .
"""


def _brute_code(world, xy):
    """The room code of a point by hand: a DW polygon if one contains it, else the smallest room."""
    hits = [r for r in world.rooms if r.contains(np.asarray(xy)[None])[0]]
    if not hits:
        return "UN"
    dws = [r for r in hits if r.code == "DW"]
    return (dws or sorted(hits, key=lambda r: r.area))[0].code


def _simple_labels(world, path, *, by="label"):
    rooms = [{"id": r.id, "category": category_from_code(r.code).label if by == "label" else r.code,
              "polygon": r.polygon.tolist()} for r in world.rooms]
    path.write_text(json.dumps({"rooms": rooms}))
    return path


def test_generated_floor_as_a_plain_map_and_simple_labels(tmp_path):
    world = generated_office_floor(3)
    yaml_path = save_map_yaml(world.map, tmp_path / "floor" / "map.yaml")
    labels = _simple_labels(world, tmp_path / "rooms.json")
    ds = build_map_place_dataset(yaml_path, labels, spacing=1.6)
    # the same places and grids as the world itself gives (its doorways are the DW polygons' centres)
    ref = build_world_place_dataset([world], spacing=1.6)
    n_lattice = ds.params["worlds"]["floor"]["lattice_places"]
    assert n_lattice == ref.params["worlds"][world.name]["lattice_places"] > 20
    np.testing.assert_array_equal(ds.cells[:n_lattice], ref.cells[:n_lattice])
    np.testing.assert_array_equal(ds.codes[:n_lattice], ref.codes[:n_lattice])
    assert ds.building == "floor" and set(ds.floors.tolist()) == {"floor"}
    for i in range(len(ds)):  # every label against the polygons by hand
        assert ds.codes[i] == _brute_code(world, ds.poses[i])
    assert len(set(ds.classes.tolist()) - {""}) >= 3 and ds.is_novel.any()
    # codes work as categories too, and give the same dataset
    by_code = build_map_place_dataset(yaml_path, _simple_labels(world, tmp_path / "codes.json", by="code"),
                                      spacing=1.6)
    np.testing.assert_array_equal(by_code.categories, ds.categories)


def test_cold_floor_as_a_plain_map_plus_labels(cold_root, tmp_path, capsys):
    src = cold_root / "groundtruth" / "Stockholm" / "floor7"
    for f in ("map.yaml", "map.png", "labels.json"):
        shutil.copy(src / f, tmp_path / f)
    out = tmp_path / "f7.npz"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # map.yaml names map.pgm; map.png is used
        code = main(["dataset", "map", str(tmp_path / "map.yaml"), "--labels", str(tmp_path / "labels.json"),
                     "--out", str(out), "--spacing", "1.6", "--name", "stockholm-7", "--json",
                     str(tmp_path / "c.json")])
        world = world_from_labelled_map(tmp_path / "map.yaml", tmp_path / "labels.json")
    assert code == 0
    ds = load_dataset(out)
    counts = json.loads((tmp_path / "c.json").read_text())
    from tests.cli_docs import assert_json_documented

    assert_json_documented("dataset map", counts)
    assert counts["places"] == len(ds) > 30 and ds.building == "stockholm-7"
    for i in range(len(ds)):
        assert ds.codes[i] == _brute_code(world, ds.poses[i])
    # the COLD floor's own categories are there: the four classes and novel rooms
    assert {"corridor", "doorway", "small_office", "large_office"} <= set(ds.classes.tolist())
    assert ds.is_novel.any() and ds.is_unlabelled.any()
    assert "stockholm-7" in capsys.readouterr().out


def test_labels_errors_name_the_file_and_room(tmp_path):
    p = tmp_path / "rooms.json"
    p.write_text(json.dumps({"rooms": [{"category": "server room", "polygon": [[0, 0], [1, 0], [1, 1]]}]}))
    with pytest.raises(FileFormatError, match=r"rooms\.json.*rooms\[0\].*--ontology"):
        load_room_categories(p)
    extra = tmp_path / "mine.ttl"
    extra.write_text(EXTRA_TTL)
    assert [r.code for r in load_room_categories(p, ontology=[extra])] == ["SRV"]
    p.write_text(json.dumps({"rooms": [{"category": "KT", "polygon": [[0, 0], [1, 0]]}]}))
    with pytest.raises(FileFormatError, match=r"rooms\[0\].*polygon"):
        load_room_categories(p)
    p.write_text(json.dumps({"rooms": [{"polygon": [[0, 0], [1, 0], [1, 1]]}]}))
    with pytest.raises(FileFormatError, match="category"):
        load_room_categories(p)
    p.write_text(json.dumps({"rooms": {"4-XYZ-1": {"outline": [[[0, 0, 0], [1, 0, 0]], [[1, 0, 0], [1, 1, 0]],
                                                               [[1, 1, 0], [0, 0, 0]]]}}}))
    with pytest.raises(FileFormatError, match="XYZ"):
        load_room_categories(p)
    p.write_text("[1, 2")
    with pytest.raises(FileFormatError, match="JSON"):
        load_room_categories(p)


def test_user_category_from_an_extra_ontology_reaches_the_dataset(tmp_path):
    world = world_from_name("tiny:office_corridor")
    yaml_path = save_map_yaml(world.map, tmp_path / "t" / "map.yaml")
    rooms = [{"category": category_from_code(r.code).label if r.code != "1PO" else "server room",
              "polygon": r.polygon.tolist()} for r in world.rooms]
    labels = tmp_path / "rooms.json"
    labels.write_text(json.dumps({"rooms": rooms}))
    extra = tmp_path / "mine.ttl"
    extra.write_text(EXTRA_TTL)
    ds = build_map_place_dataset(yaml_path, labels, spacing=0.8, ontology=[extra])
    srv = ds.codes == "SRV"
    assert srv.any() and set(ds.categories[srv].tolist()) == {"server room"}
    assert not ds.is_known[srv].any() and ds.is_novel[srv].all()  # novel to the four classes
    five = with_classes(ds, ["corridor", "doorway", "server_room"], ontology=[extra])
    assert set(five.classes[srv].tolist()) == {"server_room"}
    assert five.class_names == ("corridor", "doorway", "server_room")


def test_with_classes_beyond_the_four():
    world = generated_office_floor(4)
    ds = build_world_place_dataset([world], spacing=1.6)
    names = ("corridor", "doorway", "small_office", "large_office", "meeting_room")
    six = with_classes(ds, names)
    mr = six.codes == "MR"
    assert mr.any() and (six.classes[mr] == "meeting_room").all() and six.is_known[mr].all()
    assert (six.labels[mr] == 4).all()
    same = ~mr
    np.testing.assert_array_equal(six.classes[same], ds.classes[same])
    # novelty is relative to the chosen classes: without the doorway class, doorways are novel
    three = with_classes(ds, ["corridor", "small_office", "large_office"])
    assert three.is_novel[ds.codes == "DW"].all()
    assert not three.is_unlabelled[ds.codes == "DW"].any()
    with pytest.raises(InvalidInputError, match="no places"):
        with_classes(ds, ["corridor", "elevator_lobby"])
    with pytest.raises(InvalidInputError, match="distinct"):
        with_classes(ds, ["corridor"])


def test_drive_grids_come_from_the_robots_own_map():
    from dashkb.perception.polar import polar_grid_from_occupancy_map

    world = world_from_name("tiny:office_corridor")
    ds = build_world_place_dataset([world], grids="drive", rng=0)
    info = ds.params["worlds"][world.name]
    assert ds.params["grids"] == "drive" and info["drive_places"] == len(ds) > 5
    # the graph SLAM unless asked otherwise (the RBPF: test_cli_dataset_cold_drive_takes_the_slam)
    assert info["slam"] == ds.params["slam"]["method"] == "graph" and "particles" not in ds.params["slam"]
    assert info["processed"] > 10 and info["pose_error_m"]["mean"] < 0.3
    for i in range(len(ds)):
        assert ds.codes[i] == _brute_code(world, ds.poses[i])
    # the robot's map is not the floor map, but it maps the same walls
    same = [(ds.cells[i] == polar_grid_from_occupancy_map(world.map, ds.poses[i], heading=0.0).cells).mean()
            for i in range(len(ds))]
    assert 0.6 < float(np.mean(same)) < 1.0


def test_cold_drive_dataset_has_the_map_datasets_places(cold_root):
    from dashkb.perception.slam import SlamConfig
    from dashkb.tbox.dataset import build_cold_place_dataset
    from dashkb.tbox.map_dataset import build_cold_drive_dataset

    kw = dict(sequences=["floor5_cloudy_a1"], max_places_per_sequence=6)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        drive = build_cold_drive_dataset(cold_root, slam=SlamConfig(particles=5, linear_update=0.5,
                                                                     angular_update=0.5), **kw)
        ref = build_cold_place_dataset(cold_root, **kw)
    for f in ("poses", "codes", "room_ids", "node_ids", "classes"):
        np.testing.assert_array_equal(getattr(drive, f), getattr(ref, f))
    seq = drive.params["sequences"]["floor5_cloudy_a1"]
    # the sequence starts in the elevator, whose door the map leaves too narrow for the robot: those
    # nodes are off the route (their grids still come from the robot's map, seen from the corridor)
    assert drive.params["grids"] == "drive" and seq["processed"] > 0 and seq["skipped_points"] == 2
    assert 0.6 < float((drive.cells == ref.cells).mean()) < 1.0


def test_cold_drive_dataset_grids_depend_on_the_sequence_only(cold_root, tmp_path):
    """A sequence's drive is seeded by its place among all the building's sequences: built alone,
    with another, or in a worker process (``jobs=2``), it gives the same grids, and the cache
    returns them."""
    from dashkb.perception.slam import SlamConfig
    from dashkb.tbox.map_dataset import build_cold_drive_dataset

    kw = dict(max_places_per_sequence=3, slam=SlamConfig(particles=3, linear_update=0.5, angular_update=0.5))
    pair = ["floor5_cloudy_a1", "floor5_cloudy_b"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        both = build_cold_drive_dataset(cold_root, sequences=pair, jobs=2, cache_dir=tmp_path, **kw)
        alone = build_cold_drive_dataset(cold_root, sequences=pair[1:], **kw)
        cached = build_cold_drive_dataset(cold_root, sequences=pair, cache_dir=tmp_path, **kw)
    second = both.sequences == pair[1]
    assert second.sum() == len(alone) == 3 and (~second).sum() == 3
    np.testing.assert_array_equal(both.cells[second], alone.cells)
    np.testing.assert_array_equal(cached.cells, both.cells)
    assert len(list(tmp_path.glob("*.npz"))) == 2


def test_drive_slam_config_names_and_errors():
    from dashkb.perception.pose_graph import GraphSlamConfig
    from dashkb.perception.slam import SlamConfig
    from dashkb.tbox.map_dataset import DRIVE_SLAMS, drive_slam_config

    assert DRIVE_SLAMS[0] == "graph"
    assert drive_slam_config() == drive_slam_config("graph") == GraphSlamConfig()
    rbpf = drive_slam_config("rbpf")
    assert isinstance(rbpf, SlamConfig) and (rbpf.linear_update, rbpf.angular_update) == (0.25, 0.25)
    mine = SlamConfig(particles=4)
    assert drive_slam_config(mine) is mine
    with pytest.raises(InvalidInputError, match="graph.*rbpf"):
        drive_slam_config("gmapping")
    with pytest.raises(InvalidInputError, match="grids must be"):
        build_world_place_dataset([world_from_name("tiny:office_corridor")], grids="robot")


def test_cli_dataset_cold_drive_takes_the_slam(tmp_path):
    """``dataset cold --grids drive --slam graph|rbpf`` on a COLD-style building: the same
    places, grids from each SLAM's own map, the SLAM named in the JSON and in the cache key."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_dataset import _mini_building

    from tests.cli_docs import assert_json_documented

    root, _ = _mini_building(tmp_path)
    cache = tmp_path / "cache"
    got = {}
    for slam in ("graph", "rbpf"):
        out, js = tmp_path / f"{slam}.npz", tmp_path / f"{slam}.json"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            assert main(["dataset", "cold", "--data", str(root), "--building", "Mini", "--grids", "drive",
                         "--slam", slam, "--drive-cache", str(cache), "--out", str(out), "--json", str(js)]) == 0
        payload = json.loads(js.read_text())
        assert_json_documented("dataset cold", payload)
        assert payload["grids"] == "drive" and payload["slam"]["method"] == slam and payload["places"] == 3
        got[slam] = load_dataset(out)
        assert got[slam].params["sequences"]["floor1_test"]["slam"] == slam
    np.testing.assert_array_equal(got["graph"].poses, got["rbpf"].poses)
    assert sorted(p.name.split("-")[2] for p in cache.glob("*.npz")) == ["graph", "rbpf"]
    # the key ends in the digest of the code that made the grids
    from dashkb.tbox.map_dataset import drive_code_digest

    assert sorted(p.stem.split("-")[-1] for p in cache.glob("*.npz")) == sorted(
        drive_code_digest(s)[:8] for s in ("graph", "rbpf"))
