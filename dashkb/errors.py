"""The exceptions of dashkb.

Every error raised on purpose by dashkb is one of these classes. Each also inherits the
builtin exception that matches it, so ``except ValueError`` keeps working for callers who do
not know dashkb's classes.

Expected outcomes (no plan found, goal not reachable yet) are *not* errors: they come back as a
status in a result dataclass.
"""

from __future__ import annotations

__all__ = [
    "DashkbError",
    "InvalidInputError",
    "FileFormatError",
    "MalformedLineError",
    "TopicNotFoundError",
    "WorldNotFoundError",
    "DataNotFoundError",
    "NoPathError",
    "StoreError",
    "RefusedError",
]


class DashkbError(Exception):
    """Base class of every error dashkb raises on purpose."""


class InvalidInputError(DashkbError, ValueError):
    """A value given to a public function breaks a rule (shape, range, type)."""


class FileFormatError(DashkbError, ValueError):
    """A file does not follow its format. The message names the file (and line, where known)."""

    def __init__(self, message: str, *, path: str | None = None, line: int | None = None):
        self.path = path
        self.line = line
        where = ""
        if path is not None:
            where = f"{path}:{line}: " if line is not None else f"{path}: "
        super().__init__(f"{where}{message}")


class MalformedLineError(FileFormatError):
    """One line of a line-oriented log is malformed (raised in ``strict`` mode)."""


class TopicNotFoundError(DashkbError, KeyError):
    """A named topic is not in a bag. The message lists the topics the bag has."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class WorldNotFoundError(DashkbError, FileNotFoundError):
    """A world name (``generated:SEED``, ``cold:stockholm-N``, a map path) cannot be resolved."""


class DataNotFoundError(DashkbError, FileNotFoundError):
    """A data folder (for example ``../shared/data``) is absent or incomplete."""


class NoPathError(DashkbError, ValueError):
    """No collision-free path joins two points of a map. The message names both points."""


class StoreError(DashkbError, OSError):
    """A triple store failed: a SPARQL server is unreachable or answered with an HTTP error, or
    an embedded store could not be opened. The message names the store (its URL or folder)."""


class RefusedError(DashkbError, PermissionError):
    """A request dashkb refuses unless the user allows it explicitly (for example a SPARQL
    ``SERVICE`` call, which would send the query to another server). The message names the
    flag that allows it."""
