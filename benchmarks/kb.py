"""Benchmark: affordance queries on a knowledge base of 10,000 places; save and load times; the
mapping update time per processed scan on a COLD floor.

Usage::

    .venv/bin/python benchmarks/kb.py [--side 100] [--repeat 20] [--seed 0] [--remote]
        [--mapping WORLD | --no-mapping] [--mapping-scans N] [--json FILE]

The knowledge base is synthetic: a ``side x side`` lattice of places (0.8 m apart) cut into
10 x 10 blocks ("rooms") by walls, with a vertical corridor every tenth column, a horizontal
one along the first row, and two doorway places per block joining it to the corridors on both
sides (so the whole floor is one navigation region); paths join 8-neighbours except across walls;
a ring of placeholders surrounds the lattice, joined by exploration paths to the border places.
Every place gets a random peripersonal grid and semantics: a Dirichlet-drawn distribution
peaked at its block's category (corridor, doorway, small or large office) and a log-likelihood;
one block in twenty is "novel" (log-likelihoods below the threshold). Path probabilities and
travelled flags are random. Everything is seeded.

Each named query runs once to warm up, then ``--repeat`` times on the embedded store (and, with
``--remote``, on an ``oxigraph serve`` over HTTP); the table gives the median and the worst time
[ms], the median CPU time of this process [ms] (what the query costs when the machine is
shared: the wall-clock figures then include waiting for a core) and the number of rows
(target: under 50 ms each, embedded). ``places_of_category`` with a
threshold below 0.5 must look at every belief of the category (the "scan" row); at 0.5 and above
it starts from the places whose most likely category it is.
Build (all mutations in one batch), save and load (with and without the check that the saved
RDF equals a fresh rendering of the layers) are timed once. Timings are wall-clock, single
threaded, and contended when other jobs share the machine.

Mapping (``--mapping WORLD``, default ``cold:stockholm-7`` when the COLD data is present;
``--no-mapping`` skips it): the mapping loop of ``dashkb build`` (the simulator drives the route
through every room, RBPF SLAM, topological, peripersonal and semantic layers, the knowledge base
with its RDF view) with the world's default DGSM (for a COLD floor: trained on the other floors,
from the cache or trained on first use) and its novelty threshold. Every processed scan is timed
(``Mapper(timings=...)``, see :data:`dashkb.abox.mapping.TIMING_PARTS`): the whole update and its
parts, the SLAM filter (with the odometry and skipped scans since the last processed scan), the
perceptual window, the topological update, the polar grids, the DGSM's inference and the
knowledge base's write-through (RDF bookkeeping, pose, periodic flush with rooms and regions).
The table gives mean and 95th percentile [ms] per processed scan and each part's share of the
mean; ``--mapping-scans N`` stops after N scans (a quick run).
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CATS = ("corridor", "doorway", "small_office", "large_office")


def build_synthetic_kb(side: int = 100, *, seed: int = 0, store=None, block: int = 10):
    """The synthetic knowledge base of the module docstring (``side**2`` places)."""
    from dashkb.abox.kb import KnowledgeBase
    from dashkb.abox.semantic import SemanticLayer
    from dashkb.abox.topological import TopologicalLayer

    rng = np.random.default_rng(seed)
    spacing = 0.8
    kb = KnowledgeBase("bench", topology=TopologicalLayer(origin=(0.0, 0.0)),
                       semantics=SemanticLayer(CATS, novelty_threshold=-600.0), store=store, autoflush=False)
    ids = {}

    def category(i: int, j: int) -> int:
        if i % block == 0 or j == 0:
            return 0  # vertical corridors every block columns, one horizontal corridor at j = 0
        if i % block in (1, block - 1) and j % block == block // 2:
            return 1  # a doorway on each side of a block, next to the corridors
        return 2 + ((i // block + j // block) % 2)

    def wall(a, b) -> bool:
        c1, c2 = category(*a), category(*b)
        if c1 == 0 and c2 == 0:
            return False
        if {c1, c2} == {0, 1}:
            return False
        if c1 == 0 or c2 == 0:
            return True  # the corridors' side walls
        # rooms and their doorways: open within a block, walls between blocks
        return (a[0] // block, a[1] // block) != (b[0] // block, b[1] // block)

    novel_blocks = {(bi, bj) for bi in range(side // block + 1) for bj in range(side // block + 1)
                    if rng.random() < 0.05}
    with kb.batch():
        for i in range(side):
            for j in range(side):
                ids[(i, j)] = kb.add_place((i * spacing, j * spacing), lattice=(i, j))
        for i in range(-1, side + 1):
            for j in range(-1, side + 1):
                if 0 <= i < side and 0 <= j < side:
                    continue
                ids[(i, j)] = kb.add_placeholder((i * spacing, j * spacing), lattice=(i, j))
        for (i, j), a in list(ids.items()):
            for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
                nb = (i + di, j + dj)
                b = ids.get(nb)
                if b is None:
                    continue
                inside_a = 0 <= i < side and 0 <= j < side
                inside_b = 0 <= nb[0] < side and 0 <= nb[1] < side
                if not inside_a and not inside_b:
                    continue
                if inside_a and inside_b and wall((i, j), nb):
                    continue
                kb.add_path(a, b, float(rng.uniform(0.5, 1.0)), travelled=bool(rng.random() < 0.5))
        grids = rng.integers(0, 3, size=(side * side, 56, 21), dtype=np.uint8)
        k = 0
        for i in range(side):
            for j in range(side):
                p = ids[(i, j)]
                kb.set_grid(p, grids[k])
                k += 1
                c = category(i, j)
                alpha = np.full(4, 0.5)
                alpha[c] = 8.0
                probs = rng.dirichlet(alpha)
                novel = (i // block, j // block) in novel_blocks and c >= 2
                ll = float(rng.normal(-800.0 if novel else -450.0, 60.0))
                kb.set_semantics(p, probs, ll)
        kb.set_pose((0.0, 0.0, 0.0))
        kb.set_current_place(ids[(0, 0)])
    return kb, ids


def _time(fn, repeat: int) -> tuple[float, float, float, int]:
    """Median and worst wall-clock time and median CPU time of this process [ms], and rows."""
    res = fn()  # warm-up
    times, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        res = fn()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(times) * 1e3, max(times) * 1e3, statistics.median(cpu) * 1e3, len(res)


def _queries(kb, centre: int, border: int) -> list:
    """(name, closure) of every timed query on one knowledge base."""
    return [
        ("places_of_category corridor 0.5", lambda: kb.places_of_category("corridor", 0.5)),
        ("places_of_category corridor 0.2 (scan)", lambda: kb.places_of_category("corridor", 0.2)),
        ("placeholders_reachable border max_hops=3", lambda: kb.placeholders_reachable(border, 3)),
        ("placeholders_reachable centre max_hops=None", lambda: kb.placeholders_reachable(centre)),
        ("path_affordances centre", lambda: kb.path_affordances(centre)),
        ("novel_places", lambda: kb.novel_places()),
        ("rooms", lambda: kb.room_categories()),
        ("place_categories centre", lambda: kb.place_categories(centre)),
    ]


#: Rows of the mapping table: (key of :data:`dashkb.abox.mapping.TIMING_PARTS`, label).
MAPPING_ROWS = (
    ("total", "whole update"),
    ("slam", "SLAM filter"),
    ("window", "perceptual window"),
    ("topology", "topological update"),
    ("polar", "polar grids"),
    ("dgsm", "DGSM semantics"),
    ("kb", "RDF / KB bookkeeping"),
)


def run_mapping(world_name: str, *, seed: int = 0, max_scans: int | None = None, data_dir=None,
                progress: bool = True) -> dict:
    """Run the mapping loop on a world with per-scan timings (see the module docstring)."""
    from dashkb.abox.mapping import build_knowledge_base
    from dashkb.perception.simulator import LaserConfig, route_through_rooms, simulate_drive
    from dashkb.perception.world import world_from_name
    from dashkb.tbox.models import default_model

    world = world_from_name(world_name, data_dir=data_dir)
    route = world.meta.get("route") if world.meta.get("route") is not None else route_through_rooms(world, rng=seed)
    stream = simulate_drive(world, np.asarray(route), laser=LaserConfig(), rng=seed)
    model, info = default_model(world_name, data_dir=data_dir, progress=progress)
    threshold = info.get("novelty_threshold")
    if threshold is None:
        threshold = getattr(model, "novelty_threshold_", None)
    timings: dict = {}
    res = build_knowledge_base(stream, model, kb_id="bench-mapping", rng=seed, progress=progress,
                               max_scans=max_scans, novelty_threshold=threshold, timings=timings)
    total = np.asarray(timings["total"])
    parts = {}
    for key, label in MAPPING_ROWS:
        v = np.asarray(timings[key], dtype=float)
        parts[key] = {"label": label, "mean_ms": float(v.mean()), "p95_ms": float(np.percentile(v, 95)),
                      "max_ms": float(v.max()), "share": float(v.sum() / total.sum()) if total.sum() > 0 else None}
    mapping_s = float(total.sum()) / 1e3
    return {
        "world": world_name,
        "seed": seed,
        "scans": res.scans,
        "processed": res.processed,
        "places": len(res.kb.topology.places()),
        "placeholders": len(res.kb.topology.placeholders()),
        "wall_s": res.wall_s,
        "mapping_s": mapping_s,
        "simulator_s": res.wall_s - mapping_s,  # the simulated laser and odometry, outside the loop
        "parts": parts,
        "model": {k: info.get(k) for k in ("source", "key", "trained_on", "fit_s", "load_s", "novelty_threshold")
                  if isinstance(info.get(k), (str, int, float, bool))},
    }


def _print_mapping(m: dict) -> None:
    print(f"mapping {m['world']} (seed {m['seed']}): {m['scans']} scans, {m['processed']} processed, "
          f"{m['places']} places, {m['placeholders']} placeholders; wall {m['wall_s']:.1f} s "
          f"(mapping loop {m['mapping_s']:.1f} s, simulator {m['simulator_s']:.1f} s)")
    w = max(len(p["label"]) for p in m["parts"].values())
    print(f"{'per processed scan':<{w}}  mean ms   p95 ms   max ms  share")
    for p in m["parts"].values():
        share = "" if p["share"] is None else f"{100 * p['share']:5.1f} %"
        print(f"{p['label']:<{w}}  {p['mean_ms']:7.1f}  {p['p95_ms']:7.1f}  {p['max_ms']:7.1f}  {share}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--side", type=int, default=100, help="lattice side: side^2 places (default 100: 10,000)")
    ap.add_argument("--repeat", type=int, default=20, help="timed runs per query (default 20)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--remote", action="store_true",
                    help="also time the queries on an `oxigraph serve` started on a loopback port")
    ap.add_argument("--mapping", default=None, metavar="WORLD",
                    help="time the mapping loop on this world (default cold:stockholm-7 when the COLD data "
                         "is present)")
    ap.add_argument("--no-mapping", action="store_true", help="skip the mapping figure")
    ap.add_argument("--mapping-scans", type=int, default=None, metavar="N",
                    help="stop the mapping run after N scans (default: the whole drive)")
    ap.add_argument("--data", default=None, metavar="DIR", help="shared data folder (default: dashkb's)")
    ap.add_argument("--json", default=None, metavar="FILE", help="also write the figures to FILE as JSON")
    args = ap.parse_args(argv)
    if args.mapping_scans is not None and args.mapping_scans < 1:
        ap.error(f"--mapping-scans must be >= 1, got {args.mapping_scans}")
    if args.no_mapping and args.mapping:
        ap.error("give --mapping WORLD or --no-mapping, not both")

    from dashkb.abox.kb import KnowledgeBase
    from dashkb.errors import DataNotFoundError, WorldNotFoundError

    t0 = time.perf_counter()
    kb, ids = build_synthetic_kb(args.side, seed=args.seed)
    build_s = time.perf_counter() - t0
    n_triples = kb.store.graph_size(kb.graph_iri)
    g = kb.topology.graph
    centre = ids[(args.side // 2, args.side // 2 - 1)]
    border = ids[(10 * (args.side // 20), 1)]  # a corridor place next to the placeholder ring
    queries = _queries(kb, centre, border)
    rows = []
    for name, fn in queries:
        med, worst, cpu, n = _time(fn, args.repeat)
        rows.append({"query": name, "store": "embedded", "median_ms": med, "max_ms": worst, "cpu_ms": cpu,
                     "rows": n})

    tmp = Path(tempfile.mkdtemp(prefix="dashkb-bench-"))
    remote_load_s = None
    try:
        t0 = time.perf_counter()
        kb.save(tmp / "kb")
        save_s = time.perf_counter() - t0
        size = sum(p.stat().st_size for p in (tmp / "kb").iterdir())
        t0 = time.perf_counter()
        KnowledgeBase.load(tmp / "kb", verify_rdf=False)
        load_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        KnowledgeBase.load(tmp / "kb", verify_rdf=True)
        load_verify_s = time.perf_counter() - t0
        if args.remote:
            from dashkb.abox.oxigraph_server import OxigraphServer
            from dashkb.abox.store import RemoteStore

            with OxigraphServer(tmp / "server") as server:
                t0 = time.perf_counter()
                rkb = KnowledgeBase.load(tmp / "kb", store=RemoteStore(server.url), verify_rdf=False)
                remote_load_s = time.perf_counter() - t0
                for name, fn in _queries(rkb, centre, border):
                    med, worst, cpu, n = _time(fn, args.repeat)
                    rows.append({"query": name, "store": "remote", "median_ms": med, "max_ms": worst,
                                 "cpu_ms": cpu, "rows": n})
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    print(f"knowledge base: {len(kb.topology.places())} places, {len(kb.topology.placeholders())} placeholders, "
          f"{g.number_of_edges()} paths, {len(kb.rooms())} rooms, {n_triples} ABox triples")
    print(f"build (one batch): {build_s:.2f} s")
    w = max(len(r["query"]) for r in rows)
    print(f"{'query':<{w}}  store     median ms   max ms   CPU ms   rows  <50 ms")
    for r in rows:
        ok = "yes" if r["median_ms"] < 50 else "NO"
        print(f"{r['query']:<{w}}  {r['store']:<8}  {r['median_ms']:9.2f}  {r['max_ms']:7.2f}  {r['cpu_ms']:7.2f}"
              f"  {r['rows']:5d}  {ok}")
    print(f"save: {save_s:.2f} s ({size / 1e6:.1f} MB); load: {load_s:.2f} s; "
          f"load with RDF check: {load_verify_s:.2f} s")
    if remote_load_s is not None:
        print(f"load into the server: {remote_load_s:.2f} s")

    mapping = None
    if not args.no_mapping:
        world_name = args.mapping or "cold:stockholm-7"
        try:
            mapping = run_mapping(world_name, seed=args.seed, max_scans=args.mapping_scans, data_dir=args.data,
                                  progress=sys.stderr.isatty())
        except (DataNotFoundError, WorldNotFoundError) as exc:
            if args.mapping:
                raise
            print(f"mapping: skipped ({exc})")
        else:
            _print_mapping(mapping)
    payload = {
        "places": len(kb.topology.places()),
        "placeholders": len(kb.topology.placeholders()),
        "paths": g.number_of_edges(),
        "rooms": len(kb.rooms()),
        "abox_triples": n_triples,
        "build_s": build_s,
        "queries": rows,
        "save_s": save_s,
        "saved_bytes": size,
        "load_s": load_s,
        "load_verify_s": load_verify_s,
        "remote_load_s": remote_load_s,
        "mapping": mapping,
    }
    if args.json:
        from dashkb.perception.io import atomic_write_text

        atomic_write_text(args.json, json.dumps(payload, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
