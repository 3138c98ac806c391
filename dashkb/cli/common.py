"""Helpers every command module of the ``dashkb`` command shares: the ``--json``, ``--data`` and
pose options, writing the JSON figures, the COLD folder and the model line."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

__all__ = ["add_data", "add_json", "add_pose_options", "cold_root", "model_line", "print_poses", "write_json"]


def write_json(path: str | None, payload: dict) -> None:
    if not path:
        return
    from dashkb.perception.io import atomic_write_text, json_default

    atomic_write_text(path, json.dumps(payload, indent=2, sort_keys=False, default=json_default) + "\n")


def add_json(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", metavar="FILE", help="also write the figures to FILE as JSON")


def add_pose_options(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--poses", metavar="FILE", default=None,
                   help="use your own SLAM's poses instead of ours: TUM (t x y z qx qy qz qw) or CSV (t,x,y,theta); "
                        "scans are integrated at the poses interpolated to their times")
    g.add_argument("--pose-topic", metavar="TOPIC", default=None,
                   help="... or a bag topic of geometry_msgs/PoseStamped, PoseWithCovarianceStamped or nav_msgs/Odometry")


def add_data(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", metavar="DIR", default=None,
                   help="folder of shared real data (default: $DASHKB_DATA, else ../shared/data)")


def cold_root(data: str | None) -> Path:
    """The COLD folder: ``DIR/cold-graphspn`` if it exists, else ``DIR`` itself (when it holds
    ``topomaps/``), for ``--data DIR``; default ``<shared data>/cold-graphspn``."""
    from dashkb.perception.io import default_data_dir

    base = Path(data) if data else default_data_dir()
    if (base / "cold-graphspn").is_dir() or not (base / "topomaps").is_dir():
        return base / "cold-graphspn"
    return base


def model_line(info: dict | None) -> str:
    """Which DGSM a run used and where it came from (printed on every run, cache hit or not)."""
    info = info or {}
    where = {"cache": "cached default model", "shipped": "shipped default model", "trained": "default model trained "
             "now", "file": "model file"}.get(str(info.get("source", "file")), str(info.get("source")))
    what = f" ({info['description']})" if info.get("description") else ""
    return f"  model: {where} {info.get('path', '?')}{what}"


def print_poses(ps: dict) -> None:
    print(f"poses: {ps['poses']} from {ps['source']} ({ps['format']}), "
          f"{ps['time_span_s'][0]:.3f}-{ps['time_span_s'][1]:.3f} s; {len(ps['problems'])} lines skipped, "
          f"{ps['skipped_scans']} scans outside the span skipped")
    for p in ps["problems"][:10]:
        print(f"  line {p['line']}: {p['message']}")
    for p in ps["skipped"][:10]:
        print(f"  {p['message']}")
    if len(ps["problems"]) > 10 or len(ps["skipped"]) > 10:
        print("  ... (all are in --json)")
