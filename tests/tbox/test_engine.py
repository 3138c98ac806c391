"""The layer-wise SPN engine against brute-force enumeration on small SPNs."""

import itertools
import math

import numpy as np
import pytest
import torch

from dashkb.errors import InvalidInputError
from dashkb.tbox.engine import (
    TIE_TOLERANCE,
    compile_spn,
    fit_gradient,
    fit_hard_em,
    fit_soft_em,
)
from dashkb.tbox.spn import LEAF, PRODUCT, SPNBuilder, class_mixture_structure, dense_spn

F64 = torch.float64


pytestmark = pytest.mark.usefixtures("one_thread")


def _reference(structure, log_w, x, missing, mode):
    """Node-by-node evaluation in plain Python floats (the definition, no vectorisation)."""
    s = structure
    off = s.weight_offsets()
    val = [0.0] * s.n_nodes
    for i in range(s.n_nodes):
        if s.kind[i] == LEAF:
            v = int(s.leaf_var[i])
            val[i] = 1.0 if missing[v] or x[v] == s.leaf_state[i] else 0.0
        elif s.kind[i] == PRODUCT:
            val[i] = math.prod(val[c] for c in s.children(i))
        else:
            terms = [math.exp(log_w[off[i] + j]) * val[c] for j, c in enumerate(s.children(i))]
            val[i] = max(terms) if mode == "max" else sum(terms)
    return val


def _states(n_states):
    return np.array(list(itertools.product(*[range(k) for k in n_states])), dtype=np.int64)


SMALL = [
    dict(n_states=[2, 2, 2], num_decomps=1, num_subsets=2, num_mixtures=2, num_roots=1, rng=0),
    dict(n_states=[2, 3, 2, 2], num_decomps=2, num_subsets=2, num_mixtures=3, num_roots=2, rng=1),
    dict(n_states=[3, 2, 2, 2, 2], num_decomps=2, num_subsets=3, num_mixtures=2, num_roots=3, rng=2),
]


def _spn(cfg, seed=0, dtype=F64):
    cfg = dict(cfg)
    ns = cfg.pop("n_states")
    return compile_spn(dense_spn(ns, **cfg), rng=seed, dtype=dtype)


@pytest.mark.parametrize("cfg", SMALL)
def test_joint_sums_to_one_and_matches_reference(cfg):
    spn = _spn(cfg)
    s = spn.structure
    X = _states(s.n_states)
    ll = spn.log_likelihood(X)
    assert abs(float(ll.exp().sum()) - 1.0) < 1e-12
    lw = spn.log_weights.numpy()
    for row, got in zip(X[:7], ll[:7]):
        ref = _reference(s, lw, row, np.zeros(s.n_vars, bool), "sum")[s.root]
        assert math.isclose(float(got.exp()), ref, rel_tol=1e-12)


@pytest.mark.parametrize("cfg", SMALL)
def test_missing_data_marginalisation_equals_sum_over_hidden_states(cfg):
    spn = _spn(cfg, seed=3)
    s = spn.structure
    X = _states(s.n_states)
    p = spn.log_likelihood(X).exp().numpy().reshape(tuple(s.n_states))
    for r in range(1, s.n_vars + 1):
        for hidden in itertools.combinations(range(s.n_vars), r):
            mask = np.zeros(X.shape, bool)
            mask[:, list(hidden)] = True
            got = spn.log_likelihood(X, mask).exp().numpy().reshape(tuple(s.n_states))
            want = p.sum(axis=hidden, keepdims=True)
            np.testing.assert_allclose(got, np.broadcast_to(want, got.shape), rtol=1e-11)


def test_all_missing_gives_log_likelihood_zero():
    for dtype, tol in ((F64, 1e-12), (torch.float32, 1e-5)):
        spn = _spn(SMALL[1], dtype=dtype)
        x = torch.zeros((3, spn.structure.n_vars), dtype=torch.int64)
        ll = spn.log_likelihood(x, torch.ones_like(x, dtype=torch.bool))
        assert ll.abs().max() < tol


@pytest.mark.parametrize("cfg", SMALL)
def test_mpe_equals_brute_force(cfg):
    spn = _spn(cfg, seed=5)
    s = spn.structure
    X = _states(s.n_states)
    lw = spn.log_weights.numpy()
    ref_max = np.array([_reference(s, lw, row, np.zeros(s.n_vars, bool), "max")[s.root] for row in X])
    rng = np.random.default_rng(0)
    for _ in range(6):
        evidence = X[rng.integers(len(X))]
        hidden = rng.random(s.n_vars) < 0.6
        consistent = (X[:, ~hidden] == evidence[~hidden]).all(axis=1)
        best = np.flatnonzero(consistent)[np.argmax(ref_max[consistent])]
        states, value = spn.mpe(evidence[None], hidden[None])
        assert states[0].tolist() == X[best].tolist()
        assert math.isclose(float(value[0].exp()), ref_max[best], rel_tol=1e-12)
        # the max-product value of the evidence with the hidden variables maximised
        ref = _reference(s, lw, evidence, hidden, "max")[s.root]
        assert math.isclose(float(value[0].exp()), ref, rel_tol=1e-12)


def test_mpe_fills_missing_leaf_with_its_best_state():
    # p(x0, x1) = [x0 = 1] * (0.3 [x1 = 0] + 0.7 [x1 = 1]) inside a mixture with another component
    b = SPNBuilder([2, 2])
    s1 = b.sum([b.indicator(1, 0), b.indicator(1, 1)])
    s0 = b.sum([b.indicator(0, 0), b.indicator(0, 1)])
    s1b = b.sum([b.indicator(1, 0), b.indicator(1, 1)])
    root = b.sum([b.product([b.indicator(0, 1), s1]), b.product([s0, s1b])])
    st = b.build(root)
    w = {s1: [0.3, 0.7], s0: [0.5, 0.5], s1b: [0.9, 0.1], root: [0.6, 0.4]}
    off = st.weight_offsets()
    lw = np.zeros(st.n_weights)
    for node, ws in w.items():
        lw[off[node]:off[node] + 2] = np.log(ws)
    spn = compile_spn(st, log_weights=lw, dtype=F64)
    states, value = spn.mpe([[0, 0]], [[True, True]])
    # max(0.6 * 0.7, 0.4 * 0.5 * 0.9) = 0.42 with x = (1, 1)
    assert states.tolist() == [[1, 1]]
    assert math.isclose(float(value.exp()), 0.42, rel_tol=1e-12)
    states, value = spn.mpe([[0, 0]], [[False, True]])
    assert states.tolist() == [[0, 0]] and math.isclose(float(value.exp()), 0.4 * 0.5 * 0.9)
    # latent of the root: child 0 for x0 missing, child 1 when x0 = 0 is observed
    assert spn.latent_argmax([[0, 0], [0, 0]], [[True, True], [False, True]], [root]).tolist() == [[0], [1]]
    on, _, _ = None, None, None
    _, on, _ = spn.mpe_path([[0, 0]], [[True, True]], [s1, s0, s1b])
    assert on.tolist() == [[True, False, False]]


def test_latent_argmax_matches_reference():
    spn = _spn(SMALL[1], seed=9)
    s = spn.structure
    lw = spn.log_weights.numpy()
    off = s.weight_offsets()
    sums = np.flatnonzero(s.kind == 2)
    X = _states(s.n_states)[::5]
    got_max = spn.latent_argmax(X, None, sums, mode="max").numpy()
    got_sum = spn.latent_argmax(X, None, sums, mode="sum").numpy()
    for r, row in enumerate(X):
        for mode, got in (("max", got_max), ("sum", got_sum)):
            val = _reference(s, lw, row, np.zeros(s.n_vars, bool), mode)
            for j, i in enumerate(sums):
                scores = [lw[off[i] + q] + (math.log(val[c]) if val[c] > 0 else -math.inf)
                          for q, c in enumerate(s.children(i))]
                assert got[r, j] == int(np.argmax(scores))


def _sample_data(spn, n, rng):
    """Samples from an SPN by enumeration of its joint (small SPNs only)."""
    X = _states(spn.structure.n_states)
    p = spn.log_likelihood(X).exp().numpy()
    return X[rng.choice(len(X), size=n, p=p / p.sum())]


def test_hard_em_increases_training_log_likelihood():
    rng = np.random.default_rng(0)
    teacher = _spn(SMALL[2], seed=11)
    with torch.no_grad():  # a peaked teacher: random log-weights with spread
        teacher.set_log_weights(teacher.normalize(torch.as_tensor(rng.normal(0, 2.0, teacher.n_weights))))
    data = _sample_data(teacher, 400, rng)
    student = _spn(SMALL[2], seed=12, dtype=torch.float32)
    before = float(student.log_likelihood(data).mean())
    res = fit_hard_em(student, data, pseudo_count=1.0, tol=1e-4, max_epochs=12, batch_size=200, rng=0)
    after = float(student.log_likelihood(data).mean())
    assert after > before + 0.3
    assert res.objective[-1] > res.objective[0]
    assert res.n_epochs >= 2
    # counts: pseudo-counts plus one count per sample and epoch at the root
    off = student.structure.weight_offsets()
    root = student.structure.root
    root_counts = res.counts[off[root]:off[root + 1]]
    n_children = off[root + 1] - off[root]
    assert math.isclose(root_counts.sum(), 1.0 * n_children + 400 * res.n_epochs, rel_tol=1e-9)


def test_hard_em_counts_unweighted_choice():
    # root = 0.9 * A + 0.1 * B over one binary variable; A, B sums on indicators (weighted)
    b = SPNBuilder([2])
    a = b.sum([b.indicator(0, 0), b.indicator(0, 1)])
    c = b.sum([b.indicator(0, 0), b.indicator(0, 1)])
    root = b.sum([b.product([a]), b.product([c])])
    st = b.build(root)
    off = st.weight_offsets()
    lw = np.zeros(st.n_weights)
    lw[off[a]:off[a] + 2] = np.log([0.8, 0.2])
    lw[off[c]:off[c] + 2] = np.log([0.1, 0.9])
    lw[off[root]:off[root] + 2] = np.log([0.9, 0.1])
    spn = compile_spn(st, log_weights=lw, dtype=F64)
    counts, ll = spn.hard_em_counts([[1]])
    # unweighted at the root: child values 0.2 (A) vs 0.9 (B): B wins although w_A = 0.9
    assert counts[off[root]:off[root] + 2].tolist() == [0.0, 1.0]
    assert counts[off[c]:off[c] + 2].tolist() == [0.0, 1.0]
    assert counts[off[a]:off[a] + 2].tolist() == [0.0, 0.0]
    assert math.isclose(float(ll[0].exp()), 0.9 * 0.2 + 0.1 * 0.9)
    # missing: all child values 1, a tie: the weights decide (root -> A, A on indicators -> 0)
    counts, _ = spn.hard_em_counts([[0]], [[True]])
    assert counts[off[root]:off[root] + 2].tolist() == [1.0, 0.0]
    assert counts[off[a]:off[a] + 2].tolist() == [1.0, 0.0]
    assert TIE_TOLERANCE > 0


def test_soft_em_counts_are_posteriors_and_em_improves():
    rng = np.random.default_rng(1)
    teacher = _spn(SMALL[1], seed=21)
    with torch.no_grad():
        teacher.set_log_weights(teacher.normalize(torch.as_tensor(rng.normal(0, 2.0, teacher.n_weights))))
    data = _sample_data(teacher, 300, rng)
    student = _spn(SMALL[1], seed=22)
    counts, _ = student.soft_em_counts(data)
    off = student.structure.weight_offsets()
    root = student.structure.root
    assert math.isclose(float(counts[off[root]:off[root + 1]].sum()), 300.0, rel_tol=1e-9)
    before = float(student.log_likelihood(data).mean())
    res = fit_soft_em(student, data, pseudo_count=0.1, tol=1e-6, max_epochs=15, batch_size=128, rng=0)
    assert np.all(np.diff(res.objective) > -1e-9)  # EM never decreases the likelihood
    assert float(student.log_likelihood(data).mean()) > before + 0.05


def test_gradient_descent_ll_and_cll():
    rng = np.random.default_rng(2)
    teacher = _spn(SMALL[0], seed=31)
    with torch.no_grad():
        teacher.set_log_weights(teacher.normalize(torch.as_tensor(rng.normal(0, 2.0, teacher.n_weights))))
    data = _sample_data(teacher, 300, rng)
    student = _spn(SMALL[0], seed=32)
    before = float(student.log_likelihood(data).mean())
    fit_gradient(student, data, objective="ll", learning_rate=0.1, tol=0, max_epochs=15, batch_size=None, rng=0)
    assert float(student.log_likelihood(data).mean()) > before + 0.05
    # conditional: the class variable is 0 (x0 == x1) else 1, in a class mixture
    cls = (data[:, 0] != data[:, 1]).astype(np.int64)
    parts = [dense_spn([2, 2, 2], num_mixtures=2, rng=r) for r in (0, 1)]
    joint = compile_spn(class_mixture_structure(parts), rng=0, dtype=F64)
    xy = np.column_stack([data, cls])

    def cll():
        m = np.zeros(xy.shape, bool)
        m[:, -1] = True
        return float((joint.log_likelihood(xy) - joint.log_likelihood(xy, m)).mean())

    c0 = cll()
    res = fit_gradient(joint, xy, objective="cll", class_var=3, learning_rate=0.2, tol=0,
                       max_epochs=15, batch_size=None, rng=0)
    assert cll() > c0 + 0.2 and res.objective[-1] > res.objective[0]
    with pytest.raises(InvalidInputError, match="class_var"):
        fit_gradient(joint, xy, objective="cll")


def test_rows_are_independent_and_dtype_agrees():
    spn64 = _spn(SMALL[2], seed=4)
    spn32 = compile_spn(spn64.structure, log_weights=spn64.log_weights.detach(), dtype=torch.float32)
    rng = np.random.default_rng(3)
    X = _states(spn64.structure.n_states)[rng.permutation(48)[:40]]
    mask = rng.random(X.shape) < 0.3
    full = spn64.log_likelihood(X, mask)
    for i in (0, 17, 39):
        assert float(spn64.log_likelihood(X[i:i + 1], mask[i:i + 1])[0]) == pytest.approx(float(full[i]), abs=1e-12)
    np.testing.assert_allclose(spn32.log_likelihood(X, mask).numpy(), full.numpy(), atol=1e-5)
    s64, _ = spn64.mpe(X, mask)
    s32, _ = spn32.mpe(X, mask)
    assert (s64 == s32).float().mean() > 0.95


def test_invalid_evidence_and_structures_are_refused():
    spn = _spn(SMALL[0])
    with pytest.raises(InvalidInputError, match=r"evidence\[0, 1\] = 2 is not a state of variable 1"):
        spn.log_likelihood([[0, 2, 0]])
    spn.log_likelihood([[0, 2, 0]], [[False, True, False]])   # masked: any value is fine
    with pytest.raises(InvalidInputError, match="2 variables per row, the SPN has 3"):
        spn.log_likelihood([[0, 1]])
    with pytest.raises(InvalidInputError, match="mask has shape"):
        spn.log_likelihood([[0, 1, 0]], [[True]])
    b = SPNBuilder([2, 2])
    bad = b.sum([b.indicator(0, 0), b.indicator(1, 0)])
    st = b.build(bad, check=False)
    with pytest.raises(InvalidInputError, match=f"sum node {bad} is not complete"):
        compile_spn(st)


# -- the fused kernels (Cartesian, table, numba) against the plain layer-wise engine ----------

FUSED = SMALL + [
    # three-state variables and two mixtures: staged contractions (K < factor size)
    dict(n_states=[3, 3, 3, 3], num_decomps=2, num_subsets=2, num_mixtures=2, num_roots=1, rng=3),
    # four blocks per decomposition: four-factor Cartesian blocks, tables of up to 3 variables
    dict(n_states=[2, 2, 2, 2, 2, 2, 2, 2], num_decomps=3, num_subsets=4, num_mixtures=3, num_roots=2, rng=4),
]


def _kernel_kinds(spn):
    from dashkb.tbox.engine.layout import CART as _CART, TABLE as _TABLE

    kinds = {bk.kind for bk in spn._buckets}
    two = any(bk.kind == _CART and len(bk.blocks) == 1 and len(bk.blocks[0].factors) == 2
              for bk in spn._buckets)
    multi = any(bk.kind == _CART and len(bk.blocks) > 1 for bk in spn._buckets)
    staged = any(bk.kind == _CART and any(b.staged for b in bk.blocks) for bk in spn._buckets)
    return {"table": _TABLE in kinds, "cart": _CART in kinds, "two_factor": two, "multi_block": multi,
            "staged": staged}


def test_fused_structures_exercise_every_kernel():
    seen = {}
    for cfg in FUSED:
        for k, v in _kernel_kinds(_spn(cfg)).items():
            seen[k] = seen.get(k, False) or v
    assert all(seen.values()), seen
    # unfused: every node in the buffer, generic buckets only
    plain = compile_spn(_spn(FUSED[0]).structure, fuse=False)
    assert not any(_kernel_kinds(plain).values())


@pytest.mark.parametrize("cfg", FUSED)
def test_fused_kernels_equal_plain_engine(cfg):
    rng = np.random.default_rng(7)
    ref = _spn(cfg, seed=8)
    with torch.no_grad():   # peaked weights, so that choices are not ties
        ref.set_log_weights(ref.normalize(torch.as_tensor(rng.normal(0, 2.0, ref.n_weights))))
    s = ref.structure
    lw = ref.log_weights.detach()
    plain = compile_spn(s, log_weights=lw, dtype=F64, fuse=False)
    torch_only = compile_spn(s, log_weights=lw, dtype=F64, kernels=False)
    X = _states(s.n_states)
    X = X[rng.permutation(len(X))[:64]]
    mask = rng.random(X.shape) < 0.3
    mask[:3] = True                                     # all missing: log-likelihood 0
    for m in (None, mask):
        want = plain.log_likelihood(X, m)
        for net in (ref, torch_only):
            np.testing.assert_allclose(net.log_likelihood(X, m).numpy(), want.numpy(), rtol=1e-12, atol=1e-12)
            up = net.upward(X, m, mode="max")
            np.testing.assert_allclose(up.root.numpy(), plain.upward(X, m, mode="max").root.numpy(),
                                       rtol=1e-12, atol=1e-12)
        st, val = ref.mpe(X, m)
        st0, val0 = plain.mpe(X, m)
        assert torch.equal(st, st0)
        np.testing.assert_allclose(val.numpy(), val0.numpy(), rtol=1e-12, atol=1e-12)
        c, ll = ref.hard_em_counts(X, m)
        c0, ll0 = plain.hard_em_counts(X, m)
        assert torch.equal(c, c0)
        np.testing.assert_allclose(ll.numpy(), ll0.numpy(), rtol=1e-12, atol=1e-12)
        sc, _ = ref.soft_em_counts(X, m)
        sc0, _ = plain.soft_em_counts(X, m)
        np.testing.assert_allclose(sc.numpy(), sc0.numpy(), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ref.log_likelihood(X[:3], mask[:3]).numpy(), 0.0, atol=1e-12)
    sums = np.flatnonzero(s.kind == 2)
    for mode in ("max", "sum"):
        assert torch.equal(ref.latent_argmax(X, mask, sums, mode=mode), plain.latent_argmax(X, mask, sums, mode=mode))
    # node values: sums from the buffer, indicators not read by the pass from the evidence
    leaves = np.flatnonzero(s.kind == 0)
    up, up0 = ref.upward(X, mask), plain.upward(X, mask)
    for nodes in (sums, leaves):
        np.testing.assert_allclose(ref.node_values(up, nodes).numpy(), plain.node_values(up0, nodes).numpy(),
                                   rtol=1e-12, atol=1e-12)


def test_float32_kernels_match_float64():
    cfg = FUSED[-1]
    ref = _spn(cfg, seed=2)
    s = ref.structure
    f32 = compile_spn(s, log_weights=ref.log_weights.detach(), dtype=torch.float32)
    f32t = compile_spn(s, log_weights=ref.log_weights.detach(), dtype=torch.float32, kernels=False)
    rng = np.random.default_rng(1)
    X = _states(s.n_states)[:200]
    mask = rng.random(X.shape) < 0.25
    want = ref.log_likelihood(X, mask).numpy()
    np.testing.assert_allclose(f32.log_likelihood(X, mask).numpy(), want, atol=2e-5)
    np.testing.assert_allclose(f32t.log_likelihood(X, mask).numpy(), want, atol=2e-5)


def test_gradients_through_fused_kernels_equal_plain_engine():
    cfg = FUSED[3]
    ref = _spn(cfg, seed=5)
    plain = compile_spn(ref.structure, log_weights=ref.log_weights.detach(), dtype=F64, fuse=False)
    X = _states(ref.structure.n_states)[::3]
    grads = []
    for net in (ref, plain):
        theta = net.log_weights.detach().clone().requires_grad_(True)
        ll = net.upward(X, None, log_weights=net.normalize(theta), full=False).root
        (g,) = torch.autograd.grad(ll.sum(), theta)
        grads.append(g)
    np.testing.assert_allclose(grads[0].numpy(), grads[1].numpy(), rtol=1e-9, atol=1e-12)


def test_fused_products_have_no_row():
    spn = _spn(SMALL[0])
    fused = [int(i) for i in np.flatnonzero(spn.structure.kind == PRODUCT) if spn._pos[i] < 0]
    assert fused
    with pytest.raises(InvalidInputError, match=f"node {fused[0]} is a product fused"):
        spn.positions([fused[0]])
    plain = compile_spn(spn.structure, fuse=False)
    assert (plain._pos >= 0).all()


def test_table_and_cartesian_blocks_detection():
    from dashkb.tbox.engine.layout import cartesian_blocks as _cartesian_blocks

    kids = [np.array([a, b]) for a in (5, 6, 7) for b in (1, 2)] + [np.array([9, 3]), np.array([9, 4])]
    blocks = _cartesian_blocks(kids)
    assert [b[0] for b in blocks] == [(3, 2), (1, 2)]
    assert [f.tolist() for f in blocks[0][1]] == [[5, 6, 7], [1, 2]]
    # not a Cartesian product: single products
    odd = [np.array([1, 2]), np.array([1, 3]), np.array([4, 2]), np.array([4, 5])]
    assert [b[0] for b in _cartesian_blocks(odd)] == [(1, 1), (1, 1), (1, 2)]


def test_dgsm_shaped_mixture_kernels_equal_plain_engine():
    """Views of 5 and 6 cells (blocks of 2 and 3: table and Cartesian producers side by side),
    two classes in one mixture: the numba kernels against the plain engine."""
    from dashkb.tbox.spn import dgsm_class_structure

    views = [np.arange(0, 5), np.arange(5, 11), np.arange(11, 16), np.arange(16, 21)]
    parts = [dgsm_class_structure(views, 3, n_view_components=3, view_mixtures=2, place_decomps=2,
                                  place_subsets=2, place_mixtures=2, rng=r) for r in (0, 1)]
    st = class_mixture_structure(parts)
    rng = np.random.default_rng(4)
    ref = compile_spn(st, rng=0, dtype=F64)
    with torch.no_grad():
        ref.set_log_weights(ref.normalize(torch.as_tensor(rng.normal(0, 1.5, ref.n_weights))))
    plain = compile_spn(st, log_weights=ref.log_weights.detach(), dtype=F64, fuse=False)
    assert _kernel_kinds(ref)["two_factor"] and any(bk.table_direct for bk in ref._buckets)
    X = np.column_stack([rng.integers(0, 3, size=(40, 21)), rng.integers(0, 2, size=40)])
    mask = rng.random(X.shape) < 0.2
    mask[:, -1] = True
    np.testing.assert_allclose(ref.log_likelihood(X, mask).numpy(), plain.log_likelihood(X, mask).numpy(), rtol=1e-11)
    st_a, v_a = ref.mpe(X, mask)
    st_b, v_b = plain.mpe(X, mask)
    assert torch.equal(st_a, st_b)
    c_a, _ = ref.hard_em_counts(X[:, :], mask)
    c_b, _ = plain.hard_em_counts(X, mask)
    assert torch.equal(c_a, c_b)


def test_hard_em_without_accumulation_and_per_sum_start_counts():
    from dashkb.tbox.engine import initial_counts

    rng = np.random.default_rng(3)
    teacher = _spn(SMALL[2], seed=11)
    with torch.no_grad():
        teacher.set_log_weights(teacher.normalize(torch.as_tensor(rng.normal(0, 2.0, teacher.n_weights))))
    data = _sample_data(teacher, 300, rng)
    student = _spn(SMALL[2], seed=12, dtype=torch.float32)
    off = student.structure.weight_offsets()
    root = student.structure.root
    per_sum = initial_counts(student, 2.0, per="sum")
    assert math.isclose(per_sum[off[root]:off[root + 1]].sum(), 2.0, rel_tol=1e-6)
    res = fit_hard_em(student, data, pseudo_count=2.0, pseudo_per="sum", accumulate=False, tol=0,
                      max_epochs=3, batch_size=100, rng=0)
    # one epoch's counts only: the start counts plus one count per sample at the root
    assert math.isclose(res.counts[off[root]:off[root + 1]].sum(), 2.0 + 300, rel_tol=1e-6)
    # the weights are the normalised counts of the last epoch
    w = np.exp(student.log_weights.detach().numpy()[off[root]:off[root + 1]])
    c = res.counts[off[root]:off[root + 1]]
    np.testing.assert_allclose(w, c / c.sum(), rtol=1e-5)
    with pytest.raises(InvalidInputError, match="per must be"):
        initial_counts(student, 1.0, per="node")


def test_weighted_hard_em_counts_are_the_weighted_sum_of_each_samples_counts():
    """A DGSM-shaped mixture (numba kernels: table and Cartesian buckets) and the plain engine:
    ``hard_em_counts(X, sample_weight=w)`` is ``sum_b w_b * hard_em_counts(X[b])``, sample by sample."""
    from dashkb.tbox.spn import dgsm_class_structure

    views = [np.arange(0, 5), np.arange(5, 11), np.arange(11, 16), np.arange(16, 21)]
    parts = [dgsm_class_structure(views, 3, n_view_components=3, view_mixtures=2, place_decomps=2,
                                  place_subsets=2, place_mixtures=2, rng=r) for r in (0, 1)]
    st = class_mixture_structure(parts)
    rng = np.random.default_rng(5)
    ref = compile_spn(st, rng=0, dtype=F64)
    with torch.no_grad():
        ref.set_log_weights(ref.normalize(torch.as_tensor(rng.normal(0, 1.5, ref.n_weights))))
    plain = compile_spn(st, log_weights=ref.log_weights.detach(), dtype=F64, fuse=False, kernels=False)
    X = np.column_stack([rng.integers(0, 3, size=(12, 21)), rng.integers(0, 2, size=12)])
    mask = rng.random(X.shape) < 0.2
    w = rng.uniform(0, 2, 12)
    w[3] = 0.0
    for net in (ref, plain):
        want = sum(wb * net.hard_em_counts(X[b:b + 1], mask[b:b + 1])[0].numpy() for b, wb in enumerate(w))
        got, _ = net.hard_em_counts(X, mask, sample_weight=w)
        np.testing.assert_allclose(got.numpy(), want, rtol=1e-12, atol=1e-12)
        ones, _ = net.hard_em_counts(X, mask, sample_weight=np.ones(12))
        assert torch.equal(ones, net.hard_em_counts(X, mask)[0])
    with pytest.raises(InvalidInputError, match="sample_weight"):
        ref.hard_em_counts(X, mask, sample_weight=-w)
    # fit_hard_em: weight 2 on a sample is that sample twice
    a = compile_spn(st, log_weights=ref.log_weights.detach(), dtype=F64)
    b = compile_spn(st, log_weights=ref.log_weights.detach(), dtype=F64)
    from dashkb.tbox.engine import initial_counts

    start = initial_counts(a, 1.0)
    ra = fit_hard_em(a, X, mask, counts=start, accumulate=False, tol=0, max_epochs=3, batch_size=None,
                     sample_weight=np.r_[2.0, np.ones(11)])
    rb = fit_hard_em(b, np.vstack([X[:1], X]), np.vstack([mask[:1], mask]), counts=start, accumulate=False, tol=0,
                     max_epochs=3, batch_size=None)
    np.testing.assert_allclose(ra.counts, rb.counts, rtol=1e-12)
    np.testing.assert_allclose(ra.objective, rb.objective, rtol=1e-12)
