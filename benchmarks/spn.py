"""Benchmark: the layer-wise SPN engine on DGSM-sized inputs, one thread.

For a batch of DGSM inputs (256 polar grids, 56 x 21 cells, 4 classes, the authors'
hyper-parameters: 14 view components, view 1/2/4, place 4/4/5; about 77 thousand weights per
class) it measures:

* log-likelihood samples/s: ``DGSM.score_samples`` (one pass of the whole model compiled as
  one network, ``DGSM.joint_spn``: every class sub-SPN, then the class root);
* MPE completions/s: ``DGSM.complete`` with a random 90 degree sector masked per grid (max-product
  upward pass of the whole model, downward pass of the best class);
* one hard-EM epoch over the batch (each class sub-SPN on its own grids, as ``fit`` does), and
  one hard-EM step of one class sub-SPN on the whole batch;
* the cost of one call on a single grid, ``predict_proba`` then ``score_samples`` (what the
  mapping loop does for each new place), and the one-off costs: building and compiling the
  model, and the first inference (compiling the joint network and the numba kernels);
* when ``spflow`` is installed: the log-likelihood pass of an SPFlow RAT-SPN (categorical leaves
  with 3 states) with about as many parameters as the DGSM, on the same grids, and the ratio.

Usage::

    .venv/bin/python benchmarks/spn.py [--batch 256] [--repeats 5] [--dataset FILE.npz]
                                       [--no-spflow] [--json FILE]

Grids come from ``--dataset`` (a place dataset file, ``dashkb.tbox.dataset.load_dataset``) when
given, else from a small synthetic generator of corridor / room scans. Timings are the best of
``--repeats`` runs after one warm-up run, wall clock, ``torch.set_num_threads(1)``; the SPFlow
runs alternate with runs of ours, so that the ratio compares passes made under the same load
(the machine is shared).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np


def _ring_edges(n_rings: int = 21) -> np.ndarray:
    widths = 0.04 * 1.15 ** np.arange(n_rings)
    return 0.3 + np.concatenate([[0.0], np.cumsum(widths)])


def synthetic_grids(n: int, rng: np.random.Generator, n_angles: int = 56, n_rings: int = 21):
    """Polar grids of corridors and rectangular rooms seen from inside, with labels 0..3."""
    edges = _ring_edges(n_rings)
    theta = np.arange(n_angles) * 2 * np.pi / n_angles
    grids = np.full((n, n_angles, n_rings), 2, dtype=np.uint8)
    labels = np.arange(n) % 4
    for i, lab in enumerate(labels):
        phi = rng.uniform(0, 2 * np.pi)
        c, s = np.cos(theta - phi), np.sin(theta - phi)
        with np.errstate(divide="ignore", invalid="ignore"):
            if lab == 0:
                a, b = rng.uniform(0.6, 1.3, 2)
                r = np.where(s > 1e-9, a / s, np.where(s < -1e-9, b / -s, np.inf))
            else:
                w, h = rng.uniform(*[(1.0, 1.6), (2.4, 3.6), (4.0, 9.0)][lab - 1], size=2)
                x0, y0 = rng.uniform(0.2, 0.8) * w, rng.uniform(0.2, 0.8) * h
                rx = np.where(c > 1e-9, (w - x0) / c, np.where(c < -1e-9, x0 / -c, np.inf))
                ry = np.where(s > 1e-9, (h - y0) / s, np.where(s < -1e-9, y0 / -s, np.inf))
                r = np.minimum(rx, ry)
        for j, rj in enumerate(r):
            grids[i, j, edges[1:] <= rj] = 0
            grids[i, j, (edges[:-1] <= rj) & (rj < edges[1:])] = 1
        flip = rng.random((n_angles, n_rings)) < 0.03
        grids[i][flip] = (grids[i][flip] + rng.integers(1, 3, size=flip.sum())) % 3
    return grids, labels


def _best(f, repeats: int) -> float:
    f()
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t)
    return best


def _spflow_rat(n_vars: int, target: int):
    """An SPFlow RAT-SPN over ``n_vars`` 3-state categorical leaves with about ``target`` parameters."""
    from spflow.meta.data.scope import Scope
    from spflow.modules.leaves.categorical import Categorical
    from spflow.zoo.rat import RatSPN

    def build(region, reps, depth):
        leaf = Categorical(scope=Scope(list(range(n_vars))), out_channels=region, num_repetitions=reps, K=3)
        return RatSPN([leaf], n_root_nodes=1, n_region_nodes=region, num_repetitions=reps, depth=depth)

    best = None
    for depth in (4, 5):
        for region in (2, 4, 6, 8, 10, 12, 16, 20, 24, 32):
            for reps in (1, 2, 3, 4, 6, 8, 10, 12, 16, 20, 24, 32):
                # leaf parameters dominate: skip hopeless sizes without building them
                if n_vars * region * reps * 3 > 4 * target:
                    continue
                m = build(region, reps, depth)
                n = sum(p.numel() for p in m.parameters())
                if best is None or abs(n - target) < abs(best[0] - target):
                    best = (n, region, reps, depth)
    n, region, reps, depth = best
    return build(region, reps, depth), {"parameters": n, "n_region_nodes": region,
                                        "num_repetitions": reps, "depth": depth, "leaf_states": 3}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, default=256, help="grids per batch (default 256)")
    ap.add_argument("--repeats", type=int, default=5, help="timed runs per figure (best is kept)")
    ap.add_argument("--dataset", default=None, help="place dataset .npz to take the grids from")
    ap.add_argument("--unknown", default="state", choices=("state", "missing"),
                    help="UNKNOWN as a third cell state (the paper) or as missing evidence")
    ap.add_argument("--no-spflow", action="store_true", help="skip the SPFlow comparison")
    ap.add_argument("--json", default=None, metavar="FILE", help="also write the figures to FILE as JSON")
    args = ap.parse_args(argv)

    import torch

    from dashkb.tbox.dgsm import DGSM
    from dashkb.tbox.engine import fit_hard_em

    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    if args.dataset:
        from dashkb.tbox.dataset import load_dataset

        ds = load_dataset(args.dataset)
        known = np.flatnonzero(ds.is_known)
        pick = rng.choice(known, size=args.batch, replace=known.size < args.batch)
        grids = ds.cells[pick]
        names = list(ds.class_names)
        labels = np.array([names.index(c) for c in ds.classes[pick]])
        source = f"dataset {args.dataset}"
    else:
        grids, labels = synthetic_grids(args.batch, rng)
        source = "synthetic corridor/room grids"
    B = len(grids)

    t0 = time.perf_counter()
    model = DGSM(unknown=args.unknown, max_epochs=1, batch_size=B, random_state=0).fit(grids, labels)
    setup_s = time.perf_counter() - t0
    n_weights = int(sum(model.n_weights_))

    t0 = time.perf_counter()
    model.score_samples(grids[:1])          # compiles the joint network and the kernels
    first_s = time.perf_counter() - t0
    ll_s = _best(lambda: model.score_samples(grids), args.repeats)
    single_s = _best(lambda: (model.predict_proba(grids[:1]), model.score_samples(grids[:1])), 3 * args.repeats)
    mask = np.zeros(grids.shape, bool)
    for i in range(B):
        mask[i, (rng.integers(grids.shape[1]) + np.arange(14)) % grids.shape[1]] = True
    mpe_s = _best(lambda: model.complete(grids, mask), args.repeats)

    x, m = model._evidence(grids.reshape(B, -1).astype(np.int64), None)
    per_class = [(spn, torch.as_tensor(np.flatnonzero(labels == c))) for spn, c in zip(model.spns_, model.classes_)]

    def epoch():
        for spn, idx in per_class:
            fit_hard_em(spn, x[idx], m[idx], max_epochs=1, batch_size=B, rng=0)

    em_s = _best(epoch, args.repeats)
    spn0 = model.spns_[0]
    step_s = _best(lambda: spn0.hard_em_counts(x, m, validate=False), args.repeats)
    lab = spn0.structure.summary()

    res = {
        "batch": B, "inputs": source, "threads": torch.get_num_threads(), "unknown": args.unknown,
        "classes": int(len(model.classes_)), "weights_per_class": model.n_weights_,
        "weights_total": n_weights, "nodes_per_class": lab["n_nodes"],
        "model_setup_s": setup_s, "first_inference_s": first_s,
        "single_grid_call_s": single_s,
        "log_likelihood": {"seconds": ll_s, "samples_per_s": B / ll_s},
        "mpe_completion": {"seconds": mpe_s, "completions_per_s": B / mpe_s},
        "hard_em": {"epoch_s": em_s, "step_one_class_s": step_s},
    }
    rows = [
        ("weights (total / per class)", f"{n_weights} / {model.n_weights_[0]}"),
        ("log-likelihood", f"{B / ll_s:9.0f} samples/s  ({1e3 * ll_s:.1f} ms per batch)"),
        ("MPE completion (90 deg masked)", f"{B / mpe_s:9.0f} completions/s  ({1e3 * mpe_s:.1f} ms per batch)"),
        ("hard-EM epoch (batch, all classes)", f"{1e3 * em_s:9.1f} ms"),
        ("hard-EM step (one class, batch)", f"{1e3 * step_s:9.1f} ms"),
        ("one grid: predict_proba + score_samples", f"{1e3 * single_s:9.1f} ms"),
        ("setup: build, compile, 1 epoch / 1st inference", f"{setup_s:6.1f} s / {first_s:.1f} s"),
    ]

    if not args.no_spflow:
        try:
            import spflow  # noqa: F401
        except ImportError:
            res["spflow"] = None
            rows.append(("SPFlow RAT-SPN", "spflow not installed"))
        else:
            rat, info = _spflow_rat(grids.shape[1] * grids.shape[2], n_weights)
            xf = torch.as_tensor(grids.reshape(B, -1).astype(np.float32))

            def rat_ll():
                with torch.no_grad():
                    return rat.log_likelihood(xf)

            # interleaved with ours, so that both see the same load of a shared machine
            rat_ll()
            rat_s, ours_s = float("inf"), float("inf")
            for _ in range(args.repeats):
                t = time.perf_counter()
                rat_ll()
                rat_s = min(rat_s, time.perf_counter() - t)
                t = time.perf_counter()
                model.score_samples(grids)
                ours_s = min(ours_s, time.perf_counter() - t)
            ll_s = min(ll_s, ours_s)
            res["log_likelihood"] = {"seconds": ll_s, "samples_per_s": B / ll_s}
            rows[1] = ("log-likelihood", f"{B / ll_s:9.0f} samples/s  ({1e3 * ll_s:.1f} ms per batch)")
            ratio = (B / ll_s) / (B / rat_s)
            import importlib.metadata as md

            res["spflow"] = {"version": md.version("spflow"), **info, "seconds": rat_s,
                             "samples_per_s": B / rat_s, "ratio_ours_over_spflow": ratio}
            rows.append((f"SPFlow {md.version('spflow')} RAT-SPN ({info['parameters']} params)",
                         f"{B / rat_s:9.0f} samples/s  ({1e3 * rat_s:.1f} ms per batch)"))
            rows.append(("throughput ratio (ours / SPFlow)", f"{ratio:9.2f} x"))

    width = max(len(k) for k, _ in rows)
    print(f"SPN engine benchmark: batch {B}, {source}, 1 thread")
    for k, v in rows:
        print(f"  {k:<{width}}  {v}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
