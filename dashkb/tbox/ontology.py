"""The ontology's categories: room category codes and the place categories the DGSM knows.

Everything here is read from ``ontology/categories.ttl`` (the one table mapping codes to
categories), parsed once with rdflib on first use and cached. Nothing in Python repeats that
table.

* A *room category* is an annotation code (COLD: ``1PO``, ``CR``, ``DW``, ``MR``, ...), a
  ``dash:RoomCategory`` with ``skos:notation`` and ``rdfs:label``.
* A *known class* is a category the DGSM is trained on: a subclass of ``dash:PlaceCategory``
  with a key (``dash:classKey``, e.g. ``small_office``) and an index (``dash:classIndex``).
  :func:`known_classes` lists the keys in index order: ``corridor, doorway, small_office,
  large_office``; this order is the order of the DGSM's class vector (column ``k`` of a
  category posterior is ``known_classes()[k]``), stable because it is stored in the file.
* A room category maps to at most one known class (``dash:dgsmClass``); one that maps to
  none is *novel* (:func:`dgsm_class_from_code` returns None).

``KNOWN_CLASSES`` is also available as a module attribute (computed on first access).

**A user's own categories.** Every function takes ``extra``: Turtle files of the user's read
after ``categories.ttl`` into the same graph (``dashkb dataset map --ontology EXTRA.ttl``). A
file adds room categories (a ``dash:RoomCategory`` with ``skos:notation`` and ``rdfs:label``),
may map them to a known class (``dash:dgsmClass``), and may add known classes (a subclass of
``dash:PlaceCategory`` with ``dash:classKey`` and the next ``dash:classIndex``). The table
rules are checked on the union, and an error names the file.

**Class keys beyond the four.** :func:`class_key_from_code` is the key a place of a category
is trained as when a model's classes are chosen (``dashkb train --classes``): its known class
when it has one, else its label as a key (``meeting room`` -> ``meeting_room``).

Examples:
    >>> known_classes()
    ('corridor', 'doorway', 'small_office', 'large_office')
    >>> category_from_code("1PO").label, dgsm_class_from_code("1PO")
    ('one-person office', 'small_office')
    >>> dgsm_class_from_code("MR") is None
    True
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

from dashkb.errors import DataNotFoundError, FileFormatError, InvalidInputError

__all__ = [
    "Category",
    "KnownClass",
    "ontology_dir",
    "categories_path",
    "namespace",
    "categories",
    "category_from_code",
    "known_classes",
    "known_class",
    "dgsm_class_from_code",
    "dgsm_index_from_code",
    "category_from_name",
    "class_key_from_code",
    "key_from_label",
    "KNOWN_CLASSES",
]

_DASH = "https://dashkb.org/ontology#"
_SKOS = "http://www.w3.org/2004/02/skos/core#"


@dataclass(frozen=True)
class Category:
    """One room category code of the ontology.

    Attributes:
        code: the annotation code (``skos:notation``), e.g. ``"1PO"``.
        label: its human name (``rdfs:label``), e.g. ``"one-person office"``.
        iri: the resource's IRI.
        dgsm_class: the key of the known class it maps to (e.g. ``"small_office"``), or None
            when the category is novel to the DGSM.
    """

    code: str
    label: str
    iri: str
    dgsm_class: str | None

    @property
    def is_novel(self) -> bool:
        """True when the category maps to no known class."""
        return self.dgsm_class is None


@dataclass(frozen=True)
class KnownClass:
    """One place category the DGSM knows (a subclass of ``dash:PlaceCategory``).

    Attributes:
        key: its key in code, e.g. ``"small_office"``.
        label: its human name, e.g. ``"small office"``.
        iri: the class IRI, e.g. ``https://dashkb.org/ontology#SmallOffice``.
        index: its 0-based position in the DGSM's class vector.
        codes: the room category codes that map to it, sorted.
    """

    key: str
    label: str
    iri: str
    index: int
    codes: tuple[str, ...]


def ontology_dir() -> Path:
    """The repository's ``ontology/`` folder (``Path(__file__).resolve().parents[2] / 'ontology'``)."""
    return Path(__file__).resolve().parents[2] / "ontology"


def categories_path() -> Path:
    """The file ``ontology/categories.ttl``.

    Raises:
        DataNotFoundError: the file is absent (dashkb must run from its repository checkout).
    """
    path = ontology_dir() / "categories.ttl"
    if not path.is_file():
        raise DataNotFoundError(
            f"the category table {path} is absent: dashkb reads its ontology from the repository's "
            "ontology/ folder (install it editable, `pip install -e .`, from a full checkout)")
    return path


@dataclass(frozen=True)
class _Table:
    namespace: str
    by_code: dict[str, Category]
    classes: tuple[KnownClass, ...]


def _extra_paths(extra) -> tuple[str, ...]:
    """The user's Turtle files as resolved path strings (the cache key), checked to exist."""
    if extra is None:
        return ()
    if isinstance(extra, (str, Path)):
        extra = (extra,)
    out = []
    for e in extra:
        p = Path(e)
        if not p.is_file():
            raise DataNotFoundError(f"no ontology file {p}")
        out.append(str(p.resolve()))
    return tuple(out)


def _table(extra=()) -> _Table:
    return _table_cached(_extra_paths(extra))


@functools.lru_cache(maxsize=8)
def _table_cached(extra: tuple[str, ...]) -> _Table:
    """Parse categories.ttl (and the user's files) once and check it is a well-formed table."""
    import rdflib
    from rdflib.namespace import OWL, RDF, RDFS

    path = categories_path()
    g = rdflib.Graph()
    try:
        g.parse(path, format="turtle")
    except Exception as exc:  # rdflib raises several parser-specific types
        raise FileFormatError(f"not valid Turtle: {exc}", path=str(path)) from exc
    for e in extra:
        try:
            g.parse(e, format="turtle")
        except Exception as exc:  # rdflib raises several parser-specific types
            raise FileFormatError(f"not valid Turtle: {exc}", path=e) from exc
    if extra:  # errors of the union name every file read
        path = f"{path} + {' + '.join(extra)}"
    ns_map = {p: str(u) for p, u in g.namespaces()}
    ns = ns_map.get("dash", _DASH)
    dash = rdflib.Namespace(ns)
    skos = rdflib.Namespace(_SKOS)

    def one_literal(subject, prop, what: str) -> str:
        values = [o for o in g.objects(subject, prop) if isinstance(o, rdflib.Literal)]
        if len(values) != 1:
            raise FileFormatError(f"{subject} must have exactly one {what}, has {len(values)}", path=str(path))
        return str(values[0])

    classes: list[KnownClass] = []
    key_of_iri: dict[str, str] = {}
    for cls in sorted(set(g.subjects(RDFS.subClassOf, dash.PlaceCategory)), key=str):
        if (cls, RDF.type, OWL.Class) not in g:
            raise FileFormatError(f"{cls} is a subclass of dash:PlaceCategory but not an owl:Class", path=str(path))
        key = one_literal(cls, dash.classKey, "dash:classKey")
        idx_text = one_literal(cls, dash.classIndex, "dash:classIndex")
        try:
            index = int(idx_text)
        except ValueError:
            raise FileFormatError(f"{cls}: dash:classIndex must be an integer, got {idx_text!r}", path=str(path)) from None
        label = one_literal(cls, RDFS.label, "rdfs:label")
        key_of_iri[str(cls)] = key
        classes.append(KnownClass(key, label, str(cls), index, ()))
    classes.sort(key=lambda c: c.index)
    if [c.index for c in classes] != list(range(len(classes))):
        raise FileFormatError(
            f"the dash:classIndex values of the known classes must be 0..{len(classes) - 1}, got "
            f"{[c.index for c in classes]}", path=str(path))
    if len({c.key for c in classes}) != len(classes):
        raise FileFormatError("two known classes share a dash:classKey", path=str(path))

    by_code: dict[str, Category] = {}
    for res in sorted(set(g.subjects(RDF.type, dash.RoomCategory)), key=str):
        code = one_literal(res, skos.notation, "skos:notation")
        label = one_literal(res, RDFS.label, "rdfs:label")
        targets = [str(o) for o in g.objects(res, dash.dgsmClass)]
        if len(targets) > 1:
            raise FileFormatError(f"{res} ({code}) maps to {len(targets)} DGSM classes; at most one", path=str(path))
        dgsm = None
        if targets:
            if targets[0] not in key_of_iri:
                raise FileFormatError(f"{res} ({code}): dash:dgsmClass {targets[0]} is not a known class "
                                      "(a subclass of dash:PlaceCategory)", path=str(path))
            dgsm = key_of_iri[targets[0]]
        if code in by_code:
            raise FileFormatError(f"code {code!r} is defined twice ({by_code[code].iri}, {res})", path=str(path))
        by_code[code] = Category(code, label, str(res), dgsm)
    classes = [KnownClass(c.key, c.label, c.iri, c.index,
                          tuple(sorted(k for k, cat in by_code.items() if cat.dgsm_class == c.key)))
               for c in classes]
    return _Table(ns, by_code, tuple(classes))


def namespace() -> str:
    """The IRI of the ``dash:`` namespace (``https://dashkb.org/ontology#``)."""
    return _table().namespace


def categories(extra=()) -> dict[str, Category]:
    """Every room category of the ontology (and of the ``extra`` Turtle files), by code (a new
    dict; the values are shared)."""
    return dict(_table(extra).by_code)


def category_from_code(code: str, extra=()) -> Category:
    """The room category of a code.

    Raises:
        InvalidInputError: the code is not in the ontology (the message lists the known codes).

    Examples:
        >>> category_from_code("CR").label
        'corridor'
    """
    table = _table(extra).by_code
    try:
        return table[code]
    except (KeyError, TypeError):
        raise InvalidInputError(
            f"unknown room category code {code!r}; the codes of ontology/categories.ttl are: "
            f"{', '.join(sorted(table))}") from None


def key_from_label(label: str) -> str:
    """A category label as a class key: lower case, runs of other characters than letters and
    digits as one ``_``.

    Examples:
        >>> key_from_label("meeting room"), key_from_label("Professor's office")
        ('meeting_room', 'professor_s_office')
    """
    import re

    return re.sub(r"[^0-9a-z]+", "_", str(label).lower()).strip("_")


def category_from_name(name: str, extra=()) -> Category:
    """The room category given by its code (``MR``), its label (``meeting room``) or its label
    as a key (``meeting_room``); codes match exactly, labels case-insensitively.

    Raises:
        InvalidInputError: no category has that code or label (the message lists them, and says
            how to add one).

    Examples:
        >>> category_from_name("MR").code, category_from_name("Meeting Room").code, category_from_name("kitchen").code
        ('MR', 'MR', 'KT')
    """
    table = _table(extra).by_code
    if isinstance(name, str) and name in table:
        return table[name]
    key = key_from_label(name) if isinstance(name, str) else ""
    hits = sorted({c.code for c in table.values() if key and key_from_label(c.label) == key})
    if len(hits) == 1:
        return table[hits[0]]
    if len(hits) > 1:  # e.g. two codes of one label (PT, PA): the first code
        return table[hits[0]]
    names = ", ".join(f"{c.code} ({c.label})" for c in sorted(table.values(), key=lambda c: c.code))
    raise InvalidInputError(
        f"unknown room category {name!r}: neither a code nor a label of the ontology; known: {names}. "
        "Add your own category in a Turtle file (a dash:RoomCategory with skos:notation and rdfs:label) "
        "and pass it with --ontology")


def class_key_from_code(code: str, extra=()) -> str:
    """The class key places of a category are trained as: the known class it maps to, else its
    label as a key (:func:`key_from_label`).

    Raises:
        InvalidInputError: the code is not in the ontology.

    Examples:
        >>> class_key_from_code("1PO"), class_key_from_code("MR"), class_key_from_code("LMR")
        ('small_office', 'meeting_room', 'large_meeting_room')
    """
    cat = category_from_code(code, extra)
    return cat.dgsm_class if cat.dgsm_class is not None else key_from_label(cat.label)


def known_classes(extra=()) -> tuple[str, ...]:
    """Keys of the DGSM's known classes in class-index order (``dash:classIndex``).

    Examples:
        >>> known_classes()
        ('corridor', 'doorway', 'small_office', 'large_office')
    """
    return tuple(c.key for c in _table(extra).classes)


def known_class(key: str) -> KnownClass:
    """The known class with a key (``corridor``, ``doorway``, ``small_office``, ``large_office``).

    Raises:
        InvalidInputError: no known class has that key.
    """
    for c in _table().classes:
        if c.key == key:
            return c
    raise InvalidInputError(f"unknown DGSM class {key!r}; known classes: {', '.join(known_classes())}")


def dgsm_class_from_code(code: str) -> str | None:
    """The known class key a room category code maps to, or None when it is novel.

    Raises:
        InvalidInputError: the code is not in the ontology.

    Examples:
        >>> [dgsm_class_from_code(c) for c in ("CR", "DW", "1PO", "PRO", "KT")]
        ['corridor', 'doorway', 'small_office', 'large_office', None]
    """
    return category_from_code(code).dgsm_class


def dgsm_index_from_code(code: str) -> int | None:
    """The class index (position in :func:`known_classes`) of a code, or None when novel.

    Examples:
        >>> dgsm_index_from_code("2PO"), dgsm_index_from_code("EV")
        (3, None)
    """
    key = category_from_code(code).dgsm_class
    return None if key is None else known_classes().index(key)


def __getattr__(name: str):
    # KNOWN_CLASSES is derived from the file on first access (no parsing at import time).
    if name == "KNOWN_CLASSES":
        return known_classes()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
