"""The CLI as a user runs it: `dashkb info` on real and broken logs."""

import gzip
import json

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
