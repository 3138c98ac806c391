"""benchmarks/report.py: every number of a generated results page comes from a JSON file it read."""

import importlib.util
import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")


def _report_module():
    spec = importlib.util.spec_from_file_location("report", ROOT / "benchmarks" / "report.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _leaves(obj):
    if isinstance(obj, dict):
        for v in obj.values():
            yield from _leaves(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from _leaves(v)
    else:
        yield obj


def _allowed(report, folder: Path) -> set[str]:
    """The number tokens a page made from ``folder`` may hold: those of the JSON text (keys,
    strings, values as written), the values as the report writes them, the file names'."""
    ok = set()
    for f in folder.glob("*.json"):
        text = f.read_text()
        ok |= set(NUMBER.findall(text)) | set(NUMBER.findall(f.name))
        for v in _leaves(json.loads(text)):
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                ok |= set(NUMBER.findall(report.fmt_number(v)))
    return ok


def _numbers_not_from_json(report, page: str, commit: str, folder: Path) -> set[str]:
    return set(NUMBER.findall(page.replace(commit, ""))) - _allowed(report, folder)


FIXTURES = {
    "cold.json": {"dgsm": {"accuracy": [0.8341234, 0.933, 0.832, 0.871], "mean": 0.8667891, "auc": 0.845},
                  "splits": [{"test_floor": 4, "accuracy": 0.83412, "fit_s": 11.5},
                             {"test_floor": 5, "accuracy": 0.933, "fit_s": 17.25}],
                  "novel": ["MR", "LMR"], "rule": "quantile 0.05 of known-class places",
                  "curve": list(range(40))},
    "spn.json": {"batch": 256, "ll_samples_per_s": 1234.5678, "first_inference_s": 3.0,
                 "ratio": 1.2e-05, "nan": None, "ok": True},
    "floor7.json": [{"seed": 0, "metres": 1141.2}, {"seed": 1, "metres": 998.76}],
}


@pytest.fixture()
def folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    d = Path("results")
    d.mkdir()
    for name, data in FIXTURES.items():
        (d / name).write_text(json.dumps(data))
    return d


def test_every_number_comes_from_a_json_file(folder):
    report = _report_module()
    page = report.report(folder, "abc1234")
    assert page.count("abc1234") == 1                      # the commit is named once
    assert _numbers_not_from_json(report, page, "abc1234", folder) == set()
    # the figures are there, as the report writes them
    for token in ("0.8341", "0.8668", "1235", "1.2e-05", "1141", "998.8", "256", "MR, LMR"):
        assert token in page, token
    assert "(a list, left out)" in page                   # a 40-point curve is not a figure
    assert page.index("cold.json") < page.index("floor7.json") < page.index("spn.json")


def test_a_number_made_up_by_the_page_is_caught(folder):
    report = _report_module()
    page = report.report(folder, "abc1234") + "\n| made up | 0.4242 |\n"
    assert _numbers_not_from_json(report, page, "abc1234", folder) == {"0.4242"}


def test_the_page_is_regenerated_not_appended(folder):
    report = _report_module()
    out = Path("results.md")
    assert report.main([str(folder), "--commit", "abc1234", "--out", str(out)]) == 0
    first = out.read_text()
    assert report.main([str(folder), "--commit", "abc1234", "--out", str(out)]) == 0
    assert out.read_text() == first


def test_bad_input_is_a_clear_error(tmp_path):
    report = _report_module()
    with pytest.raises(SystemExit, match="no JSON files"):
        report.report(tmp_path, "abc1234")
    (tmp_path / "broken.json").write_text("{")
    with pytest.raises(SystemExit, match="broken.json: not JSON"):
        report.report(tmp_path, "abc1234")


def test_the_committed_results_page_is_the_report_of_its_json(monkeypatch):
    """docs/results.md is what report.py makes of docs/results/*.json at the commit it names."""
    report = _report_module()
    page = (ROOT / "docs" / "results.md").read_text()
    m = re.search(r"at commit `([0-9a-f]{7,40})`", page)
    assert m, "docs/results.md names no commit"
    monkeypatch.chdir(ROOT)
    assert report.report(Path("docs/results"), m.group(1)) == page, "regenerate docs/results.md"
    assert _numbers_not_from_json(report, page, m.group(1), ROOT / "docs" / "results") == set()


def test_the_drive_grid_table_renders_under_its_own_title(folder):
    """``evaluate cold --grids drive --json`` saved as ``cold_drive.json`` beside ``cold.json``:
    its own titled section, its splits as a table, every number from the JSON."""
    report = _report_module()
    drive = {"dgsm": {"accuracy": {"mean": 0.8123, "std": 0.0567}, "novelty_auc": 0.8321},
             "splits": [{"test_floor": "4", "dgsm_accuracy": 0.7712}, {"test_floor": "5", "dgsm_accuracy": 0.9021}],
             "dataset": {"grids": "drive", "slam": {"method": "graph", "linear_update": 0.25}}}
    (folder / "cold_drive.json").write_text(json.dumps(drive))
    page = report.report(folder, "abc1234")
    assert "## " + report.TITLES["cold_drive"] in page and "--grids drive" in report.TITLES["cold_drive"]
    assert page.index("cold.json") < page.index("cold_drive.json")
    assert "| 4 | 0.7712 |" in page and "| dataset.slam.method | graph |" in page
    assert _numbers_not_from_json(report, page, "abc1234", folder) == set()
