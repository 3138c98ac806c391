"""The semantic layer: novelty threshold rule, rooms on a hand-built graph, updates from a real model."""

import math

import networkx as nx
import numpy as np
import pytest
from scipy.special import logsumexp

from dashkb.abox.semantic import SemanticLayer, grids_array, semantics_from_model
from dashkb.errors import InvalidInputError
from dashkb.tbox.novelty import novelty_threshold_from_training

CLASSES = ("corridor", "doorway", "small_office", "large_office")


# ---------------------------------------------------------------------------------------------
# a small real model: categorical naive Bayes over the polar cells
# ---------------------------------------------------------------------------------------------

class CategoricalNB:
    """Naive Bayes over grid cells (3 states each), Laplace smoothing; DGSM-shaped API."""

    def __init__(self, alpha: float = 1.0):
        self.alpha = alpha

    def fit(self, X, y):
        X = np.asarray(X).reshape(len(X), -1)
        y = np.asarray(y)
        self.classes_ = np.array(sorted(set(y.tolist())))
        counts = np.stack([np.stack([(X[y == c] == s).sum(axis=0) for s in range(3)], axis=-1)
                           for c in self.classes_])  # (K, D, 3)
        self.log_p_ = np.log(counts + self.alpha) - np.log(counts.sum(-1, keepdims=True) + 3 * self.alpha)
        self.log_prior_ = np.log(np.array([(y == c).mean() for c in self.classes_]))
        return self

    def _joint(self, X, mask=None):
        X = np.asarray(X).reshape(len(X), -1).astype(int)
        d = np.arange(X.shape[1])
        keep = 1.0 if mask is None else ~np.asarray(mask).reshape(X.shape)   # a masked cell sums out: factor 1
        return np.stack([(self.log_p_[k][d, X] * keep).sum(axis=1) for k in range(len(self.classes_))],
                        axis=1) + self.log_prior_

    def predict_proba(self, X, mask=None):
        j = self._joint(X, mask)
        return np.exp(j - logsumexp(j, axis=1, keepdims=True))

    def score_samples(self, X):
        return logsumexp(self._joint(X), axis=1)


def _synthetic_grids(rng, n, kind):
    """Grids (n, 56, 21) whose cells depend on the class: walls at class-specific rings/angles."""
    g = rng.choice(3, size=(n, 56, 21), p=[0.6, 0.1, 0.3]).astype(np.uint8)
    if kind == "corridor":
        g[:, 10:18, 4:] = 1
        g[:, 38:46, 4:] = 1
        g[:, :8, :] = 0
    elif kind == "doorway":
        g[:, 12:16, 2:] = 1
        g[:, 40:44, 2:] = 1
    elif kind == "small_office":
        g[:, :, 10:] = 1
    elif kind == "large_office":
        g[:, :, 16:] = 1
        g[:, :, :10] = 0
    elif kind == "novel":
        g[:] = rng.choice(3, size=(n, 56, 21), p=[0.1, 0.8, 0.1])
    return g


@pytest.fixture(scope="module")
def model_and_data():
    rng = np.random.default_rng(0)
    X = np.concatenate([_synthetic_grids(rng, 40, c) for c in CLASSES])
    y = np.repeat(CLASSES, 40)
    return CategoricalNB().fit(X, y), X, y, rng


# ---------------------------------------------------------------------------------------------
def test_novelty_flag_follows_the_threshold():
    layer = SemanticLayer(CLASSES, novelty_threshold=-500.0)
    layer.set(1, [0.7, 0.1, 0.1, 0.1], -499.0)
    layer.set(2, [0.7, 0.1, 0.1, 0.1], -500.0)   # not below: known
    layer.set(3, [0.7, 0.1, 0.1, 0.1], -501.0)
    layer.set(4, [0.7, 0.1, 0.1, 0.1], -math.inf)
    assert [layer.get(i).novel for i in (1, 2, 3, 4)] == [False, False, True, True]
    layer.set_novelty_threshold(-499.5)
    assert [layer.get(i).novel for i in (1, 2, 3, 4)] == [False, True, True, True]
    layer.set_novelty_threshold(-math.inf)
    assert not any(layer.get(i).novel for i in (1, 2, 3, 4))


@pytest.mark.parametrize("probs, ll", [([0.5, 0.5, 0.1, 0.0], -1.0), ([0.5, 0.5, 0.0], -1.0),
                                       ([1.1, -0.1, 0.0, 0.0], -1.0), ([1.0, 0, 0, 0], math.nan),
                                       ([1.0, 0, 0, 0], math.inf)])
def test_set_validates(probs, ll):
    with pytest.raises(InvalidInputError):
        SemanticLayer(CLASSES).set(0, probs, ll)


# ---------------------------------------------------------------------------------------------
# rooms on a hand-built graph
# ---------------------------------------------------------------------------------------------

def _p(top, strength=0.7):
    p = np.full(4, (1 - strength) / 3)
    p[CLASSES.index(top)] = strength
    return p


def _hand_built():
    """
        0 - 1 - 2            corridor (1 novel)
                |
                3            doorway
                |
        4 - 5 - 6 - 7        small office 4, 5, 6 (4 and 5 novel); 7 large office
                |
                8 - 9        doorway 8, corridor 9;  10: placeholder next to 9;  11: place, no semantics
    """
    g = nx.Graph()
    for n in range(12):
        g.add_node(n, kind="placeholder" if n == 10 else "place")
    g.add_edges_from([(0, 1), (1, 2), (2, 3), (3, 6), (4, 5), (5, 6), (6, 7), (6, 8), (8, 9), (9, 10), (9, 11)])
    layer = SemanticLayer(CLASSES, novelty_threshold=-500.0)
    tops = {0: "corridor", 1: "corridor", 2: "corridor", 3: "doorway", 4: "small_office", 5: "small_office",
            6: "small_office", 7: "large_office", 8: "doorway", 9: "corridor"}
    for n, top in tops.items():
        layer.set(n, _p(top, 0.7 if n != 2 else 0.4), -600.0 if n in (1, 4, 5) else -400.0)
    return g, layer


def test_rooms_are_components_of_one_category_split_at_doorways():
    g, layer = _hand_built()
    rooms = layer.rooms(g)
    assert [r.places for r in rooms] == [(0, 1, 2), (4, 5, 6), (7,), (9,)]
    assert [r.id for r in rooms] == [0, 4, 7, 9]
    assert [r.category for r in rooms] == ["corridor", "small_office", "large_office", "corridor"]
    # novelty: most places novel -> 2 of 3 in room 4; 1 of 3 in room 0 is not "most"
    assert [r.novel for r in rooms] == [False, True, False, False]
    assert rooms[1].novel_share == pytest.approx(2 / 3)
    # the category distribution is the mean of the places' distributions
    expected = (2 * _p("corridor", 0.7) + _p("corridor", 0.4)) / 3
    np.testing.assert_allclose(rooms[0].probabilities, expected, rtol=0, atol=1e-15)
    assert rooms[0].probabilities.sum() == pytest.approx(1.0)


def test_rooms_half_novel_is_not_novel_and_doorway_splitting_can_be_off():
    g, layer = _hand_built()
    layer.set(6, _p("small_office"), -400.0)
    layer.set(5, _p("small_office"), -400.0)  # room 4: 1 novel of 3
    layer.set(4, _p("small_office"), -600.0)
    g.remove_edge(5, 6)                        # rooms {4, 5} (half novel) and {6}
    rooms = {r.id: r for r in layer.rooms(g)}
    assert rooms[4].places == (4, 5) and rooms[4].novel_share == 0.5 and not rooms[4].novel
    no_split = SemanticLayer(CLASSES, doorway_class=None)
    no_split.set(0, _p("corridor"), 0.0)
    no_split.set(1, _p("doorway"), 0.0)
    no_split.set(2, _p("doorway"), 0.0)
    h = nx.path_graph(3)
    nx.set_node_attributes(h, "place", "kind")
    assert [r.places for r in no_split.rooms(h)] == [(0,), (1, 2)]


# ---------------------------------------------------------------------------------------------
# updates from a model
# ---------------------------------------------------------------------------------------------

def test_update_from_model_matches_the_model_and_reorders_columns(model_and_data):
    model, X, y, rng = model_and_data
    assert tuple(model.classes_) == ("corridor", "doorway", "large_office", "small_office")  # sorted
    test = {10 + i: g for i, g in enumerate(np.concatenate([_synthetic_grids(rng, 3, c) for c in CLASSES]))}
    layer = SemanticLayer(CLASSES)
    ids = layer.update_from_model(model, test)
    assert ids == sorted(test)
    stacked = np.stack(list(test.values()))
    p = model.predict_proba(stacked)
    order = [list(model.classes_).index(c) for c in CLASSES]
    for k, place in enumerate(ids):
        s = layer.get(place)
        np.testing.assert_allclose(s.probabilities, p[k, order], rtol=1e-12, atol=1e-15)
        assert s.log_likelihood == pytest.approx(model.score_samples(stacked[k:k + 1])[0])
    # the synthetic classes are easy: the top class is the true one
    truth = np.repeat(CLASSES, 3)
    assert [layer.top_class(p) for p in ids] == truth.tolist()


def test_novelty_from_a_held_out_quantile_flags_novel_grids(model_and_data):
    model, X, y, rng = model_and_data
    held_out = np.concatenate([_synthetic_grids(rng, 20, c) for c in CLASSES])
    threshold = novelty_threshold_from_training(model.score_samples(held_out), quantile=0.05)
    # training places score optimistically (the module docstring's reason to hold some out)
    assert novelty_threshold_from_training(model.score_samples(X), quantile=0.05) > threshold
    layer = SemanticLayer(CLASSES, novelty_threshold=threshold)
    known = np.concatenate([_synthetic_grids(rng, 10, c) for c in CLASSES])
    novel = _synthetic_grids(rng, 10, "novel")
    layer.update_from_model(model, {i: g for i, g in enumerate(np.concatenate([known, novel]))})
    flags = np.array([layer.get(i).novel for i in range(50)])
    assert flags[40:].all()             # every novel grid is below the threshold
    assert flags[:40].mean() <= 0.15    # about 5 % of the known ones are


def test_integer_labels_are_the_ontology_class_indices(model_and_data):
    # the DGSM (and the COLD place dataset) label classes by their dash:classIndex
    model, X, y, rng = model_and_data
    labels = np.array([CLASSES.index(c) for c in y])
    int_model = CategoricalNB().fit(X, labels)
    assert int_model.classes_.tolist() == [0, 1, 2, 3]
    layer = SemanticLayer(CLASSES)
    grids = {i: g for i, g in enumerate(_synthetic_grids(rng, 2, "large_office"))}
    layer.update_from_model(int_model, grids)
    assert [layer.top_class(i) for i in grids] == ["large_office", "large_office"]
    keyed = SemanticLayer(CLASSES)
    keyed.update_from_model(model, grids)
    for i in grids:
        np.testing.assert_allclose(layer.get(i).probabilities, keyed.get(i).probabilities, rtol=1e-12)


class _BrokenNB(CategoricalNB):
    """A real model with a bug: it forgets one class column."""

    def predict_proba(self, X):
        return super().predict_proba(X)[:, :-1]


def test_unknown_cells_read_as_a_value_as_missing_or_both(model_and_data):
    model, X, y, _ = model_and_data
    x = X[:6]
    _, value, ll = semantics_from_model(model, x)
    _, missing, ll_m = semantics_from_model(model, x, unknown="marginalise")
    _, both, ll_b = semantics_from_model(model, x, unknown="both")
    # brute force: naive Bayes without the UNKNOWN cells' factors, and the normalised product
    u = x.reshape(len(x), -1) == 2
    d = np.arange(u.shape[1])
    flat = x.reshape(len(x), -1).astype(int)
    joint = np.stack([np.where(u, 0.0, model.log_p_[k][d, flat]).sum(axis=1) for k in range(4)], axis=1)
    joint += model.log_prior_
    expected_missing = np.exp(joint - logsumexp(joint, axis=1, keepdims=True))
    np.testing.assert_allclose(missing, expected_missing, rtol=1e-9, atol=1e-12)
    prod = value * expected_missing
    np.testing.assert_allclose(both, prod / prod.sum(axis=1, keepdims=True), rtol=1e-9, atol=1e-12)
    assert not np.allclose(np.log(missing[:, 1]), np.log(value[:, 1]))   # the readings differ
    np.testing.assert_array_equal(ll_m, ll)                    # the log-likelihood is the model's own
    np.testing.assert_array_equal(ll_b, ll)
    layer = SemanticLayer(tuple(model.classes_))
    layer.update_from_model(model, {i: g for i, g in enumerate(x)}, unknown="both")
    np.testing.assert_allclose(layer.get(3).probabilities, both[3], rtol=1e-12)
    with pytest.raises(InvalidInputError, match="unknown must be one of"):
        semantics_from_model(model, x, unknown="ignore")

    class NoMask(CategoricalNB):
        def predict_proba(self, X):
            return super().predict_proba(X)

    with pytest.raises(InvalidInputError, match="mask"):
        semantics_from_model(NoMask().fit(X, y), x, unknown="both")


def test_semantics_from_model_checks_the_model(model_and_data):
    model, X, y, _ = model_and_data
    classes, p, ll = semantics_from_model(model, X[:5])
    assert p.shape == (5, 4) and ll.shape == (5,) and classes == tuple(model.classes_)
    broken = _BrokenNB().fit(X, y)
    with pytest.raises(InvalidInputError, match="predict_proba returned shape"):
        semantics_from_model(broken, X[:5])
    with pytest.raises(InvalidInputError, match="must have 'classes_'"):
        semantics_from_model(object(), X[:5])
    other = CategoricalNB().fit(X[:80], y[:80])  # corridor and doorway only
    with pytest.raises(InvalidInputError, match="not the layer's"):
        SemanticLayer(CLASSES).update_from_model(other, {0: X[0]})


def test_grids_array_checks_shapes_and_values():
    g = np.zeros((56, 21), np.uint8)
    assert grids_array([g, g]).shape == (2, 56, 21)
    with pytest.raises(InvalidInputError):
        grids_array([g, np.zeros((56, 20), np.uint8)])
    with pytest.raises(InvalidInputError):
        grids_array(np.full((1, 56, 21), 3))


def test_knowledge_base_update_semantics_from_the_model_is_written_through(model_and_data):
    from dashkb.abox.kb import KnowledgeBase

    model, X, y, _ = model_and_data
    rng = np.random.default_rng(11)
    kb = KnowledgeBase("semantic-update")
    grids = np.concatenate([_synthetic_grids(rng, 1, c) for c in CLASSES] + [_synthetic_grids(rng, 1, "novel")])
    held_out = np.concatenate([_synthetic_grids(rng, 20, c) for c in CLASSES])
    with kb.batch():
        ids = [kb.add_place((0.8 * i, 0.0)) for i in range(len(grids))]
        for a, b in zip(ids, ids[1:]):
            kb.add_path(a, b, 0.9)
        for p, g in zip(ids, grids):
            kb.set_grid(p, g)
    threshold = novelty_threshold_from_training(model.score_samples(held_out))
    kb.set_novelty_threshold(threshold)
    assert kb.update_semantics(model) == ids
    assert [kb.semantics.top_class(p) for p in ids[:4]] == list(CLASSES)
    ll = model.score_samples(grids)
    novel = kb.novel_places().column("place")
    assert ids[4] in novel and set(novel) == {p for p, v in zip(ids, ll) if v < threshold}
    assert kb.place_categories(ids[2]).rows[0][:1] == ("small_office",)
    assert kb.in_step()


def test_from_arrays_restores_the_arrays_exactly():
    layer = SemanticLayer(CLASSES, novelty_threshold=-500.0)
    layer.set(3, [0.7, 0.1, 0.1, 0.1], log_likelihood=-420.0)
    layer.set(8, [0.1 + 1e-6, 0.1, 0.2, 0.6], log_likelihood=-650.0)     # normalised by set
    ids, probs, ll, novel = layer.arrays()
    back = SemanticLayer.from_arrays(CLASSES, ids, probs, ll, novelty_threshold=-500.0)
    for a, b in zip(back.arrays(), (ids, probs, ll, novel)):
        np.testing.assert_array_equal(a, b)
    assert not back.get(8).probabilities.flags.writeable
    with pytest.raises(InvalidInputError, match="sum to 1"):
        SemanticLayer.from_arrays(CLASSES, [1], [[0.5, 0.1, 0.1, 0.1]], [-1.0])
