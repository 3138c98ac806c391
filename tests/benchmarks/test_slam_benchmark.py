"""benchmarks/slam.py: the degraded-odometry suite on a real log, and resuming from the cache."""

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from dashkb.perception.sensors import Odometry

ROOT = Path(__file__).resolve().parents[2]


def _bench():
    spec = importlib.util.spec_from_file_location("slam_bench", ROOT / "benchmarks" / "slam.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def messages(carmen_dir):
    from dashkb.perception.carmen import read_carmen

    return list(read_carmen(carmen_dir / "intel-corrected.log.gz"))


def test_gaps_are_five_three_second_holes_over_turns(messages):
    bench = _bench()
    out, info = bench.degrade(messages, "gaps", np.random.default_rng(0))
    gaps = info["gaps"]
    assert len(gaps) == bench.GAPS == 5
    odo_t = np.array([m.timestamp for m in out if isinstance(m, Odometry)])
    for g in gaps:
        assert g["turn_deg"] >= 60.0
        assert g["to_s"] - g["from_s"] >= bench.GAP_S - 0.5
        inside = (odo_t > g["from_s"]) & (odo_t < g["to_s"])
        assert not inside.any()
    for a, b in zip(gaps, gaps[1:]):
        assert a["to_s"] < b["from_s"]
    # the scans are all kept, and the same seed gives the same gaps
    n_scans = sum(1 for m in messages if not isinstance(m, Odometry))
    assert sum(1 for m in out if not isinstance(m, Odometry)) == n_scans
    assert bench.degrade(messages, "gaps", np.random.default_rng(0))[1] == info


def test_drift_scales_and_turns_every_step(messages):
    bench = _bench()
    out, _ = bench.degrade(messages, "drift", np.random.default_rng(0))
    raw = [m.pose for m in messages if isinstance(m, Odometry)][:200]
    new = [m.pose for m in out if isinstance(m, Odometry)][:200]
    assert new[0] == raw[0]
    d_raw = sum(math.hypot(b.x - a.x, b.y - a.y) for a, b in zip(raw, raw[1:]))
    d_new = sum(math.hypot(b.x - a.x, b.y - a.y) for a, b in zip(new, new[1:]))
    assert d_new == pytest.approx(1.05 * d_raw, rel=1e-9)
    turn_raw = sum(math.remainder(b.theta - a.theta, 2 * math.pi) for a, b in zip(raw, raw[1:]))
    turn_new = sum(math.remainder(b.theta - a.theta, 2 * math.pi) for a, b in zip(new, new[1:]))
    assert turn_new - turn_raw == pytest.approx(math.radians(2.0) * d_raw, rel=1e-6)
    assert not any(isinstance(m, Odometry) for m in bench.degrade(messages, "no-odometry", None)[0])


def test_a_finished_run_is_read_back_from_the_cache(carmen_dir, tmp_path, monkeypatch):
    bench = _bench()
    argv = ["--data", str(carmen_dir.parent), "--logs", "aces", "--slams", "graph", "--conditions", "odometry,drift", "--max-scans", "12",
            "--cache", str(tmp_path / "cache"), "--json", str(tmp_path / "a.json")]
    assert bench.main(argv) == 0
    first = json.loads((tmp_path / "a.json").read_text())
    assert [(r["log"], r["condition"]) for r in first["table"]] == [("aces", "odometry"), ("aces", "drift")]
    assert len(list((tmp_path / "cache").glob("*.json"))) == 2

    def fail(job):
        raise AssertionError(f"ran {job[1:4]} again")

    monkeypatch.setattr(bench, "_run", fail)
    argv[-1] = str(tmp_path / "b.json")
    assert bench.main(argv) == 0
    assert json.loads((tmp_path / "b.json").read_text())["table"] == first["table"]
    # --cached-only runs nothing: the table holds the cached runs only
    more = ["--conditions" if a == "--conditions" else a for a in argv]
    more[more.index("--conditions") + 1] = "odometry,gaps,drift"
    more[-1] = str(tmp_path / "c.json")
    assert bench.main(more + ["--cached-only"]) == 0
    assert json.loads((tmp_path / "c.json").read_text())["table"] == first["table"]
    # another setting is another run
    with pytest.raises(AssertionError, match="ran"):
        bench.main(argv + ["--set", "graph.loop_score=0.8"])


def test_the_cache_key_ignores_docstrings_and_comments_not_code():
    bench = _bench()
    code = 'def f(x):\n    """Twice x."""\n    # doubled\n    return 2 * x\n'
    assert bench.code_of(code) == bench.code_of('def f(x):\n    """Other words."""\n    return 2 * x\n')
    assert bench.code_of(code) != bench.code_of('def f(x):\n    return 3 * x\n')
    assert bench.code_digest("graph") != bench.code_digest("rbpf")
    # the library's SLAM digest with the suite's own code (dashkb.perception.code_digest)
    from dashkb.perception.code_digest import perception_code_digest

    for m in ("graph", "rbpf"):
        assert bench.code_digest(m) == perception_code_digest(m, extra=bench._SUITE_SOURCE) != perception_code_digest(m)
