"""Small file helpers shared by every writer in dashkb: atomic writes of a file or a whole
folder, fsync, checksums, progress bars and data-folder lookup.

**A folder replaced atomically** (:func:`atomic_write_dir`): the new version is written and
fsynced in a sibling folder ``.NAME.new-PID-*``, then swapped in with one
``renameat2(RENAME_EXCHANGE)`` where the kernel offers it, else with two renames, the old version
kept as ``.NAME.old`` (:func:`previous_version`) in between; a crash at any point leaves a
complete version, either at ``NAME`` or at ``.NAME.old``."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
import tempfile
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

__all__ = ["atomic_write", "atomic_write_dir", "atomic_write_text", "default_data_dir", "exchange_paths",
           "fsync_path", "json_default", "previous_version", "progress_bar", "read_json_file",
           "remove_stale_new_dirs", "set_quiet", "sha256_file", "write_synced"]


def atomic_write(path: str | os.PathLike, write: Callable[[BinaryIO], object]) -> Path:
    """Write a file atomically: ``write(f)`` fills a temporary file beside ``path``, which then
    replaces ``path`` in one rename. A crash mid-write leaves the previous file untouched. The
    file's mode follows the umask (0644 under the usual 022), as a plain ``open`` would give."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        if hasattr(os, "fchmod"):  # mkstemp makes 0600; a written file follows the umask like open()'s
            os.fchmod(fd, 0o666 & ~current_umask())
        with os.fdopen(fd, "wb") as f:
            _fill_synced(f, write)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


def _fill_synced(f: BinaryIO, write: Callable[[BinaryIO], object]) -> None:
    write(f)
    f.flush()
    os.fsync(f.fileno())


def write_synced(path: str | os.PathLike, write: Callable[[BinaryIO], object]) -> Path:
    """Write a new file with ``write(f)`` and fsync it before returning: for the files of a
    folder that :func:`atomic_write_dir` swaps in whole (the file itself is not atomic)."""
    path = Path(path)
    with open(path, "wb") as f:
        _fill_synced(f, write)
    return path


def fsync_path(path: str | os.PathLike) -> None:
    """fsync a file or a folder (a folder's entries; skipped on Windows, which cannot open one)."""
    if os.name == "nt" and Path(path).is_dir():  # pragma: no cover
        return
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def sha256_file(path: str | os.PathLike) -> str:
    """The SHA-256 of a file's bytes (hex), read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def exchange_paths(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """Atomically exchange two paths with Linux's renameat2(RENAME_EXCHANGE); False where the
    platform, the C library or the file system does not offer it."""
    if not sys.platform.startswith("linux"):
        return False
    import ctypes
    import errno

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    at_fdcwd, rename_exchange = -100, 2
    if fn(at_fdcwd, os.fsencode(str(a)), at_fdcwd, os.fsencode(str(b)), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP, errno.EXDEV):
        return False
    raise OSError(err, os.strerror(err), str(a))


def previous_version(target: str | os.PathLike) -> Path:
    """Where :func:`atomic_write_dir` keeps the old version of ``target`` during a two-rename swap."""
    target = Path(target)
    return target.parent / f".{target.name}.old"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):  # alive, another user's
        return True
    return True


def remove_stale_new_dirs(target: str | os.PathLike) -> list[Path]:
    """Remove the ``.NAME.new-PID-*`` folders of writes whose process is gone (killed before
    its swap); a write in progress in a live process is left alone. Returns what was removed."""
    target = Path(target)
    removed = []
    prefix = f".{target.name}.new-"
    for d in target.parent.iterdir():
        if not d.name.startswith(prefix):
            continue
        pid_text = d.name[len(prefix):].partition("-")[0]
        if not pid_text.isdigit() or not d.is_dir():
            continue
        pid = int(pid_text)
        if pid != os.getpid() and not _pid_alive(pid):
            shutil.rmtree(d, ignore_errors=True)
            removed.append(d)
    return removed


def _swap_into_place(new: Path, target: Path) -> None:
    """Make ``new`` the folder ``target`` (see the module docstring); ``new`` is consumed."""
    parent = target.parent
    old = previous_version(target)
    if not target.exists():
        os.rename(new, target)
        fsync_path(parent)
        if old.exists():
            shutil.rmtree(old, ignore_errors=True)
        return
    if exchange_paths(new, target):
        fsync_path(parent)
        shutil.rmtree(new, ignore_errors=True)  # now the previous version
        return
    if old.exists():  # garbage of an earlier interrupted swap: target is complete
        shutil.rmtree(old)
    os.rename(target, old)
    fsync_path(parent)
    os.rename(new, target)
    fsync_path(parent)
    shutil.rmtree(old, ignore_errors=True)


def atomic_write_dir(target: str | os.PathLike, fill: Callable[[Path], object]) -> Path:
    """Replace the folder ``target`` atomically (see the module docstring): ``fill(folder)``
    writes the new version's files (fsynced, e.g. with :func:`write_synced`) into a fresh
    sibling folder, which is fsynced and swapped in. On a failure the sibling is removed and
    the previous version stays. Returns ``target``."""
    target = Path(target)
    parent = target.parent
    parent.mkdir(parents=True, exist_ok=True)
    remove_stale_new_dirs(target)
    new = parent / f".{target.name}.new-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    new.mkdir()
    try:
        fill(new)
        fsync_path(new)
        _swap_into_place(new, target)
    except BaseException:
        shutil.rmtree(new, ignore_errors=True)
        raise
    return target


def current_umask() -> int:
    """The process's umask (read from /proc where it can be, so nothing changes it even briefly)."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write text (UTF-8) atomically; see :func:`atomic_write`."""
    return atomic_write(path, lambda f: f.write(text.encode("utf-8")))


_QUIET = [False]


def set_quiet(quiet: bool) -> None:
    """Silence (or allow again) every progress bar of dashkb: the ``--quiet`` of the command."""
    _QUIET[0] = bool(quiet)


def progress_bar(total: int | None = None, *, desc: str | None = None, unit: str = "it", enabled: bool = True,
                 leave: bool = False, iterable=None):
    """The one rule for progress bars: a tqdm bar on stderr, shown only when ``enabled``, stderr
    is a terminal and ``--quiet`` (:func:`set_quiet`) is off. A hidden bar still counts, so
    callers use it the same way; piped output never fills with bars."""
    import sys

    from tqdm import tqdm

    stream = sys.stderr
    try:
        tty = stream is not None and stream.isatty()
    except (AttributeError, ValueError):  # a closed or replaced stream
        tty = False
    show = enabled and tty and not _QUIET[0]
    return tqdm(iterable, total=total, desc=desc, unit=unit, leave=leave, file=stream, disable=not show)


def default_data_dir() -> Path:
    """The folder of shared real data: ``$DASHKB_DATA`` if set, else ``../shared/data`` from
    the repository root (the layout of this project's workplace), else ``./shared/data``."""
    env = os.environ.get("DASHKB_DATA")
    if env:
        return Path(env)
    repo = Path(__file__).resolve().parents[2]
    for cand in (repo.parent / "shared" / "data", repo / "shared" / "data", Path.cwd().parent / "shared" / "data"):
        if cand.is_dir():
            return cand
    return repo.parent / "shared" / "data"


def json_default(obj):
    """``json.dumps(..., default=json_default)``: numpy scalars and arrays as Python numbers and
    lists, paths as text; anything else raises TypeError naming its type.

    Examples:
        >>> import json, numpy as np
        >>> json.dumps({"a": np.float32(0.5), "b": np.arange(2), "c": Path("x")}, default=json_default)
        '{"a": 0.5, "b": [0, 1], "c": "x"}'
    """
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def read_json_file(path: str | os.PathLike, what: str = "file"):
    """The JSON value of a UTF-8 file; a missing file, bad text or bad JSON is a
    ``FileFormatError`` naming the file (and the line, for bad JSON). ``what`` names the file
    in the missing-file message (``"no such labels file"``)."""
    from dashkb.errors import FileFormatError

    p = Path(path)
    if not p.is_file():
        raise FileFormatError(f"no such {what}", path=str(p))
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise FileFormatError(f"not UTF-8 text: {exc}", path=str(p)) from None
    except json.JSONDecodeError as exc:
        raise FileFormatError(f"not valid JSON: {exc.msg} (column {exc.colno})", path=str(p), line=exc.lineno) from None
