"""Small file helpers shared by every writer in dashkb: atomic writes and data-folder lookup."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

__all__ = ["atomic_write", "atomic_write_text", "default_data_dir", "json_default", "progress_bar", "set_quiet"]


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
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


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
