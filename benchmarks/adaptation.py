"""Benchmark: adapting a trained DGSM to a new building with one labelled room per class.

Three experiments, each per test floor, before and after adaptation (``dashkb train --init``,
:func:`dashkb.tbox.adaptation.adapt_model`):

* ``cold``: leave-one-floor-out within COLD-Stockholm: the default model of the other three
  floors (``cold:stockholm-F``'s default model) adapted with one labelled room per known class
  of floor F (drawn at random among the floor's rooms of that class), tested on the rest of
  floor F (the adaptation rooms left out of the test before and after);
* ``generated-to-cold``: the shipped generated-floor model, adapted and tested the same way on
  each COLD floor;
* ``cold-to-generated``: the shipped COLD-Stockholm model (all four floors), adapted with one
  room per class of a generated floor the models never saw (``--generated-seeds``, default the
  demo's 0..4), tested on the rest of that floor.

and, with ``--experiments headroom``, why a fit of only the class roots' weights
(``--method root_weights``) cannot move the decisions: per test floor, the split model's
misclassified known places, the margin ``log p(x, wrong) - log p(x, true)`` and the true
class's headroom ``max_j v_j - log p(x | true)`` (the most any reweighting of its root's
children ``v`` can raise it), and how many errors have a headroom above their margin.

With ``--experiments tune-generated``: the prior strength of ``--method all_weights``
(:func:`dashkb.tbox.adaptation.fit_all_weights`) by the same protocol on generated floors that
no other experiment tests (``--tune-seeds``, default 5..9; the shipped COLD model adapted to
each, every ``--strengths`` value on the same rooms), the best mean chosen (ties: the stiffer).

With ``--method semi_em`` (:func:`dashkb.tbox.adaptation.fit_semi_em`) the test floor's other
rooms, sorted by room id, are split alternately into two disjoint halves: the 1st, 3rd, ...
room's places are the unlabelled adaptation places (their labels unread), the 2nd, 4th, ...
room's are scored, before and after (``--both-folds`` also runs the swapped halves as a second
row; ``--halves`` scores any other method on the same scored half). ``tune-generated`` with
``--method semi_em`` compares its unlabelled weights (``--strengths``; ties: the smaller).

Figures: class accuracy (mean of per-class recall, the paper's), per-class recall, novelty ROC
AUC (known test places vs the novel ones: the authors' novel codes on COLD, every labelled
non-class place on generated floors), before and after; means over the test floors and the room
draws (``--draws``, seeds 0..D-1).

Usage::

    .venv/bin/python benchmarks/adaptation.py --cold-dataset /tmp/cold.npz [--draws 3] \\
        [--method map_em|all_weights|semi_em|...] [--offset-prior-std 2] [--prior-strength S] [--epochs N] \\
        [--unlabelled-weight L] [--gate-novel 0|1] [--halves] [--both-folds] \\
        [--learning-rate 0.002] \\
        [--experiments cold generated-to-cold cold-to-generated headroom tune-generated] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def one_room_per_class(ds, floor_mask, rng) -> list[str]:
    """One room id per known class among the rooms of the masked places (none of ``0-UN-0``)."""
    rooms = []
    for c in ds.class_names:
        ids = sorted(set(ds.room_ids[floor_mask & (ds.classes == c)].tolist()) - {"0-UN-0"})
        if ids:
            rooms.append(str(rng.choice(ids)))
    return rooms


def halves(ds, rest_mask) -> tuple[np.ndarray, np.ndarray]:
    """The disjoint halves of the masked places' rooms: sorted by room id, alternately the
    unlabelled adaptation half (the 1st, 3rd, ... room) and the scored half (the 2nd, 4th, ...)."""
    ids = sorted(set(ds.room_ids[rest_mask].tolist()))
    unl = rest_mask & np.isin(ds.room_ids, ids[0::2])
    return unl, rest_mask & np.isin(ds.room_ids, ids[1::2])


def split_rows(ds, floor_mask, rng, semi: bool, fold: int = 0):
    """The adaptation rooms (one per class), the labelled adaptation rows, the unlabelled
    adaptation rows (``semi``: every place of the unlabelled half, labels unread; else none) and
    the scored mask (the rest of the floor, or its scored half; ``fold`` 1 swaps the halves)."""
    rooms = one_room_per_class(ds, floor_mask, rng)
    in_rooms = np.isin(ds.room_ids, rooms)
    adapt_rows = np.flatnonzero(floor_mask & in_rooms & ds.is_known)
    rest = floor_mask & ~in_rooms
    if not semi:
        return rooms, adapt_rows, np.zeros(0, dtype=np.int64), rest
    unl, scored = halves(ds, rest)
    if fold == 1:
        unl, scored = scored, unl
    return rooms, adapt_rows, np.flatnonzero(unl), scored


def run_split(model, info, ds, floor_mask, novel_codes, rng, args, fold: int = 0) -> dict:
    from dashkb.tbox.evaluation import evaluate_model
    from dashkb.tbox.adaptation import adapt_model

    semi = args.method.startswith("semi_em")
    rooms, adapt_rows, unl_rows, scored = split_rows(ds, floor_mask, rng, semi or args.halves, fold)
    if not semi:
        unl_rows = None
    test = ds.subset(scored)
    names = info["class_names"]
    before = evaluate_model(model, test, model_classes=names, novel_codes=novel_codes)
    t0, c0 = time.perf_counter(), time.process_time()
    adapted, meta = adapt_model(model, info, ds, adapt_rows, method=args.method, epochs=args.epochs,
                                learning_rate=args.learning_rate, prior_strength=args.prior_strength,
                                offset_prior_std=args.offset_prior_std, unlabelled_rows=unl_rows,
                                unlabelled_weight=args.unlabelled_weight, gate_novel=args.gate_novel)
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    after = evaluate_model(adapted, test, model_classes=names, novel_codes=novel_codes)
    keep = ("accuracy", "per_class_recall", "novelty_auc", "counts")
    fit = {k: meta["adaptation"][k] for k in ("epochs", "objective_start", "objective_end", "iterations", "kl_nats",
                                              "root_kl_nats", "class_offsets", "n_unlabelled", "unlabelled_weight",
                                              "rounds", "unlabelled_mass", "gate_novel", "n_novel")
           if k in meta["adaptation"]}
    return {"rooms": rooms, "adapt_places": int(adapt_rows.size), "adapt_per_class": meta["per_class"],
            "unlabelled_places": 0 if unl_rows is None else int(unl_rows.size),
            "unlabelled_rooms": sorted(set(ds.room_ids[unl_rows].tolist())) if unl_rows is not None else [],
            "scored_places": int(scored.sum()), "scored_rooms": sorted(set(ds.room_ids[scored].tolist())),
            "adapt_s": round(seconds, 2), "adapt_cpu_s": round(cpu, 2), "fit": fit, "before": {k: before[k] for k in keep},
            "after": {k: after[k] for k in keep}}


def tune_strengths(model, info, ds, floor_mask, rng, strengths, args) -> dict:
    """The ``tune-generated`` experiment on one split: ``--method all_weights`` at each prior
    strength, or ``--method semi_em`` at each unlabelled weight (the halves protocol), the same
    adaptation rooms and test places (the generated floors' labelled non-class places as the
    novel ones)."""
    from dashkb.tbox.adaptation import adapt_model
    from dashkb.tbox.evaluation import evaluate_model

    semi = args.method == "semi_em"
    rooms, adapt_rows, unl_rows, scored = split_rows(ds, floor_mask, rng, semi)
    test = ds.subset(scored)
    names = info["class_names"]
    before = evaluate_model(model, test, model_classes=names)["accuracy"]
    after = {}
    for a in strengths:
        if semi:
            adapted, _ = adapt_model(model, info, ds, adapt_rows, method="semi_em", epochs=args.epochs,
                                     prior_strength=args.prior_strength, unlabelled_rows=unl_rows, unlabelled_weight=a,
                                     gate_novel=args.gate_novel)
        else:
            adapted, _ = adapt_model(model, info, ds, adapt_rows, method="all_weights", epochs=args.epochs,
                                     prior_strength=a)
        after[str(a)] = evaluate_model(adapted, test, model_classes=names)["accuracy"]
    return {"rooms": rooms, "adapt_places": int(adapt_rows.size), "unlabelled_places": int(unl_rows.size),
            "scored_places": int(scored.sum()), "before": before, "after": after}


def headroom(model, ds, floor_mask) -> dict:
    """The ``headroom`` experiment on one split (see the module docstring)."""
    from dashkb.tbox.adaptation import root_children_values

    sel = np.flatnonzero(floor_mask & ds.is_known)
    ll = model.class_log_likelihood(ds.cells[sel])
    joint = ll + np.log(model.class_prior_)
    y = np.searchsorted(model.classes_, ds.labels[sel])
    pred = joint.argmax(axis=1)
    wrong = np.flatnonzero(pred != y)
    vals = root_children_values(model, ds.cells[sel[wrong]])
    margin = joint[wrong, pred[wrong]] - joint[wrong, y[wrong]]
    head = np.array([vals[y[i]][k].max() for k, i in enumerate(wrong)]) - ll[wrong, y[wrong]]
    return {"known": int(sel.size), "wrong": int(wrong.size),
            "margin_nats_median": round(float(np.median(margin)), 2) if wrong.size else None,
            "headroom_nats_median": round(float(np.median(head)), 2) if wrong.size else None,
            "headroom_nats_max": round(float(head.max()), 2) if wrong.size else None,
            "headroom_above_margin": int((head > margin).sum())}


def summarise(rows: list[dict]) -> dict:
    def mean(key, when):
        v = [r[when][key] for r in rows if r[when][key] is not None]
        return float(np.mean(v)) if v else None

    out = {when: {"accuracy": mean("accuracy", when), "novelty_auc": mean("novelty_auc", when)}
           for when in ("before", "after")}
    if out["before"]["accuracy"] is not None:
        out["gain_points"] = round(100 * (out["after"]["accuracy"] - out["before"]["accuracy"]), 2)
    return out


def main(argv=None) -> int:
    from dashkb.perception.io import atomic_write_text, default_data_dir
    from dashkb.tbox import models
    from dashkb.tbox.dataset import build_cold_place_dataset, load_dataset, save_dataset
    from dashkb.tbox.evaluation import AUTHORS_NOVEL_CODES

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--cold-dataset", help="the COLD place dataset (built and written here if absent)")
    p.add_argument("--data", default=None, help="the shared data folder")
    p.add_argument("--experiments", nargs="+", default=["cold", "generated-to-cold", "cold-to-generated"],
                   help="also: headroom (the root-weight adaptation's reach, no adaptation run), "
                        "tune-generated (all_weights' prior strength on generated floors no other experiment uses)")
    p.add_argument("--floors", nargs="+", default=["4", "5", "6", "7"])
    p.add_argument("--generated-seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--tune-seeds", type=int, nargs="+", default=[5, 6, 7, 8, 9],
                   help="tune-generated: the generated floors (none of --generated-seeds)")
    p.add_argument("--strengths", type=float, nargs="+", default=None,
                   help="tune-generated: all_weights' prior strengths to compare (default 0.03 0.1 0.3 1), or with "
                        "--method semi_em its unlabelled weights (default 0.1 0.3 1)")
    p.add_argument("--draws", type=int, default=3, help="room draws per test floor (seeds 0..D-1)")
    p.add_argument("--method", default="map_em", help="a DGSM.adapt method (map_em, the default, soft_em, "
                   "gd_cll, gd_ll), class_prior, root_weights, all_weights, or one of them +class_prior")
    p.add_argument("--offset-prior-std", type=float, default=None, help="class_prior: the offsets' prior std in "
                   "temperature units (default dashkb.tbox.adaptation.CLASS_OFFSET_PRIOR_STD)")
    p.add_argument("--epochs", type=int, default=None, help="EM epochs or gradient steps (default 10), or "
                   "all_weights' L-BFGS iterations (default dashkb.tbox.adaptation.ALL_WEIGHTS_MAX_ITER)")
    p.add_argument("--learning-rate", type=float, default=None, help="the gd_* methods' Adam step (default 0.002)")
    p.add_argument("--prior-strength", type=float, default=None, help="map_em, root_weights, all_weights "
                   "(default: per class, its number of adaptation places)")
    p.add_argument("--unlabelled-weight", type=float, default=None, help="semi_em: an unlabelled place's weight "
                   "(default dashkb.tbox.adaptation.SEMI_EM_UNLABELLED_WEIGHT)")
    p.add_argument("--halves", action="store_true", help="score only the scored half of the test floor's other "
                   "rooms, as semi_em always does (so that other methods compare on the same places)")
    p.add_argument("--gate-novel", type=int, choices=(0, 1), default=None, help="semi_em: 1 leaves out the "
                   "unlabelled places the trained model calls novel (default dashkb.tbox.adaptation.SEMI_EM_GATE_NOVEL)")
    p.add_argument("--both-folds", action="store_true", help="with the halves: also the swapped fold (the scored "
                   "half unlabelled, the unlabelled half scored), a row each")
    p.add_argument("--json", metavar="FILE")
    args = p.parse_args(argv)
    halved = args.halves or args.method.startswith("semi_em")
    folds = (0, 1) if args.both_folds and halved else (0,)
    if args.strengths is None:
        args.strengths = [0.1, 0.3, 1.0] if args.method == "semi_em" else [0.03, 0.1, 0.3, 1.0]

    data = Path(args.data) if args.data else default_data_dir()
    t_start = time.perf_counter()
    result: dict = {"method": args.method, "epochs": args.epochs, "learning_rate": args.learning_rate,
                    "prior_strength": args.prior_strength, "offset_prior_std": args.offset_prior_std,
                    "unlabelled_weight": args.unlabelled_weight, "gate_novel": args.gate_novel,
                    "protocol": "halves" if halved else "rest", "folds": list(folds),
                    "draws": args.draws, "experiments": {}}
    ds = None
    if {"cold", "generated-to-cold", "headroom"} & set(args.experiments):
        path = Path(args.cold_dataset) if args.cold_dataset else None
        if path is not None and path.is_file():
            ds = load_dataset(path)
        else:
            ds = build_cold_place_dataset(data / "cold-graphspn", progress=True)
            if path is not None:
                save_dataset(ds, path)
    for exp in args.experiments:
        rows_out = []
        if exp in ("cold", "generated-to-cold"):
            init = None
            if exp == "generated-to-cold":
                init = models.default_model("generated:0", training="generated", progress=True)
            for floor in args.floors:
                model, info = init if init is not None else models.default_model(
                    f"cold:stockholm-{floor}", data_dir=data, progress=True)
                for d, fold in [(d, f) for d in range(args.draws) for f in folds]:
                    r = run_split(model, info, ds, ds.floors == floor, AUTHORS_NOVEL_CODES,
                                  np.random.default_rng(d), args, fold)
                    r.update(test_floor=floor, draw=d, fold=fold, model=info.get("name"))
                    rows_out.append(r)
                    print(f"{exp} floor {floor} draw {d} fold {fold}: {100 * r['before']['accuracy']:.1f} -> "
                          f"{100 * r['after']['accuracy']:.1f} %  AUC {r['before']['novelty_auc']} -> "
                          f"{r['after']['novelty_auc']}  rooms {r['rooms']}", flush=True)
        elif exp == "headroom":
            for floor in args.floors:
                model, info = models.default_model(f"cold:stockholm-{floor}", data_dir=data, progress=True)
                r = {"test_floor": floor, "model": info.get("name"), **headroom(model, ds, ds.floors == floor)}
                rows_out.append(r)
                print(f"{exp} floor {floor}: {r}", flush=True)
            result["experiments"][exp] = {"splits": rows_out}
            continue
        elif exp == "tune-generated":
            from dashkb.perception.generated import generated_office_floor
            from dashkb.tbox.map_dataset import build_world_place_dataset

            if set(args.tune_seeds) & set(args.generated_seeds):
                p.error("--tune-seeds must be none of --generated-seeds")
            model, info = models.default_model(None, data_dir=data, progress=True)
            tune_ds = build_world_place_dataset([generated_office_floor(s_) for s_ in args.tune_seeds], progress=True)
            for floor in sorted(set(tune_ds.floors.tolist())):
                for d in range(args.draws):
                    r = tune_strengths(model, info, tune_ds, tune_ds.floors == floor, np.random.default_rng(d),
                                       args.strengths, args)
                    r.update(test_floor=floor, draw=d, model=info.get("name"))
                    rows_out.append(r)
                    print(f"{exp} {floor} draw {d}: {100 * r['before']:.1f} -> "
                          + ", ".join(f"a={k}: {100 * v:.1f}" for k, v in r["after"].items()), flush=True)
            mean = {k: float(np.mean([r["after"][k] for r in rows_out])) for k in rows_out[0]["after"]}
            before = float(np.mean([r["before"] for r in rows_out]))
            # ties: the stiffer prior (all_weights), the smaller unlabelled weight (semi_em)
            best = max(mean, key=lambda k: (round(mean[k], 6), -float(k) if args.method == "semi_em" else float(k)))
            result["experiments"][exp] = {"splits": rows_out, "before": before, "after": mean, "chosen": float(best)}
            result["experiments"][exp]["tuned"] = "unlabelled_weight" if args.method == "semi_em" else "prior_strength"
            print(f"== {exp}: {100 * before:.1f} % before; " + ", ".join(f"a={k}: {100 * v:.1f} %" for k, v in mean.items())
                  + f"; chosen a={best}", flush=True)
            continue
        elif exp == "cold-to-generated":
            from dashkb.perception.generated import generated_office_floor
            from dashkb.tbox.map_dataset import build_world_place_dataset

            model, info = models.default_model(None, data_dir=data, progress=True)
            gen_ds = build_world_place_dataset([generated_office_floor(s) for s in args.generated_seeds],
                                               progress=True)
            for floor in sorted(set(gen_ds.floors.tolist())):
                for d, fold in [(d, f) for d in range(args.draws) for f in folds]:
                    r = run_split(model, info, gen_ds, gen_ds.floors == floor, None, np.random.default_rng(d), args,
                                  fold)
                    r.update(test_floor=floor, draw=d, fold=fold, model=info.get("name"))
                    rows_out.append(r)
                    print(f"{exp} {floor} draw {d} fold {fold}: {100 * r['before']['accuracy']:.1f} -> "
                          f"{100 * r['after']['accuracy']:.1f} %  AUC {r['before']['novelty_auc']} -> "
                          f"{r['after']['novelty_auc']}", flush=True)
        else:
            p.error(f"unknown experiment {exp!r}")
        result["experiments"][exp] = {"splits": rows_out, "mean": summarise(rows_out)}
        m = result["experiments"][exp]["mean"]
        print(f"== {exp}: class accuracy {100 * m['before']['accuracy']:.1f} -> {100 * m['after']['accuracy']:.1f} % "
              f"({m['gain_points']:+.1f} points), novelty AUC {m['before']['novelty_auc']} -> "
              f"{m['after']['novelty_auc']}", flush=True)
    result["wall_s"] = round(time.perf_counter() - t_start, 1)
    if args.json:
        atomic_write_text(args.json, json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
