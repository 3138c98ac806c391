"""The world place dataset builder and the default trained models (cache, shipped model)."""

import json
import warnings

import numpy as np
import pytest
from scipy import ndimage

from dashkb.errors import DataNotFoundError, FileFormatError, InvalidInputError, WorldNotFoundError
from dashkb.perception.generated import generated_office_floor
from dashkb.perception.tiny_worlds import tiny_world
from dashkb.perception.io import default_data_dir
from dashkb.perception.maps import FREE
from dashkb.perception.polar import polar_grid_from_occupancy_map
from dashkb.tbox import models
from dashkb.tbox.dataset import build_world_place_dataset, leave_one_floor_out

# the known classes of NOTES.md, written out by hand (the ontology must agree)
EXPECTED_CLASS = {"CR": "corridor", "DW": "doorway", "1PO": "small_office", "2PO": "large_office",
                  "MPO": "large_office", "LO": "large_office", "PRO": "large_office"}
NOVEL_CODES = {"MR", "KT", "EV", "LR"}
# a small DGSM: seconds to train, same code paths as the paper's
SMALL = dict(n_view_components=2, view_mixtures=1, place_decomps=1, place_mixtures=1, max_epochs=1)
SPACING = 1.6  # a coarse lattice: few places, every class still present


@pytest.fixture(scope="module")
def world():
    return generated_office_floor(101)


@pytest.fixture(scope="module")
def world_ds(world):
    return build_world_place_dataset([world], spacing=SPACING)


def _brute_room(world, xy):
    """The room of a point by hand: a DW polygon if one contains it, else the smallest room."""
    hits = [r for r in world.rooms if r.contains(np.asarray(xy)[None])[0]]
    if not hits:
        return None
    dws = [r for r in hits if r.code == "DW"]
    return dws[0] if dws else min(hits, key=lambda r: r.area)


def test_world_dataset_counts_and_labels(world, world_ds):
    ds = world_ds
    n_doors = len(world.meta["doorways"])
    lattice = len(ds) - n_doors
    assert lattice > 30
    assert ds.params["worlds"][world.name] == {"lattice_offset": [0.0, 0.0], "lattice_places": lattice,
                                               "doorway_places": n_doors}
    # every known class is represented, and novel rooms too
    for c in ds.class_names:
        assert (ds.classes == c).sum() > 0, c
    assert ds.is_novel.sum() > 0
    assert set(ds.floors.tolist()) == {world.name} and set(ds.sequences.tolist()) == {world.name}
    np.testing.assert_array_equal(ds.node_ids, np.arange(len(ds)))
    # labels agree with the room polygons, and the codes with the hand-written class table
    for i in range(len(ds)):
        room = _brute_room(world, ds.poses[i])
        if room is None:
            assert ds.codes[i] == "UN" and ds.room_ids[i] == "0-UN-0" and ds.classes[i] == ""
            continue
        assert ds.room_ids[i] == room.id and ds.codes[i] == room.code
        assert ds.classes[i] == EXPECTED_CLASS.get(room.code, "")
        assert ds.is_novel[i] == (room.code in NOVEL_CODES)
    # the doorway places are the doorway centres, in doorway polygons
    door_xy = np.array([d["centre"] for d in world.meta["doorways"]])
    np.testing.assert_allclose(ds.poses[lattice:], door_xy)
    assert (ds.codes[lattice:] == "DW").all()


def test_world_dataset_lattice_and_clearance(world, world_ds):
    ds = world_ds
    lattice = len(ds) - len(world.meta["doorways"])
    pts = ds.poses[:lattice]
    # points on the lattice through the origin
    np.testing.assert_allclose(pts / SPACING, np.round(pts / SPACING), atol=1e-9)
    # clearance by brute force: no non-free cell centre within 0.25 m (minus half a cell of
    # discretisation, the builder measures from cell centres), and the cell itself is free
    m = world.map
    rows, cols = np.nonzero(m.cells != FREE)
    centres = np.column_stack([m.origin[0] + (cols + 0.5) * m.resolution, m.origin[1] + (rows + 0.5) * m.resolution])
    for p in pts[:: max(1, lattice // 15)]:
        d = np.sqrt(((centres - p) ** 2).sum(axis=1)).min()
        assert d >= 0.25 - m.resolution, (p, d)
        assert m.state_at(p[None])[0] == FREE
    # every free cell with clearance that is on the lattice was taken (none missed)
    free = m.cells == FREE
    clear = ndimage.distance_transform_edt(free) * m.resolution >= 0.25
    xs = np.arange(np.ceil(m.origin[0] / SPACING), np.floor((m.origin[0] + m.cells.shape[1] * m.resolution) / SPACING) + 1)
    ys = np.arange(np.ceil(m.origin[1] / SPACING), np.floor((m.origin[1] + m.cells.shape[0] * m.resolution) / SPACING) + 1)
    expected = 0
    for y in ys * SPACING:
        for x in xs * SPACING:
            c, r = int(np.floor((x - m.origin[0]) / m.resolution)), int(np.floor((y - m.origin[1]) / m.resolution))
            if 0 <= r < free.shape[0] and 0 <= c < free.shape[1] and clear[r, c]:
                expected += 1
    assert expected == lattice
    # the grids are the COLD recipe's at the place (visibility on, heading 0)
    for i in (0, lattice // 2, len(ds) - 1):
        ref = polar_grid_from_occupancy_map(m, tuple(ds.poses[i]), heading=0.0)
        np.testing.assert_array_equal(ds.cells[i], ref.cells)


def test_world_dataset_offsets_and_splits():
    a, b = tiny_world("office_corridor"), tiny_world("two_rooms")
    ds = build_world_place_dataset([a, b], spacing=0.5, clearance=0.2, rng=3)
    for w in (a, b):
        off = np.array(ds.params["worlds"][w.name]["lattice_offset"])
        assert ((0 <= off) & (off < 0.5)).all()
        sel = (ds.floors == w.name) & (ds.codes != "DW")
        k = (ds.poses[sel] - off) / 0.5
        np.testing.assert_allclose(k, np.round(k), atol=1e-9)
    assert [f for *_, f in leave_one_floor_out(ds)] == sorted([a.name, b.name])
    # the same seed gives the same dataset
    again = build_world_place_dataset([a, b], spacing=0.5, clearance=0.2, rng=3)
    np.testing.assert_array_equal(again.cells, ds.cells)
    np.testing.assert_array_equal(again.poses, ds.poses)


def test_world_dataset_rejects_bad_input():
    w = tiny_world("corridor")
    with pytest.raises(InvalidInputError, match="at least one world"):
        build_world_place_dataset([])
    with pytest.raises(InvalidInputError, match="distinct"):
        build_world_place_dataset([w, w])
    with pytest.raises(InvalidInputError, match="spacing"):
        build_world_place_dataset([w], spacing=0.0)
    with pytest.raises(InvalidInputError, match="clearance"):
        build_world_place_dataset([w], clearance=-1.0)
    with pytest.raises(InvalidInputError, match="World"):
        build_world_place_dataset(["generated:0"])


# -- which data a default model trains on ---------------------------------------------------------------

def test_training_spec_without_cold_data(tmp_path):
    spec = models.training_spec("generated:0", data_dir=tmp_path, generated_seeds=(100,))
    assert spec.kind == "generated" and spec.trained_on["seeds"] == [100]
    with pytest.raises(DataNotFoundError, match="shipped COLD model"):  # the rule never falls back silently
        models.training_spec(None, data_dir=tmp_path, generated_seeds=(100,))
    with pytest.raises(DataNotFoundError, match="COLD"):
        models.training_spec("cold:stockholm-5", data_dir=tmp_path)
    with pytest.raises(DataNotFoundError):
        models.training_spec(None, training="cold", data_dir=tmp_path)
    with pytest.raises(InvalidInputError, match="demo seeds"):
        models.training_spec(None, training="generated", generated_seeds=(3, 100))
    with pytest.raises(InvalidInputError, match="training"):
        models.training_spec(None, training="everything")


def test_training_spec_with_cold_data():
    if not (default_data_dir() / "cold-graphspn" / "groundtruth").is_dir():
        pytest.skip("COLD data absent")
    spec = models.training_spec("cold:stockholm-5")
    assert spec.kind == "cold" and spec.trained_on["floors"] == ["4", "6", "7"]
    assert spec.trained_on["held_out"] == "5" and spec.trained_on["building"] == "Stockholm"
    assert models.training_spec("generated:0").kind == "generated"  # whatever folders exist
    every = models.training_spec(None)
    assert every.kind == "cold" and every.trained_on["floors"] == ["4", "5", "6", "7"]
    assert every.trained_on["source_sha256"] == spec.trained_on["source_sha256"]
    forced = models.training_spec("generated:0", training="generated", generated_seeds=(100,))
    assert forced.kind == "generated"
    with pytest.raises(WorldNotFoundError, match="no floor"):
        models.training_spec("cold:stockholm-9")


def test_model_key_tracks_data_and_hyper(tmp_path):
    s100 = models.training_spec(None, training="generated", generated_seeds=(100,))
    s101 = models.training_spec(None, training="generated", generated_seeds=(101,))
    k = models.model_key(s100, SMALL)
    assert k == models.model_key(models.training_spec(None, training="generated", generated_seeds=(100,)), SMALL)
    assert k != models.model_key(s101, SMALL)
    assert k != models.model_key(s100, {**SMALL, "max_epochs": 3})
    assert k != models.model_key(s100, SMALL, novelty_quantile=0.1)
    assert k == models.model_key(s100, {**SMALL, "progress": True})  # display only
    from dashkb.tbox.dgsm import DGSM

    same = {"random_state": 0, "max_epochs": DGSM().max_epochs}
    assert models.model_key(s100, None) == models.model_key(s100, same)  # the DGSM's defaults
    with pytest.raises(InvalidInputError, match="hyper"):
        models.model_key(s100, {"n_layers": 3})


# -- the cache -----------------------------------------------------------------------------------------

def _get(cache, **kw):
    return models.default_model("generated:0", training="generated", cache_dir=cache, hyper=SMALL,
                                generated_seeds=(101,), spacing=SPACING, progress=False, **kw)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")
    model, info = _get(cache)
    return cache, model, info


def test_first_call_trains_and_describes(trained, world_ds):
    cache, model, info = trained
    assert info["source"] == "trained" and info["world"] == "generated:0"
    assert info["trained_on"]["kind"] == "generated" and info["trained_on"]["seeds"] == [101]
    assert info["class_names"] == ["corridor", "doorway", "small_office", "large_office"]
    assert info["n_train"] == int(world_ds.is_known.sum())
    assert sum(info["per_class"].values()) == info["n_train"]
    assert info["hyper_parameters"]["max_epochs"] == 1 and info["hyper_parameters"]["random_state"] == 0
    assert info["fit_s"] > 0 and np.isfinite(info["novelty_threshold"])
    # the threshold is the 5 % quantile of the training places' log-likelihoods
    known = world_ds.cells[world_ds.is_known]
    assert info["novelty_threshold"] == pytest.approx(np.quantile(model.score_samples(known), 0.05), rel=1e-9)
    path = cache / "models" / f"dgsm-{info['key']}.dgsm"
    assert info["path"] == str(path) and path.is_file() and path.with_suffix(".json").is_file()
    assert not list((cache / "models").glob(".*tmp"))  # nothing half-written left behind
    # calibrated on the training places: the fitted temperature_, saved with the model
    assert model.temperature_ == info["temperature"] and model.temperature_ != 1.0
    json.dumps(info)


def test_second_call_loads_bit_identical(trained, world_ds, monkeypatch):
    cache, model, info = trained

    def no_training(*a, **k):
        raise AssertionError("retrained although the cache holds the model")

    monkeypatch.setattr(models, "train_model", no_training)
    again, info2 = _get(cache)
    assert info2["source"] == "cache" and info2["key"] == info["key"]
    assert info2["novelty_threshold"] == info["novelty_threshold"] and info2["fit_s"] == info["fit_s"]
    g = world_ds.cells[:40]
    np.testing.assert_array_equal(again.predict_proba(g), model.predict_proba(g))
    np.testing.assert_array_equal(again.score_samples(g), model.score_samples(g))
    assert again.temperature_ == model.temperature_     # the fitted temperature comes with the file


def _damaged_copy(src_cache, dst_cache, key, damage):
    """Copy a cache entry into another cache folder, damaged."""
    (dst_cache / "models").mkdir(parents=True, exist_ok=True)
    name = f"dgsm-{key}"
    path = dst_cache / "models" / f"{name}.dgsm"
    raw = bytearray((src_cache / "models" / f"{name}.dgsm").read_bytes())
    path.with_suffix(".json").write_text((src_cache / "models" / f"{name}.json").read_text())
    if damage == "flip":
        raw[len(raw) // 2] ^= 0xFF
    elif damage == "truncate":
        raw = raw[: len(raw) // 3]
    elif damage == "no_info":
        path.with_suffix(".json").unlink()
    elif damage == "bad_info":
        path.with_suffix(".json").write_text("{not json")
    path.write_bytes(bytes(raw))
    return path


@pytest.mark.parametrize("damage", ["flip", "truncate", "no_info", "bad_info"])
def test_corrupt_entry_is_detected(trained, tmp_path, damage):
    src_cache, _, info = trained
    path = _damaged_copy(src_cache, tmp_path, info["key"], damage)
    with pytest.raises(FileFormatError):
        models.load_entry(path, info["key"])
    if damage == "flip":  # the undamaged entry loads, under its own key only
        good = src_cache / "models" / path.name
        assert models.load_entry(good, info["key"])[1]["key"] == info["key"]
        with pytest.raises(FileFormatError, match="key"):
            models.load_entry(good, "0" * 24)


def test_corrupt_entry_is_retrained(trained, tmp_path, world_ds):
    src_cache, model, info = trained
    _damaged_copy(src_cache, tmp_path, info["key"], "flip")
    with pytest.warns(UserWarning, match="corrupt"):
        again, info2 = _get(tmp_path)
    assert info2["source"] == "trained"
    # retrained with the same seed: the same model, and a valid entry again
    g = world_ds.cells[:20]
    np.testing.assert_array_equal(again.predict_proba(g), model.predict_proba(g))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert _get(tmp_path)[1]["source"] == "cache"


def test_corrupt_entry_is_removed_before_it_is_replaced(trained, tmp_path, monkeypatch):
    # whatever replaces it (the shipped model, a new training), the bad entry warns only once
    src_cache, _, info = trained
    path = _damaged_copy(src_cache, tmp_path, info["key"], "flip")

    class Stop(Exception):
        pass

    def stop(*args, **kwargs):
        raise Stop

    monkeypatch.setattr(models, "training_dataset", stop)
    with pytest.warns(UserWarning, match="corrupt or of an older format"), pytest.raises(Stop):
        _get(tmp_path)
    assert not path.exists() and not path.with_suffix(".json").exists()


def test_cache_dir_default(monkeypatch, tmp_path):
    monkeypatch.setenv("DASHKB_CACHE", str(tmp_path / "a"))
    assert models.default_cache_dir() == tmp_path / "a"
    monkeypatch.delenv("DASHKB_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "x"))
    assert models.default_cache_dir() == tmp_path / "x" / "dashkb"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "h"))
    assert models.default_cache_dir() == tmp_path / "h" / ".cache" / "dashkb"


def test_class_key_model_feeds_the_semantic_layer(trained, world_ds):
    from dashkb.abox.semantic import SemanticLayer

    _, model, info = trained
    keyed = models.ClassKeyModel(model, info["class_names"])
    assert keyed.classes_.tolist() == [info["class_names"][int(c)] for c in model.classes_]
    layer = SemanticLayer(novelty_threshold=info["novelty_threshold"])
    grids = {i: world_ds.cells[i] for i in range(10)}
    layer.update_from_model(keyed, grids)
    proba = model.predict_proba(world_ds.cells[:10])
    cols = [list(model.classes_).index(info["class_names"].index(c)) for c in layer.classes]
    np.testing.assert_allclose(layer.arrays()[1], proba[:, cols], atol=1e-12)
    assert keyed.predict(world_ds.cells[:3]).tolist() == [info["class_names"][int(c)]
                                                          for c in model.predict(world_ds.cells[:3])]
    np.testing.assert_array_equal(keyed.generate("corridor"), model.generate(0))
    with pytest.raises(InvalidInputError):
        models.ClassKeyModel(model, ("corridor",))


# -- the shipped model -------------------------------------------------------------------------------

def test_shipped_model_matches_the_default_recipe(tmp_path):
    path = models.shipped_model_path()
    # the package data ships with the repository: a missing model is a broken package
    assert path.is_file(), f"no shipped model at {path} (python -m dashkb.tbox.models --train-shipped)"
    info = json.loads(path.with_suffix(".json").read_text())
    spec = models.training_spec(None, training="generated")
    # a stale shipped model (generated worlds, recipe or hyper-parameters changed) fails here
    assert info["key"] == models.model_key(spec, None), "re-run python -m dashkb.tbox.models --train-shipped"
    assert info["trained_on"]["seeds"] == list(models.GENERATED_TRAINING_SEEDS)
    assert not set(info["trained_on"]["seeds"]) & set(models.DEMO_SEEDS)
    assert path.read_bytes()[:2] == b"PK"  # torch.save format: loads without safetensors
    got, info2 = models.default_model("generated:0", training="generated", cache_dir=tmp_path, progress=False)
    assert info2["source"] == "shipped" and info2["key"] == info["key"]
    # better than chance on a floor it has not seen (a demo floor, coarse lattice)
    ds = build_world_place_dataset([generated_office_floor(0)], spacing=2.0)
    known = ds.is_known
    acc = (got.predict(ds.cells[known]) == ds.labels[known]).mean()
    assert acc > 0.5


def test_cold_floor_model_trains_on_the_other_floors(tmp_path, monkeypatch):
    if not (default_data_dir() / "cold-graphspn" / "groundtruth").is_dir():
        pytest.skip("COLD data absent")
    import dashkb.tbox.dataset as dataset_mod

    real = dataset_mod.build_cold_place_dataset
    calls = []

    def few_places(root, building, **kw):  # 2 places per sequence: the same code, seconds
        calls.append(building)
        return real(root, building, max_places_per_sequence=2, **{k: v for k, v in kw.items() if k != "progress"})

    monkeypatch.setattr(dataset_mod, "build_cold_place_dataset", few_places)
    model, info = models.default_model("cold:stockholm-5", cache_dir=tmp_path, hyper=SMALL, progress=False)
    assert info["source"] == "trained" and info["trained_on"]["floors"] == ["4", "6", "7"]
    assert info["trained_on"]["held_out"] == "5"
    ds = dataset_mod.load_dataset(next((tmp_path / "datasets").glob("cold-stockholm-*.npz")))
    assert info["n_train"] == int((ds.is_known & (ds.floors != "5")).sum()) > 0
    # the second call needs neither the places nor training
    again, info2 = models.default_model("cold:stockholm-5", cache_dir=tmp_path, hyper=SMALL, progress=False)
    assert info2["source"] == "cache" and calls == ["Stockholm"]
    g = ds.cells[:10]
    np.testing.assert_array_equal(again.score_samples(g), model.score_samples(g))
    # another floor left out: another model, the cached places reused
    _, info7 = models.default_model("cold:stockholm-7", cache_dir=tmp_path, hyper=SMALL, progress=False)
    assert info7["key"] != info["key"] and info7["trained_on"]["floors"] == ["4", "5", "6"]
    assert calls == ["Stockholm"]


# -- the default rule and the shipped COLD model ------------------------------------------------------

def test_the_default_rule_depends_on_the_world_name_only(tmp_path, monkeypatch):
    empty = tmp_path / "no-data"
    empty.mkdir()
    monkeypatch.setenv("DASHKB_DATA", str(empty))
    assert [models.default_training(w) for w in ("generated", "generated:7", "tiny:office_corridor")] == \
        ["generated"] * 3
    assert [models.default_training(w) for w in ("cold:stockholm-4", "/x/map.yaml", None)] == ["cold"] * 3
    # generated floors get the generated model whether or not the COLD data is there
    assert models.training_spec("generated:2").kind == "generated"
    with pytest.raises(DataNotFoundError):
        models.training_spec(None)  # the COLD model's data is absent: only its shipped file can serve
    with pytest.raises(DataNotFoundError):
        models.default_model("cold:stockholm-5", cache_dir=tmp_path, progress=False)
    assert models.model_name({"kind": "cold", "building": "Stockholm", "held_out": "5"}) == \
        "dgsm-cold-stockholm-without-5"
    assert models.model_name({"kind": "generated", "seeds": list(models.GENERATED_TRAINING_SEEDS)}) == "dgsm-generated"


def _shipped_cold_info():
    path = models.shipped_model_path("cold")
    if not path.is_file():
        pytest.skip("no shipped COLD model (python -m dashkb.tbox.models --train-shipped cold)")
    return path, json.loads(path.with_suffix(".json").read_text())


def test_shipped_cold_model_is_not_stale():
    path, info = _shipped_cold_info()
    assert info["name"] == "dgsm-cold-stockholm" and info["trained_on"]["floors"] == ["4", "5", "6", "7"]
    assert info["trained_on"]["held_out"] is None and "data" not in info["trained_on"]
    # the code's part of the key (recipe, hyper-parameters, versions) holds without the data ...
    assert info["code_key"] == models.code_key(info["trained_on"]), \
        "stale: re-run python -m dashkb.tbox.models --train-shipped cold"
    assert path.stat().st_size < 2_000_000 and path.read_bytes()[:2] == b"PK"
    # ... and with the data, the whole key (the data's digest too)
    if (default_data_dir() / "cold-graphspn" / "groundtruth").is_dir():
        spec = models.training_spec(None, training="cold")
        assert info["key"] == models.model_key(spec, None), \
            "stale: re-run python -m dashkb.tbox.models --train-shipped cold"


def test_build_log_and_a_map_world_use_the_shipped_cold_model_without_the_data(tmp_path, monkeypatch, capsys):
    _shipped_cold_info()
    src = default_data_dir()
    log_src = src / "carmen-radish-corrected" / "aces-corrected.log.gz"
    floor = src / "cold-graphspn" / "groundtruth" / "Stockholm" / "floor5"
    if not log_src.is_file() or not floor.is_dir():
        pytest.skip("the real data to copy is absent")
    import shutil

    log = tmp_path / "aces.log.gz"
    shutil.copy(log_src, log)
    (tmp_path / "f5").mkdir()
    for f in ("map.yaml", "map.png", "labels.json"):
        shutil.copy(floor / f, tmp_path / "f5" / f)
    empty = tmp_path / "no-data"
    empty.mkdir()
    monkeypatch.setenv("DASHKB_DATA", str(empty))
    monkeypatch.setenv("DASHKB_CACHE", str(tmp_path / "cache"))
    from dashkb.cli import main

    js = tmp_path / "b.json"
    assert main(["build", "--log", str(log), "--max-scans", "15", "--out", str(tmp_path / "b"),
                 "--json", str(js)]) == 0
    m = json.loads(js.read_text())["model"]
    assert m["name"] == "dgsm-cold-stockholm" and m["source"] == "shipped"
    # explore asks default_model for its world's model the same way: a real building's map (a COLD
    # floor as a plain map.yaml) gets the shipped COLD model too
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a stale shipped model would warn
        _, info = models.default_model(str(tmp_path / "f5" / "map.yaml"), cache_dir=tmp_path / "cache",
                                       progress=False)
    assert info["name"] == "dgsm-cold-stockholm" and info["source"] == "shipped" and info["data_checked"] is False
    assert not (tmp_path / "cache" / "models").exists()  # nothing was trained
