"""The RDF terms of the knowledge base, read from ``ontology/dash.ttl`` (the one source of truth).

Every ``dash:`` IRI the code writes or queries comes from here: ``D.Place``, ``D.connects``, ...
(:data:`D`) or :func:`iri`. Each name is checked against the terms declared in
``ontology/dash.ttl`` and the file it imports, ``ontology/categories.ttl`` (a term is declared
when the files give it an ``rdf:type``); an undeclared name raises, so a typo or a term removed
from the ontology fails at once rather than writing an IRI nobody defined. The files are parsed
once, on first use, with pyoxigraph.

Examples:
    >>> D.Place
    'https://dashkb.org/ontology#Place'
    >>> "navigabilityProbability" in declared_terms()
    True
    >>> D.Plaec
    Traceback (most recent call last):
    ...
    dashkb.errors.InvalidInputError: 'Plaec' is not declared in ontology/dash.ttl or ontology/categories.ttl
"""

from __future__ import annotations

import functools
from pathlib import Path

from dashkb.errors import DataNotFoundError, FileFormatError, InvalidInputError

__all__ = [
    "DASH",
    "ONTOLOGY_IRI",
    "CATEGORIES_IRI",
    "TBOX_GRAPH",
    "KB_BASE",
    "RDF_TYPE",
    "XSD",
    "PREFIXES",
    "dash_path",
    "ontology_files",
    "declared_terms",
    "iri",
    "D",
]

#: The namespace of the dash vocabulary (shared by dash.ttl and categories.ttl).
DASH = "https://dashkb.org/ontology#"
#: The ontology IRI of dash.ttl.
ONTOLOGY_IRI = "https://dashkb.org/ontology"
#: The ontology IRI of categories.ttl (imported by dash.ttl).
CATEGORIES_IRI = "https://dashkb.org/ontology/categories"
#: The named graph holding the TBox (both ontology files) in a store.
TBOX_GRAPH = ONTOLOGY_IRI
#: Minted ABox IRIs start with ``KB_BASE + kb_id``.
KB_BASE = "https://dashkb.org/kb/"
RDF_TYPE = "http://www.w3.org/1999/02/22-rdf-syntax-ns#type"
XSD = "http://www.w3.org/2001/XMLSchema#"

#: Prefixes known to raw SPARQL queries (a query may redeclare them).
PREFIXES: dict[str, str] = {
    "dash": DASH,
    "rdf": "http://www.w3.org/1999/02/22-rdf-syntax-ns#",
    "rdfs": "http://www.w3.org/2000/01/rdf-schema#",
    "owl": "http://www.w3.org/2002/07/owl#",
    "xsd": XSD,
    "skos": "http://www.w3.org/2004/02/skos/core#",
}


def dash_path() -> Path:
    """The file ``ontology/dash.ttl`` of the repository.

    Raises:
        DataNotFoundError: the file is absent.
    """
    from dashkb.tbox.ontology import ontology_dir

    path = ontology_dir() / "dash.ttl"
    if not path.is_file():
        raise DataNotFoundError(f"the vocabulary {path} is absent: dashkb reads its RDF terms from the "
                                "repository's ontology/ folder (install it editable from a full checkout)")
    return path


def ontology_files() -> tuple[Path, ...]:
    """The TBox files loaded into every store: dash.ttl and the categories.ttl it imports."""
    from dashkb.tbox.ontology import categories_path

    return (dash_path(), categories_path())


@functools.lru_cache(maxsize=1)
def declared_terms() -> frozenset[str]:
    """Local names of every ``dash:`` resource with an ``rdf:type`` in the ontology files.

    Raises:
        FileFormatError: a file is not valid Turtle, or dash.ttl does not import categories.ttl.
    """
    import pyoxigraph as ox

    names: set[str] = set()
    imports: set[str] = set()
    for path in ontology_files():
        try:
            triples = list(ox.parse(path=str(path), format=ox.RdfFormat.TURTLE))
        except SyntaxError as exc:
            raise FileFormatError(f"not valid Turtle: {exc}", path=str(path)) from None
        for t in triples:
            s = t.subject
            if isinstance(s, ox.NamedNode) and s.value.startswith(DASH) and t.predicate.value == RDF_TYPE:
                names.add(s.value[len(DASH):])
            if (isinstance(s, ox.NamedNode) and s.value == ONTOLOGY_IRI
                    and t.predicate.value == "http://www.w3.org/2002/07/owl#imports"):
                imports.add(t.object.value)
    if CATEGORIES_IRI not in imports:
        raise FileFormatError(f"dash.ttl must declare <{ONTOLOGY_IRI}> owl:imports <{CATEGORIES_IRI}>",
                              path=str(dash_path()))
    return frozenset(names)


def iri(name: str) -> str:
    """The IRI of a declared ``dash:`` term.

    Raises:
        InvalidInputError: the name is not declared in the ontology files.

    Examples:
        >>> iri("Room")
        'https://dashkb.org/ontology#Room'
    """
    if name not in declared_terms():
        raise InvalidInputError(f"{name!r} is not declared in ontology/dash.ttl or ontology/categories.ttl")
    return DASH + name


class _Terms:
    """Attribute access to declared terms: ``D.Place`` is ``iri("Place")``, checked on first
    access and then stored as a plain attribute (later accesses cost a dict lookup)."""

    def __getattr__(self, name: str) -> str:
        if name.startswith("_"):
            raise AttributeError(name)
        value = iri(name)
        setattr(self, name, value)
        return value


#: The declared terms as attributes (``D.Path``, ``D.navigabilityProbability``, ...).
D = _Terms()
