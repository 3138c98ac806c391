"""The CLI as a user runs it: `dashkb info` on real and broken logs."""

import gzip
import json

import pytest

from dashkb.cli import main


def test_info_on_a_real_log_writes_the_documented_keys(carmen_dir, tmp_path, capsys):
    out = tmp_path / "info.json"
    assert main(["info", str(carmen_dir / "aces-corrected.log.gz"), "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    for key in ("scans", "odometry", "beams", "time_span_s", "problems"):
        assert key in d
    assert d["scans"] == 440 and d["beams"]["count"] == 180
    assert d["odometry"] > 0 and d["time_span_s"] > 0 and d["reference_poses"] is True
    assert "scans:       440" in capsys.readouterr().out


def test_info_reports_a_broken_line_with_its_number(carmen_dir, tmp_path, capsys):
    lines = gzip.open(carmen_dir / "aces-corrected.log.gz", "rt").read().splitlines()
    first_scan = next(i for i, line in enumerate(lines) if line.startswith("FLASER"))
    fields = lines[first_scan].split()
    fields[5] = "abc"
    lines[first_scan] = " ".join(fields)
    log = tmp_path / "broken.log"
    log.write_text("\n".join(lines) + "\n")
    out = tmp_path / "info.json"
    assert main(["info", str(log), "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["scans"] == 439
    broken = [p for p in d["problems"] if p["line"] == first_scan + 1]
    assert len(broken) == 1 and "abc" in broken[0]["message"]
    assert f"line {first_scan + 1}:" in capsys.readouterr().out


def test_info_on_a_missing_file_is_a_clear_error(tmp_path, capsys):
    assert main(["info", str(tmp_path / "nope.log")]) == 2
    assert "no such file" in capsys.readouterr().err


def _kb_with_unreachable_parts(folder, asked=None):
    """A saved knowledge base: the robot's part (places 0-2, place 2 novel, placeholder 3) and a
    part no known path reaches (place 4 novel, placeholder 5)."""
    from dashkb.abox.kb import KnowledgeBase

    kb = KnowledgeBase("unreachable")
    kb.set_novelty_threshold(-50.0)
    a, b, c = kb.add_place((0.0, 0.0)), kb.add_place((0.8, 0.0)), kb.add_place((0.0, 0.8))
    h = kb.add_placeholder((1.6, 0.0))
    far, far_h = kb.add_place((8.0, 8.0)), kb.add_placeholder((8.8, 8.0))
    for u, v in ((a, b), (a, c), (b, h), (far, far_h)):
        kb.add_path(u, v, 0.9)
    kb.set_semantics(a, [0.6, 0.1, 0.3, 0.0], 0.0)
    kb.set_semantics(b, [0.2, 0.1, 0.6, 0.1], 0.0)
    kb.set_semantics(c, [0.1, 0.1, 0.4, 0.4], -100.0)     # novel: below the threshold
    kb.set_semantics(far, [0.1, 0.1, 0.4, 0.4], -100.0)   # novel, unreachable
    kb.set_current_place(a)
    if asked is not None:
        kb.set_metadata("explore", {"asked": {str(k): v for k, v in asked.items()}})
    kb.save(folder)
    return (a, b, c, h, far, far_h)


def test_plan_takes_a_persons_answer_as_a_fact(tmp_path):
    """A run's answer (the knowledge base's ``explore.asked``): the novel place a person named a
    server room is one, and ``plan --goal find-place:server_room`` goes back there."""
    a, b, c, h, far, far_h = _kb_with_unreachable_parts(tmp_path / "plain")
    js = tmp_path / "plan.json"
    assert main(["plan", str(tmp_path / "plain"), "--goal", "find-place:server_room", "--json", str(js)]) == 0
    assert json.loads(js.read_text())["status"] == "unsolvable"
    _kb_with_unreachable_parts(tmp_path / "named", asked={c: "server room", b: None})
    assert main(["plan", str(tmp_path / "named"), "--goal", "find-place:server_room", "--json", str(js)]) == 0
    p = json.loads(js.read_text())
    assert p["status"] == "solved" and p["actions"] == [f"(move n{a} n{c})", f"(recognise-place n{c} server_room)"]


@pytest.mark.parametrize("method", ["flat", "hierarchical"])
def test_plan_explore_and_ask_leave_the_unreachable_targets_out(tmp_path, capsys, method):
    a, b, c, h, far, far_h = _kb_with_unreachable_parts(tmp_path / "kb")
    js = tmp_path / "plan.json"
    assert main(["plan", str(tmp_path / "kb"), "--goal", "explore", "--method", method, "--json", str(js)]) == 0
    p = json.loads(js.read_text())
    assert p["status"] == "solved" and p["left_out"] == [far_h]
    assert p["explored"] == [h] and p["actions"][-1] == f"(explore n{b} n{h})"
    assert f"left out: n{far_h}" in p["reason"] and "left out" in capsys.readouterr().out
    assert main(["plan", str(tmp_path / "kb"), "--goal", "ask", "--method", method, "--json", str(js)]) == 0
    p = json.loads(js.read_text())
    assert p["status"] == "solved" and p["left_out"] == [far]
    assert [q[0] for q in p["asked"]] == [c] and p["places"][-1] == c
    # from the other part, the other way round
    assert main(["plan", str(tmp_path / "kb"), "--goal", "explore", "--robot", str(far), "--method", method,
                 "--json", str(js)]) == 0
    p = json.loads(js.read_text())
    assert p["status"] == "solved" and p["left_out"] == [h] and p["explored"] == [far_h]
