"""The planning package's shape: modules of about 600 lines at most, imports at the top (only
unified-planning, which is heavy, where a problem is asked for), and from perception only the
sensor and map types it plans on."""

import ast
from pathlib import Path

PLANNING = Path(__file__).resolve().parents[2] / "dashkb" / "planning"

#: what planning may import from perception: sensor types, occupancy / polar / path grids, and
#: the file helpers; never the simulator
PERCEPTION_OK = {"dashkb.perception.sensors", "dashkb.perception.maps", "dashkb.perception.occupancy",
                 "dashkb.perception.polar", "dashkb.perception.paths", "dashkb.perception.io"}


def _modules():
    return sorted(p for p in PLANNING.glob("*.py"))


def test_no_planning_module_is_over_about_600_lines():
    sizes = {p.name: len(p.read_text().splitlines()) for p in _modules()}
    assert max(sizes.values()) <= 650, sizes     # "about 600": room for a hook, not for a new job


def test_planning_imports_at_the_top_and_from_perception_only_sensor_and_map_types():
    for path in _modules():
        tree = ast.parse(path.read_text())
        top = set(tree.body)
        for node in ast.walk(tree):
            if not isinstance(node, (ast.Import, ast.ImportFrom)):
                continue
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
            if node not in top:
                assert all(n.startswith("unified_planning") for n in names), (path.name, node.lineno, names)
            for n in names:
                if n.startswith("dashkb.perception"):
                    assert n in PERCEPTION_OK, (path.name, node.lineno, n)


def _depth(obj) -> int:
    import dataclasses

    if not dataclasses.is_dataclass(obj) or isinstance(obj, type):
        return 0
    return 1 + max((_depth(getattr(obj, f.name)) for f in dataclasses.fields(obj)), default=0)


def test_the_loops_configs_nest_at_most_three_deep():
    from dashkb.perception.simulated_robot import SimulatorConfig
    from dashkb.planning.loop_config import ExploreConfig

    assert _depth(ExploreConfig()) <= 3 and _depth(SimulatorConfig()) <= 3
    assert _depth(ExploreConfig()) >= 2          # it holds the cost model: the measure sees nesting
