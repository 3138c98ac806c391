"""People who answer the loop's questions: the category names they may give, and a real person
on the terminal (:class:`TerminalPerson`, ``dashkb explore --ask terminal``).

A person implements :class:`~dashkb.planning.protocols.Person`: a ``name`` (stored in the
knowledge base with every answer) and ``ask(question) -> category key or None`` (None: "don't
know"). The simulated person, who answers from a world's room annotation, is
:class:`dashkb.simulation.SimulatedPerson`.

Examples:
    >>> answer_key("one-person office"), answer_key("1PO"), answer_key("Meeting room"), answer_key("kitchenette")
    ('small_office', 'small_office', 'meeting_room', None)
"""

from __future__ import annotations

import functools
import getpass
import os
import sys
from collections.abc import Sequence
from typing import TextIO

import numpy as np

from dashkb.planning.protocols import Question
from dashkb.planning.view import category_key
from dashkb.tbox.ontology import categories

__all__ = ["answer_choices", "answer_key", "question_about", "DONT_KNOW", "TerminalPerson"]

#: What a person types for "don't know" (case and surrounding spaces ignored).
DONT_KNOW = ("don't know", "dont know", "do not know", "?")


@functools.lru_cache(maxsize=1)
def _aliases() -> dict[str, str]:
    """Every way to name a category (its key, its label, its annotation code, lower case) ->
    its key as the planner names it (the DGSM class key for a known class, else the label's
    key). The ontology's "unknown" code is left out: that answer is "don't know"."""
    out: dict[str, str] = {}
    for code, cat in categories().items():
        if code == "UN":
            continue
        key = cat.dgsm_class if cat.dgsm_class is not None else category_key(cat.label)
        for alias in (key, category_key(cat.label), cat.label.lower(), code.lower()):
            out.setdefault(alias, key)
    return out


def answer_choices() -> tuple[str, ...]:
    """The category keys a person may answer with, sorted (the ontology's categories)."""
    return tuple(sorted(set(_aliases().values())))


def answer_key(text: str) -> str | None:
    """The category key a person's words name (a key, a label or an annotation code, any case),
    or None when they name no category of the ontology."""
    t = " ".join(str(text).strip().lower().split())
    al = _aliases()
    if t in al:
        return al[t]
    try:
        return al.get(category_key(t))
    except Exception:  # noqa: BLE001 - words that make no key name no category
        return None


def question_about(kb, place: int, classes: Sequence, *, hoping_for: str | None = None,
                   figure: str | os.PathLike | None = None) -> Question:
    """The question about a place of a knowledge base: its position, its three most likely
    categories (``classes``: the DGSM's, in the order of the semantic layer's probabilities),
    the answers a person may give, what the plan hopes for, the figure's path."""
    g = kb.topology.graph
    xy = tuple(float(v) for v in g.nodes[place]["xy"]) if place in g else (float("nan"), float("nan"))
    cats: tuple = ()
    s = kb.semantics.get(place) if place in g else None
    if s is not None:
        keys = [category_key(str(c)) for c in classes]
        p = np.asarray(s.probabilities, dtype=float)
        cats = tuple((keys[i], round(float(p[i]), 3)) for i in np.argsort(-p, kind="stable")[:3])
    return Question(int(place), xy, cats, answer_choices(), hoping_for, None if figure is None else str(figure))


class TerminalPerson:
    """A person at the terminal: each question shows the place, its most likely categories and
    the figure's path, and takes a category (its key, label or code) or "don't know"; anything
    else is an unknown category and asked again.

    Args:
        name: who answers (default ``terminal:<user name>``).
        stdin, stdout: the terminal (default ``sys.stdin`` / ``sys.stdout``).
    """

    def __init__(self, name: str | None = None, *, stdin: TextIO | None = None, stdout: TextIO | None = None):
        if name is None:
            try:
                user = getpass.getuser()
            except (KeyError, OSError):
                user = "unknown"
            name = f"terminal:{user}"
        self.name = str(name)
        self._in = stdin
        self._out = stdout

    def _print(self, text: str = "") -> None:
        out = self._out or sys.stdout
        out.write(text + "\n")
        out.flush()

    def _read(self, prompt: str) -> str | None:
        out = self._out or sys.stdout
        out.write(prompt)
        out.flush()
        line = (self._in or sys.stdin).readline()
        return None if line == "" else line.rstrip("\n")

    def ask(self, question: Question) -> str | None:
        """Ask on the terminal; returns the category key, or None ("don't know", or the end of input)."""
        q = question
        self._print()
        self._print(f"The robot asks about place n{q.place} at ({q.xy[0]:.2f}, {q.xy[1]:.2f}) m in its map.")
        if q.categories:
            self._print("  it takes it for: " + ", ".join(f"{c} {p:.2f}" for c, p in q.categories))
        if q.hoping_for:
            self._print(f"  the plan hopes for: {q.hoping_for}")
        if q.figure:
            self._print(f"  figure: {q.figure}")
        choices = set(q.choices) if q.choices else set(answer_choices())
        while True:
            line = self._read("What is this place? A category, or \"don't know\": ")
            if line is None:
                self._print("(end of input: don't know)")
                return None
            text = line.strip()
            if text.lower() in DONT_KNOW:
                return None
            key = answer_key(text) if text else None
            if key is not None and key in choices:
                return key
            self._print(f"unknown category {text!r}; one of: {', '.join(sorted(choices))}; or \"don't know\"")
