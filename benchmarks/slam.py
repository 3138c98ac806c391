"""Benchmark: RBPF SLAM (`dashkb map`) on the Radish corrected CARMEN logs, with its accuracy.

Usage::

    .venv/bin/python benchmarks/slam.py [--data DIR] [--logs intel,fr079,aces,csail]
                                        [--particles 30] [--resolution 0.05]
                                        [--preset thinned] [--max-scans N] [--seed 0]
                                        [--out DIR] [--json FILE]

For each log it runs ``dashkb map LOG --out DIR/<log> --preset ... --json ...`` (in process,
the command's own code path) and prints a table: scans read, scans processed, the filter's
CPU time per processed scan [ms] (and the wall time of the whole run per processed scan,
reading the log and writing nothing included), and the relative pose errors (Kuemmerle et
al. 2009) of the SLAM trajectory and of raw odometry against the logs' corrected poses, over
all pairs of processed scans 1 to 10 m apart along the reference path: translational
mean +- std [m] and rotational mean +- std [deg].

Targets (issue 3): SLAM translational error at most half the odometry's on every log; mean
at most 0.10 m on Intel and FR079; 30 particles at 0.05 m under 50 ms per processed scan.
Timings are single-core (the filter is single-threaded); on a shared machine they are
contended, the CPU time less so than the wall time.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

LOGS = {
    "intel": "intel-corrected.log.gz",
    "fr079": "freiburg-079-corrected.log.gz",
    "aces": "aces-corrected.log.gz",
    "csail": "csail-corrected.log.gz",
}


def _fmt(e: dict | None, key: str, digits: int) -> str:
    if not e:
        return "-"
    v = e[key]
    return f"{v['mean']:.{digits}f} +- {v['std']:.{digits}f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=None, help="shared data folder (default: $DASHKB_DATA, else ../shared/data)")
    ap.add_argument("--logs", default="intel,fr079,aces,csail", help="comma-separated: " + ", ".join(LOGS))
    ap.add_argument("--particles", type=int, default=30)
    ap.add_argument("--resolution", type=float, default=0.05)
    ap.add_argument("--preset", choices=("gmapping", "thinned"), default="thinned",
                    help="`dashkb map --preset` (default thinned: these logs are thinned)")
    ap.add_argument("--max-scans", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="folder for the maps (default: a temporary folder)")
    ap.add_argument("--json", default=None, metavar="FILE", help="also write the figures to FILE as JSON")
    args = ap.parse_args(argv)

    from dashkb.cli import main as dashkb_main
    from dashkb.perception.io import atomic_write_text, default_data_dir

    folder = (Path(args.data) if args.data else default_data_dir()) / "carmen-radish-corrected"
    names = [n.strip() for n in args.logs.split(",") if n.strip()]
    unknown = [n for n in names if n not in LOGS]
    if unknown:
        print(f"unknown logs {unknown}; known: {', '.join(LOGS)}", file=sys.stderr)
        return 2
    tmp = tempfile.TemporaryDirectory() if args.out is None else None
    out_root = Path(args.out) if args.out else Path(tmp.name)
    rows = {}
    for name in names:
        log = folder / LOGS[name]
        if not log.is_file():
            print(f"{log} absent; skipped", file=sys.stderr)
            continue
        js = out_root / f"{name}.json"
        cmd = ["map", str(log), "--out", str(out_root / name), "--preset", args.preset,
               "--particles", str(args.particles), "--resolution", str(args.resolution),
               "--seed", str(args.seed), "--json", str(js)]
        if args.max_scans:
            cmd += ["--max-scans", str(args.max_scans)]
        rc = dashkb_main(cmd)
        if rc != 0:
            print(f"dashkb map failed on {name} (exit {rc})", file=sys.stderr)
            return rc
        rows[name] = json.loads(js.read_text())

    print()
    print(f"RBPF SLAM, {args.particles} particles, {args.resolution} m cells, preset {args.preset}, seed {args.seed}")
    head = (f"{'log':<6} {'scans':>6} {'proc':>6} {'ms/scan':>8} {'wall ms':>8}  "
            f"{'SLAM trans [m]':>16} {'SLAM rot [deg]':>15}  {'odom trans [m]':>16} {'odom rot [deg]':>15}  {'ratio':>5}")
    print(head)
    print("-" * len(head))
    summary = {}
    for name, r in rows.items():
        s, o = r.get("slam"), r.get("odometry")
        ratio = s["trans_err_m"]["mean"] / o["trans_err_m"]["mean"] if s and o else float("nan")
        print(f"{name:<6} {r['scans']:>6} {r['processed']:>6} {r['ms_per_scan']:>8.1f} {r['ms_per_scan_wall']:>8.1f}  "
              f"{_fmt(s, 'trans_err_m', 3):>16} {_fmt(s, 'rot_err_deg', 2):>15}  "
              f"{_fmt(o, 'trans_err_m', 3):>16} {_fmt(o, 'rot_err_deg', 2):>15}  {ratio:>5.2f}")
        checks = {"slam_at_most_half_odometry": bool(ratio <= 0.5)}
        if name in ("intel", "fr079") and s:
            checks["slam_trans_at_most_0.10_m"] = bool(s["trans_err_m"]["mean"] <= 0.10)
        if args.particles == 30 and abs(args.resolution - 0.05) < 1e-12:
            checks["under_50_ms_per_scan_cpu"] = bool(r["ms_per_scan"] < 50.0)
        summary[name] = {**r, "ratio_slam_to_odometry": ratio, "targets": checks}
    print()
    for name, r in summary.items():
        met = ", ".join(f"{k}: {'yes' if v else 'NO'}" for k, v in r["targets"].items())
        print(f"{name:<6} {met}")
    if args.json:
        atomic_write_text(args.json, json.dumps({"particles": args.particles, "resolution": args.resolution,
                                                 "preset": args.preset, "seed": args.seed, "logs": summary},
                                                indent=2) + "\n")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
