"""Benchmark: a seeded fuzz campaign over dashkb's readers and loaders.

Usage::

    .venv/bin/python benchmarks/fuzz.py [--cases 10000] [--seed 0] [--data DIR] [--json FILE]
                                        [--only carmen,map,bag,model,model-config,kb]

Each case takes a real input (the aces CARMEN log, a crop of the Willow Garage map, three
small bags, the shipped DGSM model, a small saved knowledge base: see ``tests/_fuzz.py``),
applies 1-4 mutations drawn from a numpy generator seeded with ``--seed``, and runs the reader
or loader a command would run. The rule: the outcome is a result or a DashkbError with a
message; anything else is a *crash* and its traceback is printed (the first of each kind).

The cases are shared out over the targets in fixed proportions (carmen 30 %, map 25 %, bag
20 %, model bytes 10 %, model config without digest 1.5 %, saved knowledge base 13.5 %). It prints
the cases per target, outcomes by kind (ok, each DashkbError class, each crash), and the
tracebacks; ``--json`` writes the same figures.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import _fuzz as fz  # noqa: E402  (tests/_fuzz.py: the targets shared with tests/test_fuzz.py)

SHARES = {"carmen": 0.30, "map": 0.25, "bag": 0.20, "model": 0.10, "model-config": 0.015, "kb": 0.135}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=10000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--data", default=None, help="shared data folder (default: dashkb's default)")
    ap.add_argument("--only", default=None, help="comma-separated targets (default all)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    import logging
    import warnings

    logging.disable(logging.CRITICAL)  # the readers log each skipped line
    warnings.simplefilter("ignore")
    from dashkb.perception.io import default_data_dir
    from dashkb.tbox.models import shipped_model_path

    data = Path(args.data) if args.data else default_data_dir()
    targets = [t.strip() for t in args.only.split(",")] if args.only else list(SHARES)
    total_share = sum(SHARES[t] for t in targets)
    counts = {t: int(round(args.cases * SHARES[t] / total_share)) for t in targets}
    counts[targets[0]] += args.cases - sum(counts.values())
    rng = np.random.default_rng(args.seed)
    by_target: dict[str, collections.Counter] = {t: collections.Counter() for t in targets}
    seconds: dict[str, float] = dict.fromkeys(targets, 0.0)
    crashes: dict[str, dict] = {}
    t_all = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="dashkb-fuzz-") as tmp:
        tmp = Path(tmp)
        seeds = tmp / "seeds"
        seeds.mkdir()
        cases = tmp / "cases"
        cases.mkdir()
        carmen = fz.carmen_seed(data)
        map_seed = fz.map_seed(data)
        bags = fz.bag_seeds(seeds)
        kb = fz.kb_seed(seeds)
        model = shipped_model_path()
        order = [t for t in targets for _ in range(counts[t])]
        rng.shuffle(order)
        for i, target in enumerate(order):
            t0 = time.perf_counter()
            with np.errstate(all="ignore"):
                run, path = _case(target, rng, cases, carmen, map_seed, bags, model, kb)
            out = fz.outcome_of(run, path)
            seconds[target] += time.perf_counter() - t0
            key = "ok" if out.kind == "ok" else f"{out.kind}:{out.error}"
            by_target[target][key] += 1
            if out.kind == "crash":
                sig = f"{target}:{out.error}:{out.traceback.strip().splitlines()[-2].strip() if out.traceback else ''}"
                if sig not in crashes:
                    crashes[sig] = {"target": target, "case": i, "error": out.error, "message": out.message[:300],
                                    "traceback": out.traceback}
            if (i + 1) % 1000 == 0:
                print(f"  {i + 1} cases, {sum(c[k] for c in by_target.values() for k in c if k.startswith('crash'))} "
                      f"crashes, {time.perf_counter() - t_all:.0f} s", file=sys.stderr, flush=True)
    wall = time.perf_counter() - t_all
    n_crash = sum(v for c in by_target.values() for k, v in c.items() if k.startswith("crash"))
    print(f"fuzz campaign: {args.cases} cases, seed {args.seed}, {wall:.0f} s; tracebacks: {n_crash}")
    print(f"{'target':<14}{'cases':>7}{'ok':>7}{'errors':>8}{'crashes':>9}{'ms/case':>9}  errors by kind")
    for t in targets:
        c = by_target[t]
        n = sum(c.values())
        errs = {k.split(':', 1)[1]: v for k, v in c.items() if k.startswith("error:")}
        cr = sum(v for k, v in c.items() if k.startswith("crash:"))
        kinds = ", ".join(f"{k} {v}" for k, v in sorted(errs.items(), key=lambda kv: -kv[1]))
        print(f"{t:<14}{n:>7}{c['ok']:>7}{sum(errs.values()):>8}{cr:>9}{1000 * seconds[t] / max(n, 1):>9.1f}  {kinds}")
    for sig, cr in crashes.items():
        print(f"\n--- crash {sig} (first at case {cr['case']}) ---\n{cr['traceback']}")
    if args.json:
        from dashkb.perception.io import atomic_write_text

        atomic_write_text(args.json, json.dumps({
            "cases": args.cases, "seed": args.seed, "wall_s": round(wall, 1), "tracebacks": n_crash,
            "targets": {t: {"cases": sum(by_target[t].values()), "outcomes": dict(by_target[t]),
                            "ms_per_case": round(1000 * seconds[t] / max(sum(by_target[t].values()), 1), 2)}
                        for t in targets},
            "crashes": list(crashes.values()),
        }, indent=2) + "\n")
    return 0 if n_crash == 0 else 1


def _case(target, rng, cases, carmen, map_seed, bags, model, kb):
    """Write one mutated input; return the run and its path."""
    if target == "carmen":
        as_bytes = bool(rng.integers(2))
        m = fz.random_mutations(rng, fz.BYTE_OPS if as_bytes else fz.LINE_OPS)
        return fz.run_source, fz.write_carmen_case(cases, carmen, m, as_bytes)
    if target == "map":
        yaml_m = fz.random_mutations(rng, fz.LINE_OPS + fz.BYTE_OPS) if rng.integers(4) else []
        image_m = fz.random_mutations(rng, fz.BYTE_OPS) if rng.integers(2) else []
        if not yaml_m and not image_m:
            yaml_m = fz.random_mutations(rng, fz.LINE_OPS)
        return fz.run_map, fz.write_map_case(cases, map_seed, yaml_m, image_m)
    if target == "bag":
        which = ["ros1", "sqlite3", "mcap", "lone-mcap", "metadata"][int(rng.integers(5))]
        if which == "metadata":
            return fz.run_source, fz.write_bag_case(cases, bags["sqlite3"], fz.random_mutations(rng, fz.LINE_OPS),
                                                    metadata=True)
        return fz.run_source, fz.write_bag_case(cases, bags[which], fz.random_mutations(rng, fz.BYTE_OPS))
    if target == "model":
        return fz.run_model, fz.write_model_case(cases, model, fz.random_mutations(rng, fz.BYTE_OPS))
    if target == "model-config":
        return fz.run_model, fz.write_model_case(cases, model, fz.random_mutations(rng, fz.BYTE_OPS),
                                                 config_edit=True)
    if target == "kb":
        array_edit = int(rng.integers(0, 500)) if rng.integers(2) else None
        return fz.run_kb, fz.write_kb_case(cases, kb, fz.random_mutations(rng, fz.BYTE_OPS),
                                           file_index=int(rng.integers(3)), fix_checksums=bool(rng.integers(2)),
                                           array_edit=array_edit)
    raise ValueError(target)


if __name__ == "__main__":
    sys.exit(main())
