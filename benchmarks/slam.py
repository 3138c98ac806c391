"""Benchmark: the graph SLAM and the RBPF side by side on the nine Radish corrected CARMEN logs,
with the defaults (no preset), and on a seeded degraded-odometry suite built from them.

Usage::

    .venv/bin/python benchmarks/slam.py [--data DIR] [--logs intel,fr079,...] [--slams graph,rbpf]
                                        [--conditions odometry,no-odometry,gaps,drift]
                                        [--max-scans N] [--seed 0] [--jobs 1] [--json FILE]
                                        [--set graph.search_linear=0.5 ...]

Each run is :func:`dashkb.perception.slam.run_slam` with
:func:`~dashkb.perception.slam.default_slam_config` (what ``dashkb map --slam graph|rbpf``
runs without flags) on the log's stream, after the condition is applied to its odometry:

* ``odometry``: the log as it is;
* ``no-odometry``: every odometry reading removed;
* ``gaps``: five 3-second gaps (no odometry reading) per log, each over a turn of at least
  60 deg of the odometry (net heading change across the gap), chosen at random (seeded)
  among the non-overlapping candidates; in a log without a clock (csail, freiburg-campus:
  ``meta["clock"] == "synthetic"``, the timestamps are message positions) a gap spans the
  readings of 3 s at the median odometry rate of the clocked logs (:data:`SYNTHETIC_RATE`);
* ``drift``: every odometry step scaled by 1.05 and turned by 2 deg per metre driven.

The table: scans read, then per SLAM scans processed, CPU time per processed scan [ms]
(loop-closure search, optimisation and the final map rebuild included), and the mean
relative translation error [m] (Kuemmerle et al. 2009: pairs of processed scans 1 to 10 m
apart along the reference path), and the same error of the condition's odometry at the
graph's processed scans. Targets (issue 14): on every log (``odometry``) SLAM at most half the
odometry's error; at most 0.10 m on Intel, FR079, ACES and CSAIL; median under 50 ms per
processed scan; on those four logs in every degraded condition at most 0.15 m and never
worse than the undegraded odometry.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import zlib
from pathlib import Path

import numpy as np

LOGS = {
    "intel": "intel-corrected.log.gz",
    "fr079": "freiburg-079-corrected.log.gz",
    "aces": "aces-corrected.log.gz",
    "csail": "csail-corrected.log.gz",
    "fr101": "freiburg-101-corrected.log.gz",
    "campus": "freiburg-campus-corrected.log.gz",
    "fhw": "fhw-corrected.log.gz",
    "edmonton": "edmonton-corrected.log.gz",
    "acapulco": "acapulco-corrected.log.gz",
}
TARGET_LOGS = ("intel", "fr079", "aces", "csail")
CONDITIONS = ("odometry", "no-odometry", "gaps", "drift")
GAP_S = 3.0
GAP_TURN = math.radians(60.0)
GAPS = 5
#: odometry readings per second assumed for a log without a clock (the median rate of the
#: clocked logs of the folder is 4-11 Hz; 6 Hz)
SYNTHETIC_RATE = 6.0


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def degrade(messages: list, condition: str, rng: np.random.Generator, *, clock: str = "timestamp") -> tuple[list, dict]:
    """The messages with the condition applied to their odometry, and what was done."""
    from dashkb.perception.sensors import Odometry, Pose2D

    if condition == "odometry":
        return list(messages), {}
    if condition == "no-odometry":
        return [m for m in messages if not isinstance(m, Odometry)], {}
    odo_idx = [i for i, m in enumerate(messages) if isinstance(m, Odometry)]
    if condition == "drift":
        out = list(messages)
        prev_raw = prev_new = None
        for i in odo_idx:
            raw = messages[i].pose
            if prev_raw is None:
                new = raw
            else:
                d = prev_raw.inverse().compose(raw)
                dist = math.hypot(d.x, d.y)
                new = prev_new.compose(Pose2D(1.05 * d.x, 1.05 * d.y, d.theta + math.radians(2.0) * dist))
            out[i] = Odometry(messages[i].timestamp, new, messages[i].reference_pose)
            prev_raw, prev_new = raw, new
        return out, {"scale": 1.05, "drift_deg_per_m": 2.0}
    if condition != "gaps":
        raise ValueError(f"unknown condition {condition!r}")
    t = np.array([messages[i].timestamp for i in odo_idx])
    th = np.unwrap(np.array([messages[i].pose.theta for i in odo_idx]))
    n = len(odo_idx)
    # a candidate gap: the readings strictly inside (start, start + span) removed
    if clock == "synthetic":
        span_readings = int(round(GAP_S * SYNTHETIC_RATE))
        ends = np.minimum(np.arange(n) + span_readings + 1, n - 1)
    else:
        ends = np.minimum(np.searchsorted(t, t + GAP_S, side="left"), n - 1)
    turn = np.abs(th[ends] - th[np.arange(n)])
    cand = np.flatnonzero((turn >= GAP_TURN) & (ends > np.arange(n) + 1))
    chosen: list[tuple[int, int]] = []
    for c in rng.permutation(cand):
        lo, hi = int(c), int(ends[c])
        if all(hi < a or lo > b for a, b in chosen):
            chosen.append((lo, hi))
        if len(chosen) == GAPS:
            break
    drop = set()
    for lo, hi in chosen:
        drop.update(odo_idx[lo + 1:hi])
    out = [m for i, m in enumerate(messages) if i not in drop]
    gaps = [{"from_s": float(t[lo]), "to_s": float(t[hi]), "turn_deg": float(np.degrees(abs(th[hi] - th[lo])))}
            for lo, hi in sorted(chosen)]
    return out, {"gaps": gaps}


def _run(job: tuple) -> dict:
    """One (log, condition, slam) run; returns its summary."""
    path, name, condition, method, seed, max_scans, overrides = job
    from dashkb.perception.carmen import read_carmen
    from dashkb.perception.sensors import SensorStream
    from dashkb.perception.slam import default_slam_config, run_slam, slam_summary

    stream = read_carmen(path)
    messages = list(stream)
    rng = np.random.default_rng([seed, zlib.crc32(name.encode())])
    msgs, info = degrade(messages, condition, rng, clock=str(stream.meta.get("clock", "timestamp")))
    t0 = time.perf_counter()
    config = default_slam_config(method, **overrides.get(method, {}))
    result = run_slam(SensorStream(msgs, source=str(path), meta=stream.meta), config,
                      rng=seed, progress=False, max_scans=max_scans)
    s = slam_summary(result)
    s.update(log=name, condition=condition, degraded=info, wall_run_s=time.perf_counter() - t0)
    s["warnings_count"] = len(s.pop("warnings"))
    return s


def _err(r: dict | None, key: str) -> float:
    if not r or key not in r:
        return float("nan")
    return float(r[key]["trans_err_m"]["mean"])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=None, help="shared data folder (default: $DASHKB_DATA, else ../shared/data)")
    ap.add_argument("--logs", default=",".join(LOGS), help="comma-separated: " + ", ".join(LOGS))
    ap.add_argument("--slams", default="graph,rbpf", help="comma-separated: graph, rbpf")
    ap.add_argument("--conditions", default=",".join(CONDITIONS), help="comma-separated: " + ", ".join(CONDITIONS))
    ap.add_argument("--max-scans", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=1, help="runs in parallel (each is single-threaded)")
    ap.add_argument("--set", action="append", default=[], metavar="SLAM.KEY=VALUE",
                    help="override a default, e.g. graph.search_linear=0.5 (for measuring a choice)")
    ap.add_argument("--json", default=None, metavar="FILE", help="also write the figures to FILE as JSON")
    args = ap.parse_args(argv)
    overrides: dict = {}
    for item in args.set:
        key, _, value = item.partition("=")
        method, _, field = key.partition(".")
        overrides.setdefault(method, {})[field] = eval(value, {"math": math})  # numbers, tuples, math.radians(...)

    from dashkb.perception.io import atomic_write_text, default_data_dir

    folder = (Path(args.data) if args.data else default_data_dir()) / "carmen-radish-corrected"
    names = [n.strip() for n in args.logs.split(",") if n.strip()]
    slams = [n.strip() for n in args.slams.split(",") if n.strip()]
    conds = [n.strip() for n in args.conditions.split(",") if n.strip()]
    for given, known, what in ((names, LOGS, "logs"), (slams, ("graph", "rbpf"), "slams"),
                               (conds, CONDITIONS, "conditions")):
        unknown = [n for n in given if n not in known]
        if unknown:
            print(f"unknown {what} {unknown}; known: {', '.join(known)}", file=sys.stderr)
            return 2
    jobs = []
    for name in names:
        log = folder / LOGS[name]
        if not log.is_file():
            print(f"{log} absent; skipped", file=sys.stderr)
            continue
        for cond in conds:
            for method in slams:
                jobs.append((str(log), name, cond, method, args.seed, args.max_scans, overrides))
    if args.jobs > 1:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(args.jobs) as pool:
            results = pool.map(_run, jobs, chunksize=1)
    else:
        results = []
        for j in jobs:
            results.append(_run(j))
            r = results[-1]
            print(f"  {r['log']:<9} {r['condition']:<12} {r['method']:<6} {r['processed']:>5} processed "
                  f"{r['ms_per_scan']:6.1f} ms  SLAM {_err(r, 'slam'):.3f} m  odometry {_err(r, 'odometry'):.3f} m",
                  file=sys.stderr, flush=True)
    table: dict = {}
    for r in results:
        table.setdefault((r["log"], r["condition"]), {})[r["method"]] = r

    print()
    print(f"SLAM defaults (no preset), seed {args.seed}{f', first {args.max_scans} scans' if args.max_scans else ''}; "
          f"relative translation error [m], mean over pairs 1-10 m apart")
    head = f"{'log':<9} {'condition':<12} {'scans':>6}"
    for m in slams:
        head += f" | {m + ' proc':>10} {'ms/scan':>8} {'SLAM [m]':>9}"
    head += f" | {'odometry [m]':>12}"
    print(head)
    print("-" * len(head))
    for (name, cond), row in table.items():
        any_r = next(iter(row.values()))
        line = f"{name:<9} {cond:<12} {any_r['scans']:>6}"
        for m in slams:
            r = row.get(m)
            line += (f" | {r['processed']:>10} {r['ms_per_scan']:>8.1f} {_err(r, 'slam'):>9.3f}" if r
                     else f" | {'-':>10} {'-':>8} {'-':>9}")
        odo = _err(any_r, "odometry") if cond != "no-odometry" else float("nan")
        line += f" | {odo:>12.3f}" if math.isfinite(odo) else f" | {'-':>12}"
        print(line)

    # targets
    checks: dict = {}
    for m in slams:
        c: dict = {}
        ms = [table[(n, "odometry")][m]["ms_per_scan"] for n in names if m in table.get((n, "odometry"), {})]
        if ms:
            c["median_ms_per_scan"] = float(np.median(ms))
            c["median_under_50_ms"] = bool(np.median(ms) < 50.0)
        for n in names:
            base = table.get((n, "odometry"), {}).get(m)
            if base is None:
                continue
            s, o = _err(base, "slam"), _err(base, "odometry")
            c[f"{n}: SLAM <= half the odometry"] = bool(s <= 0.5 * o)
            if n in TARGET_LOGS:
                c[f"{n}: SLAM <= 0.10 m"] = bool(s <= 0.10)
            for cond in ("no-odometry", "gaps", "drift"):
                r = table.get((n, cond), {}).get(m)
                if r is None or n not in TARGET_LOGS:
                    continue
                e = _err(r, "slam")
                c[f"{n} {cond}: SLAM <= 0.15 m and <= the undegraded odometry"] = bool(e <= 0.15 and e <= o)
        checks[m] = c
    print()
    for m, c in checks.items():
        failed = [k for k, v in c.items() if v is False]
        print(f"{m}: median {c.get('median_ms_per_scan', float('nan')):.1f} ms per processed scan; "
              f"{sum(1 for v in c.values() if v is True)} targets met, {len(failed)} missed"
              + (": " + "; ".join(failed) if failed else ""))
    if args.json:
        payload = {"seed": args.seed, "max_scans": args.max_scans, "overrides": overrides,
                   "runs": [r for r in results], "targets": checks}
        atomic_write_text(args.json, json.dumps(payload, indent=2, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
