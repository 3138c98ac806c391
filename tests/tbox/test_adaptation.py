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


# -- root weights -----------------------------------------------------------------------------

def _root_objective(u, s, v, lw0, lp, y, t, a):
    """fit_root_weights' objective for two classes of two children, written out by hand (the
    test's own copy), at every (u, s) of two grids: the logit of child 1 against child 0 in
    class 0 (u) and class 1 (s). Returns (len(u), len(s))."""
    from scipy.special import logsumexp

    lw = [np.log(np.stack([1.0 / (1.0 + np.exp(g)), 1.0 / (1.0 + np.exp(-g))], axis=1)) for g in (u, s)]  # (G, 2)
    ll = [logsumexp(lw[c][:, None, :] + v[c][None], axis=2) for c in range(2)]     # (G, N)
    z0 = ll[0][:, None, :] + lp[0]
    z1 = ll[1][None, :, :] + lp[1]
    z = np.stack(np.broadcast_arrays(z0, z1), axis=-1) / t                          # (G, G, N, 2)
    logp = z - logsumexp(z, axis=-1, keepdims=True)
    n = np.bincount(y, minlength=2).astype(float)
    wi = 1.0 / (n[y] * np.count_nonzero(n))
    cll = (wi * logp[:, :, np.arange(y.size), y]).sum(axis=-1)
    kl = [(np.exp(lw0[c])[None] * (lw0[c][None] - lw[c])).sum(axis=1) for c in range(2)]   # (G,)
    return -(cll - a[0] / y.size * kl[0][:, None] - a[1] / y.size * kl[1][None, :])


def test_root_weights_are_the_map_optimum_found_by_brute_force():
    from dashkb.tbox.adaptation import fit_root_weights

    rng = np.random.default_rng(3)
    # two classes, two children each: one free logit per class, searched on a grid
    v = [rng.normal(0.0, 3.0, size=(10, 2)), rng.normal(0.0, 3.0, size=(10, 2))]
    y = np.r_[np.zeros(5, int), np.ones(5, int)]
    v[1][y == 1, 0] += 4.0   # class 1's places favour its child 0 ...
    v[0][y == 1, 1] += 6.0   # ... and class 0's child 1 explains them too: class 0 should drop it
    lw0 = [np.log([0.5, 0.5]), np.log([0.3, 0.7])]
    lp, t, a = np.log([0.5, 0.5]), 2.0, np.array([1.0, 1.0])
    new = fit_root_weights(v, lw0, lp, y, temperature=t, prior_strength=a)
    for w in new:
        assert abs(np.exp(w).sum() - 1.0) < 1e-9
    grid = np.linspace(-8, 8, 321)
    vals = _root_objective(grid, grid, v, lw0, lp, y, t, a)
    u, s = np.unravel_index(vals.argmin(), vals.shape)
    got = _root_objective(np.array([new[0][1] - new[0][0]]), np.array([new[1][1] - new[1][0]]), v, lw0, lp, y, t, a)
    assert got[0, 0] <= vals.min() + 1e-9
    assert 0 < u < grid.size - 1 and 0 < s < grid.size - 1     # an inner optimum
    np.testing.assert_allclose([new[0][1] - new[0][0], new[1][1] - new[1][0]], [grid[u], grid[s]], atol=0.15)
    assert new[0][1] - new[0][0] < lw0[0][1] - lw0[0][0]      # class 0 gives up the child that explains class 1
    assert new[1][0] - new[1][1] > lw0[1][0] - lw0[1][1]      # class 1 moves to the child its places favour
    # a prior worth very many places keeps the trained weights
    stiff = fit_root_weights(v, lw0, lp, y, temperature=t, prior_strength=1e7)
    for w, w0 in zip(stiff, lw0):
        np.testing.assert_allclose(w, w0, atol=1e-4)


def test_root_children_values_give_the_class_likelihoods(one_thread):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_dgsm_estimator import TINY, small_grids

    from dashkb.tbox.adaptation import fit_root_weights, root_children_values
    from dashkb.tbox.dgsm import DGSM
    from scipy.special import logsumexp

    rng = np.random.default_rng(0)
    x, y = small_grids(10, rng)
    model = DGSM(**TINY).fit(x, y)
    vals = root_children_values(model, x[:20])
    ll = model.class_log_likelihood(x[:20])
    for k, spn in enumerate(model.spns_):
        s = spn.structure
        off = s.weight_offsets()
        lw = spn.log_weights.detach().double().numpy()[off[s.root]:off[s.root + 1]]
        assert vals[k].shape == (20, s.children(s.root).size)
        np.testing.assert_allclose(logsumexp(lw[None] + vals[k], axis=1), ll[:, k], rtol=1e-5, atol=1e-3)
    # adapting in place: only the roots' weights move, they stay normalised, and the labelled
    # places' class-balanced conditional log-likelihood (the objective, prior aside) rises
    from dashkb.tbox.adaptation import _adapt_root_weights
    from dashkb.tbox.models import copy_model

    xb, yb = small_grids(4, np.random.default_rng(5))
    t = 5.0

    def balanced_cll(m):
        lp = m.predict_log_proba(xb, temperature=t)[np.arange(yb.size), np.searchsorted(m.classes_, yb)]
        return np.mean([lp[yb == c].mean() for c in np.unique(yb)])

    adapted = copy_model(model)
    kl = _adapt_root_weights(adapted, xb, yb, temperature=t, prior_strength=0.1)
    assert balanced_cll(adapted) > balanced_cll(model) and max(kl.values()) > 1e-3
    for a, b in zip(adapted.spns_, model.spns_):
        s = b.structure
        off = s.weight_offsets()
        root = np.zeros(s.n_weights, bool)
        root[off[s.root]:off[s.root + 1]] = True
        wa, wb = a.log_weights.detach().double().numpy(), b.log_weights.detach().double().numpy()
        np.testing.assert_array_equal(wa[~root], wb[~root])
        assert abs(np.exp(wa[root]).sum() - 1.0) < 1e-5
    with pytest.raises(InvalidInputError, match="labels"):
        fit_root_weights(vals, [np.zeros(v_.shape[1]) for v_ in vals], np.log(model.class_prior_), np.full(20, 9))
    with pytest.raises(InvalidInputError, match="prior_strength"):
        fit_root_weights(vals, [np.zeros(v_.shape[1]) for v_ in vals], np.log(model.class_prior_),
                         np.zeros(20, int), prior_strength=-1.0)


def _tiny_model():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_dgsm_estimator import TINY, small_grids

    from dashkb.tbox.dgsm import DGSM

    x, y = small_grids(10, np.random.default_rng(0))
    return DGSM(**TINY).fit(x, y), small_grids


def _brute_all_weights_objective(model, theta, xb, yb, t, a):
    """The all_weights objective by hand: the weights set on a copy (per-sum log-softmax in numpy),
    the class likelihoods from the model's own inference, the balanced CLL and the Dirichlet
    cross-entropy of each sum."""
    import torch
    from scipy.special import logsumexp

    from dashkb.tbox.models import copy_model

    m = copy_model(model)
    cuts = np.cumsum([0] + [s.log_weights.numel() for s in model.spns_])
    prior = 0.0
    for c, spn in enumerate(m.spns_):
        th = theta[cuts[c]:cuts[c + 1]]
        seg = spn.structure.weight_sum_ids()
        lw = th.copy()
        for s_ in np.unique(seg):
            lw[seg == s_] = th[seg == s_] - logsumexp(th[seg == s_])
        w0 = np.exp(model.spns_[c].log_weights.detach().double().numpy())
        prior -= a[c] / yb.size * (w0 * lw).sum()
        with torch.no_grad():
            spn.set_log_weights(torch.as_tensor(lw))
    lp = m.predict_log_proba(xb, temperature=t)[np.arange(yb.size), np.searchsorted(m.classes_, yb)]
    return -np.mean([lp[yb == c].mean() for c in np.unique(yb)]) + prior


def test_all_weights_objective_and_gradient_against_brute_force(one_thread):
    from dashkb.tbox.adaptation import all_weights_objective

    model, small_grids = _tiny_model()
    xb, yb = small_grids(3, np.random.default_rng(7))
    t = 4.0
    rng = np.random.default_rng(1)
    theta = np.concatenate([s.log_weights.detach().double().numpy() for s in model.spns_])
    theta = theta + rng.normal(0, 0.3, theta.size)
    a = np.bincount(np.searchsorted(model.classes_, yb), minlength=len(model.classes_)).astype(float)
    f, g = all_weights_objective(model, xb, yb, theta, temperature=t, prior_strength=None)   # a: places per class
    assert f == pytest.approx(_brute_all_weights_objective(model, theta, xb, yb, t, a), rel=1e-4)
    # the gradient against central differences along random directions (float32 network)
    for _ in range(3):
        d = rng.normal(0, 1, theta.size)
        d /= np.linalg.norm(d)
        eps = 1e-2
        fp = all_weights_objective(model, xb, yb, theta + eps * d, temperature=t, prior_strength=None)[0]
        fm = all_weights_objective(model, xb, yb, theta - eps * d, temperature=t, prior_strength=None)[0]
        assert g @ d == pytest.approx((fp - fm) / (2 * eps), rel=2e-2, abs=1e-4)
    # without a prior the value is the balanced conditional log-likelihood alone
    f0, _ = all_weights_objective(model, xb, yb, theta, temperature=t, prior_strength=0.0)
    assert f0 == pytest.approx(_brute_all_weights_objective(model, theta, xb, yb, t, 0 * a), rel=1e-4)


def test_fit_all_weights_raises_the_labelled_cll_and_a_stiff_prior_keeps_the_model(one_thread):
    from dashkb.tbox.adaptation import fit_all_weights
    from dashkb.tbox.models import copy_model

    model, small_grids = _tiny_model()
    xb, yb = small_grids(3, np.random.default_rng(7))
    t = 4.0

    def balanced_cll(m):
        lp = m.predict_log_proba(xb, temperature=t)[np.arange(yb.size), np.searchsorted(m.classes_, yb)]
        return np.mean([lp[yb == c].mean() for c in np.unique(yb)])

    free = copy_model(model)
    r = fit_all_weights(free, xb, yb, temperature=t, prior_strength=0.0, max_iter=20)
    assert r["objective_end"] < r["objective_start"] and r["iterations"] >= 1
    assert balanced_cll(free) > balanced_cll(model) + 0.05
    assert min(r["kl_nats"].values()) >= 0 and max(r["kl_nats"].values()) > 1e-3
    for spn in free.spns_:                 # every sum stays normalised
        w = np.exp(spn.log_weights.detach().double().numpy())
        seg = spn.structure.weight_sum_ids()
        np.testing.assert_allclose(np.bincount(np.searchsorted(np.unique(seg), seg), weights=w), 1.0, atol=1e-5)
    np.testing.assert_array_equal(free.class_prior_, model.class_prior_)
    # a prior worth very many places keeps the trained weights
    stiff = copy_model(model)
    fit_all_weights(stiff, xb, yb, temperature=t, prior_strength=1e7, max_iter=20)
    for a_, b_ in zip(stiff.spns_, model.spns_):
        np.testing.assert_allclose(np.exp(a_.log_weights.detach().numpy()), np.exp(b_.log_weights.detach().numpy()),
                                   atol=1e-4)
    with pytest.raises(InvalidInputError, match="labels"):
        fit_all_weights(copy_model(model), xb, np.full(yb.size, 99))
    with pytest.raises(InvalidInputError, match="prior_strength"):
        fit_all_weights(copy_model(model), xb, yb, prior_strength=-1.0)
    with pytest.raises(InvalidInputError, match="max_iter"):
        fit_all_weights(copy_model(model), xb, yb, max_iter=0)


# -- semi-supervised EM -------------------------------------------------------------------------

def test_semi_em_one_round_is_the_em_step_by_hand(one_thread):
    """One round of fit_semi_em against the step computed sample by sample: the unlabelled
    grids' posteriors at T, then per class normalise(a_k w0_k + the labelled grids' hard-EM
    counts + lambda sum_i g_ik counts(u_i)), a_k = n_k + lambda sum_i g_ik."""
    import torch

    from dashkb.tbox.adaptation import fit_semi_em
    from dashkb.tbox.models import copy_model

    model, small_grids = _tiny_model()
    model.tol = 0.0
    xb, yb = small_grids(2, np.random.default_rng(7))
    xu, _ = small_grids(3, np.random.default_rng(8))
    t, lam = 4.0, 0.5
    g = model.predict_proba(xu, temperature=t)
    cu, _ = model._cells(xu)
    xu_t, mu_t = model._evidence(cu, None)
    cb, _ = model._cells(xb)
    xb_t, mb_t = model._evidence(cb, None)
    yi = np.searchsorted(model.classes_, yb)
    want = []
    for k, spn in enumerate(model.spns_):
        w0 = np.exp(spn.log_weights.detach().double().numpy())
        a = (yi == k).sum() + lam * g[:, k].sum()
        c = a * w0
        for i in np.flatnonzero(yi == k):                  # labelled: their own class only, weight 1
            c = c + spn.hard_em_counts(xb_t[i:i + 1], mb_t[i:i + 1])[0].numpy()
        for i in range(cu.shape[0]):
            c = c + lam * g[i, k] * spn.hard_em_counts(xu_t[i:i + 1], mu_t[i:i + 1])[0].numpy()
        want.append(spn.weights_from_counts(torch.as_tensor(c)).double().numpy())
    got = copy_model(model)
    r = fit_semi_em(got, xb, yb, xu, temperature=t, unlabelled_weight=lam, rounds=1)
    assert r["rounds"] == 1
    for k, spn in enumerate(got.spns_):
        np.testing.assert_allclose(np.exp(spn.log_weights.detach().double().numpy()), np.exp(want[k]), atol=2e-4)
        assert r["prior_strength"][k] == pytest.approx((yi == k).sum() + lam * g[:, k].sum())
    # the posteriors were those of the step's start: the adapted model gives other ones
    assert not np.allclose(got.predict_proba(xu, temperature=t), g, atol=1e-6)
    np.testing.assert_array_equal(got.class_prior_, model.class_prior_)


def test_semi_em_without_unlabelled_weight_is_map_em_and_labels_stay_fixed(one_thread):
    from dashkb.tbox.adaptation import fit_semi_em
    from dashkb.tbox.models import copy_model

    model, small_grids = _tiny_model()
    model.tol = 0.0
    xb, yb = small_grids(2, np.random.default_rng(7))
    xu, _ = small_grids(3, np.random.default_rng(8))
    ref = copy_model(model).adapt(xb, yb, method="map_em", epochs=3)
    semi = copy_model(model)
    fit_semi_em(semi, xb, yb, xu, temperature=4.0, unlabelled_weight=0.0, rounds=3)
    for a_, b_ in zip(semi.spns_, ref.spns_):
        np.testing.assert_allclose(a_.log_weights.detach().numpy(), b_.log_weights.detach().numpy(), atol=1e-6)
    # every unlabelled grid below the novelty threshold: none takes part, which is map_em again
    gated = copy_model(model)
    r = fit_semi_em(gated, xb, yb, xu, temperature=4.0, unlabelled_weight=0.5, rounds=3, novelty_threshold=np.inf)
    assert r["n_novel"] == len(xu) and sum(r["unlabelled_mass"].values()) == 0.0
    for a_, b_ in zip(gated.spns_, ref.spns_):
        np.testing.assert_allclose(a_.log_weights.detach().numpy(), b_.log_weights.detach().numpy(), atol=1e-6)
    low = model.score_samples(xu) < np.median(model.score_samples(xu))
    r = fit_semi_em(copy_model(model), xb, yb, xu, temperature=4.0, unlabelled_weight=0.5, rounds=1,
                    novelty_threshold=float(np.median(model.score_samples(xu))))
    assert r["n_novel"] == int(low.sum())
    # the labelled grids count for their given class whatever the model thinks: flipping the
    # labels of the labelled grids changes the fit, while the unlabelled ones are weighed by posterior
    flipped = copy_model(model)
    fit_semi_em(flipped, xb, yb[::-1].copy(), xu, temperature=4.0, unlabelled_weight=0.5, rounds=1)
    same = copy_model(model)
    fit_semi_em(same, xb, yb, xu, temperature=4.0, unlabelled_weight=0.5, rounds=1)
    assert any(not np.allclose(a_.log_weights.detach().numpy(), b_.log_weights.detach().numpy())
               for a_, b_ in zip(flipped.spns_, same.spns_))
    with pytest.raises(InvalidInputError, match="unlabelled_weight"):
        fit_semi_em(copy_model(model), xb, yb, xu, unlabelled_weight=-1.0)
    with pytest.raises(InvalidInputError, match="rounds"):
        fit_semi_em(copy_model(model), xb, yb, xu, rounds=0)
    with pytest.raises(InvalidInputError, match="unlabelled"):
        fit_semi_em(copy_model(model), xb, yb, xu[:, :3])
    with pytest.raises(InvalidInputError, match="labels"):
        fit_semi_em(copy_model(model), xb, np.full(yb.size, 99), xu)


def test_semi_em_refuses_a_bad_prior_strength(one_thread):
    from dashkb.tbox.adaptation import fit_semi_em
    from dashkb.tbox.models import copy_model

    model, small_grids = _tiny_model()
    xb, yb = small_grids(1, np.random.default_rng(7))
    with pytest.raises(InvalidInputError, match="prior_strength"):
        fit_semi_em(copy_model(model), xb, yb, xb[:0], prior_strength=0.0)
    # no unlabelled grid at all: the labelled ones alone, by map_em's update
    r = fit_semi_em(copy_model(model), xb, yb, xb[:0], rounds=2)
    assert r["rounds"] == 2 and r["n_novel"] == 0 and sum(r["unlabelled_mass"].values()) == 0.0
