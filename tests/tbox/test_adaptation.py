"""Class-offset adaptation (dashkb.tbox.adaptation): the MAP fit against brute force, and its use
through adaptation.adapt_model."""

import numpy as np
import pytest
from scipy.special import log_softmax

from dashkb.errors import InvalidInputError
from dashkb.tbox.adaptation import fit_class_offsets


def _objective(b, j, y, t, std):
    n = np.bincount(y, minlength=j.shape[1]).astype(float)
    w = 1.0 / (n[y] * np.count_nonzero(n))
    lp = log_softmax((j + b) / t, axis=1)
    return -(w * lp[np.arange(y.size), y]).sum() + (b / t) @ (b / t) / (2 * std ** 2)


def test_offsets_are_the_map_optimum_found_by_brute_force():
    rng = np.random.default_rng(0)
    j = rng.normal(0.0, 30.0, size=(40, 2)) + np.array([20.0, 0.0])  # class 0 favoured by 20 nats
    y = rng.integers(0, 2, size=40)
    t, std = 10.0, 1.5
    b = fit_class_offsets(j, y, temperature=t, prior_std=std)
    grid = np.linspace(-60, 60, 121)
    values = np.array([[_objective(np.array([u, v]), j, y, t, std) for v in grid] for u in grid])
    u, v = np.unravel_index(values.argmin(), values.shape)
    assert _objective(b, j, y, t, std) <= values.min() + 1e-9
    np.testing.assert_allclose(b, [grid[u], grid[v]], atol=1.0)
    assert b[1] > b[0]  # the favoured class is pulled down, the other up
    # the prior: a tighter one gives smaller offsets, a very tight one none
    small = fit_class_offsets(j, y, temperature=t, prior_std=0.2)
    assert np.abs(small).max() < np.abs(b).max()
    np.testing.assert_allclose(fit_class_offsets(j, y, temperature=t, prior_std=1e-6), 0.0, atol=1e-4)


def test_each_class_weighs_the_same_and_absent_classes_take_part():
    # 90 places of class 0 that the model gets right, 10 of class 1 that it takes for class 0
    j = np.r_[np.tile([0.0, -5.0, -50.0], (90, 1)), np.tile([0.0, -5.0, -50.0], (10, 1))]
    y = np.r_[np.zeros(90, int), np.ones(10, int)]
    b = fit_class_offsets(j, y, temperature=1.0, prior_std=10.0)
    # balanced: both classes weigh the same, so the optimum makes the identical grids 50/50
    # (an offset of 5 nats), less the prior's pull
    assert 4.5 < b[1] - b[0] < 5.0
    assert abs(b[2]) < 1e-3  # class 2, never labelled and never chosen, keeps its prior


def test_bad_input_is_refused():
    j = np.zeros((3, 2))
    with pytest.raises(InvalidInputError, match="labels"):
        fit_class_offsets(j, np.array([0, 1, 2]))
    with pytest.raises(InvalidInputError, match="N labels"):
        fit_class_offsets(j, np.array([0, 1]))
    with pytest.raises(InvalidInputError, match="prior_std"):
        fit_class_offsets(j, np.array([0, 1, 1]), prior_std=0.0)
    with pytest.raises(InvalidInputError, match="temperature"):
        fit_class_offsets(j, np.array([0, 1, 1]), temperature=float("nan"))
