"""Benchmark: affordance queries on a knowledge base of 10,000 places; save and load times.

Usage::

    .venv/bin/python benchmarks/kb.py [--side 100] [--repeat 20] [--seed 0] [--json FILE]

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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--side", type=int, default=100, help="lattice side: side^2 places (default 100: 10,000)")
    ap.add_argument("--repeat", type=int, default=20, help="timed runs per query (default 20)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--remote", action="store_true",
                    help="also time the queries on an `oxigraph serve` started on a loopback port")
    ap.add_argument("--json", default=None, metavar="FILE", help="also write the figures to FILE as JSON")
    args = ap.parse_args(argv)

    from dashkb.abox.kb import KnowledgeBase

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
            from dashkb.abox.store import OxigraphServer, RemoteStore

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
    }
    if args.json:
        from dashkb.perception.io import atomic_write_text

        atomic_write_text(args.json, json.dumps(payload, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
