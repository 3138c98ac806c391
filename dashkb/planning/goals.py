"""Planning goals: a small text syntax and its parser.

=====================  ==================================================================
``at:PLACE``           be at a node (``at:12`` or ``at:n12``); a placeholder is explored
``find-place:CAT``     be at a place of category CAT (known, assumed at a placeholder, or
                       named by a person at a novel place)
``find-room:CAT``      be in a room of category CAT (the same three ways)
``explore``            explore every placeholder (explore everything known to be unexplored)
``ask``                ask a person at every novel place
``ask:PLACE``          ask a person at one novel place
=====================  ==================================================================

Category names are category keys (:func:`dashkb.planning.view.category_key`: ``small_office``,
``meeting_room``; spaces and capitals are normalised).

Examples:
    >>> parse_goal("find-room:Meeting room")
    Goal(kind='find-room', category='meeting_room', node=None)
    >>> str(parse_goal("at:n12")), str(parse_goal(" explore "))
    ('at:12', 'explore')
"""

from __future__ import annotations

from dataclasses import dataclass

from dashkb.errors import InvalidInputError
from dashkb.planning.view import category_key, node_from_name

__all__ = ["Goal", "GOAL_KINDS", "parse_goal"]

GOAL_KINDS = ("at", "find-place", "find-room", "explore", "ask")

_SYNTAX = "at:PLACE, find-place:CATEGORY, find-room:CATEGORY, explore, ask or ask:PLACE"


@dataclass(frozen=True)
class Goal:
    """A parsed goal.

    Attributes:
        kind: one of :data:`GOAL_KINDS`.
        category: the category key of ``find-place`` / ``find-room`` goals.
        node: the node id of ``at`` and ``ask:PLACE`` goals.
    """

    kind: str
    category: str | None = None
    node: int | None = None

    def __post_init__(self) -> None:
        if self.kind not in GOAL_KINDS:
            raise InvalidInputError(f"goal kind {self.kind!r} is not one of {GOAL_KINDS}")
        if self.kind in ("find-place", "find-room") and self.category is None:
            raise InvalidInputError(f"a {self.kind} goal needs a category")
        if self.kind == "at" and self.node is None:
            raise InvalidInputError("an at goal needs a node")

    def __str__(self) -> str:
        if self.category is not None:
            return f"{self.kind}:{self.category}"
        if self.node is not None:
            return f"{self.kind}:{self.node}"
        return self.kind


def parse_goal(text: str | Goal) -> Goal:
    """Parse a goal (see the module docstring); a :class:`Goal` is returned as it is.

    Raises:
        InvalidInputError: the text is not one of the forms, naming them.
    """
    if isinstance(text, Goal):
        return text
    if not isinstance(text, str):
        raise InvalidInputError(f"a goal must be a string ({_SYNTAX}), got {type(text).__name__}")
    s = text.strip()
    kind, sep, arg = s.partition(":")
    kind = kind.strip().lower()
    arg = arg.strip()
    if kind == "explore" and not arg:
        return Goal("explore")
    if kind == "ask" and not sep:
        return Goal("ask")
    if kind in ("at", "ask") and arg:
        return Goal(kind, node=node_from_name(arg))
    if kind in ("find-place", "find-room") and arg:
        return Goal(kind, category=category_key(arg))
    raise InvalidInputError(f"goal {text!r} is not one of: {_SYNTAX}")
