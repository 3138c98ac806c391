"""benchmarks/explore_starts.py: the per-setting summary and the paired comparisons."""

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("explore_starts", ROOT / "benchmarks" / "explore_starts.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _run(setting, start, dist, found=True, planner=10, fallback=0, total=2.0):
    return {"setting": setting, "expectations": setting != "nearest", "start": [start, 0.0, 0.0], "seed": 0,
            "status": "succeeded", "goal_true": found, "distance_m": dist,
            "decisions": {"planner": planner, "fallback": fallback}, "planning_s": {"n": planner + fallback,
                                                                                    "total": total}}


def test_summary_counts_settings_and_pairs(bench):
    runs = [_run("expectations", 0, 20.0, planner=2, fallback=8), _run("bets", 0, 18.0), _run("nearest", 0, 30.0),
            _run("expectations", 1, 40.0), _run("bets", 1, 45.0, planner=19, fallback=1), _run("nearest", 1, 40.2)]
    s = bench.summarise(runs)
    assert s["bets"]["planner_share_min"] == pytest.approx(0.95) and s["expectations"]["planner_share_min"] == 0.2
    assert s["bets"]["decisions"] == {"planner": 29, "fallback": 1}
    assert s["bets"]["mean_distance_m"] == pytest.approx(31.5)
    assert s["bets"]["mean_planning_s"] == pytest.approx(4.0 / 30)
    assert s["paired"] == {"both_found": 2, "mean_expectations_m": 30.0, "mean_nearest_m": 35.1,
                           "median_expectations_m": 30.0, "median_nearest_m": 35.1, "wins": 1, "ties": 1, "losses": 0}
    assert (s["paired_bets"]["wins"], s["paired_bets"]["losses"]) == (1, 1)
    assert s["paired_bets_vs_expectations"]["wins"] == 1 and s["paired_bets_vs_expectations"]["losses"] == 1
    # without the bets setting, no bets keys; a run the goal was not truly found in is not paired
    s2 = bench.summarise([_run("expectations", 0, 20.0, found=False), _run("nearest", 0, 30.0)])
    assert "bets" not in s2 and "paired_bets" not in s2 and s2["paired"] == {"both_found": 0}


def test_summary_of_one_setting_and_planning_cpu(bench):
    """A quick look runs one setting (``--only bets``): its summary alone, no pairs; the planning
    CPU per decision is the runs' total over their decisions."""
    runs = [_run("bets", 0, 18.0, planner=9, fallback=1), _run("bets", 1, 30.0, planner=10)]
    runs[0]["planning_cpu_s"] = {"n": 10, "total": 1.5}
    runs[1]["planning_cpu_s"] = {"n": 10, "total": 2.5}
    s = bench.summarise(runs)
    assert set(s) == {"bets", "paired_bets", "paired_bets_vs_expectations"}
    assert s["bets"]["mean_planning_cpu_s"] == pytest.approx(4.0 / 20)
    assert s["paired_bets"] == {"both_found": 0}
