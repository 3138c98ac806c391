"""The shared file helpers: a folder replaced atomically, the renameat2 exchange, checksums."""

import hashlib
import os
import subprocess
import sys

import pytest

from dashkb.perception import io as file_io


def _fill(text):
    def fill(folder):
        file_io.write_synced(folder / "a.txt", lambda f: f.write(text.encode()))
    return fill


def test_a_folder_is_replaced_whole_and_a_failed_write_leaves_the_old_one(tmp_path):
    target = tmp_path / "kb"
    assert file_io.atomic_write_dir(target, _fill("one")) == target
    assert (target / "a.txt").read_text() == "one"
    file_io.atomic_write_dir(target, _fill("two"))
    assert (target / "a.txt").read_text() == "two"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kb"]  # no sibling, no .kb.old left

    def broken(folder):
        (folder / "a.txt").write_text("half")
        raise OSError("disk full (injected)")

    with pytest.raises(OSError, match="injected"):
        file_io.atomic_write_dir(target, broken)
    assert (target / "a.txt").read_text() == "two" and sorted(p.name for p in tmp_path.iterdir()) == ["kb"]


def test_the_two_rename_swap_gives_the_same_result(tmp_path, monkeypatch):
    monkeypatch.setattr(file_io, "exchange_paths", lambda a, b: False)  # a kernel without renameat2
    target = tmp_path / "kb"
    file_io.atomic_write_dir(target, _fill("one"))
    file_io.atomic_write_dir(target, _fill("two"))
    assert (target / "a.txt").read_text() == "two" and sorted(p.name for p in tmp_path.iterdir()) == ["kb"]
    assert file_io.previous_version(target) == tmp_path / ".kb.old"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="renameat2 is Linux's")
def test_exchange_swaps_two_folders(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    (a / "x").write_text("from a")
    (b / "x").write_text("from b")
    if not file_io.exchange_paths(a, b):  # e.g. a file system without RENAME_EXCHANGE
        pytest.skip("the file system of the temporary folder does not exchange")
    assert (a / "x").read_text() == "from b" and (b / "x").read_text() == "from a"
    with pytest.raises(FileNotFoundError):
        file_io.exchange_paths(a, tmp_path / "absent")


def test_stale_folders_of_dead_writers_are_removed_and_live_ones_kept(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    target = tmp_path / "kb"
    stale = tmp_path / f".kb.new-{dead.pid}-abcd1234"
    mine = tmp_path / f".kb.new-{os.getpid()}-abcd1234"
    other = tmp_path / ".kb.new-notapid"
    for d in (stale, mine, other):
        d.mkdir()
    assert file_io.remove_stale_new_dirs(target) == [stale]
    assert not stale.exists() and mine.exists() and other.exists()


def test_sha256_file_is_the_digest_of_the_bytes(tmp_path):
    data = os.urandom(3 << 20)  # more than one 1 MiB chunk
    (tmp_path / "f").write_bytes(data)
    assert file_io.sha256_file(tmp_path / "f") == hashlib.sha256(data).hexdigest()
