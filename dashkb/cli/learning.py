"""``dashkb dataset cold|map``, ``dashkb evaluate cold``, ``dashkb train`` and ``dashkb test``:
place datasets and the DGSM experiments (keys in docs/cli.md)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from dashkb.cli.common import add_data, add_json, cold_root, write_json


def _cmd_dataset_cold(args: argparse.Namespace) -> int:
    import time

    from dashkb.tbox.dataset import build_cold_place_dataset

    root = cold_root(args.data)
    t0 = time.perf_counter()
    if getattr(args, "grids", "map") == "drive":
        from dashkb.tbox.map_dataset import build_cold_drive_dataset

        ds = build_cold_drive_dataset(root, args.building, jobs=args.jobs, cache_dir=args.drive_cache, slam=args.slam,
                                      progress=True)
    else:
        ds = build_cold_place_dataset(root, args.building, progress=True)
    return _report_dataset(args, ds, time.perf_counter() - t0)


def _cmd_dataset_map(args: argparse.Namespace) -> int:
    import time

    from dashkb.tbox.map_dataset import build_map_place_dataset

    t0 = time.perf_counter()
    ds = build_map_place_dataset(args.map, args.labels, grids=args.grids, name=args.name,
                                 ontology=tuple(args.ontology or ()), spacing=args.spacing, rng=args.seed,
                                 slam=args.slam, progress=True)
    return _report_dataset(args, ds, time.perf_counter() - t0)


def _report_dataset(args: argparse.Namespace, ds, seconds: float) -> int:
    from dashkb.tbox.dataset import dataset_counts
    from dashkb.tbox.dataset_file import save_dataset

    out = save_dataset(ds, args.out)
    counts = dataset_counts(ds)
    floors = list(counts["by_floor"])
    codes = list(counts["by_category"])
    name_of = {str(c): str(n) for c, n in zip(ds.codes, ds.categories)}
    cls_of = {str(c): (str(k) or ("unlabelled" if u else "novel"))
              for c, k, u in zip(ds.codes, ds.classes, ds.is_unlabelled)}
    print(f"{ds.building}: {counts['places']} places from {len(set(ds.sequences.tolist()))} sequences "
          f"in {seconds:.1f} s -> {out}")
    head = f"{'code':<5} {'category':<22} {'class':<13}" + "".join(f"{'floor ' + f:>9}" for f in floors) + f"{'total':>8}"
    print(head)
    for c in codes:
        row = "".join(f"{counts['by_floor'][f].get(c, 0):>9}" for f in floors)
        print(f"{c:<5} {name_of[c][:22]:<22} {cls_of[c]:<13}{row}{counts['by_category'][c]:>8}")
    print("-" * len(head))
    for k in counts["by_class"]:
        row = "".join(f"{counts['by_floor_class'][f].get(k, 0):>9}" for f in floors)
        print(f"{'':<5} {'':<22} {k:<13}{row}{counts['by_class'][k]:>8}")
    total_row = "".join(f"{sum(counts['by_floor'][f].values()):>9}" for f in floors)
    print(f"{'':<5} {'all':<22} {'':<13}{total_row}{counts['places']:>8}")
    write_json(args.json, {**counts, "building": ds.building, "grids": ds.params.get("grids", "map"),
                            "slam": ds.params.get("slam"), "build_seconds": round(seconds, 3), "out": str(out)})
    return 0


def _hyper(pairs: list[str] | None) -> dict:
    """``KEY=VALUE`` pairs as DGSM hyper-parameters (VALUE read as JSON, else as text)."""
    from dashkb.errors import InvalidInputError

    out = {}
    for item in pairs or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise InvalidInputError(f"--hyper wants KEY=VALUE, got {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def _dgsm_factory(args: argparse.Namespace):
    from dashkb.tbox.evaluation import default_model_factory

    hyper = {"random_state": args.seed, **_hyper(args.hyper)}
    return default_model_factory(**hyper)


def _cmd_evaluate_cold(args: argparse.Namespace) -> int:
    from dashkb.tbox.dataset import build_cold_place_dataset
    from dashkb.tbox.dataset_file import load_dataset
    from dashkb.tbox.evaluation import AUTHORS_NOVEL_CODES, evaluate_cold, format_table

    root = cold_root(args.data)
    if args.dataset:
        ds = load_dataset(args.dataset)
        if args.grids and ds.params.get("grids", "map") != args.grids:
            from dashkb.errors import InvalidInputError

            raise InvalidInputError(f"--grids {args.grids}: the dataset {args.dataset} has grids from the "
                                    f"{ds.params.get('grids', 'map')}")
    elif args.grids == "drive":
        from dashkb.tbox.map_dataset import build_cold_drive_dataset

        ds = build_cold_drive_dataset(root, args.building, jobs=args.jobs, cache_dir=args.drive_cache, slam=args.slam,
                                      progress=True)
    else:
        ds = build_cold_place_dataset(root, args.building, progress=True)
    if args.classes:
        from dashkb.tbox.dataset import with_classes

        ds = with_classes(ds, args.classes)
    novel = None if args.novel == ["all"] else (args.novel or list(AUTHORS_NOVEL_CODES))
    svm_grid = (args.svm_C, args.svm_gamma) if args.svm_C or args.svm_gamma else None
    if svm_grid is not None:
        from dashkb.tbox.baselines import DEFAULT_CS, DEFAULT_GAMMAS

        svm_grid = (svm_grid[0] or DEFAULT_CS, svm_grid[1] or DEFAULT_GAMMAS)
    oc_grid = (args.oc_nu, args.oc_gamma) if args.oc_nu or args.oc_gamma else None
    if oc_grid is not None:
        from dashkb.tbox.baselines import DEFAULT_NUS, DEFAULT_OC_GAMMAS

        oc_grid = (oc_grid[0] or DEFAULT_NUS, oc_grid[1] or DEFAULT_OC_GAMMAS)
    result = evaluate_cold(ds, cold_root=root, make_model=_dgsm_factory(args), floors=args.floors,
                           novel_codes=novel, svm_grid=svm_grid, ocsvm_grid=oc_grid,
                           completion_rng=args.seed, figures_dir=args.figures, progress=True)
    result["dataset"] = {"path": args.dataset, "building": ds.building, "places": len(ds),
                         "grids": ds.params.get("grids", "map"), "slam": ds.params.get("slam"),
                         "classes": list(ds.class_names)}
    print(format_table(result))
    print(f"(SVM and one-class SVM parameters chosen on each test split, as in the paper; "
          f"wall time {result['wall_s']:.1f} s)")
    for name, path in result.get("figures", {}).items():
        print(f"wrote {path}")
    write_json(args.json, result)
    return 0


def _train_dataset(args: argparse.Namespace):
    """The dataset of `dashkb train`, with --classes applied."""
    from dashkb.tbox.dataset import with_classes
    from dashkb.tbox.dataset_file import load_dataset

    ds = load_dataset(args.dataset)
    if args.classes:
        ds = with_classes(ds, args.classes, ontology=tuple(args.ontology or ()))
    return ds


def _cmd_train(args: argparse.Namespace) -> int:
    import numpy as np

    from dashkb.errors import InvalidInputError
    from dashkb.perception.io import atomic_write_text
    from dashkb.tbox.adaptation import adapt_model
    from dashkb.tbox.models import load_trained, train_model

    ds = _train_dataset(args)
    floors = [str(f) for f in args.floors] if args.floors else sorted(set(ds.floors.tolist()))
    missing = sorted(set(floors) - set(ds.floors.tolist()))
    if missing:
        raise InvalidInputError(f"floors {missing} have no places in {args.dataset}; its floors: "
                                f"{sorted(set(ds.floors.tolist()))}")
    pool = np.isin(ds.floors, floors) & ds.is_known
    if args.rooms:
        unknown_rooms = sorted(set(args.rooms) - set(ds.room_ids[pool].tolist()))
        if unknown_rooms:
            raise InvalidInputError(f"rooms {unknown_rooms} hold no known-class places of {args.dataset} "
                                    f"(floors {', '.join(floors)})")
        pool &= np.isin(ds.room_ids, args.rooms)
    rows = np.flatnonzero(pool)
    hyper = {"random_state": args.seed, **_hyper(args.hyper)}
    unlabelled = None
    if args.init and args.adapt == "semi_em":
        if not args.rooms:
            raise InvalidInputError("--adapt semi_em needs --rooms: the labelled rooms (the other places of --floors "
                                    "are its unlabelled places)")
        unlabelled = np.flatnonzero(np.isin(ds.floors, floors) & ~np.isin(ds.room_ids, args.rooms))
    elif args.unlabelled_weight is not None:
        raise InvalidInputError("--unlabelled-weight is for --init with --adapt semi_em only")
    if args.init:
        init, init_info = load_trained(args.init)
        model, meta = adapt_model(init, init_info, ds, rows, method=args.adapt, epochs=args.epochs,
                                  learning_rate=args.learning_rate, prior_strength=args.prior_strength,
                                  unlabelled_rows=unlabelled, unlabelled_weight=args.unlabelled_weight)
        what = f"adapted {args.init} ({args.adapt}, {meta['adaptation']['epochs']} epochs) with"
    else:
        if len(np.unique(ds.labels[rows])) < 2:
            raise InvalidInputError(f"floors {floors} hold known places of fewer than 2 classes")
        model, meta = train_model(ds, rows, hyper)
        what = "trained a DGSM on"
    model.save(args.out)
    meta.update({"model": str(args.out), "name": Path(args.out).stem, "source": "dashkb train",
                 "floors": floors, "rooms": list(args.rooms or []), "dataset": str(args.dataset),
                 "building": ds.building})
    atomic_write_text(str(args.out) + ".meta.json", json.dumps(meta, indent=2) + "\n")
    per_class = meta["per_class"]
    print(f"{what} {len(rows)} known places of floors {', '.join(floors)} "
          f"({', '.join(f'{k} {v}' for k, v in per_class.items())}) in {meta['fit_s']:.1f} s -> {args.out}")
    write_json(args.json, meta)
    return 0


def _cmd_test(args: argparse.Namespace) -> int:
    from dashkb.tbox.dataset import with_classes
    from dashkb.tbox.dataset_file import load_dataset
    from dashkb.tbox.evaluation import evaluate_model
    from dashkb.tbox.models import load_trained

    model, info = load_trained(args.model)
    ds = load_dataset(args.dataset)
    if args.floors:
        import numpy as np

        ds = ds.subset(np.isin(ds.floors, [str(f) for f in args.floors]))
    names = info.get("class_names")
    if names and tuple(names) != ds.class_names:  # novelty is relative to the model's classes
        ds = with_classes(ds, names, ontology=tuple(args.ontology or ()), strict=False)
    result = evaluate_model(model, ds, model_classes=names, novel_codes=args.novel)
    result["model"] = {"path": str(args.model), "name": info.get("name", Path(args.model).stem),
                       "source": info.get("source", "file")}
    result["dataset"] = {"path": str(args.dataset), "building": ds.building, "places": len(ds)}
    c = result["counts"]
    print(f"{args.model} on {args.dataset}: {c['known']} known, {c['novel']} novel, {c['excluded']} excluded places")
    acc = result["accuracy"]
    print(f"  class accuracy: {'-' if acc is None else f'{100 * acc:.1f} %'} (mean of per-class recall)")
    auc = result["novelty_auc"]
    print(f"  novelty AUC:    {'-' if auc is None else f'{auc:.3f}'}")
    conf = result["confusion"]
    if conf["matrix"] is not None:
        names = conf["classes"]
        print("  confusion [%] (row = true class; last column: places): " + " | ".join(n.replace("_", " ") for n in names))
        for n, row, counts in zip(names, conf["matrix"], conf["counts"]):
            print(f"    {n.replace('_', ' '):<14}" + "".join("      -" if v is None else f"{100 * v:7.1f}" for v in row)
                  + f"{sum(counts):8d}")
    write_json(args.json, result)
    return 0


def add_dataset(sub) -> None:
    """The ``dataset`` command, its two subcommands and their options."""
    dataset = sub.add_parser("dataset", help="build data sets")
    dataset_sub = dataset.add_subparsers(dest="what", metavar="WHAT")
    p = dataset_sub.add_parser("cold", help="the COLD place dataset: a polar grid per topological-map place")
    add_data(p)
    p.add_argument("--building", default="Stockholm", help="COLD building folder (default Stockholm)")
    p.add_argument("--out", required=True, metavar="FILE", help="dataset file to write (.npz)")
    p.add_argument("--grids", choices=("map", "drive"), default="map",
                   help="each place's grid from the floor map (default) or from the robot's own map along a "
                        "simulated drive of its sequence")
    add_drive_options(p)
    add_json(p)
    p.set_defaults(func=_cmd_dataset_cold)
    p = dataset_sub.add_parser("map", help="the place dataset of any labelled map (your own building)")
    p.add_argument("map", metavar="MAP.yaml", help="a ROS map.yaml (with its image)")
    p.add_argument("--labels", required=True, metavar="LABELS.json",
                   help='room polygons: COLD labels.json, or {"rooms": [{"category": NAME_OR_CODE, '
                        '"polygon": [[x, y], ...]}, ...]}')
    p.add_argument("--out", required=True, metavar="FILE", help="dataset file to write (.npz)")
    p.add_argument("--grids", choices=("map", "drive"), default="map",
                   help="places on the free-space lattice with grids from the map (default), or along a simulated "
                        "drive with grids from the robot's own map")
    add_slam(p)
    p.add_argument("--ontology", nargs="+", metavar="EXTRA.ttl", help="Turtle files with your own categories")
    p.add_argument("--name", help="the building/floor name in the dataset (default: the map folder's name)")
    p.add_argument("--spacing", type=float, default=0.8, help="lattice spacing in m (default 0.8)")
    p.add_argument("--seed", type=int, default=None,
                   help="map: shift the lattice by a random offset; drive: the drive's seed (default 0)")
    add_json(p)
    p.set_defaults(func=_cmd_dataset_map)


def add_drive_options(p: argparse.ArgumentParser) -> None:
    """The drive-dataset options of ``dataset cold`` and ``evaluate cold`` (``--grids drive``)."""
    p.add_argument("--jobs", type=int, default=1, help="with --grids drive: sequences driven at once (processes)")
    p.add_argument("--drive-cache", metavar="DIR", help="with --grids drive: keep each sequence's grids here, so "
                   "that a build resumes (keyed on the SLAM's configuration and code)")
    add_slam(p)


def add_slam(p: argparse.ArgumentParser) -> None:
    """The drive's SLAM (``--grids drive``), the graph by default as for ``dashkb map``."""
    p.add_argument("--slam", choices=("graph", "rbpf"), default="graph",
                   help="with --grids drive: the SLAM the robot maps with (default graph; rbpf: the particle filter)")


def add_dgsm(p: argparse.ArgumentParser) -> None:
    """The DGSM options of ``evaluate cold`` and ``train``."""
    p.add_argument("--hyper", action="append", metavar="KEY=VALUE",
                   help="a DGSM hyper-parameter (repeatable), e.g. max_epochs=20 (default: the DGSM's "
                        "recommended recipe; the authors' is DGSM.PAPER_RECIPE: pseudo_count=20 "
                        "max_epochs=100 score_unknown=state)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")


def add_evaluate(sub) -> None:
    """The ``evaluate`` command, its ``cold`` subcommand and its options."""
    evaluate = sub.add_parser("evaluate", help="run the paper's experiments")
    evaluate_sub = evaluate.add_subparsers(dest="what", metavar="WHAT")
    p = evaluate_sub.add_parser("cold", help="COLD leave-one-floor-out: DGSM vs SVM accuracy, novelty AUC, "
                                "completion (DASH section 6)")
    add_data(p)
    p.add_argument("--dataset", metavar="FILE", help="a place dataset (default: built from --data)")
    p.add_argument("--building", default="Stockholm", help="COLD building when building the dataset")
    p.add_argument("--grids", choices=("map", "drive"), default=None,
                   help="when building the dataset: grids from the floor map (default) or from the robot's own "
                        "map along simulated drives (slow: minutes per sequence)")
    add_drive_options(p)
    p.add_argument("--classes", nargs="+", metavar="KEY", help="the classes (default the four known ones; "
                   "e.g. add meeting_room)")
    p.add_argument("--figures", metavar="DIR", help="write the figures (confusion, ROC, prototypes, completions) there")
    p.add_argument("--floors", nargs="+", default=["4", "5", "6", "7"], help="floors of the splits (default 4 5 6 7)")
    p.add_argument("--novel", nargs="+", metavar="CODE",
                   help="novel category codes (default the authors': MR LMR EV KT LR; 'all' = every "
                        "labelled category that is not a known class)")
    p.add_argument("--svm-C", dest="svm_C", type=float, nargs="+", help="grid of the SVM's C (chosen on the test split)")
    p.add_argument("--svm-gamma", type=float, nargs="+", help="grid of the SVM's gamma x n_features")
    p.add_argument("--oc-nu", type=float, nargs="+", help="grid of the one-class SVM's nu (chosen on the test split)")
    p.add_argument("--oc-gamma", type=float, nargs="+", help="grid of the one-class SVM's gamma x n_features")
    add_dgsm(p)
    add_json(p)
    p.set_defaults(func=_cmd_evaluate_cold)


def add_train(sub) -> None:
    """The ``train`` command and its options."""
    p = sub.add_parser("train", help="train a DGSM on the known places of chosen floors of a dataset, or adapt "
                       "a trained one to a few labelled rooms of a new building (--init)")
    p.add_argument("--dataset", required=True, metavar="FILE", help="a place dataset (.npz)")
    p.add_argument("--floors", nargs="+", help="train on these floors (default all)")
    p.add_argument("--rooms", nargs="+", metavar="ROOM_ID", help="only the places of these rooms (e.g. the few "
                   "labelled rooms of a new building, with --init)")
    p.add_argument("--classes", nargs="+", metavar="KEY",
                   help="the classes to train (default the ontology's four: corridor doorway small_office "
                        "large_office); a category is trained as its known class or its label as a key, e.g. "
                        "meeting_room; places of other categories are novel")
    p.add_argument("--ontology", nargs="+", metavar="EXTRA.ttl", help="Turtle files with your own categories")
    p.add_argument("--init", metavar="MODEL", help="fine-tune this trained model (a `dashkb train` model or a "
                   "shipped/cached default model) from its weights instead of training anew")
    p.add_argument("--adapt", choices=("map_em", "gd_cll", "gd_ll", "soft_em", "class_prior", "map_em+class_prior",
                                       "root_weights", "all_weights", "semi_em"),
                   default="map_em",
                   help="with --init: the fine-tuning (default map_em: hard EM with the trained weights as a "
                        "Dirichlet prior; gd_cll: Adam on the conditional log-likelihood; class_prior: only the "
                        "class weights, a MAP fit of one log-offset per class; root_weights: only each class "
                        "root's weights, a MAP fit of the conditional log-likelihood; all_weights: every sum's "
                        "weights, that MAP fit through the whole network; semi_em: map_em on the --rooms plus every "
                        "other place of --floors unlabelled, weighted by its class posterior)")
    p.add_argument("--epochs", type=int, default=None, help="with --init: fine-tuning epochs (default 10; "
                   "all_weights: L-BFGS iterations, default 30; semi_em: EM rounds, default 10)")
    p.add_argument("--unlabelled-weight", type=float, default=None, help="with --adapt semi_em: an unlabelled "
                   "place's weight against a labelled one's 1 (default 0.3)")
    p.add_argument("--learning-rate", type=float, default=None, help="with --init and gd_*: Adam step (default 0.002)")
    p.add_argument("--prior-strength", type=float, default=None,
                   help="with --init and map_em, root_weights, all_weights or semi_em: the trained weights' worth in samples "
                        "per sum (default: each class's number of adaptation places; all_weights 0.1)")
    p.add_argument("--out", required=True, metavar="MODEL", help="model file to write (and MODEL.meta.json)")
    add_dgsm(p)
    add_json(p)
    p.set_defaults(func=_cmd_train)


def add_test(sub) -> None:
    """The ``test`` command and its options."""
    p = sub.add_parser("test", help="accuracy, confusion and novelty AUC of a trained DGSM on a dataset")
    p.add_argument("--model", required=True, metavar="MODEL", help="a model from `dashkb train`")
    p.add_argument("--dataset", required=True, metavar="FILE", help="a place dataset (any building)")
    p.add_argument("--floors", nargs="+", help="test on these floors only (default all)")
    p.add_argument("--novel", nargs="+", metavar="CODE",
                   help="count only these codes as novel (default: every category the model does not know)")
    p.add_argument("--ontology", nargs="+", metavar="EXTRA.ttl", help="Turtle files with your own categories")
    add_json(p)
    p.set_defaults(func=_cmd_test)
