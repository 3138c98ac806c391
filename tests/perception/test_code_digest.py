"""The code digests that key the SLAM caches (dashkb.perception.code_digest): a change of code
changes them, a change of docstrings or comments does not."""

import shutil
from pathlib import Path

import pytest

import dashkb.perception.code_digest as cd
from dashkb.errors import InvalidInputError


@pytest.fixture
def perception_copy(tmp_path, monkeypatch):
    """A copy of dashkb/perception's modules that the digest reads instead of the package."""
    folder = tmp_path / "perception"
    folder.mkdir()
    for f in Path(cd.__file__).parent.glob("*.py"):
        shutil.copy(f, folder / f.name)
    monkeypatch.setattr(cd, "_PERCEPTION", folder)
    return folder


def test_a_changed_source_changes_the_digest_of_the_slam_that_runs_it(perception_copy):
    graph, rbpf = cd.perception_code_digest("graph"), cd.perception_code_digest("rbpf")
    assert graph != rbpf and len(graph) == 64
    pg = perception_copy / "pose_graph.py"
    pg.write_text(pg.read_text() + "\nEXTRA_CONSTANT = 1\n")
    assert cd.perception_code_digest("graph") != graph
    assert cd.perception_code_digest("rbpf") == rbpf            # the RBPF never runs pose_graph.py
    scan = perception_copy / "scan_matching.py"
    scan.write_text(scan.read_text().replace("def ", "def _renamed_", 1))
    assert cd.perception_code_digest("rbpf") != rbpf
    # extra code of the caller's own counts too
    assert cd.perception_code_digest("rbpf", extra="x") != cd.perception_code_digest("rbpf")


def test_docstrings_and_comments_leave_the_digest(perception_copy):
    before = cd.perception_code_digest("graph")
    f = perception_copy / "occupancy.py"
    text = f.read_text()
    f.write_text('"""Another module docstring."""\n' + text.split('"""', 2)[2] + "\n# a comment\n")
    assert cd.perception_code_digest("graph") == before
    assert cd.code_of("x = 1  # one\n") == cd.code_of("x = 1\n") != cd.code_of("x = 2\n")


def test_the_drive_cache_key_follows_the_slam_code(perception_copy):
    from dashkb.tbox.map_dataset import drive_code_digest

    before = drive_code_digest("graph"), drive_code_digest("rbpf")
    pg = perception_copy / "pose_graph.py"
    pg.write_text(pg.read_text().replace("def ", "def _renamed_", 1))
    assert drive_code_digest("graph") != before[0] and drive_code_digest("rbpf") == before[1]


def test_an_unknown_method_is_refused():
    with pytest.raises(InvalidInputError, match="SLAM method"):
        cd.perception_code_digest("icp")
