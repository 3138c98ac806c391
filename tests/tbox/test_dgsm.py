"""The DGSM estimator on small synthetic polar-like grids (reduced hyper-parameters, fast)."""

import sys

import numpy as np
import pytest
import torch

from dashkb.errors import FileFormatError, InvalidInputError
from dashkb.tbox.dgsm import DGSM, N_ANGLES, N_RINGS, view_cells
from dashkb.tbox.engine import compile_spn

FREE, OCC, UNK = 0, 1, 2


pytestmark = pytest.mark.usefixtures("one_thread")


def _ring_edges():
    widths = 0.04 * 1.15 ** np.arange(N_RINGS)
    return 0.3 + np.concatenate([[0.0], np.cumsum(widths)])      # 22 edges, last ~5.05 m


def _grid_from_ranges(r):
    """Polar grid from the range [m] of the first wall along each angular column's centre."""
    edges = _ring_edges()
    g = np.full((N_ANGLES, N_RINGS), UNK, dtype=np.int64)
    for j, rj in enumerate(r):
        g[j, edges[1:] <= rj] = FREE
        hit = (edges[:-1] <= rj) & (rj < edges[1:])
        g[j, hit] = OCC
    return g


def synthetic_grids(n_per_class, rng, noise=0.03, small=(2.4, 3.4), large=(6.0, 9.0)):
    """Three place classes seen from the robot: corridor, small room, large room (sides [m])."""
    theta = np.arange(N_ANGLES) * 2 * np.pi / N_ANGLES
    grids, labels = [], []
    for label in range(3):
        for _ in range(n_per_class):
            # corridors run along the robot's heading (it drives along them); rooms turn freely
            phi = rng.normal(0, 0.2) if label == 0 else rng.uniform(0, 2 * np.pi)
            c, s = np.cos(theta - phi), np.sin(theta - phi)
            with np.errstate(divide="ignore"):
                if label == 0:      # corridor: two parallel walls
                    a, b = rng.uniform(0.6, 1.2, size=2)
                    r = np.where(s > 1e-9, a / s, np.where(s < -1e-9, b / -s, np.inf))
                else:               # rectangular room, robot inside
                    w, h = (rng.uniform(*small, 2) if label == 1 else rng.uniform(*large, 2))
                    x0, y0 = rng.uniform(0.25, 0.75) * w, rng.uniform(0.25, 0.75) * h
                    rx = np.where(c > 1e-9, (w - x0) / c, np.where(c < -1e-9, x0 / -c, np.inf))
                    ry = np.where(s > 1e-9, (h - y0) / s, np.where(s < -1e-9, y0 / -s, np.inf))
                    r = np.minimum(rx, ry)
            g = _grid_from_ranges(r)
            flip = rng.random(g.shape) < noise
            g[flip] = (g[flip] + rng.integers(1, 3, size=flip.sum())) % 3
            grids.append(g)
            labels.append(label)
    return np.asarray(grids), np.asarray(labels)


# the authors' start count and score (the recipe these tests were written for; the default
# recipe is tested below)
SMALL = dict(n_view_components=4, view_mixtures=2, place_decomps=2, place_subsets=4,
             place_mixtures=2, max_epochs=8, batch_size=64, random_state=0, pseudo_count=20.0,
             score_unknown="state")


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    train = synthetic_grids(40, rng)
    test = synthetic_grids(20, rng)
    return train, test


@pytest.fixture(scope="module")
def model(data):
    (xtr, ytr), _ = data
    return DGSM(**SMALL).fit(xtr, ytr)


def test_fit_sets_learned_attributes(model, data):
    (xtr, ytr), _ = data
    assert model.classes_.tolist() == [0, 1, 2]
    np.testing.assert_allclose(model.class_prior_, [1 / 3] * 3)
    assert len(model.spns_) == 3 and len(model.structure_seeds_) == 3
    assert model.n_weights_ == [s.n_weights for s in model.spns_]
    for r in model.fit_results_:
        assert r.objective[-1] > r.objective[0]        # hard EM raised the likelihood
    assert DGSM().get_params()["n_view_components"] == 14
    assert "place_mixtures=5" in repr(DGSM())


def test_classifies_above_chance(model, data):
    _, (xte, yte) = data
    pred = model.predict(xte)
    acc = np.mean([np.mean(pred[yte == c] == c) for c in range(3)])
    assert acc > 0.8, acc                               # chance is 1/3
    p = model.predict_proba(xte)
    np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-9)
    assert (model.classes_[p.argmax(axis=1)] == pred).all()


def test_missing_cells_are_marginalised(model, data):
    _, (xte, _) = data
    all_missing = np.ones(xte[:4].shape, bool)
    # nothing observed: p(x) = 1 and the posterior is the prior
    np.testing.assert_allclose(model.score_samples(xte[:4], all_missing), 0.0, atol=1e-4)
    np.testing.assert_allclose(model.predict_proba(xte[:4], all_missing), [model.class_prior_] * 4, atol=1e-4)
    # marginalising a view: log p(x_observed) >= log p(x) (a marginal is a sum over more states)
    mask = np.zeros(xte.shape, bool)
    mask[:, :7] = True
    assert (model.score_samples(xte, mask) >= model.score_samples(xte) - 1e-3).all()


def test_score_samples_flags_novel_grids(model, data):
    _, (xte, _) = data
    rng = np.random.default_rng(5)
    novel = rng.integers(0, 3, size=(20,) + xte.shape[1:])
    known = model.score_samples(xte)
    assert np.median(known) > np.max(model.score_samples(novel))
    joint = model.class_log_likelihood(xte) + np.log(model.class_prior_)
    np.testing.assert_allclose(known, np.logaddexp.reduce(joint, axis=1), rtol=1e-9)


def test_completes_masked_sectors_better_than_chance(model, data):
    (xtr, _), (xte, _) = data
    rng = np.random.default_rng(6)
    mask = np.zeros(xte.shape, bool)
    for i in range(len(xte)):                            # 14 consecutive columns: 90 degrees
        cols = (rng.integers(N_ANGLES) + np.arange(14)) % N_ANGLES
        mask[i, cols] = True
    filled = model.complete(xte, mask)
    assert filled.shape == xte.shape and filled.dtype == xte.dtype
    assert (filled[~mask] == xte[~mask]).all()
    ratio = np.mean(filled[mask] == xte[mask])
    freq = np.bincount(xtr.ravel(), minlength=3) / xtr.size
    chance = float(np.sum(freq ** 2))                    # guessing from the state frequencies
    assert ratio > chance + 0.2, (ratio, chance)
    # flat cells work too
    flat = model.complete(xte[:2].reshape(2, -1), mask[:2].reshape(2, -1))
    assert (flat.reshape(2, N_ANGLES, N_RINGS) == filled[:2]).all()


def test_generate_prototypes_are_their_class(model):
    for c in model.classes_:
        g = model.generate(c)
        assert g.shape == (N_ANGLES, N_RINGS) and g.dtype == np.uint8
        assert set(np.unique(g)) <= {0, 1, 2}
        assert model.predict(g[None].astype(np.int64))[0] == c
    with pytest.raises(InvalidInputError, match="not one of the classes"):
        model.generate(7)


def test_descriptors(model, data):
    _, (xte, _) = data
    d = model.descriptors(xte[:10])
    assert d.category.shape == (10,) and d.view.shape == (10, 8)
    assert (d.view >= 0).all() and (d.view < SMALL["n_view_components"]).all()
    n_place = model.spns_[0].structure.groups["place_sums"].size
    assert d.place.shape == (10, n_place) and (d.place >= 0).all()
    # the MPE class agrees with the MPE of the whole model computed another way
    st, lw = model.to_spn()
    joint = compile_spn(st, log_weights=lw, dtype=torch.float32)
    x = np.column_stack([xte[:10].reshape(10, -1), np.zeros(10, np.int64)])
    m = np.zeros(x.shape, bool)
    m[:, -1] = True
    states, _ = joint.mpe(x, m)
    assert (model.classes_[states[:, -1].numpy()] == d.category).all()


def test_single_spn_equals_class_combination(model, data):
    _, (xte, _) = data
    st, lw = model.to_spn()
    joint = compile_spn(st, log_weights=lw, dtype=torch.float32)
    x = np.column_stack([xte.reshape(len(xte), -1), np.zeros(len(xte), np.int64)])
    m = np.zeros(x.shape, bool)
    m[:, -1] = True
    np.testing.assert_allclose(joint.log_likelihood(x, m).numpy(), model.score_samples(xte), rtol=1e-5)


@pytest.mark.parametrize("fallback", [False, True])
def test_save_load_round_trip_is_exact(model, data, tmp_path, monkeypatch, fallback):
    _, (xte, _) = data
    if fallback:   # no safetensors: torch.save of plain tensors, torch.load(weights_only=True)
        monkeypatch.setitem(sys.modules, "safetensors.torch", None)
    path = tmp_path / "model.dgsm"
    model.save(path)
    if fallback:
        assert path.read_bytes()[:2] == b"PK"
    loaded = DGSM.load(path)
    assert loaded.get_params() == model.get_params()
    assert loaded.structure_seeds_ == model.structure_seeds_
    for a, b in zip(model.spns_, loaded.spns_):
        assert torch.equal(a.log_weights, b.log_weights)
        assert a.structure.digest() == b.structure.digest()
    assert np.array_equal(loaded.score_samples(xte), model.score_samples(xte))
    mask = np.zeros(xte.shape, bool)
    mask[:, 10:24] = True
    assert np.array_equal(loaded.complete(xte, mask), model.complete(xte, mask))
    assert np.array_equal(loaded.generate(1), model.generate(1))


def test_load_rejects_other_files(tmp_path):
    p = tmp_path / "junk.dgsm"
    p.write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{\"a\": 1}        ")
    with pytest.raises(FileFormatError, match="junk.dgsm"):
        DGSM.load(p)
    with pytest.raises(FileFormatError, match="cannot read"):
        DGSM.load(tmp_path / "absent.dgsm")


def test_input_checks(model, data):
    (xtr, ytr), _ = data
    with pytest.raises(InvalidInputError, match=r"shape \(N, 56, 21\) or \(N, 1176\)"):
        model.predict(xtr[:, :10])
    bad = xtr[:2].copy()
    bad[0, 3, 4] = 3
    with pytest.raises(InvalidInputError, match="cell 67 = 3"):
        model.predict(bad)
    with pytest.raises(InvalidInputError, match="labels must be 120 integer class labels"):
        DGSM(**SMALL).fit(xtr, ytr[:5])
    with pytest.raises(InvalidInputError, match="not fitted"):
        DGSM().predict(xtr[:1])
    with pytest.raises(InvalidInputError, match="unknown must be"):
        DGSM(unknown="maybe").fit(xtr[:3], ytr[:3])
    with pytest.raises(InvalidInputError, match="mask has shape"):
        model.complete(xtr[:2], np.ones((2, 5), bool))


def test_unknown_as_missing_and_other_learning_options(data):
    (xtr, ytr), (xte, yte) = data
    small = dict(SMALL, max_epochs=3)
    m = DGSM(unknown="missing", **small).fit(xtr, ytr)
    assert m.spns_[0].structure.n_states.max() == 2
    filled = m.complete(xte[:3], np.ones(xte[:3].shape, bool))
    assert set(np.unique(filled)) <= {0, 1}             # binary cells: filled as FREE/OCCUPIED
    assert np.mean(m.predict(xte) == yte) > 0.45      # chance 1/3; UNKNOWN is informative here
    two = ytr < 2
    for learning in ("soft_em", "gd_ll", "gd_cll"):
        mm = DGSM(learning=learning, **dict(small, max_epochs=1, pseudo_count=1.0)).fit(xtr[two][::4], ytr[two][::4])
        assert np.isfinite(mm.score_samples(xte[:4])).all()


def test_view_cells_cover_the_grid():
    v = view_cells()
    assert sorted(np.concatenate(v).tolist()) == list(range(N_ANGLES * N_RINGS))
    # view 2 is centred on column 14 (90 degrees)
    assert sorted({int(c) // N_RINGS for c in v[2]}) == list(range(11, 18))


def test_default_recipe_scores_observed_cells(data):
    (xtr, ytr), (xte, yte) = data
    small = {k: v for k, v in SMALL.items() if k not in ("pseudo_count", "score_unknown")}
    m = DGSM(**small).fit(xtr, ytr)
    assert m.pseudo_count == 1.0 and m.score_unknown == "missing"
    acc = np.mean([np.mean(m.predict(xte)[yte == c] == c) for c in range(3)])
    assert acc > 0.8, acc
    # the novelty score is the likelihood of the cells seen FREE or OCCUPIED
    joint = m.class_log_likelihood(xte, xte == UNK) + np.log(m.class_prior_)
    np.testing.assert_allclose(m.score_samples(xte), np.logaddexp.reduce(joint, axis=1), rtol=1e-9)
    extra = np.zeros(xte.shape, bool)
    extra[:, :7] = True
    joint = m.class_log_likelihood(xte, (xte == UNK) | extra) + np.log(m.class_prior_)
    np.testing.assert_allclose(m.score_samples(xte, extra), np.logaddexp.reduce(joint, axis=1), rtol=1e-9)
    paper = DGSM(**DGSM.PAPER_RECIPE)
    assert paper.pseudo_count == 20.0 and paper.max_epochs == 100 and paper.score_unknown == "state"


def test_joint_network_follows_the_class_weights(model, data):
    _, (xte, _) = data
    before = model.class_log_likelihood(xte[:5])
    s = model.spns_[1]
    old = s.log_weights.detach().clone()
    rng = np.random.default_rng(0)
    try:
        s.set_log_weights(s.normalize(torch.as_tensor(rng.normal(0, 1, s.n_weights), dtype=torch.float32)))
        after = model.class_log_likelihood(xte[:5])
        np.testing.assert_allclose(after[:, 1], s.log_likelihood(xte[:5].reshape(5, -1)).double().numpy(),
                                   rtol=1e-5)
        np.testing.assert_allclose(after[:, 0], before[:, 0], rtol=1e-6)
    finally:
        s.set_log_weights(old)
    np.testing.assert_allclose(model.class_log_likelihood(xte[:5]), before, rtol=1e-6)


def test_augmentation_priors_and_fine_tuning_options(data):
    (xtr, ytr), (xte, _) = data
    small = dict(SMALL, max_epochs=1)
    m = DGSM(rotations=4, class_prior="uniform", **small).fit(xtr[::4], ytr[::4])
    np.testing.assert_allclose(m.class_prior_, [1 / 3] * 3)
    assert m.fit_results_[0].counts is not None
    ft = DGSM(finetune="gd_cll", finetune_epochs=1, **small).fit(xtr[::4], ytr[::4])
    assert ft.finetune_results_ is not None and np.isfinite(ft.finetune_results_[0].objective).all()
    assert np.isfinite(ft.score_samples(xte[:3])).all()
    for bad, msg in ((dict(rotations=5), "rotations must be a positive divisor"),
                     (dict(class_prior="odd"), "class_prior must be"),
                     (dict(score_unknown="x"), "score_unknown must be"),
                     (dict(finetune="sgd", finetune_epochs=1), "finetune must be one of"),
                     (dict(pseudo_per="node"), "pseudo_per must be")):
        with pytest.raises(InvalidInputError, match=msg):
            DGSM(**dict(small, **bad)).fit(xtr[:6], ytr[:6])


def test_temperature_scaling_softens_the_posterior_and_is_fitted_by_likelihood(model, data):
    from dashkb.tbox.dgsm import fit_temperature

    _, (xte, yte) = data
    p1 = model.predict_proba(xte)
    np.testing.assert_allclose(model.predict_proba(xte, temperature=1.0), p1)
    hot = model.predict_proba(xte, temperature=1e6)
    np.testing.assert_allclose(hot, np.full_like(hot, 1 / 3), atol=1e-3)     # T -> inf: uniform
    warm = model.predict_proba(xte, temperature=10.0)
    assert (warm.argmax(axis=1) == p1.argmax(axis=1)).all()                 # the ranking stays
    np.testing.assert_allclose(warm.sum(axis=1), 1.0)
    with pytest.raises(InvalidInputError, match="temperature"):
        model.predict_proba(xte, temperature=0.0)
    # the fitted T minimises the labels' negative log-likelihood: better than T = 1 and T = 1e4
    joint = model.class_log_likelihood(xte) + np.log(model.class_prior_)
    y = np.searchsorted(model.classes_, yte)
    t = fit_temperature(joint, y)

    def nll(temp):
        return -model.predict_log_proba(xte, temperature=temp)[np.arange(y.size), y].mean()

    assert nll(t) <= min(nll(1.0), nll(1e4), nll(t * 2), nll(t / 2)) + 1e-9


def test_the_temperature_is_a_fitted_attribute_set_by_calibrate_and_saved(model, data, tmp_path):
    from sklearn.base import clone

    from dashkb.tbox.calibration import fit_temperature
    from dashkb.tbox.models import copy_model

    (xtr, ytr), (xte, yte) = data
    assert model.temperature_ == 1.0                       # fit: the model's own posterior
    assert "temperature" not in model.get_params()          # not a hyper-parameter
    m = copy_model(model)
    assert m.calibrate(xte, yte) is m
    joint = model.class_log_likelihood(xte) + np.log(model.class_prior_)
    assert m.temperature_ == fit_temperature(joint, np.searchsorted(model.classes_, yte))  # the same rule, exactly
    assert m.temperature_ != 1.0
    np.testing.assert_array_equal(m.predict_proba(xte), model.predict_proba(xte))         # weights unchanged
    m.save(tmp_path / "m.dgsm")
    back = DGSM.load(tmp_path / "m.dgsm")
    assert back.temperature_ == m.temperature_
    np.testing.assert_array_equal(back.predict_proba(xte, temperature=back.temperature_),
                                  m.predict_proba(xte, temperature=m.temperature_))
    assert not hasattr(clone(m), "temperature_")           # clone copies hyper-parameters only
    with pytest.raises(InvalidInputError, match=r"labels \[7\] are not among the classes"):
        m.calibrate(xte[:2], [7, 7])


def test_adapt_fine_tunes_from_the_trained_weights(model):
    """A building whose small rooms are larger (4-5 m instead of 2.4-3.4 m): a few labelled grids
    of it move the model towards it; a prior worth very many samples leaves it as it was."""
    from dashkb.tbox.models import copy_model

    gen = np.random.default_rng(1)
    xb, yb = synthetic_grids(8, gen, small=(4.0, 5.0))
    xt, yt = synthetic_grids(30, gen, small=(4.0, 5.0))
    before = (model.predict(xt) == yt).mean()
    ll_before = model.score_samples(xt).mean()
    adapted = copy_model(model).adapt(xb, yb, method="map_em", prior_strength=5.0, epochs=10)
    assert (adapted.predict(xt) == yt).mean() >= before + 0.08
    assert adapted.score_samples(xt).mean() > ll_before + 50
    assert adapted.classes_.tolist() == model.classes_.tolist()
    np.testing.assert_array_equal(adapted.class_prior_, model.class_prior_)
    assert len(adapted.adapt_results_) == 3
    # the original is untouched (copy_model), and a huge prior keeps the trained weights
    assert model.score_samples(xt).mean() == pytest.approx(ll_before)
    stiff = copy_model(model).adapt(xb, yb, method="map_em", prior_strength=1e9, epochs=2)
    for a, b in zip(stiff.spns_, model.spns_):
        np.testing.assert_allclose(torch.exp(a.log_weights).numpy(), torch.exp(b.log_weights).numpy(), atol=1e-6)
    cll = copy_model(model).adapt(xb, yb, method="gd_cll", learning_rate=0.01, epochs=10)
    assert (cll.predict(xt) == yt).mean() > before
    with pytest.raises(InvalidInputError, match="not classes"):
        copy_model(model).adapt(xb, np.full(len(xb), 7))
    with pytest.raises(InvalidInputError, match="method"):
        copy_model(model).adapt(xb, yb, method="sgd")
    with pytest.raises(InvalidInputError, match="fitted"):
        DGSM(**SMALL).adapt(xb, yb)
