"""The programs in examples/ run, and use only what they say they use."""

import ast
import runpy
from pathlib import Path

import numpy as np

from dashkb.perception.tiny_worlds import tiny_world
from tests.planning.stand_in import MAPPING, GeometryModel

ROOT = Path(__file__).resolve().parents[1]


def _imports(path: Path) -> set[str]:
    mods = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            mods.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            mods.add(node.module)
    return mods


def test_own_robot_finds_the_office_through_step_with_a_robot_written_against_the_protocol():
    path = ROOT / "examples" / "own_robot.py"
    mods = _imports(path)
    assert not any("simulat" in m for m in mods), mods           # the protocol alone, no simulator
    example = runpy.run_path(str(path), run_name="example")
    res = example["run"](GeometryModel(), mapping=MAPPING, max_steps=12)
    assert res.status == "succeeded", res.reason
    assert res.goal.category == "small_office" and res.steps >= 1
    actions = [e for e in res.events if e["event"] == "action"]
    assert actions and all(e["true_pose"] is None for e in actions)   # a real robot: no ground truth
    assert res.distance_m > 0.5 and len(res.true_trajectory) == 0       # the distance by odometry
    # the toy's odometry is perfect: its map frame is the world's, and its place is in the office
    here = res.kb.topology.graph.nodes[res.kb.topology.current_place]["xy"]
    assert tiny_world("office_corridor").room_at(np.array([here]))[0].code in ("1PO", "DW"), here
