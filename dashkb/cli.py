"""The ``dashkb`` command. Thin: it parses arguments and calls the packages.

Every command that reports figures takes ``--json FILE`` and writes them there (atomically);
the README documents the keys of each.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from dashkb import __version__
from dashkb.errors import DashkbError

__all__ = ["main", "build_parser"]


def _write_json(path: str | None, payload: dict) -> None:
    if not path:
        return
    from dashkb.perception.io import atomic_write_text, json_default

    atomic_write_text(path, json.dumps(payload, indent=2, sort_keys=False, default=json_default) + "\n")


def _add_json(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", metavar="FILE", help="also write the figures to FILE as JSON")


def _add_pose_options(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--poses", metavar="FILE", default=None,
                   help="use your own SLAM's poses instead of ours: TUM (t x y z qx qy qz qw) or CSV (t,x,y,theta); "
                        "scans are integrated at the poses interpolated to their times")
    g.add_argument("--pose-topic", metavar="TOPIC", default=None,
                   help="... or a bag topic of geometry_msgs/PoseStamped, PoseWithCovarianceStamped or nav_msgs/Odometry")


def _add_data(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", metavar="DIR", default=None,
                   help="folder of shared real data (default: $DASHKB_DATA, else ../shared/data)")


# ---------------------------------------------------------------------------------------------
# dashkb info
# ---------------------------------------------------------------------------------------------

def _cmd_info(args: argparse.Namespace) -> int:
    from dashkb.perception.diagnosis import diagnose_odometry
    from dashkb.perception.sensors import SensorStream
    from dashkb.perception.sources import open_source, summarize

    stream = open_source(args.path, scan_topic=args.scan_topic, odom_topic=args.odom_topic)
    messages = list(stream)
    summary = summarize(SensorStream(messages, source=stream.source, meta=stream.meta, problems=stream.problems))
    # the odometry diagnosis: {"line": None, "time": t or None, "message"} after the reader's lines
    summary["problems"] = summary["problems"] + diagnose_odometry(messages)
    print(f"{args.path}")
    print(f"  format:      {summary['format']}")
    print(f"  scans:       {summary['scans']}")
    print(f"  odometry:    {summary['odometry']}")
    b = summary["beams"]
    if b:
        print(f"  beams:       {b['count']} from {b['angle_min_deg']:.2f} to {b['angle_max_deg']:.2f} deg, "
              f"range {b['range_min_m']:.2f}-{b['range_max_m']:.2f} m, no return {100 * b['no_return_fraction']:.1f} %")
    span = summary["time_span_s"]
    print(f"  time span:   {'unknown (the file has no clock)' if span is None else f'{span:.3f} s'}")
    print(f"  reference:   {'yes' if summary['reference_poses'] else 'no'}")
    shown = {"format", "scans", "odometry", "beams", "time_span_s"}
    details = {k: v for k, v in summary.get("meta", {}).items() if k not in shown}
    if details:
        print("  details:     " + ", ".join(f"{k}={v}" for k, v in details.items()))
    probs = summary["problems"]
    print(f"  problems:    {len(probs)}")
    for p in probs[:50]:
        where = (f"line {p['line']}" if p.get("line") is not None
                 else f"t={p['time']:.3f} s" if p.get("time") is not None else "log")
        print(f"    {where}: {p['message']}")
    if len(probs) > 50:
        print(f"    ... and {len(probs) - 50} more (all are in --json)")
    _write_json(args.json, summary)
    return 0


# ---------------------------------------------------------------------------------------------
# dashkb show
# ---------------------------------------------------------------------------------------------

def _cmd_show_map(args: argparse.Namespace) -> int:
    from dashkb.perception.world import world_from_name

    world = world_from_name(args.world, data_dir=args.data)
    from dashkb.perception.figures import draw_world
    from dashkb.tbox.ontology import categories

    cats = categories()  # room names from ontology/categories.ttl, e.g. "one-person office (1PO)"

    def label_of(room) -> str:
        cat = cats.get(room.code)
        return f"{cat.label} ({room.code})" if cat is not None else room.code

    out = draw_world(world, args.out, labels=not args.no_labels, label_of=label_of)
    print(f"wrote {out}")
    return 0


def _cold_root(data: str | None) -> Path:
    """The COLD folder: ``DIR/cold-graphspn`` if it exists, else ``DIR`` itself (when it holds
    ``topomaps/``), for ``--data DIR``; default ``<shared data>/cold-graphspn``."""
    from dashkb.perception.io import default_data_dir

    base = Path(data) if data else default_data_dir()
    if (base / "cold-graphspn").is_dir() or not (base / "topomaps").is_dir():
        return base / "cold-graphspn"
    return base


def _cmd_show_place(args: argparse.Namespace) -> int:
    from dashkb.errors import InvalidInputError
    from dashkb.perception.place_figure import draw_places

    if args.dataset:
        from dashkb.tbox.dataset import example_indices, load_dataset, place_panels

        ds = load_dataset(args.dataset)
        indices = list(args.index or [])
        if args.sequence is not None or args.node is not None:
            if args.sequence is None or args.node is None:
                raise InvalidInputError("--sequence and --node go together")
            indices.append(ds.index_of(args.sequence, args.node))
        if args.per_class:
            indices.extend(example_indices(ds, rng=args.seed))
        if not indices:
            raise InvalidInputError("with --dataset, give --index I, --sequence S --node N, or --per-class")
        panels = place_panels(ds, indices, _cold_root(args.data))
        for i, (_, _, title) in zip(indices, panels):
            print(f"place {i}: {title}")
    elif args.world:
        import math

        from dashkb.perception.polar import local_grid_at, polar_grid_from_occupancy_map
        from dashkb.perception.world import world_from_name

        if args.pose is None:
            raise InvalidInputError("--world needs --pose X Y")
        world = world_from_name(args.world, data_dir=args.data)
        heading = math.radians(args.heading)
        polar = polar_grid_from_occupancy_map(world.map, tuple(args.pose), heading=heading)
        local = local_grid_at(world.map, tuple(args.pose))
        room = world.room_at([args.pose])[0]
        where = f", room {room.id}" if room is not None else ""
        panels = [(local, polar, f"{world.name} at ({args.pose[0]:.2f}, {args.pose[1]:.2f}) m{where}")]
    else:
        raise InvalidInputError("give a dataset entry (--dataset FILE --index I) or a pose on a map "
                                "(--world WORLD --pose X Y)")
    out = draw_places(panels, args.out, columns=args.columns)
    print(f"wrote {out}")
    return 0


def _cmd_show_kb(args: argparse.Namespace) -> int:
    from dashkb.abox.html_view import show_kb

    res = show_kb(args.kb, args.html, map_path=args.map)
    print(f"wrote {res['out']}: {res['places']} places, {res['placeholders']} placeholders, "
          f"map {res['map'] or 'none (no map.yaml beside the knowledge base; give --map)'}"
          + (", with the run's history (time slider)" if res["history"] else ""))
    _write_json(args.json, res)
    return 0


# [cli:show-commands] (helpers add `show` subcommand handlers above this line)


# ---------------------------------------------------------------------------------------------
# dashkb simulate / demo
# ---------------------------------------------------------------------------------------------

def _cmd_simulate(args: argparse.Namespace) -> int:
    from dashkb.perception.demo import simulate_world_drive

    summary = simulate_world_drive(args.world, args.out, data_dir=args.data, seed=args.seed,
                                   max_scans=args.max_scans)
    _write_json(args.json, summary)
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from dashkb.jobs import run_demo

    summary = run_demo(args.out, world=args.world, data_dir=args.data, seed=args.seed,
                       progress=not getattr(args, "quiet", False))
    _print_explore(summary)
    print(f"  summary: {Path(args.out) / 'summary.json'}")
    _write_json(args.json, summary)
    return 0


# ---------------------------------------------------------------------------------------------
# dashkb dataset
# ---------------------------------------------------------------------------------------------

def _add_drive_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--jobs", type=int, default=1, help="with --grids drive: sequences driven at once (processes)")
    p.add_argument("--drive-cache", metavar="DIR", help="with --grids drive: keep each sequence's grids here, so "
                   "that a build resumes")


def _cmd_dataset_cold(args: argparse.Namespace) -> int:
    import time

    from dashkb.tbox.dataset import build_cold_place_dataset

    root = _cold_root(args.data)
    t0 = time.perf_counter()
    if getattr(args, "grids", "map") == "drive":
        from dashkb.tbox.map_dataset import build_cold_drive_dataset

        ds = build_cold_drive_dataset(root, args.building, jobs=args.jobs, cache_dir=args.drive_cache, progress=True)
    else:
        ds = build_cold_place_dataset(root, args.building, progress=True)
    return _report_dataset(args, ds, time.perf_counter() - t0)


def _cmd_dataset_map(args: argparse.Namespace) -> int:
    import time

    from dashkb.tbox.map_dataset import build_map_place_dataset

    t0 = time.perf_counter()
    ds = build_map_place_dataset(args.map, args.labels, grids=args.grids, name=args.name,
                                 ontology=tuple(args.ontology or ()), spacing=args.spacing, rng=args.seed,
                                 progress=True)
    return _report_dataset(args, ds, time.perf_counter() - t0)


def _report_dataset(args: argparse.Namespace, ds, seconds: float) -> int:
    from dashkb.tbox.dataset import dataset_counts, save_dataset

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
    _write_json(args.json, {**counts, "building": ds.building, "grids": ds.params.get("grids", "map"),
                            "build_seconds": round(seconds, 3), "out": str(out)})
    return 0


# ---------------------------------------------------------------------------------------------
# dashkb evaluate cold / train / test (the DGSM experiments; keys in the README)
# ---------------------------------------------------------------------------------------------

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
    from dashkb.tbox.dataset import build_cold_place_dataset, load_dataset
    from dashkb.tbox.evaluation import AUTHORS_NOVEL_CODES, evaluate_cold, format_table

    root = _cold_root(args.data)
    if args.dataset:
        ds = load_dataset(args.dataset)
        if args.grids and ds.params.get("grids", "map") != args.grids:
            from dashkb.errors import InvalidInputError

            raise InvalidInputError(f"--grids {args.grids}: the dataset {args.dataset} has grids from the "
                                    f"{ds.params.get('grids', 'map')}")
    elif args.grids == "drive":
        from dashkb.tbox.map_dataset import build_cold_drive_dataset

        ds = build_cold_drive_dataset(root, args.building, jobs=args.jobs, cache_dir=args.drive_cache, progress=True)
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
                         "grids": ds.params.get("grids", "map"), "classes": list(ds.class_names)}
    print(format_table(result))
    print(f"(SVM and one-class SVM parameters chosen on each test split, as in the paper; "
          f"wall time {result['wall_s']:.1f} s)")
    for name, path in result.get("figures", {}).items():
        print(f"wrote {path}")
    _write_json(args.json, result)
    return 0


def _train_dataset(args: argparse.Namespace):
    """The dataset of `dashkb train`, with --classes applied."""
    from dashkb.tbox.dataset import load_dataset, with_classes

    ds = load_dataset(args.dataset)
    if args.classes:
        ds = with_classes(ds, args.classes, ontology=tuple(args.ontology or ()))
    return ds


def _cmd_train(args: argparse.Namespace) -> int:
    import numpy as np

    from dashkb.errors import InvalidInputError
    from dashkb.perception.io import atomic_write_text
    from dashkb.tbox.models import adapt_model, load_trained, train_model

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
    if args.init:
        init, init_info = load_trained(args.init)
        model, meta = adapt_model(init, init_info, ds, rows, method=args.adapt, epochs=args.epochs,
                                  learning_rate=args.learning_rate, prior_strength=args.prior_strength)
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
    _write_json(args.json, meta)
    return 0


def _cmd_test(args: argparse.Namespace) -> int:
    from dashkb.tbox.dataset import load_dataset, with_classes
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
    _write_json(args.json, result)
    return 0


# ---------------------------------------------------------------------------------------------
# dashkb map
# ---------------------------------------------------------------------------------------------

def _print_poses(ps: dict) -> None:
    print(f"poses: {ps['poses']} from {ps['source']} ({ps['format']}), "
          f"{ps['time_span_s'][0]:.3f}-{ps['time_span_s'][1]:.3f} s; {len(ps['problems'])} lines skipped, "
          f"{ps['skipped_scans']} scans outside the span skipped")
    for p in ps["problems"][:10]:
        print(f"  line {p['line']}: {p['message']}")
    for p in ps["skipped"][:10]:
        print(f"  {p['message']}")
    if len(ps["problems"]) > 10 or len(ps["skipped"]) > 10:
        print("  ... (all are in --json)")


def _cmd_map(args: argparse.Namespace) -> int:
    from dashkb.errors import InvalidInputError
    from dashkb.perception.slam import SlamConfig, default_slam_config, run_slam, slam_summary, write_slam_outputs
    from dashkb.perception.poses import map_with_poses, pose_summary
    from dashkb.perception.sources import external_poses, odometry_topic_beside, open_source

    track = external_poses(args.path, args.poses, args.pose_topic)
    if args.slam == "graph":
        bad = [f"--{k}" for k, v in (("particles", args.particles), ("kernel", args.kernel), ("preset", args.preset))
               if v is not None]
        if bad and track is None:
            raise InvalidInputError(f"{', '.join(bad)} apply to --slam rbpf only")
        overrides = {"resolution": args.resolution, "linear_update": args.linear_update,
                     "angular_update": args.angular_update}
        config = default_slam_config("graph", **{k: v for k, v in overrides.items() if v is not None})
    else:
        overrides = {"particles": args.particles, "resolution": args.resolution,
                     "linear_update": args.linear_update, "angular_update": args.angular_update,
                     "kernel_size": args.kernel}
        overrides = {k: v for k, v in overrides.items() if v is not None}
        # the RBPF's default is the configuration that processes every scan (thinned logs and
        # dense ones alike: see dashkb.perception.slam); gmapping is one flag away
        config = SlamConfig(**overrides) if args.preset == "gmapping" else default_slam_config("rbpf", **overrides)
    odom_topic = odometry_topic_beside(args.path, args.pose_topic, args.odom_topic)
    stream = open_source(args.path, scan_topic=args.scan_topic, odom_topic=odom_topic)
    if track is not None:  # the user's own poses: every scan integrated at them, no SLAM
        known = {"particles": 1, "linear_update": 0.0, "angular_update": 0.0}
        res_only = {"resolution": args.resolution} if args.resolution is not None else {}
        result, skipped = map_with_poses(stream, track, SlamConfig(**{**res_only, **known}), progress=True,
                                         max_scans=args.max_scans)
    else:
        result = run_slam(stream, config, rng=args.seed, progress=True, max_scans=args.max_scans)
    paths = write_slam_outputs(result, args.out)
    summary = slam_summary(result)
    if track is not None:
        summary["poses"] = pose_summary(track, skipped)
        _print_poses(summary["poses"])
    print(f"{args.path}: {summary['method']} SLAM, {summary['scans']} scans, {summary['processed']} processed, "
          f"{summary['ms_per_scan']:.1f} ms per processed scan (SLAM CPU), {summary['wall_s']:.1f} s wall")
    for key in ("slam", "odometry"):
        if key in summary:
            e = summary[key]
            print(f"  {key:<9} relative error: {e['trans_err_m']['mean']:.3f} +- {e['trans_err_m']['std']:.3f} m, "
                  f"{e['rot_err_deg']['mean']:.2f} +- {e['rot_err_deg']['std']:.2f} deg ({e['pairs']} pairs 1-10 m apart)")
    if result.method == "graph":
        st = summary["stats"]
        print(f"  loop closures: {st['loop_closures']} accepted of {st['loop_attempts']} searches, "
              f"{st['loops_rejected']} rejected by the robust kernel")
    warns = summary["warnings"]
    print(f"  warnings:  {len(warns)}")
    for w in warns[:10]:
        print(f"    scan {w['scan']}: {w['message']}")
    if len(warns) > 10:
        print(f"    ... and {len(warns) - 10} more (all are in --json)")
    for p in paths.values():
        print(f"  wrote {p}")
    _write_json(args.json, summary)
    return 0


# ---------------------------------------------------------------------------------------------
# dashkb query
# ---------------------------------------------------------------------------------------------

def _query_epilog() -> str:
    from dashkb.abox.queries import NAMED_QUERIES

    lines = ["named queries (arguments in order, or as name=value):"]
    for q in NAMED_QUERIES.values():
        lines.append(f"  {q.usage()}")
        lines.append(f"      {q.summary}")
        for prm in q.params:
            lines.append(f"      {prm.name}: {prm.help}")
    lines.append("--sparql FILE runs a read-only SPARQL query over the ABox and the ontology "
                 "(prefixes dash, rdf, rdfs, owl, xsd, skos predeclared).")
    return "\n".join(lines)


def _cmd_query(args: argparse.Namespace) -> int:
    from dashkb.abox.kb import KnowledgeBase
    from dashkb.abox.queries import named_query

    if (args.name is None) == (args.sparql is None):
        print("dashkb query: error: give a query NAME or --sparql FILE (not both); "
              "`dashkb query --help` lists the named queries", file=sys.stderr)
        return 2
    if args.sparql is None:
        q = named_query(args.name)  # before loading: a wrong name fails fast
        names = {prm.name for prm in q.params}
        positional, keywords = [], {}
        for a in args.args:
            key, eq, value = a.partition("=")
            if eq and key in names:
                keywords[key] = value
            else:
                positional.append(a)
    elif args.args:
        print("dashkb query: error: --sparql takes no query arguments", file=sys.stderr)
        return 2
    kb = KnowledgeBase.load(args.kb, verify_rdf=False)
    if args.sparql is not None:
        result = kb.sparql_file(args.sparql, allow_service=args.allow_service)
        what = {"sparql": str(args.sparql)}
    else:
        result = kb.query(args.name, *positional, **keywords)
        what = {"query": args.name, "args": list(args.args)}
    print(result.table(max_rows=args.limit))
    _write_json(args.json, {"kb": str(args.kb), **what, **result.to_json()})
    return 0


def _model_line(info: dict | None) -> str:
    """Which DGSM a run used and where it came from (printed on every run, cache hit or not)."""
    info = info or {}
    where = {"cache": "cached default model", "shipped": "shipped default model", "trained": "default model trained "
             "now", "file": "model file"}.get(str(info.get("source", "file")), str(info.get("source")))
    what = f" ({info['description']})" if info.get("description") else ""
    return f"  model: {where} {info.get('path', '?')}{what}"


def _cmd_build(args: argparse.Namespace) -> int:
    from dashkb.abox.mapping import run_build

    summary = run_build(world=args.world, log=args.log, model_path=args.model, out_dir=args.out,
                        data_dir=args.data, seed=args.seed, route_seed=args.route_seed, max_scans=args.max_scans,
                        particles=args.particles, scan_topic=args.scan_topic, odom_topic=args.odom_topic,
                        novelty_threshold=args.novelty_threshold, poses=args.poses, pose_topic=args.pose_topic,
                        record=args.record)
    if "poses" in summary:
        _print_poses(summary["poses"])
    print(f"{summary['source']}: {summary['scans']} scans ({summary['processed']} processed), "
          f"{summary['places']} places in {summary['components']} connected piece(s), "
          f"{summary['placeholders']} placeholders, "
          f"{summary['update_ms']:.0f} ms per update, {summary['wall_s']:.1f} s")
    for key in ("mean_spacing_m", "coverage", "semantic_accuracy"):
        if summary.get(key) is not None:
            print(f"  {key}: {summary[key]:.3f}")
    if "novelty" in summary:
        nv = summary["novelty"]
        fmt = lambda v: "n/a" if v is None else f"{v:.3f}"  # noqa: E731
        print(f"  novelty: recall {fmt(nv['recall'])}, precision {fmt(nv['precision'])} "
              f"({nv['novel_places']} places in novel rooms, {nv['flagged']} flagged)")
    if "authors_places" in summary:
        print(f"  the authors' topological maps of this floor hold {summary['authors_places']['mean']:.0f} places "
              f"on average ({len(summary['authors_places']['sequences'])} sequences)")
    print(_model_line(summary.get("model")))
    print(f"  knowledge base: {summary['kb']}")
    for f in summary["figures"]:
        print(f"  figure: {f}")
    if "recording" in summary:
        print(f"  recording: {summary['recording']['path']}")
    _write_json(args.json, summary)
    return 0


# ---------------------------------------------------------------------------------------------
# dashkb export (a saved knowledge base as an MCAP ROS 2 bag; topics in the README)
# ---------------------------------------------------------------------------------------------

def _cmd_export(args: argparse.Namespace) -> int:
    from dashkb.abox.recording import export_kb

    res = export_kb(args.kb, args.mcap, map_path=args.map, events_path=args.events,
                    trajectory_path=args.trajectory, overwrite=True)
    print(f"{args.kb} -> {res['out']}: " + ", ".join(f"{t} {n}" for t, n in sorted(res["topics"].items())))
    for key in ("map", "trajectory", "events"):
        print(f"  {key}: {res[key] or 'none found beside the knowledge base'}")
    _write_json(args.json, res)
    return 0


# ---------------------------------------------------------------------------------------------
# dashkb explore / plan (the plan-and-explore loop; keys in the README)
# ---------------------------------------------------------------------------------------------

def _print_explore(summary: dict) -> None:
    ps = summary["planning_s"]
    mean = "-" if ps["mean"] is None else f"{ps['mean']:.2f}"
    mx = "-" if ps["max"] is None else f"{ps['max']:.2f}"
    print(f"{summary['world']} {summary['goal']}: {summary['status']} ({summary['reason']})")
    if summary.get("goal_true") is False and summary["status"] == "succeeded":
        room = summary["final_true_room"]
        print(f"  but the world's annotation disagrees: the robot stopped in {room['id']} ({room['category']})")
    print(f"  distance {summary['distance_m']:.1f} m, {summary['steps']} actions, {summary['replans']} replans, "
          f"planning {mean} s mean / {mx} s max per plan ({summary['planner_calls']} planner calls), "
          f"{summary['places']} places, {summary['wall_s']:.0f} s")
    d = summary.get("decisions") or {}
    if d:
        why = ", ".join(f"{k} {v}" for k, v in (summary.get("fallback_for") or {}).items())
        print(f"  decisions: {d['planner']} from the planner, {d['fallback']} from the frontier fallback"
              + (f" ({why})" if why else ""))
    if summary["novel_places"]:
        n_aff = sum(1 for a in summary["ask_affordances"] if a["affordance"])
        print(f"  novel places {summary['novel_places']} ({n_aff} with a human-interaction affordance)")
    thr = summary.get("novelty_threshold")
    print(f"{_model_line(summary.get('model'))}; novelty threshold: {'none' if thr is None else f'{thr:.2f}'} "
          "(log-likelihood)")
    for a in summary.get("asked", []):
        who = f" ({a['who']})" if a.get("who") else ""
        print(f"  asked a person at n{a['place']}{who}: {a['answer'] if a['answer'] is not None else 'did not know'}")
    if "compare" in summary:
        c = summary["compare"]
        e, n = c["expectations"], c["nearest_placeholder"]
        def _truth(r):
            return "" if r.get("goal_true") is not False or r["status"] != "succeeded" else \
                f" (in truth {r['final_true_room']['category']})"

        print(f"  with semantic expectations: {e['status']}{_truth(e)}, {e['distance_m']:.1f} m; nearest placeholder: "
              f"{n['status']}{_truth(n)}, {n['distance_m']:.1f} m")
    print(f"  knowledge base: {summary['kb']}")
    for f in summary["figures"]:
        print(f"  figure: {f}")
    print(f"  plans: {summary['plans_log']}, problems: {summary['pddl']}")


def _explore_taps(args: argparse.Namespace) -> tuple[list, object, object]:
    """The observers of ``--record`` and ``--live``: (observers, recorder, live server)."""
    from dashkb.errors import InvalidInputError

    if args.live_host is not None and args.live is None:
        raise InvalidInputError("--live-host goes with --live [PORT]")
    recorder = server = None
    sinks = []
    if args.record:
        from dashkb.abox.recording import Recorder

        recorder = Recorder(args.record, overwrite=True)
        sinks.append(recorder)
    if args.live is not None:
        from dashkb.planning.live import LOOPBACK, LiveServer

        server = LiveServer(args.live, host=args.live_host or LOOPBACK)
        print(f"live view: {server.url} (Foxglove: open a Foxglove WebSocket connection there)")
        sinks.append(server)
    if not sinks:
        return [], None, None
    from dashkb.planning.recording import Fanout, LoopTap

    return [LoopTap(Fanout(sinks))], recorder, server


def _cmd_explore(args: argparse.Namespace) -> int:
    from dashkb.jobs import run_explore
    from dashkb.planning.solve import check_planner

    check_planner(args.planner)  # before the world and the model: a wrong name fails fast
    observers, recorder, server = _explore_taps(args)
    try:
        summary = run_explore(world=args.world, goal=args.goal, out_dir=args.out, planner=args.planner,
                              expectations=not args.no_expectations, start=args.start, model_path=args.model,
                              data_dir=args.data, seed=args.seed, max_steps=args.max_steps, compare=args.compare,
                              particles=args.particles, novelty_threshold=args.novelty_threshold,
                              ask=args.ask, observers=observers, progress=not getattr(args, "quiet", False))
    finally:
        for tap in observers:
            tap.close()
    if recorder is not None:
        summary["recording"] = {"path": str(recorder.path), "topics": dict(recorder.counts)}
    if server is not None:
        summary["live"] = {"url": server.url, "topics": dict(server.counts)}
    _print_explore(summary)
    if recorder is not None:
        print(f"  recording: {recorder.path}")
    _write_json(args.json, summary)
    return 0


def _cmd_plan(args: argparse.Namespace) -> int:
    from dashkb.jobs import run_plan
    from dashkb.planning.solve import check_planner

    check_planner(args.planner)

    res, summary = run_plan(args.kb, args.goal, planner=args.planner, pddl_out=args.pddl_out, robot=args.robot,
                            method=args.method, expectations=not args.no_expectations, timeout=args.timeout)
    print(f"{args.kb}: {summary['goal']} from n{summary['robot']} ({summary['places']} places, "
          f"{summary['placeholders']} placeholders): {summary['status']}"
          + (f", cost {summary['cost']}" if summary["cost"] is not None else ""))
    if summary["reason"]:
        print(f"  {summary['reason']}")
    for a in summary["actions"]:
        print(f"  {a}")
    if "pddl" in summary:
        print(f"  wrote {summary['pddl']['domain']} and {summary['pddl']['problem']}")
    _write_json(args.json, summary)
    return 0


# [cli:commands] (helpers add command handlers above this line)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dashkb",
        description="dashkb: a planner-facing spatial knowledge base (DASH) for mobile robots.",
    )
    parser.add_argument("--version", action="version", version=f"dashkb {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("info", help="print what a laser log or bag holds (sensors, counts, problems)")
    p.add_argument("path", help="a CARMEN log (.log, .log.gz, .clf) or a ROS 1/2 bag")
    p.add_argument("--scan-topic", default=None, help="bag topic of sensor_msgs/LaserScan (default: the only one)")
    p.add_argument("--odom-topic", default=None, help="bag topic of nav_msgs/Odometry (default: the only one)")
    _add_json(p)
    p.set_defaults(func=_cmd_info)

    show = sub.add_parser("show", help="draw figures")
    show_sub = show.add_subparsers(dest="what", metavar="WHAT")
    p = show_sub.add_parser("map", help="draw a world's map with room outlines and category names")
    p.add_argument("world", help="generated[:SEED] | tiny:NAME | cold:stockholm-N | path/to/map.yaml")
    p.add_argument("--out", required=True, help="PNG file to write")
    p.add_argument("--no-labels", action="store_true", help="do not write category names")
    _add_data(p)
    p.set_defaults(func=_cmd_show_map)
    p = show_sub.add_parser("place", help="draw places: the visible local grid beside the polar grid (DASH Fig. 2)")
    p.add_argument("--dataset", metavar="FILE", help="a place dataset (from `dashkb dataset cold`)")
    p.add_argument("--index", type=int, action="append", metavar="I", help="place I of the dataset (repeatable)")
    p.add_argument("--sequence", metavar="S", help="with --node: the place of node N in sequence S")
    p.add_argument("--node", type=int, metavar="N", help="node id (with --sequence)")
    p.add_argument("--per-class", action="store_true", help="one random place of each known class")
    p.add_argument("--seed", type=int, default=0, help="seed of --per-class (default 0)")
    p.add_argument("--world", metavar="WORLD", help="or a world: generated[:SEED] | tiny:NAME | cold:stockholm-N | map.yaml")
    p.add_argument("--pose", type=float, nargs=2, metavar=("X", "Y"), help="with --world: the place's position [m]")
    p.add_argument("--heading", type=float, default=0.0, help="with --world: direction of polar column 0 [deg] (default 0)")
    p.add_argument("--columns", type=int, default=2, help="places per row of the figure (default 2)")
    p.add_argument("--out", required=True, help="PNG file to write")
    _add_data(p)
    p.set_defaults(func=_cmd_show_place)
    p = show_sub.add_parser("kb", help="a saved knowledge base as one self-contained web page (pan, zoom, click a "
                            "place for its categories, novelty, views and polar grid)")
    p.add_argument("kb", help="the saved knowledge base folder")
    p.add_argument("--html", required=True, metavar="FILE", help="the page to write (.html)")
    p.add_argument("--map", default=None, metavar="MAP_YAML",
                   help="the global map (default: map.yaml beside the knowledge base, if any)")
    _add_json(p)
    p.set_defaults(func=_cmd_show_kb)
    # [cli:show-parsers] (helpers add `show` subparsers above this line)

    p = sub.add_parser("simulate", help="drive the simulated robot through every room of a world; draw the scans")
    p.add_argument("world", help="generated[:SEED] | tiny:NAME | cold:stockholm-N | path/to/map.yaml")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--seed", type=int, default=0, help="seed of the laser and odometry noise")
    p.add_argument("--max-scans", type=int, default=None, help="stop after this many scans")
    _add_data(p)
    _add_json(p)
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("demo", help="the main job (what `make demo` runs): plan and explore a generated office "
                       "floor from scratch to find a meeting room")
    p.add_argument("--out", default="demo-out", help="output folder (default: demo-out)")
    p.add_argument("--world", default="generated:0", help="the world (default generated:0; e.g. cold:stockholm-7 "
                   "with the COLD data)")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulator and the particle filter (default 0)")
    _add_data(p)
    _add_json(p)
    p.set_defaults(func=_cmd_demo)

    dataset = sub.add_parser("dataset", help="build data sets")
    dataset_sub = dataset.add_subparsers(dest="what", metavar="WHAT")
    p = dataset_sub.add_parser("cold", help="the COLD place dataset: a polar grid per topological-map place")
    _add_data(p)
    p.add_argument("--building", default="Stockholm", help="COLD building folder (default Stockholm)")
    p.add_argument("--out", required=True, metavar="FILE", help="dataset file to write (.npz)")
    p.add_argument("--grids", choices=("map", "drive"), default="map",
                   help="each place's grid from the floor map (default) or from the robot's own map along a "
                        "simulated drive of its sequence")
    _add_drive_options(p)
    _add_json(p)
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
    p.add_argument("--ontology", nargs="+", metavar="EXTRA.ttl", help="Turtle files with your own categories")
    p.add_argument("--name", help="the building/floor name in the dataset (default: the map folder's name)")
    p.add_argument("--spacing", type=float, default=0.8, help="lattice spacing in m (default 0.8)")
    p.add_argument("--seed", type=int, default=None,
                   help="map: shift the lattice by a random offset; drive: the drive's seed (default 0)")
    _add_json(p)
    p.set_defaults(func=_cmd_dataset_map)

    def add_dgsm(p: argparse.ArgumentParser) -> None:
        p.add_argument("--hyper", action="append", metavar="KEY=VALUE",
                       help="a DGSM hyper-parameter (repeatable), e.g. max_epochs=20 (default: the DGSM's "
                            "recommended recipe; the authors' is DGSM.PAPER_RECIPE: pseudo_count=20 "
                            "max_epochs=100 score_unknown=state)")
        p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")

    evaluate = sub.add_parser("evaluate", help="run the paper's experiments")
    evaluate_sub = evaluate.add_subparsers(dest="what", metavar="WHAT")
    p = evaluate_sub.add_parser("cold", help="COLD leave-one-floor-out: DGSM vs SVM accuracy, novelty AUC, "
                                "completion (DASH section 6)")
    _add_data(p)
    p.add_argument("--dataset", metavar="FILE", help="a place dataset (default: built from --data)")
    p.add_argument("--building", default="Stockholm", help="COLD building when building the dataset")
    p.add_argument("--grids", choices=("map", "drive"), default=None,
                   help="when building the dataset: grids from the floor map (default) or from the robot's own "
                        "map along simulated drives (slow: minutes per sequence)")
    _add_drive_options(p)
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
    _add_json(p)
    p.set_defaults(func=_cmd_evaluate_cold)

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
    p.add_argument("--adapt", choices=("map_em", "gd_cll", "gd_ll", "soft_em", "class_prior", "map_em+class_prior"),
                   default="map_em",
                   help="with --init: the fine-tuning (default map_em: hard EM with the trained weights as a "
                        "Dirichlet prior; gd_cll: Adam on the conditional log-likelihood; class_prior: only the "
                        "class weights, a MAP fit of one log-offset per class)")
    p.add_argument("--epochs", type=int, default=None, help="with --init: fine-tuning epochs (default 10)")
    p.add_argument("--learning-rate", type=float, default=None, help="with --init and gd_*: Adam step (default 0.002)")
    p.add_argument("--prior-strength", type=float, default=None,
                   help="with --init and map_em: the trained weights' worth in samples per sum (default: each "
                        "class's number of adaptation places)")
    p.add_argument("--out", required=True, metavar="MODEL", help="model file to write (and MODEL.meta.json)")
    add_dgsm(p)
    _add_json(p)
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser("test", help="accuracy, confusion and novelty AUC of a trained DGSM on a dataset")
    p.add_argument("--model", required=True, metavar="MODEL", help="a model from `dashkb train`")
    p.add_argument("--dataset", required=True, metavar="FILE", help="a place dataset (any building)")
    p.add_argument("--floors", nargs="+", help="test on these floors only (default all)")
    p.add_argument("--novel", nargs="+", metavar="CODE",
                   help="count only these codes as novel (default: every category the model does not know)")
    p.add_argument("--ontology", nargs="+", metavar="EXTRA.ttl", help="Turtle files with your own categories")
    _add_json(p)
    p.set_defaults(func=_cmd_test)

    p = sub.add_parser("map", help="build an occupancy-grid map from a laser log or bag (graph SLAM on GTSAM, or RBPF)")
    p.add_argument("path", help="a CARMEN log (.log, .log.gz, .clf) or a ROS 1/2 bag")
    p.add_argument("--out", required=True, help="output folder: map.yaml + map.pgm, map.png, trajectory.csv")
    p.add_argument("--slam", choices=("graph", "rbpf"), default="graph",
                   help="graph: correlative scan matching and loop closure on a GTSAM pose graph (default); "
                        "rbpf: the Rao-Blackwellized particle filter (GMapping)")
    p.add_argument("--particles", type=int, default=None, help="rbpf: number of particles (default 30)")
    p.add_argument("--resolution", type=float, default=None, help="cell size in m (default 0.05)")
    p.add_argument("--max-scans", type=int, default=None, help="stop after this many scans")
    p.add_argument("--seed", type=int, default=0, help="seed of the filter's randomness (default 0)")
    p.add_argument("--linear-update", type=float, default=None,
                   help="process a scan after this much travel in m (graph 0.25, rbpf 0 = every scan; "
                        "always when the odometry is missing or stale)")
    p.add_argument("--angular-update", type=float, default=None,
                   help="... or this much turning in rad (graph 0.2, rbpf 0)")
    p.add_argument("--preset", choices=("gmapping", "thinned"), default=None,
                   help="rbpf: parameters: GMapping's defaults, or thinned (every scan processed, 2-cell kernel, "
                        "motion per odometry reading; the default)")
    p.add_argument("--kernel", type=int, default=None, help="rbpf: scan-matching search kernel in cells (default 2)")
    p.add_argument("--scan-topic", default=None, help="bag topic of sensor_msgs/LaserScan (default: the only one)")
    p.add_argument("--odom-topic", default=None, help="bag topic of nav_msgs/Odometry (default: the only one)")
    _add_pose_options(p)
    _add_json(p)
    p.set_defaults(func=_cmd_map)

    p = sub.add_parser("query", help="run a named affordance query or a SPARQL file on a saved knowledge base",
                       description="Run a named affordance query, or a SPARQL query from a file, on a knowledge "
                                   "base saved by dashkb (a folder with manifest.json); print a table.",
                       epilog=_query_epilog(), formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("kb", help="the saved knowledge base folder")
    p.add_argument("name", nargs="?", default=None, help="a named query (listed below)")
    p.add_argument("args", nargs="*", help="its arguments, in order or as name=value")
    p.add_argument("--sparql", metavar="FILE", default=None, help="run the SPARQL query in FILE instead")
    p.add_argument("--allow-service", action="store_true",
                   help="let --sparql's SERVICE clauses query other servers over the network (refused by default)")
    p.add_argument("--limit", type=int, default=None, metavar="N", help="print at most N rows (JSON has all)")
    _add_json(p)
    p.set_defaults(func=_cmd_query)

    p = sub.add_parser("build", help="build the knowledge base (all four layers) from a world or a log")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--world", help="simulate a drive through every room of a world: generated[:SEED] | "
                     "tiny:NAME | cold:stockholm-N | map.yaml")
    src.add_argument("--log", metavar="LOG_OR_BAG", help="a CARMEN log or a ROS 1/2 bag")
    p.add_argument("--model", default=None, help="a trained DGSM (default: the cached default model for the "
                   "world, trained on first use)")
    p.add_argument("--out", required=True, help="output folder (knowledge base in OUT/kb, figures)")
    p.add_argument("--seed", type=int, default=0, help="seed of the laser and odometry noise and the particle "
                   "filter (default 0)")
    p.add_argument("--route-seed", type=int, default=None,
                   help="seed of the route's start (default: --seed; give the same one to compare noise seeds "
                        "on one route)")
    p.add_argument("--max-scans", type=int, default=None, help="stop after this many scans")
    p.add_argument("--particles", type=int, default=None, help="particles of the filter (default 30)")
    p.add_argument("--novelty-threshold", type=float, default=None,
                   help="log-likelihood below which a place is novel (default: the model's, chosen on its training data)")
    p.add_argument("--scan-topic", default=None, help="bag topic of the laser scans")
    p.add_argument("--odom-topic", default=None, help="bag topic of the odometry")
    _add_pose_options(p)
    p.add_argument("--record", metavar="FILE", default=None,
                   help="also record the run as a ROS 2 bag: FILE.mcap one MCAP file, else a rosbag2 folder")
    _add_data(p)
    _add_json(p)
    p.set_defaults(func=_cmd_build)

    p = sub.add_parser("export", help="write a saved knowledge base as an MCAP ROS 2 bag (rviz2, Foxglove)")
    p.add_argument("kb", help="the saved knowledge base folder")
    p.add_argument("--mcap", required=True, metavar="FILE", help="the bag to write (FILE.mcap: one MCAP file)")
    p.add_argument("--map", default=None, metavar="MAP_YAML",
                   help="the global map (default: map.yaml beside the knowledge base, if any)")
    p.add_argument("--events", default=None, metavar="JSONL",
                   help="the loop's event log (default: plans.jsonl beside the knowledge base, if any)")
    p.add_argument("--trajectory", default=None, metavar="CSV",
                   help="the trajectory (default: trajectory.csv beside the knowledge base, if any)")
    _add_json(p)
    p.set_defaults(func=_cmd_export)

    p = sub.add_parser("explore", help="plan and explore a world with a simulated robot until a goal holds")
    p.add_argument("--world", required=True, help="generated[:SEED] | tiny:NAME | cold:stockholm-N | map.yaml")
    p.add_argument("--goal", required=True, help="at:PLACE | find-place:CATEGORY | find-room:CATEGORY | explore | "
                   "ask[:PLACE]")
    p.add_argument("--planner", default="fast-downward", help="unified-planning planner (default fast-downward; "
                   "pyperplan, enhsp, ... when installed)")
    p.add_argument("--no-expectations", action="store_true", help="plan without the DGSM's expected categories at "
                   "placeholders (plain nearest-placeholder exploration when the goal is not known)")
    p.add_argument("--compare", action="store_true", help="also run with the other setting of --no-expectations "
                   "(same world, start, goal and seed) and report both distances")
    p.add_argument("--start", type=float, nargs=2, metavar=("X", "Y"), default=None,
                   help="start position in m (default: the world's start; COLD: the far end of the corridor)")
    p.add_argument("--model", default=None, help="a trained DGSM (default: the cached default model for the world)")
    p.add_argument("--out", required=True, help="output folder: knowledge.png, kb/, pddl/, plans.jsonl")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulator and the particle filter (default 0)")
    p.add_argument("--max-steps", type=int, default=None, help="fail after this many actions (default 2000)")
    p.add_argument("--particles", type=int, default=None, help="particles of the filter (default 30)")
    p.add_argument("--novelty-threshold", type=float, default=None,
                   help="log-likelihood below which a place is novel (default: the model's)")
    p.add_argument("--ask", choices=("simulated", "terminal", "none"), default="simulated",
                   help="who answers the robot's questions: the world's annotation (default), a person at the "
                   "terminal, or nobody (no questions)")
    p.add_argument("--record", metavar="FILE", default=None,
                   help="record the run as a ROS 2 bag: FILE.mcap one MCAP file, else a rosbag2 folder")
    p.add_argument("--live", type=int, nargs="?", const=8765, default=None, metavar="PORT",
                   help="stream the run to Foxglove over its WebSocket protocol on PORT (default 8765; 0 = any "
                        "free port), bound to 127.0.0.1")
    p.add_argument("--live-host", default=None, metavar="ADDRESS",
                   help="bind the live view to this address instead of 127.0.0.1 (exposes it to that network)")
    _add_data(p)
    _add_json(p)
    p.set_defaults(func=_cmd_explore)

    p = sub.add_parser("plan", help="plan one goal on a saved knowledge base; write the PDDL and the plan")
    p.add_argument("kb", help="the saved knowledge base folder")
    p.add_argument("--goal", required=True, help="at:PLACE | find-place:CATEGORY | find-room:CATEGORY | explore | "
                   "ask[:PLACE]")
    p.add_argument("--planner", default="fast-downward", help="unified-planning planner (default fast-downward)")
    p.add_argument("--method", choices=("auto", "flat", "hierarchical"), default="auto",
                   help="flat, hierarchical, or auto (hierarchical from 400 nodes on)")
    p.add_argument("--robot", type=int, default=None, help="plan from this place (default: the robot's)")
    p.add_argument("--no-expectations", action="store_true", help="ignore the expected categories at placeholders")
    p.add_argument("--timeout", type=float, default=60.0, help="planner time limit in s (default 60)")
    p.add_argument("--pddl-out", default=None, metavar="DIR", help="write domain.pddl and problem.pddl there")
    _add_json(p)
    p.set_defaults(func=_cmd_plan)

    # [cli:parsers] (helpers add subparsers above this line)
    return parser


#: Exit codes of ``dashkb`` (the README's "Bad input" section lists them).
EXIT_OK = 0
EXIT_ERROR = 2        # bad input or a refused request (a DashkbError), or bad arguments (argparse)
EXIT_OS = 74          # the system refused: a file cannot be read or written (sysexits EX_IOERR)
EXIT_INTERNAL = 70    # an unexpected failure inside dashkb (sysexits EX_SOFTWARE)
EXIT_INTERRUPTED = 130

_INPUT_ARGS = ("path", "world", "log", "kb", "dataset", "model", "sparql", "out")


def _add_common(parser: argparse.ArgumentParser, *, top: bool = False) -> None:
    """``--debug`` and ``--quiet`` on the top parser and on every subcommand (either place works)."""
    default = {} if top else {"default": argparse.SUPPRESS}
    parser.add_argument("--debug", action="store_true", help="on an error, show the full Python traceback",
                        **({"default": False} if top else default))
    parser.add_argument("--quiet", action="store_true", help="no progress bars (they show only on a terminal)",
                        **({"default": False} if top else default))
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in set(action.choices.values()):
                _add_common(sub)


def _inputs(args: argparse.Namespace) -> str:
    """The inputs a command was given (for the last-resort message)."""
    parts = [f"{k} {getattr(args, k)}" for k in _INPUT_ARGS if getattr(args, k, None) not in (None, "", [])]
    return ", ".join(parts) or "no input"


def _where(exc: BaseException) -> str:
    """``module.py:LINE (function)`` of the innermost frame of dashkb in a traceback."""
    import traceback

    frames = [f for f in traceback.extract_tb(exc.__traceback__) if f"{Path('dashkb')}" in f.filename]
    if not frames:
        return ""
    f = frames[-1]
    name = f.filename[f.filename.rfind("dashkb"):]
    return f" at {name}:{f.lineno} ({f.name})"


def main(argv: list[str] | None = None) -> int:
    """Run ``dashkb``; return the exit code.

    Exit codes: 0 done; 2 bad input or arguments (the message names the file, line or field);
    74 the system refused a file (permissions, disk full); 70 an unexpected failure inside dashkb
    (one line, and ``--debug`` shows the traceback); 130 interrupted.
    """
    parser = build_parser()
    _add_common(parser, top=True)
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_OK if args.command is None else EXIT_ERROR
    from dashkb.perception.io import set_quiet

    set_quiet(args.quiet)
    command = " ".join(x for x in (args.command, getattr(args, "what", None)) if x)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # output piped into `head` and the like
        sys.stderr.close()
        return EXIT_OK
    except Exception as exc:  # noqa: BLE001 - the last resort: one line, never a traceback
        if args.debug:
            raise
        if isinstance(exc, DashkbError):
            print(f"dashkb {command}: error: {exc}", file=sys.stderr)
            return EXIT_ERROR
        if isinstance(exc, OSError):
            what = exc.strerror or str(exc) or type(exc).__name__
            name = f": {exc.filename}" if exc.filename else ""
            print(f"dashkb {command}: error: {what}{name} (on {_inputs(args)})", file=sys.stderr)
            return EXIT_OS
        text = str(exc).splitlines()[0] if str(exc) else ""
        print(f"dashkb {command}: internal error: {type(exc).__name__}{': ' + text if text else ''}{_where(exc)} "
              f"(on {_inputs(args)}); run with --debug for the traceback", file=sys.stderr)
        return EXIT_INTERNAL
    finally:
        set_quiet(False)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
