"""Digests of the code a cached result depends on, so that a cache keyed on them goes stale when
the code changes and stays valid when only docstrings or comments do.

:func:`perception_code_digest` hashes the SLAM's code: every module of ``dashkb/perception`` but this
one (the RBPF's digest also leaves out ``pose_graph.py``, which it never runs), each reduced by
:func:`code_of` to its syntax tree without docstrings and comments, plus whatever code of its
own the caller adds (``extra``). The drive datasets' cache
(:func:`dashkb.tbox.map_dataset.build_cold_drive_dataset`) and the SLAM benchmark's
(``benchmarks/slam.py``) are keyed on it.

Examples:
    >>> code_of('def f():\\n    "doc"\\n    return 1  # one\\n') == code_of("def f():\\n    return 1\\n")
    True
    >>> len(perception_code_digest("graph"))
    64
"""

from __future__ import annotations

import ast
import hashlib
from pathlib import Path

from dashkb.errors import InvalidInputError

__all__ = ["SLAM_METHODS", "code_of", "perception_code_digest"]

#: The SLAM methods whose code :func:`perception_code_digest` knows.
SLAM_METHODS = ("graph", "rbpf")

_PERCEPTION = Path(__file__).resolve().parent
_SELF = Path(__file__).name


def code_of(source: str) -> str:
    """The code of a Python source without its docstrings and comments (``ast.dump`` of its tree
    with every leading string expression of a body removed)."""
    tree = ast.parse(source)
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(body, list) and body and isinstance(body[0], ast.Expr)
                and isinstance(body[0].value, ast.Constant) and isinstance(body[0].value.value, str)):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree)


def perception_code_digest(method: str = "graph", extra: str = "") -> str:
    """SHA-256 (hex) over ``dashkb/perception/*.py`` in name order but this module (for
    ``"rbpf"`` also without ``pose_graph.py``), each file's name then :func:`code_of` its text,
    then ``extra``.

    Raises:
        InvalidInputError: ``method`` is not one of :data:`SLAM_METHODS`.
    """
    if method not in SLAM_METHODS:
        raise InvalidInputError(f"SLAM method must be one of {SLAM_METHODS}, got {method!r}")
    h = hashlib.sha256()
    for f in sorted(_PERCEPTION.glob("*.py")):
        if f.name == _SELF or (method == "rbpf" and f.name == "pose_graph.py"):
            continue
        h.update(f.name.encode())
        h.update(code_of(f.read_text()).encode())
    h.update(extra.encode())
    return h.hexdigest()
