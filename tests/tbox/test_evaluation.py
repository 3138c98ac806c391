"""The experiment harness: metrics against hand-computed answers, the protocol pieces, and
evaluate_cold / evaluate_model / the CLI on a small synthetic COLD-like building."""

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from dashkb.errors import InvalidInputError
from dashkb.perception.maps import FREE, OCCUPIED, OccupancyMap, save_map_yaml
from dashkb.tbox.evaluation import (AUTHORS_NOVEL_CODES, completion_ratio, evaluate_cold, evaluate_model,
                                    format_table, novelty_groups, sector_mask)
from dashkb.tbox.metrics import class_accuracy, confusion_matrix, roc_auc, roc_curve, row_normalise

sys.path.insert(0, str(Path(__file__).parent))
from _naive_bayes import CategoricalNaiveBayes  # noqa: E402

# -- metrics -------------------------------------------------------------------------------------


def test_class_accuracy_is_the_mean_per_class_recall():
    truth = [0, 0, 0, 0, 1, 1, 2, 2, 2, 2, 2]
    pred = [0, 0, 1, 2, 1, 0, 2, 2, 2, 2, 1]
    c = confusion_matrix(truth, pred, 4)
    assert c.tolist() == [[2, 1, 1, 0], [1, 1, 0, 0], [0, 1, 4, 0], [0, 0, 0, 0]]
    # recalls 2/4, 1/2, 4/5; class 3 has no true sample and is left out
    assert class_accuracy(c) == pytest.approx((0.5 + 0.5 + 0.8) / 3)
    rn = row_normalise(c)
    assert np.isnan(rn[3]).all() and rn[2].tolist() == [0.0, 0.2, 0.8, 0.0]
    with pytest.raises(InvalidInputError, match="empty"):
        class_accuracy(np.zeros((2, 2)))
    with pytest.raises(InvalidInputError, match="class indices"):
        confusion_matrix([0, 5], [0, 1], 3)


def test_auc_matches_sklearn_on_a_hand_computed_example():
    from sklearn.metrics import roc_auc_score, roc_curve as sk_roc_curve

    scores = [0.9, 0.8, 0.8, 0.7, 0.5, 0.5, 0.3, 0.1]
    known = [True, True, False, True, False, True, False, False]
    # by hand: pairs (positive, negative) with the positive above: 0.9 beats 4, 0.8 beats 3 + tie,
    # 0.7 beats 3, 0.5 beats 2 + tie  -> (4 + 3.5 + 3 + 2.5) / 16
    assert roc_auc(scores, known) == pytest.approx(13 / 16)
    assert roc_auc(scores, known) == pytest.approx(roc_auc_score(known, scores))
    fpr, tpr, thr = roc_curve(scores, known)
    sk_fpr, sk_tpr, _ = sk_roc_curve(known, scores, drop_intermediate=False)
    assert np.allclose(fpr, sk_fpr) and np.allclose(tpr, sk_tpr)
    assert np.trapezoid(tpr, fpr) == pytest.approx(13 / 16)
    with pytest.raises(InvalidInputError, match="positives and negatives"):
        roc_auc([1, 2], [True, True])


# -- protocol pieces -------------------------------------------------------------------------------


def test_sector_mask_is_14_consecutive_columns_of_all_rings():
    m = sector_mask(200, rng=3)
    assert m.shape == (200, 56, 21)
    assert (m.sum(axis=(1, 2)) == 14 * 21).all()
    assert (m.all(axis=2) == m.any(axis=2)).all()  # whole columns
    cols = m.any(axis=2)
    for row in cols:
        # one run of 14 columns, circularly: exactly one start (masked after unmasked)
        assert int((row & ~np.roll(row, 1)).sum()) == 1
    starts = np.argmax(cols & ~np.roll(cols, 1, axis=1), axis=1)
    assert len(set(starts.tolist())) > 20  # random starts, wrapping sectors included
    assert (starts > 42).any()


def test_completion_ratio_with_and_without_unknown_truth():
    truth = np.array([[[0, 1, 2, 2, 0, 1]]])
    filled = np.array([[[0, 0, 2, 0, 1, 1]]])
    mask = np.array([[[True, True, True, True, False, True]]])
    # masked: (0->0 ok), (1->0), (2->2 ok), (2->0), (1->1 ok): 3 of 5; known truths only: 2 of 3
    assert completion_ratio(truth, filled, mask) == pytest.approx(3 / 5)
    assert completion_ratio(truth, filled, mask, count_unknown=False) == pytest.approx(2 / 3)
    assert math.isnan(completion_ratio(truth, filled, np.zeros_like(mask)))


# -- a small synthetic COLD-like building ----------------------------------------------------------

ROOMS = {  # code: (x0, y0, x1, y1) [m] of a room of the synthetic floor
    "CR": (0.0, 0.0, 10.0, 1.2),
    "1PO": (0.0, 1.24, 2.6, 4.0),
    "2PO": (2.64, 1.24, 7.0, 6.0),
    "MR": (7.04, 1.24, 10.0, 6.0),
    "PT": (0.0, 4.04, 2.6, 6.0),
}
PER_ROOM = {"CR": 7, "1PO": 6, "2PO": 6, "MR": 5, "PT": 2}
FLOORS = ("1", "2", "3")


def _floor_map() -> OccupancyMap:
    res = 0.02
    cells = np.full((302, 502), OCCUPIED, np.uint8)
    for x0, y0, x1, y1 in ROOMS.values():
        cells[1 + int(round(y0 / res)):1 + int(round(y1 / res)), 1 + int(round(x0 / res)):1 + int(round(x1 / res))] = FREE
    # doorways from the corridor into the rooms (doorway places stand in them)
    for x in (1.2, 4.5, 8.5):
        c = 1 + int(round(x / res))
        cells[1 + 60:1 + 63, c - 20:c + 20] = FREE
    return OccupancyMap(cells, res, (-0.02, -0.02))


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    """(data dir, cold root, dataset, its file): a 3-floor building 'Synth' with real polar grids."""
    from dashkb.perception.polar import polar_grid_from_occupancy_map, ring_edges
    from dashkb.tbox.dataset import PlaceDataset, save_dataset
    from dashkb.tbox.ontology import category_from_code, known_classes

    base = tmp_path_factory.mktemp("synth")
    root = base / "cold-graphspn"
    grid = _floor_map()
    rng = np.random.default_rng(0)
    rows = []
    for floor in FLOORS:
        fdir = root / "groundtruth" / "Synth" / f"floor{floor}"
        save_map_yaml(grid, fdir / "map.yaml")
        (fdir / "labels.json").write_text(json.dumps({"rooms": {}}))
        for code, (x0, y0, x1, y1) in ROOMS.items():
            for _ in range(PER_ROOM[code]):
                rows.append((floor, code, rng.uniform(x0 + 0.35, x1 - 0.35), rng.uniform(y0 + 0.35, y1 - 0.35)))
        for x in (1.2, 4.5, 8.5):  # doorways
            rows.append((floor, "DW", x + rng.uniform(-0.2, 0.2), 1.22))
            rows.append((floor, "DW", x + rng.uniform(-0.2, 0.2), 1.23))
    poses = np.array([[r[2], r[3]] for r in rows])
    cells = np.stack([polar_grid_from_occupancy_map(grid, p, heading=0.0).cells for p in poses])
    codes = np.array([r[1] for r in rows])
    classes = np.array([category_from_code(c).dgsm_class or "" for c in codes])
    n = len(rows)
    ds = PlaceDataset(cells=cells, ring_edges=ring_edges(), heading=0.0, poses=poses,
                      floors=np.array([r[0] for r in rows]), sequences=np.array([f"floor{r[0]}_synth" for r in rows]),
                      node_ids=np.arange(n), room_ids=np.array([f"{r[0]}-{r[1]}-1" for r in rows]), codes=codes,
                      categories=np.array([category_from_code(c).label for c in codes]), classes=classes,
                      class_names=known_classes(), building="Synth")
    path = save_dataset(ds, base / "synth.npz")
    return base, root, ds, path


def _check_fractions(obj, where="result"):
    if isinstance(obj, float):
        assert 0.0 <= obj <= 1.0, where


def test_novelty_groups_use_the_authors_codes_and_exclude_the_rest(synthetic):
    _, _, ds, _ = synthetic
    known, novel = novelty_groups(ds)
    assert set(ds.codes[novel].tolist()) == {"MR"}
    assert set(ds.codes[~known & ~novel].tolist()) == {"PT"}
    _, novel_all = novelty_groups(ds, None)
    assert set(ds.codes[novel_all].tolist()) == {"MR", "PT"}
    assert "MR" in AUTHORS_NOVEL_CODES and "PT" not in AUTHORS_NOVEL_CODES


def test_evaluate_cold_on_a_synthetic_building(synthetic, tmp_path):
    _, root, ds, _ = synthetic
    r = evaluate_cold(ds, cold_root=root, make_model=CategoricalNaiveBayes, floors=FLOORS,
                      svm_grid=([1.0, 10.0], [0.5]), ocsvm_grid=([0.5], [0.5]))
    json.loads(json.dumps(r))  # JSON-able as it is
    for key in ("mean", "std", "per_split"):
        assert key in r["dgsm"]["accuracy"] and key in r["svm"]["accuracy"]
    assert set(r["dgsm"]["completion"]) >= {"mean", "std"}
    values = [r["dgsm"]["accuracy"]["mean"], r["dgsm"]["accuracy"]["std"], r["dgsm"]["novelty_auc"],
              r["dgsm"]["completion"]["mean"], r["dgsm"]["completion"]["std"], r["svm"]["accuracy"]["mean"],
              r["svm"]["accuracy"]["std"], r["ocsvm"]["novelty_auc"],
              *r["dgsm"]["accuracy"]["per_split"], *r["svm"]["accuracy"]["per_split"]]
    assert all(isinstance(v, float) and 0.0 <= v <= 1.0 for v in values), values
    conf = np.array(r["confusion"]["dgsm"], dtype=float)
    assert conf.shape == (4, 4) and np.allclose(conf.sum(axis=1), 1.0)
    assert r["confusion"]["classes"] == list(ds.class_names)
    assert len(r["splits"]) == 3 and [s["test_floor"] for s in r["splits"]] == list(FLOORS)
    assert r["paper"]["dgsm"]["accuracy"]["mean"] == 0.927 and r["paper"]["ocsvm"]["novelty_auc"] == 0.76
    assert r["protocol"]["excluded_codes"] == ["PT"] and r["protocol"]["novel_codes_present"] == ["MR"]
    assert r["wall_s"] > 0
    # accuracy per split equals the class accuracy of that split's confusion counts
    for s in r["splits"]:
        assert s["dgsm"]["accuracy"] == pytest.approx(class_accuracy(np.array(s["dgsm"]["confusion_counts"])))
        assert s["n_test_known"] == sum(PER_ROOM[c] for c in ("CR", "1PO", "2PO")) + 6
    # the naive Bayes on real polar grids of distinct room shapes beats chance clearly
    assert r["dgsm"]["accuracy"]["mean"] > 0.5
    assert "figures" not in r and "paper" in format_table(r)


def test_write_figures(synthetic, tmp_path):
    from dashkb.tbox.evaluation import write_figures

    _, _, ds, _ = synthetic
    two = ds.subset(np.isin(ds.labels, [0, 2]))  # two classes keep the drawing quick
    model = CategoricalNaiveBayes().fit(two.cells, two.labels)
    mask = sector_mask(1, rng=0)
    examples = {"truth": two.cells[:1], "mask": mask, "filled": model.complete(two.cells[:1], mask),
                "labels": two.labels[:1], "floor": "1"}
    scores = model.score_samples(ds.cells)
    curve = roc_curve(scores, ds.is_known)
    conf = row_normalise(confusion_matrix(two.labels, model.predict(two.cells), 4))
    paths = write_figures(tmp_path / "fig", classes=ds.class_names, confusion=conf, svm_confusion=conf,
                          rocs={"NB": (curve, roc_auc(scores, ds.is_known))}, model=model, examples=examples,
                          ring_edges=ds.ring_edges, model_name="NB")
    assert sorted(paths) == ["completions", "confusion", "prototypes", "roc"]
    for p in paths.values():
        assert Path(p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_evaluate_model_counts_unknown_categories_as_novel(synthetic):
    _, _, ds, _ = synthetic
    labels = ds.labels
    keep = labels >= 0
    keep &= labels != 1  # the model never sees doorways
    model = CategoricalNaiveBayes().fit(ds.cells[keep], labels[keep])
    r = evaluate_model(model, ds)
    n_dw = int((ds.codes == "DW").sum())
    assert r["counts"]["novel"] == n_dw + int(np.isin(ds.codes, ["MR", "PT"]).sum())
    assert r["counts"]["known"] == int(keep.sum()) and r["counts"]["excluded"] == 0
    assert 0.0 <= r["accuracy"] <= 1.0 and 0.0 <= r["novelty_auc"] <= 1.0
    assert r["confusion"]["matrix"][1] == [None, None, None, None]  # no known doorway place
    only_mr = evaluate_model(model, ds, novel_codes=["MR"])
    assert only_mr["counts"]["novel"] == int((ds.codes == "MR").sum())


# -- the command line ------------------------------------------------------------------------------


def test_cli_evaluate_cold(synthetic, tmp_path, monkeypatch, capsys):
    import dashkb.tbox.evaluation as evaluation
    from dashkb.cli import main

    base, _, _, path = synthetic
    # the naive Bayes stands in for the DGSM to keep the test fast (the DGSM runs in test_train_test)
    monkeypatch.setattr(evaluation, "default_model_factory", lambda **hyper: CategoricalNaiveBayes)
    out = tmp_path / "eval.json"
    rc = main(["evaluate", "cold", "--data", str(base), "--dataset", str(path), "--floors", "1", "2",
               "--svm-C", "1", "--svm-gamma", "0.5", "--oc-nu", "0.5", "--oc-gamma", "0.5",
               "--json", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "SVM class accuracy" in text and "paper" in text
    r = json.loads(out.read_text())
    for key in ("dgsm", "svm", "ocsvm", "confusion", "paper", "wall_s", "splits"):
        assert key in r
    from tests.cli_docs import assert_json_documented

    assert_json_documented("evaluate cold", r)
    assert 0 <= r["dgsm"]["novelty_auc"] <= 1 and 0 <= r["ocsvm"]["novelty_auc"] <= 1
    assert r["protocol"]["svm_grid"] == {"C": [1.0], "gamma_times_n_features": [0.5]}
    assert [s["test_floor"] for s in r["splits"]] == ["1", "2"]


def test_cli_train_and_test_with_a_small_dgsm(synthetic, tmp_path, capsys):
    from dashkb.cli import main

    _, _, ds, path = synthetic
    model = tmp_path / "m.dgsm"
    small = ["--hyper", "n_view_components=2", "--hyper", "view_mixtures=1", "--hyper", "place_decomps=1",
             "--hyper", "place_mixtures=1", "--hyper", "max_epochs=1"]
    assert main(["train", "--dataset", str(path), "--floors", "1", "--out", str(model), *small]) == 0
    assert model.is_file() and (tmp_path / "m.dgsm.meta.json").is_file()
    out = tmp_path / "test.json"
    assert main(["test", "--model", str(model), "--dataset", str(path), "--floors", "3", "--json", str(out)]) == 0
    assert "novelty AUC" in capsys.readouterr().out
    r = json.loads(out.read_text())
    assert 0 <= r["accuracy"] <= 1 and 0 <= r["novelty_auc"] <= 1
    from tests.cli_docs import assert_json_documented

    assert_json_documented("test", r)
    assert r["confusion"]["classes"] == list(ds.class_names) and len(r["confusion"]["matrix"]) == 4
    on3 = ds.floors == "3"
    assert r["counts"]["known"] == int((on3 & ds.is_known).sum())
    assert r["counts"]["novel"] == int((on3 & np.isin(ds.codes, ["MR", "PT"])).sum())
    # a bad floor is refused with a clear message
    assert main(["train", "--dataset", str(path), "--floors", "9", "--out", str(model)]) == 2


def test_cli_train_more_classes_then_adapt_to_a_few_rooms(synthetic, tmp_path, capsys):
    from dashkb.cli import main
    from dashkb.tbox.dgsm import DGSM

    _, _, ds, path = synthetic
    small = ["--hyper", "n_view_components=2", "--hyper", "view_mixtures=1", "--hyper", "place_decomps=1",
             "--hyper", "place_mixtures=1", "--hyper", "max_epochs=1"]
    five = ["corridor", "doorway", "small_office", "large_office", "meeting_room"]
    m5 = tmp_path / "m5.dgsm"
    assert main(["train", "--dataset", str(path), "--floors", "1", "2", "--classes", *five, "--out", str(m5),
                 *small]) == 0
    meta = json.loads((tmp_path / "m5.dgsm.meta.json").read_text())
    assert meta["class_names"] == five and meta["per_class"]["meeting_room"] == int(
        (np.isin(ds.floors, ["1", "2"]) & (ds.codes == "MR")).sum())
    assert meta["name"] == "m5" and "novelty_threshold" in meta
    out = tmp_path / "t5.json"
    assert main(["test", "--model", str(m5), "--dataset", str(path), "--floors", "3", "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    on3 = ds.floors == "3"
    assert r["confusion"]["classes"] == five and "meeting_room" in r["per_class_recall"]
    # novelty relative to the trained classes: meeting rooms are known now, printer areas still novel
    assert r["counts"]["known"] == int((on3 & (ds.is_known | (ds.codes == "MR"))).sum())
    assert r["counts"]["novel"] == int((on3 & (ds.codes == "PT")).sum())
    assert r["model"]["name"] == "m5"
    # adaptation: two labelled rooms of floor 3, from the trained weights
    ma = tmp_path / "ma.dgsm"
    rooms = ["3-1PO-1", "3-CR-1"]
    assert main(["train", "--dataset", str(path), "--init", str(m5), "--floors", "3", "--rooms", *rooms,
                 "--epochs", "2", "--out", str(ma)]) == 0
    am = json.loads((tmp_path / "ma.dgsm.meta.json").read_text())
    assert am["adaptation"]["init"] == str(m5) and am["adaptation"]["method"] == "map_em"
    assert am["n_train"] == int((on3 & np.isin(ds.room_ids, rooms)).sum()) and am["class_names"] == five
    assert am["novelty_threshold"] == meta["novelty_threshold"]
    g = ds.cells[on3 & (ds.codes == "1PO")]
    assert not np.allclose(DGSM.load(ma).score_samples(g), DGSM.load(m5).score_samples(g))
    # class_prior: the class sub-SPNs stay, only the class weights move, and they move to the MAP
    # optimum of fit_class_offsets, which no worse than the trained weights (offsets 0) on the rooms
    mc = tmp_path / "mc.dgsm"
    assert main(["train", "--dataset", str(path), "--init", str(m5), "--floors", "3", "--rooms", *rooms,
                 "--adapt", "class_prior", "--out", str(mc)]) == 0
    cm = json.loads((tmp_path / "mc.dgsm.meta.json").read_text())
    offsets = cm["adaptation"]["class_offsets"]
    assert cm["adaptation"]["method"] == "class_prior" and sorted(offsets) == sorted(five)
    trained, adapted_c = DGSM.load(m5), DGSM.load(mc)
    for a, b in zip(adapted_c.spns_, trained.spns_):
        np.testing.assert_array_equal(a.log_weights.detach().numpy(), b.log_weights.detach().numpy())
    shift = np.log(adapted_c.class_prior_) - np.log(trained.class_prior_)
    names = [five[int(c)] for c in trained.classes_]
    np.testing.assert_allclose(shift - shift.mean(), [offsets[n] for n in names] - np.mean(list(offsets.values())),
                               atol=2e-3)
    from dashkb.tbox.dataset import with_classes

    d5 = with_classes(ds, five)
    sel = on3 & np.isin(ds.room_ids, rooms)
    y = np.searchsorted(trained.classes_, d5.labels[sel])
    t = meta["temperature"]

    def balanced_cll(m):
        lp = m.predict_log_proba(ds.cells[sel], temperature=t)[np.arange(y.size), y]
        return np.mean([lp[y == c].mean() for c in np.unique(y)])

    assert balanced_cll(adapted_c) >= balanced_cll(trained) - 1e-9
    # root_weights: only the class roots' weights may move (the rest of each sub-SPN and the class
    # weights stay; this small recipe's roots have one child each, so they stay too: the roots
    # that move are tested in test_adaptation), the file round-trips, the rooms' CLL is no worse
    mr = tmp_path / "mr.dgsm"
    assert main(["train", "--dataset", str(path), "--init", str(m5), "--floors", "3", "--rooms", *rooms,
                 "--adapt", "root_weights", "--out", str(mr)]) == 0
    rm = json.loads((tmp_path / "mr.dgsm.meta.json").read_text())
    assert rm["adaptation"]["method"] == "root_weights" and sorted(rm["adaptation"]["root_kl_nats"]) == sorted(five)
    adapted_r = DGSM.load(mr)
    np.testing.assert_array_equal(adapted_r.class_prior_, trained.class_prior_)
    for a, b in zip(adapted_r.spns_, trained.spns_):
        s = b.structure
        off = s.weight_offsets()
        root = np.zeros(s.n_weights, bool)
        root[off[s.root]:off[s.root + 1]] = True
        wa, wb = a.log_weights.detach().numpy(), b.log_weights.detach().numpy()
        np.testing.assert_array_equal(wa[~root], wb[~root])
        assert abs(np.exp(wa[root].astype(np.float64)).sum() - 1.0) < 1e-4
    assert balanced_cll(adapted_r) >= balanced_cll(trained) - 1e-6
    # all_weights: every sum may move, the rooms' CLL rises (a weak prior), the fit is recorded
    mw = tmp_path / "mw.dgsm"
    assert main(["train", "--dataset", str(path), "--init", str(m5), "--floors", "3", "--rooms", *rooms,
                 "--adapt", "all_weights", "--prior-strength", "0.1", "--epochs", "5", "--out", str(mw)]) == 0
    wm = json.loads((tmp_path / "mw.dgsm.meta.json").read_text())["adaptation"]
    assert wm["method"] == "all_weights" and wm["epochs"] == 5 and 1 <= wm["iterations"] <= 5
    assert wm["objective_end"] < wm["objective_start"] and sorted(wm["kl_nats"]) == sorted(five)
    adapted_w = DGSM.load(mw)
    np.testing.assert_array_equal(adapted_w.class_prior_, trained.class_prior_)
    assert balanced_cll(adapted_w) > balanced_cll(trained)
    # semi_em: the other places of floor 3 are its unlabelled places; with them the fit differs
    # from map_em's on the same rooms and rounds
    ms = tmp_path / "ms.dgsm"
    assert main(["train", "--dataset", str(path), "--init", str(m5), "--floors", "3", "--rooms", *rooms,
                 "--adapt", "semi_em", "--epochs", "2", "--unlabelled-weight", "0.5", "--out", str(ms)]) == 0
    sm = json.loads((tmp_path / "ms.dgsm.meta.json").read_text())["adaptation"]
    assert sm["method"] == "semi_em" and sm["unlabelled_weight"] == 0.5 and 1 <= sm["rounds"] <= 2
    assert sm["n_unlabelled"] == int((on3 & ~np.isin(ds.room_ids, rooms)).sum()) > 0
    assert sum(sm["unlabelled_mass"].values()) == pytest.approx(sm["n_unlabelled"], rel=1e-3)
    assert not np.allclose(DGSM.load(ms).score_samples(g), DGSM.load(ma).score_samples(g))
    assert main(["train", "--dataset", str(path), "--init", str(m5), "--floors", "3", "--adapt", "semi_em",
                 "--out", str(ms)]) == 2
    assert "--rooms" in capsys.readouterr().err
    assert main(["train", "--dataset", str(path), "--init", str(m5), "--rooms", "9-XX-1", "--out", str(ma)]) == 2
    assert "9-XX-1" in capsys.readouterr().err
