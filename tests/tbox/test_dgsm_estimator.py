"""The DGSM as a scikit-learn estimator: parameters, clone, model selection."""

import sys
from pathlib import Path

import numpy as np
import pytest
from sklearn.base import clone, is_classifier
from sklearn.model_selection import GridSearchCV

from dashkb.tbox.dgsm import DGSM

sys.path.insert(0, str(Path(__file__).parent))
from test_dgsm import synthetic_grids  # noqa: E402

TINY = dict(n_view_components=2, view_mixtures=2, place_decomps=1, place_subsets=2, place_mixtures=2,
            max_epochs=3, batch_size=64, random_state=0, grid_shape=(8, 7))


def small_grids(n_per_class, rng):
    """The test_dgsm place shapes on a coarse (8, 7) polar grid (every 7th angle, 3rd ring)."""
    x, y = synthetic_grids(n_per_class, rng)
    return np.ascontiguousarray(x[:, ::7, ::3]), y


pytestmark = pytest.mark.usefixtures("one_thread")


def test_params_are_the_constructor_arguments():
    m = DGSM(**TINY)
    assert is_classifier(m)
    assert set(m.get_params()) == set(DGSM._get_param_names())   # what clone rebuilds from
    assert m.set_params(max_epochs=5, tol=0.1) is m
    assert (m.max_epochs, m.tol) == (5, 0.1)
    with pytest.raises(ValueError, match="no_such"):
        m.set_params(no_such=1)


def test_clone_is_unfitted_with_the_same_params():
    rng = np.random.default_rng(3)
    x, y = small_grids(6, rng)
    m = DGSM(**TINY).fit(x, y)
    c = clone(m)
    assert c is not m and c.get_params() == m.get_params()
    assert not hasattr(c, "classes_") and hasattr(m, "classes_")
    # the clone trains to the same model (same seed, same data)
    np.testing.assert_array_equal(c.fit(x, y).score_samples(x), m.score_samples(x))


def test_grid_search_over_one_hyper_parameter():
    rng = np.random.default_rng(0)
    x, y = small_grids(12, rng)
    search = GridSearchCV(DGSM(**TINY), {"n_view_components": [1, 2]}, cv=2, error_score="raise")
    search.fit(x, y)
    scores = search.cv_results_["mean_test_score"]
    assert len(scores) == 2 and np.isfinite(scores).all()
    assert search.best_params_["n_view_components"] in (1, 2)
    assert search.best_estimator_.n_view_components == search.best_params_["n_view_components"]
    # the refitted model is a real classifier of the three place shapes (chance is 1/3)
    xt, yt = small_grids(10, np.random.default_rng(1))
    assert search.score(xt, yt) > 0.6
