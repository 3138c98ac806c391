"""``dashkb show map|place|kb`` and ``dashkb simulate``: figures, the knowledge-base page and a
simulated drive."""

from __future__ import annotations

import argparse

from dashkb.cli.common import add_data, add_json, cold_root, write_json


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


def _cmd_show_place(args: argparse.Namespace) -> int:
    from dashkb.errors import InvalidInputError
    from dashkb.perception.place_figure import draw_places

    if args.dataset:
        from dashkb.tbox.dataset import example_indices, place_panels
        from dashkb.tbox.dataset_file import load_dataset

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
        panels = place_panels(ds, indices, cold_root(args.data))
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
    write_json(args.json, res)
    return 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    from dashkb.perception.demo import simulate_world_drive

    summary = simulate_world_drive(args.world, args.out, data_dir=args.data, seed=args.seed,
                                   max_scans=args.max_scans)
    write_json(args.json, summary)


def add_show(sub) -> None:
    """The ``show`` command, its three subcommands and their options."""
    show = sub.add_parser("show", help="draw figures")
    show_sub = show.add_subparsers(dest="what", metavar="WHAT")
    p = show_sub.add_parser("map", help="draw a world's map with room outlines and category names")
    p.add_argument("world", help="generated[:SEED] | tiny:NAME | cold:stockholm-N | path/to/map.yaml")
    p.add_argument("--out", required=True, help="PNG file to write")
    p.add_argument("--no-labels", action="store_true", help="do not write category names")
    add_data(p)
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
    add_data(p)
    p.set_defaults(func=_cmd_show_place)
    p = show_sub.add_parser("kb", help="a saved knowledge base as one self-contained web page (pan, zoom, click a "
                            "place for its categories, novelty, views and polar grid)")
    p.add_argument("kb", help="the saved knowledge base folder")
    p.add_argument("--html", required=True, metavar="FILE", help="the page to write (.html)")
    p.add_argument("--map", default=None, metavar="MAP_YAML",
                   help="the global map (default: map.yaml beside the knowledge base, if any)")
    add_json(p)
    p.set_defaults(func=_cmd_show_kb)


def add_simulate(sub) -> None:
    """The ``simulate`` command and its options."""
    p = sub.add_parser("simulate", help="drive the simulated robot through every room of a world; draw the scans")
    p.add_argument("world", help="generated[:SEED] | tiny:NAME | cold:stockholm-N | path/to/map.yaml")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--seed", type=int, default=0, help="seed of the laser and odometry noise")
    p.add_argument("--max-scans", type=int, default=None, help="stop after this many scans")
    add_data(p)
    add_json(p)
    p.set_defaults(func=_cmd_simulate)
