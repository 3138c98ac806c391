"""SVM and one-class SVM baselines: grid search on the test set, known answers on small problems."""

import numpy as np
import pytest

from dashkb.errors import InvalidInputError
from dashkb.tbox.baselines import OneClassSVMNovelty, SVMBaseline
from dashkb.tbox.metrics import class_accuracy, confusion_matrix, roc_auc


def blobs(n_per_class: int, centres, scale: float, rng) -> tuple[np.ndarray, np.ndarray]:
    x = np.concatenate([rng.normal(c, scale, size=(n_per_class, len(c))) for c in centres])
    y = np.repeat(np.arange(len(centres)), n_per_class)
    return x, y


def test_svm_grid_search_on_test_picks_the_best_point_and_beats_chance():
    rng = np.random.default_rng(1)
    centres = [(0, 0, 0, 0), (3, 0, 0, 0), (0, 3, 0, 0)]
    # features on very different scales: the scaler must handle them
    xtr, ytr = blobs(30, centres, 1.0, rng)
    xte, yte = blobs(30, centres, 1.0, rng)
    xtr[:, 1] *= 1000.0
    xte[:, 1] *= 1000.0
    svm = SVMBaseline()
    r = svm.fit_grid_search_on_test(xtr, ytr, xte, yte, Cs=[0.01, 1.0, 100.0], gammas=[0.01, 1.0, 100.0])
    assert len(r.grid) == 9
    scores = [g["score"] for g in r.grid]
    assert r.score == max(scores)
    first_best = r.grid[int(np.argmax(scores))]
    assert r.params == {"C": first_best["C"], "gamma": first_best["gamma"]}
    assert (svm.C, svm.gamma) == (r.params["C"], r.params["gamma"])
    assert r.score > 0.8 > 1 / 3  # separable blobs: far above chance
    # the kept model is the best one: its accuracy is the reported score
    pred = svm.predict(xte)
    assert class_accuracy(confusion_matrix(yte, pred, 3)) == pytest.approx(r.score)
    # a huge gamma over-fits (each training point its own bump): worse than the best
    assert min(scores) < r.score


def test_svm_fit_predict_and_errors():
    rng = np.random.default_rng(0)
    x, y = blobs(20, [(0, 0), (4, 4)], 0.5, rng)
    svm = SVMBaseline(C=1.0, gamma=1.0).fit(x, y)
    assert (svm.predict(x) == y).mean() == 1.0
    with pytest.raises(InvalidInputError, match="not fitted"):
        SVMBaseline().predict(x)
    with pytest.raises(InvalidInputError, match="2 classes"):
        SVMBaseline().fit(x, np.zeros(len(x), int))
    with pytest.raises(InvalidInputError, match="not training classes"):
        SVMBaseline().fit_grid_search_on_test(x, y, x, y + 5, Cs=[1.0], gammas=[1.0])
    with pytest.raises(InvalidInputError, match="features"):
        svm.predict(x[:, :1])


def test_one_class_svm_grid_search_on_test_auc():
    rng = np.random.default_rng(2)
    known_train, _ = blobs(60, [(0, 0, 0)], 1.0, rng)
    known_test, _ = blobs(40, [(0, 0, 0)], 1.0, rng)
    novel_test, _ = blobs(40, [(4, 4, 4)], 1.0, rng)
    xt = np.r_[known_test, novel_test]
    is_known = np.r_[np.ones(40, bool), np.zeros(40, bool)]
    oc = OneClassSVMNovelty()
    r = oc.fit_grid_search_on_test(known_train, xt, is_known, nus=[0.05, 0.5], gammas=[0.1, 1.0])
    assert len(r.grid) == 4 and r.score == max(g["score"] for g in r.grid)
    assert r.score > 0.95
    assert roc_auc(oc.score_samples(xt), is_known) == pytest.approx(r.score)
    assert (oc.nu, oc.gamma) == (r.params["nu"], r.params["gamma"])
    with pytest.raises(InvalidInputError, match="known and novel"):
        oc.fit_grid_search_on_test(known_train, xt, np.ones(80, bool), nus=[0.1], gammas=[1.0])
    with pytest.raises(InvalidInputError, match="nus"):
        oc.fit_grid_search_on_test(known_train, xt, is_known, nus=[1.5], gammas=[1.0])
