"""Benchmark: the graph SLAM and the RBPF side by side on the nine Radish corrected CARMEN logs,
with the defaults (no preset), and on a seeded degraded-odometry suite built from them.

Usage::

    .venv/bin/python benchmarks/slam.py [--data DIR] [--logs intel,fr079,...] [--slams graph,rbpf]
                                        [--conditions odometry,no-odometry,gaps,drift]
                                        [--max-scans N] [--seed 0] [--jobs 1] [--json FILE]
                                        [--cache DIR | --no-cache] [--set graph.search_linear=0.5 ...]

With no options it runs everything the issue asks for in one table: both SLAMs on all nine
logs, and the degraded suite (``no-odometry``, ``gaps``, ``drift``) on whole logs of
:data:`TARGET_LOGS`. Each run (log, condition, SLAM) is cached as JSON in ``--cache`` (default
``~/.cache/dashkb/slam-benchmark``) under a key of its settings and a digest of the code it
ran (``dashkb/perception`` and the suite's code here, :func:`code_digest`), so an interrupted benchmark resumes where it
stopped and a changed code re-runs; ``--jobs N`` runs N at once (each single-threaded; the
shortest first, so that an interrupted run has the most rows; ``--order long`` the longest
first); ``--cached-only`` prints the table of what is cached, running nothing.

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
import hashlib
import inspect
import json
import math
import os
import sys
import time
import zlib
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from dashkb.perception.code_digest import code_of, perception_code_digest  # noqa: E402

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
DEGRADED = ("no-odometry", "gaps", "drift")
#: laser scans per log (SOURCE.md of the folder): the order of the runs, longest first
SCANS = {"intel": 910, "fr079": 4791, "aces": 440, "csail": 406, "fr101": 292, "campus": 2008,
         "fhw": 488, "edmonton": 340, "acapulco": 861}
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


def _run_indexed(item: tuple) -> tuple[int, dict]:
    return item[0], _run(item[1])


#: what :func:`code_digest` takes from this file (read once, at import)
_SUITE_SOURCE = (code_of(inspect.getsource(degrade)) + code_of(inspect.getsource(_run))
                 + repr((GAP_S, GAP_TURN, GAPS, SYNTHETIC_RATE)))


def code_digest(method: str = "graph") -> str:
    """The SLAM's code digest (:func:`dashkb.perception.code_digest.perception_code_digest`:
    ``dashkb/perception/*.py``, for the RBPF without ``pose_graph.py``) with this file's
    :func:`degrade` and :func:`_run` and the suite's constants; docstrings and comments left out
    (editing them, or the table's printing, re-runs nothing)."""
    return perception_code_digest(method, extra=_SUITE_SOURCE)


def _cache_file(folder: Path, job: tuple, digest: str) -> Path:
    path, name, condition, method, seed, max_scans, overrides = job
    key = json.dumps([name, condition, method, seed, max_scans, overrides.get(method, {}), digest],
                     sort_keys=True, default=repr)
    tag = hashlib.sha256(key.encode()).hexdigest()[:16]
    return folder / f"{name}-{condition}-{method}-{tag}.json"


def _cost(job: tuple) -> float:
    """A rough relative cost of a run (for starting the longest first)."""
    _, name, condition, method, _, max_scans, _ = job
    n = SCANS.get(name, 1000) if max_scans is None else min(SCANS.get(name, 1000), max_scans)
    return n * (3.0 if method == "rbpf" else 1.0) * (2.0 if condition == "no-odometry" else 1.0)


def _line(r: dict) -> str:
    return (f"  {r['log']:<9} {r['condition']:<12} {r['method']:<6} {r['processed']:>5} processed "
            f"{r['ms_per_scan']:6.1f} ms  SLAM {_err(r, 'slam'):.3f} m  odometry {_err(r, 'odometry'):.3f} m")


def _err(r: dict | None, key: str) -> float:
    if not r or key not in r:
        return float("nan")
    return float(r[key]["trans_err_m"]["mean"])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=None, help="shared data folder (default: $DASHKB_DATA, else ../shared/data)")
    ap.add_argument("--logs", default=",".join(LOGS), help="comma-separated: " + ", ".join(LOGS))
    ap.add_argument("--slams", default="graph,rbpf", help="comma-separated: graph, rbpf")
    ap.add_argument("--conditions", default=",".join(CONDITIONS),
                    help="comma-separated: " + ", ".join(CONDITIONS) + " (the degraded ones on "
                         + ", ".join(TARGET_LOGS) + " only, unless --degrade-all)")
    ap.add_argument("--degrade-all", action="store_true", help="the degraded conditions on every log given")
    ap.add_argument("--cache", default=None, metavar="DIR",
                    help="one JSON per finished run (default ~/.cache/dashkb/slam-benchmark)")
    ap.add_argument("--no-cache", action="store_true", help="neither read nor write the cache")
    ap.add_argument("--cached-only", action="store_true",
                    help="run nothing: the table of the cached runs, the others listed as not run")
    ap.add_argument("--order", choices=("short", "long"), default="short",
                    help="the runs to do, shortest first (default) or longest first")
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
            if cond in DEGRADED and name not in TARGET_LOGS and not args.degrade_all:
                continue
            for method in slams:
                jobs.append((str(log), name, cond, method, args.seed, args.max_scans, overrides))
    digests = {m: code_digest(m) for m in slams}
    cache = None if args.no_cache else Path(args.cache or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "dashkb", "slam-benchmark"))
    done: dict[int, dict] = {}
    todo = []
    for i, j in enumerate(jobs):
        f = _cache_file(cache, j, digests[j[3]]) if cache else None
        if f is not None and f.is_file():
            done[i] = json.loads(f.read_text())
            print(_line(done[i]) + "  (cached)", file=sys.stderr, flush=True)
        else:
            todo.append(i)
    # the shortest first: an interrupted benchmark has then the most rows (--order long for
    # the best use of --jobs on an idle machine)
    todo.sort(key=lambda i: _cost(jobs[i]) * (-1 if args.order == "long" else 1))
    if args.cached_only:
        for i in todo:
            j = jobs[i]
            print(f"  {j[1]:<9} {j[2]:<12} {j[3]:<6} not run (--cached-only)", file=sys.stderr)
        jobs = [jobs[i] for i in sorted(done)]
        done = {k: done[i] for k, i in enumerate(sorted(done))}
        todo = []
        if not jobs:
            print("no cached runs", file=sys.stderr)
            return 1
    print(f"{len(jobs)} runs, {len(done)} cached, {len(todo)} to run with --jobs {args.jobs}", file=sys.stderr, flush=True)

    def finished(i: int, r: dict) -> None:
        r["code_digest"] = digests[jobs[i][3]]
        done[i] = r
        if cache is not None:
            cache.mkdir(parents=True, exist_ok=True)
            atomic_write_text(_cache_file(cache, jobs[i], r["code_digest"]), json.dumps(r, default=float) + "\n")
        print(_line(r), file=sys.stderr, flush=True)

    if args.jobs > 1 and len(todo) > 1:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(min(args.jobs, len(todo))) as pool:
            for i, r in pool.imap_unordered(_run_indexed, [(i, jobs[i]) for i in todo], chunksize=1):
                finished(i, r)
    else:
        for i in todo:
            finished(i, _run(jobs[i]))
    results = [done[i] for i in range(len(jobs))]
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
        rows = []
        for (name, cond), row in table.items():
            any_r = next(iter(row.values()))
            d = {"log": name, "condition": cond, "scans": any_r["scans"]}
            for m in slams:
                r = row.get(m)
                if r is not None:
                    d.update({f"{m}_processed": r["processed"], f"{m}_ms_per_scan": r["ms_per_scan"],
                              f"{m}_trans_err_m": _err(r, "slam")})
            d["odometry_trans_err_m"] = _err(any_r, "odometry") if cond != "no-odometry" else None
            rows.append(d)
        payload = {"seed": args.seed, "max_scans": args.max_scans, "overrides": overrides,
                   "code_digest": digests, "table": rows, "targets": checks, "runs": results}
        atomic_write_text(args.json, json.dumps(payload, indent=2, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
