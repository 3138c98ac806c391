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
    from tests.cli_docs import assert_json_documented

    assert_json_documented("info", d)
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
    from tests.cli_docs import assert_json_documented

    assert_json_documented("plan", p)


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
    from tests.cli_docs import assert_json_documented

    assert_json_documented("plan", p)
    assert [q[0] for q in p["asked"]] == [c] and p["places"][-1] == c
    # from the other part, the other way round
    assert main(["plan", str(tmp_path / "kb"), "--goal", "explore", "--robot", str(far), "--method", method,
                 "--json", str(js)]) == 0
    p = json.loads(js.read_text())
    assert p["status"] == "solved" and p["left_out"] == [h] and p["explored"] == [far_h]


def _raise(exc):
    def f(*a, **k):
        raise exc
    return f


def test_an_unexpected_failure_is_one_line_with_its_own_exit_code(tmp_path, capsys, monkeypatch):
    import dashkb.perception.sources as sources

    monkeypatch.setattr(sources, "open_source", _raise(ValueError("boom\nsecond line")))
    log = tmp_path / "x.log"
    assert main(["info", str(log)]) == 70
    err = capsys.readouterr().err
    import re

    assert re.fullmatch(re.escape("dashkb info: internal error: ValueError: boom at dashkb/cli/logs.py:") + r"\d+"
                        + re.escape(f" (_cmd_info) (on path {log}); run with --debug for the traceback\n"), err), err


def test_debug_shows_the_traceback(tmp_path, monkeypatch):
    import pytest

    import dashkb.perception.sources as sources

    monkeypatch.setattr(sources, "open_source", _raise(KeyError("k")))
    with pytest.raises(KeyError, match="'k'"):
        main(["info", str(tmp_path / "x.log"), "--debug"])
    with pytest.raises(KeyError, match="'k'"):
        main(["--debug", "info", str(tmp_path / "x.log")])


def test_a_refused_file_is_a_system_error(tmp_path, capsys, monkeypatch):
    import dashkb.perception.sources as sources

    monkeypatch.setattr(sources, "open_source", _raise(PermissionError(13, "Permission denied", "/root/x.log")))
    assert main(["info", "/root/x.log"]) == 74
    assert capsys.readouterr().err == "dashkb info: error: Permission denied: /root/x.log (on path /root/x.log)\n"


def test_quiet_and_piped_output_hide_progress_bars(capsys, monkeypatch):
    import io

    from dashkb.perception.io import progress_bar, set_quiet

    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty = Tty()
    monkeypatch.setattr("sys.stderr", tty)
    with progress_bar(3, desc="shown") as bar:
        bar.update(3)
    assert "shown" in tty.getvalue()
    set_quiet(True)
    try:
        with progress_bar(3, desc="quiet") as bar:
            bar.update(3)
    finally:
        set_quiet(False)
    assert "quiet" not in tty.getvalue()
    piped = io.StringIO()  # not a terminal
    monkeypatch.setattr("sys.stderr", piped)
    with progress_bar(3, desc="piped") as bar:
        bar.update(3)
    assert piped.getvalue() == ""


def test_info_reports_garbage_appended_to_a_log_line_by_line(carmen_dir, tmp_path, capsys):
    import numpy as np

    text = gzip.open(carmen_dir / "aces-corrected.log.gz", "rb").read()
    n = text.count(b"\n")
    junk = np.random.default_rng(0).integers(1, 256, 300, dtype=np.uint8).tobytes()  # no NUL
    log = tmp_path / "junk.log"
    log.write_bytes(text + junk)
    out = tmp_path / "info.json"
    assert main(["info", str(log), "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["scans"] == 440  # nothing lost
    junk_lines = [ln for ln in junk.decode("utf-8", "replace").splitlines() if ln.split()]
    lines = _reader_problems(d)  # the odometry diagnosis adds ACES's one real gap (line null)
    assert len(lines) == len(junk_lines) > 0
    assert all(p["line"] > n and p["message"].startswith("not a CARMEN message: the line starts with ")
               for p in lines)
    first = lines[0]
    assert f"line {first['line']}: {first['message']}" in capsys.readouterr().out


def test_info_reports_a_log_cut_in_its_last_field(carmen_dir, tmp_path):
    lines = gzip.open(carmen_dir / "aces-corrected.log.gz", "rt").read().splitlines()
    last = lines[-1].split()
    assert last[0] == "ODOM" and last[-1] == last[-3] and len(last[-1]) > 2
    cut = lines[-1][:-2]  # mid logger_timestamp: the line still parses
    log = tmp_path / "cut.log"
    log.write_text("\n".join(lines[:-1] + [cut]))
    out = tmp_path / "info.json"
    assert main(["info", str(log), "--json", str(out)]) == 0
    assert _reader_problems(json.loads(out.read_text())) == [{
        "line": len(lines),
        "message": f"the file ends in the middle of this line: field logger_timestamp {last[-1][:-2]!r} is cut "
                   f"short of the timestamp {last[-3]!r}; the line was read as it stands"}]
    intact = tmp_path / "intact.log"  # no newline at the end but nothing cut (freiburg-101 is so)
    intact.write_text("\n".join(lines))
    assert main(["info", str(intact), "--json", str(out)]) == 0
    assert _reader_problems(json.loads(out.read_text())) == []


def _reader_problems(info: dict) -> list[dict]:
    """The reader's problems of ``dashkb info --json`` (each with its line), without the
    odometry diagnosis's (``line`` null, with a ``time``)."""
    return [p for p in info["problems"] if p["line"] is not None]


def test_the_model_line_says_which_dgsm_and_where_it_came_from():
    from dashkb.cli.common import model_line

    assert model_line({"source": "cache", "path": "/c/m.dgsm", "description": "generated floors"}) == \
        "  model: cached default model /c/m.dgsm (generated floors)"
    assert model_line({"source": "file", "path": "mine.dgsm"}) == "  model: model file mine.dgsm"
    assert model_line({"path": "mine.dgsm"}) == "  model: model file mine.dgsm"


def test_a_model_file_given_to_explore_is_named_with_its_source(tmp_path):
    from dashkb.jobs import load_model
    from dashkb.tbox.dgsm import DGSM
    from dashkb.tbox.models import shipped_model_path

    path = tmp_path / "mine.dgsm"
    DGSM.load(shipped_model_path()).save(path)  # a model file with no info beside it
    model, info = load_model("tiny:office_corridor", path, None, None, False)
    assert info["source"] == "file" and info["path"] == str(path) and info["name"] == "mine"
    assert info.get("novelty_threshold") == getattr(model, "novelty_threshold_", None)
