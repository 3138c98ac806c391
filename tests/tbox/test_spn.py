"""SPN structures: builder, validity checks, the dense random generator, the DGSM layout."""

import itertools

import numpy as np
import pytest

from dashkb.errors import InvalidInputError
from dashkb.tbox.spn import (
    LEAF,
    PRODUCT,
    SUM,
    SPNBuilder,
    SPNStructure,
    balanced_partitions,
    check_structure,
    class_mixture_structure,
    dense_region,
    dense_spn,
    dgsm_class_structure,
    node_scopes,
)


def _two_var_mixture():
    b = SPNBuilder([2, 2])
    prods = [b.product([b.indicator(0, s0), b.indicator(1, s1)]) for s0 in (0, 1) for s1 in (0, 1)]
    return b, prods


def test_builder_counts_and_indicator_reuse():
    b, prods = _two_var_mixture()
    assert b.indicator(0, 1) == b.indicator(0, 1)
    s = b.build(b.sum(prods))
    assert s.summary() == {"n_vars": 2, "n_nodes": 9, "n_indicators": 4, "n_products": 4,
                           "n_sums": 1, "n_weights": 4}
    assert s.root == 8 and s.kind[s.root] == SUM
    assert list(s.weight_offsets()[-2:]) == [0, 4]
    assert (s.weight_sum_ids() == 8).all()


def test_build_drops_unreachable_nodes_and_renumbers_groups():
    b, prods = _two_var_mixture()
    b.sum(prods[:2] + prods[2:])          # an unused sum
    root = b.sum(prods)
    s = b.build(root, {"mix": np.array([root])})
    assert s.n_nodes == 9
    assert s.groups["mix"].tolist() == [s.root]


def test_not_decomposable_product_is_refused_with_nodes_and_scopes():
    b = SPNBuilder([2, 2])
    p = b.product([b.indicator(0, 0), b.indicator(0, 1)])
    with pytest.raises(InvalidInputError) as err:
        b.build(b.sum([p]))
    msg = str(err.value)
    assert f"product node {p} is not decomposable" in msg
    assert "scope {0}" in msg and "in variables {0}" in msg


def test_incomplete_sum_is_refused_with_scopes():
    b = SPNBuilder([2, 2, 2])
    p01 = b.product([b.indicator(0, 0), b.indicator(1, 0)])
    p02 = b.product([b.indicator(0, 1), b.indicator(2, 0)])
    s = b.sum([p01, p02])
    with pytest.raises(InvalidInputError, match=rf"sum node {s} is not complete: child {p02} has "
                                                r"scope \{0, 2\} but child \d+ has scope \{0, 1\}"):
        b.build(b.product([s, b.indicator(2, 1)]), check=True)


def test_root_must_cover_every_variable():
    b = SPNBuilder([2, 2])
    with pytest.raises(InvalidInputError, match=r"root node \d+ has scope \{0\}.*misses \{1\}"):
        b.build(b.sum([b.indicator(0, 0), b.indicator(0, 1)]))


def test_hand_made_structure_errors():
    # a sum whose child id is not earlier (topological order broken)
    s = SPNStructure(
        n_states=np.array([2]), kind=np.array([SUM, LEAF, LEAF], dtype=np.int8),
        leaf_var=np.array([-1, 0, 0]), leaf_state=np.array([-1, 0, 1]),
        child_ptr=np.array([0, 2, 2, 2]), child_idx=np.array([1, 2]), root=0)
    with pytest.raises(InvalidInputError, match="sum node 0 has child 1 that is not an earlier node"):
        check_structure(s)
    bad_state = SPNStructure(
        n_states=np.array([2]), kind=np.array([LEAF, LEAF, SUM], dtype=np.int8),
        leaf_var=np.array([0, 0, -1]), leaf_state=np.array([0, 2, -1]),
        child_ptr=np.array([0, 0, 0, 2]), child_idx=np.array([0, 1]), root=2)
    with pytest.raises(InvalidInputError, match="indicator node 1 names variable 0 state 2"):
        check_structure(bad_state)
    with pytest.raises(InvalidInputError, match="state 2 of variable 0"):
        SPNBuilder([2]).indicator(0, 2)
    with pytest.raises(InvalidInputError, match="at least one child"):
        SPNBuilder([2]).sum([])


def test_balanced_partitions_distinct_balanced_and_capped():
    parts = balanced_partitions(range(7), 2, 5, rng=1)
    assert len(parts) == 5
    assert len({frozenset(p) for p in map(tuple, parts)}) == 5
    for p in parts:
        assert sorted(len(b) for b in p) == [3, 4]
        assert sorted(itertools.chain(*p)) == list(range(7))
    # {0,1,2} has exactly 3 partitions into blocks of sizes 1 and 2; {a,b} has one
    assert len(balanced_partitions([0, 1, 2], 2, 10, rng=0)) == 3
    assert balanced_partitions([4, 9], 4, 4, rng=0) == [[(4,), (9,)]]
    # 8 items into 4 pairs: 8! / (2^4 4!) = 105 partitions
    assert len(balanced_partitions(range(8), 4, 200, rng=0)) == 105


def test_dense_spn_is_valid_and_seeded():
    a = dense_spn([2, 3, 2, 2, 2], num_decomps=2, num_subsets=2, num_mixtures=3, rng=7)
    b = dense_spn([2, 3, 2, 2, 2], num_decomps=2, num_subsets=2, num_mixtures=3, rng=7)
    c = dense_spn([2, 3, 2, 2, 2], num_decomps=2, num_subsets=2, num_mixtures=3, rng=8)
    check_structure(a)
    assert a.digest() == b.digest()
    assert a.digest() != c.digest()
    assert node_scopes(a)[a.root] == (1 << 5) - 1


def test_dense_region_products_are_all_combinations():
    b = SPNBuilder([2, 2])
    top, sums = dense_region(b, [b.indicators(0), b.indicators(1)], num_decomps=3, num_subsets=2,
                             num_mixtures=4, rng=0)
    # one distinct partition {0}{1}; products = 2 x 2 combinations of raw indicators, no sums
    assert len(top) == 4 and sums == []
    b = SPNBuilder([2, 2, 2])
    top, sums = dense_region(b, [b.indicators(v) for v in range(3)], num_decomps=1, num_subsets=2,
                             num_mixtures=4, rng=0)
    # blocks of sizes 1 and 2: the pair gets 4 sums over its 4 products; top = 2 x 4 products
    assert len(sums) == 4 and len(top) == 8


def _view_weights(n: int, states: int, mixtures: int, top: int) -> int:
    """Weights of a 1-decomposition, 2-subset view sub-SPN (hand recursion, balanced halves)."""
    def out(k):
        return states if k == 1 else mixtures

    def block(k):
        a, c = k // 2, k - k // 2
        inner = sum(block(m) for m in (a, c) if m > 1)
        return inner + mixtures * out(a) * out(c)

    a, c = n // 2, n - n // 2
    return sum(block(m) for m in (a, c) if m > 1) + top * out(a) * out(c)


def test_dgsm_class_structure_sizes():
    from dashkb.tbox.dgsm import view_cells

    views = view_cells()
    s3 = dgsm_class_structure(views, 3, rng=0)
    # place level: 4 decompositions x 4 pairs of views, each pair 5 sums over 14 x 14 products,
    # root over 4 x 5^4 products
    place = 4 * 4 * 5 * 14 * 14 + 4 * 5 ** 4
    assert s3.n_weights == 8 * _view_weights(147, 3, 4, 14) + place == 77444
    assert s3.groups["view_components"].shape == (8, 14)
    assert s3.groups["place_sums"].shape == (4 * 4 * 5 + 1,)
    assert s3.groups["place_sums"][-1] == s3.root
    s2 = dgsm_class_structure(views, 2, rng=0)
    assert s2.n_weights == 8 * _view_weights(147, 2, 4, 14) + place == 64772
    # each view component covers exactly its view's cells
    scopes = node_scopes(s3)
    for k, v in enumerate(views):
        want = sum(1 << int(c) for c in v)
        assert all(scopes[int(n)] == want for n in s3.groups["view_components"][k])


def test_dgsm_class_structure_rejects_bad_views():
    with pytest.raises(InvalidInputError, match="partition range"):
        dgsm_class_structure([[0, 1], [1, 2]], 2)
    with pytest.raises(InvalidInputError, match="at least 2 views"):
        dgsm_class_structure([[0, 1]], 2)


def test_class_mixture_structure_adds_class_variable():
    parts = [dense_spn([2, 2, 2], num_mixtures=2, rng=r) for r in (0, 1, 2)]
    s = class_mixture_structure(parts)
    check_structure(s)
    assert s.n_vars == 4 and s.n_states[-1] == 3
    assert s.n_weights == sum(p.n_weights for p in parts) + 3
    assert s.groups["class_roots"].shape == (3,)
