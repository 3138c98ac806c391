"""Benchmark: training the default DGSMs, and how good they are.

For each training set it trains a DGSM with :func:`dashkb.tbox.models.train_model` (the code
``dashkb build`` / ``dashkb demo`` use) with the DGSM's default hyper-parameters, or with
``--paper`` the authors' learning recipe (``DGSM.PAPER_RECIPE``),
and reports the places, the training wall and CPU time, the epochs and whether hard EM
converged, and on held-out places: the class accuracy (mean per-class recall, the paper's),
the plain accuracy, the novelty ROC AUC (``score_samples``, known vs novel), and the share of
held-out known and novel places below the novelty threshold chosen on the training places.

Training sets (``--train``, repeatable):

* ``cold-loo:F``: COLD-Stockholm without floor F (the model ``dashkb build --world
  cold:stockholm-F`` uses), evaluated on floor F;
* ``generated``: the default generated floors (seeds 100..107), evaluated on the generated
  floors ``--eval-seeds`` (default 0..4, the demo's: never trained on) and, with the COLD data,
  on every COLD-Stockholm place of a known class (``--eval-cold``).

Usage::

    .venv/bin/python benchmarks/train_default_model.py --train cold-loo:7 --train generated \\
        [--paper] [--max-epochs N] [--hyper KEY=VALUE ...] [--eval-seeds 0 1 2] [--eval-cold] \\
        [--cold-dataset FILE.npz] [--save-shipped] [--json FILE]

``--save-shipped`` writes the ``generated`` model (default hyper-parameters only) as the
shipped model, as ``python -m dashkb.tbox.models --train-shipped`` does. Timings are wall
clock and process CPU time; on a shared machine the CPU time is the better guide.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _evaluate(model, info, ds, rows_known, rows_novel) -> dict:
    from dashkb.tbox.metrics import class_accuracy, confusion_matrix, roc_auc

    out: dict = {"n_known": int(rows_known.size), "n_novel": int(rows_novel.size)}
    t0 = time.perf_counter()
    rows = np.concatenate([rows_known, rows_novel])
    ll = np.asarray(model.score_samples(ds.cells[rows]), dtype=float)
    pred = np.asarray(model.predict(ds.cells[rows]))
    out["eval_s"] = round(time.perf_counter() - t0, 2)
    k = rows_known.size
    y = ds.labels[rows_known]
    cm = confusion_matrix(y, pred[:k], len(ds.class_names))
    out["class_accuracy"] = class_accuracy(cm)
    out["accuracy"] = float((pred[:k] == y).mean())
    out["confusion"] = cm.tolist()
    thr = info["novelty_threshold"]
    out["known_below_threshold"] = float((ll[:k] < thr).mean())
    if rows_novel.size:
        out["novel_below_threshold"] = float((ll[k:] < thr).mean())
        out["novelty_auc"] = roc_auc(ll, np.r_[np.ones(k, bool), np.zeros(rows_novel.size, bool)])
    return out


def _train(ds, rows, hyper, progress):
    from dashkb.tbox.models import train_model

    c0, t0 = time.process_time(), time.perf_counter()
    model, info = train_model(ds, rows, hyper, progress=progress)
    info["train_wall_s"] = round(time.perf_counter() - t0, 2)
    info["train_cpu_s"] = round(time.process_time() - c0, 2)
    return model, info


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--train", action="append", required=True, help="cold-loo:F or generated (repeatable)")
    p.add_argument("--paper", action="store_true", help="the authors' recipe (DGSM.PAPER_RECIPE)")
    p.add_argument("--max-epochs", type=int, help="override the DGSM's max_epochs")
    p.add_argument("--hyper", action="append", default=[], metavar="KEY=VALUE", help="a DGSM hyper-parameter")
    p.add_argument("--eval-seeds", type=int, nargs="*", default=[0, 1, 2, 3, 4])
    p.add_argument("--eval-cold", action="store_true", help="also evaluate the generated model on COLD")
    p.add_argument("--cold-dataset", help="a COLD place dataset file (default: build it, cached)")
    p.add_argument("--save-shipped", action="store_true")
    p.add_argument("--json")
    args = p.parse_args(argv)

    from dashkb.perception.generated import generated_office_floor
    from dashkb.tbox import models
    from dashkb.tbox.dataset import build_world_place_dataset, load_dataset

    hyper = {}
    if args.paper:
        from dashkb.tbox.dgsm import DGSM

        hyper.update(DGSM.PAPER_RECIPE)
    for kv in args.hyper:
        k, _, v = kv.partition("=")
        try:
            hyper[k] = json.loads(v)
        except json.JSONDecodeError:
            hyper[k] = v
    if args.max_epochs is not None:
        hyper["max_epochs"] = args.max_epochs

    cold_ds = None

    def get_cold():
        nonlocal cold_ds
        if cold_ds is None:
            if args.cold_dataset:
                cold_ds = load_dataset(args.cold_dataset)
            else:
                spec = models.training_spec(None, training="cold")
                cold_ds, _ = models.training_dataset(spec, cache_dir=models.default_cache_dir(), progress=True)
        return cold_ds

    results = []
    for what in args.train:
        row: dict = {"train": what}
        if what.startswith("cold-loo:"):
            floor = what.partition(":")[2]
            ds = get_cold()
            tr = np.flatnonzero((ds.floors != floor) & ds.is_known)
            model, info = _train(ds, tr, hyper, True)
            te_k = np.flatnonzero((ds.floors == floor) & ds.is_known)
            te_n = np.flatnonzero((ds.floors == floor) & ds.is_novel)
            row["eval"] = {f"cold floor {floor}": _evaluate(model, info, ds, te_k, te_n)}
        elif what == "generated":
            spec = models.training_spec(None, training="generated")
            t0 = time.perf_counter()
            ds, tr = models.training_dataset(spec, progress=True)
            row["places_s"] = round(time.perf_counter() - t0, 2)
            model, info = _train(ds, tr, hyper, True)
            ev = build_world_place_dataset([generated_office_floor(s) for s in args.eval_seeds], progress=True)
            row["eval"] = {f"generated seeds {args.eval_seeds}": _evaluate(
                model, info, ev, np.flatnonzero(ev.is_known), np.flatnonzero(ev.is_novel))}
            if args.eval_cold:
                c = get_cold()
                row["eval"]["cold all floors"] = _evaluate(model, info, c, np.flatnonzero(c.is_known),
                                                           np.flatnonzero(c.is_novel))
            if args.save_shipped:
                if hyper:
                    print("--save-shipped ignored: the shipped model has the default hyper-parameters", file=sys.stderr)
                else:
                    info.update(format=models.CACHE_FORMAT, version=models.CACHE_VERSION,
                                key=models.model_key(spec, None), trained_on=spec.trained_on,
                                description=spec.describe(), versions=models._versions(),
                                created=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                                trained_by="benchmarks/train_default_model.py --save-shipped")
                    models.save_entry(model, info, models.shipped_model_path(), portable=True)
                    row["shipped"] = str(models.shipped_model_path())
        else:
            p.error(f"--train {what!r}: expected cold-loo:F or generated")
        row["train_info"] = {k: info[k] for k in ("n_train", "per_class", "fit_s", "train_wall_s", "train_cpu_s",
                                                  "epochs", "converged", "train_accuracy", "novelty_threshold",
                                                  "hyper_parameters")}
        results.append(row)
        print(json.dumps(row, indent=1), file=sys.stderr, flush=True)

    print(f"{'training':<12}{'places':>7}{'epochs':>12}{'wall s':>8}{'cpu s':>8}  {'evaluated on':<26}"
          f"{'cls acc':>8}{'acc':>7}{'AUC':>7}{'known<t':>8}{'novel<t':>8}")
    for r in results:
        ti = r["train_info"]
        ep = "/".join(map(str, ti["epochs"]))
        for name, e in r["eval"].items():
            print(f"{r['train']:<12}{ti['n_train']:>7}{ep:>12}{ti['train_wall_s']:>8.0f}{ti['train_cpu_s']:>8.0f}  "
                  f"{name:<26}{e['class_accuracy']:>8.3f}{e['accuracy']:>7.3f}{e.get('novelty_auc', float('nan')):>7.3f}"
                  f"{e['known_below_threshold']:>8.3f}{e.get('novel_below_threshold', float('nan')):>8.3f}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
