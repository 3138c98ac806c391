"""Named affordance queries over a knowledge base's RDF view (SPARQL templates with bound terms).

Each named query is a SPARQL ``SELECT`` over the default graph made of the knowledge base's ABox
and the TBox (the ontology); arguments are checked, turned into RDF terms (pyoxigraph
``Literal`` / ``NamedNode``, which escape and validate), and bound with an inline ``VALUES``
block at the top of the query's ``WHERE`` clause. No argument text is ever pasted into a
query: a category name such as ``corridor" } DROP ALL {`` becomes one string literal that
names no category, so the query returns nothing. The same query text runs on the embedded
store and on a SPARQL server.

Query shapes are chosen for Oxigraph's planner (measured by ``benchmarks/kb.py``): plain basic
graph patterns that start from the bound term (a ``UNION`` of chain lengths would be planned
without the binding, so ``placeholders_reachable`` with ``max_hops`` runs one query per length
and merges them); nested ``OPTIONAL`` for the view of a path; ``places_of_category`` with a
threshold of at least 0.5 starts from the places whose most likely category it is (the same
rows: a probability of 0.5 or more is a place's highest).

=======================  ============================================================================
query                    rows
=======================  ============================================================================
places_of_category       places whose belief in a category is at least a probability
placeholders_reachable   placeholders reachable from a place over navigation paths, with the
                         exploration path that reaches each; within ``max_hops`` paths with the
                         best chain probability, or (``max_hops=None``) all reachable ones
path_affordances         the paths at a node: the other end, navigation or exploration,
                         probability, travelled, length, the view it leaves through
novel_places             places of novel categories (and their human-interaction affordance)
rooms                    rooms with their most likely category, its probability, size, novelty
place_categories         a place's category distribution
=======================  ============================================================================
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from dashkb.errors import InvalidInputError

__all__ = ["Param", "NamedQuery", "NAMED_QUERIES", "MAX_HOPS", "named_query", "bind_arguments", "render_values",
           "sparql_of", "run_named"]

#: The largest ``max_hops`` of ``placeholders_reachable`` (the chains enumerated grow as 7^hops).
MAX_HOPS = 5
_REQUIRED = object()


@dataclass(frozen=True)
class Param:
    """One argument of a named query.

    Attributes:
        name: its name (a Python keyword argument; ``--name`` is not used: the CLI takes
            positional arguments in this order, or ``name=value``).
        kind: ``category`` (a class key, bound as a string literal), ``node`` (a node id,
            bound as the node's IRI), ``probability`` (in [0, 1], bound as xsd:double),
            ``hops`` (an integer 1..MAX_HOPS or None).
        default: the default value (absent: required).
        help: one line for the CLI's help.
    """

    name: str
    kind: str
    default: object = _REQUIRED
    help: str = ""

    @property
    def required(self) -> bool:
        return self.default is _REQUIRED


@dataclass(frozen=True)
class NamedQuery:
    """A named query: its parameters and the builder of its SPARQL text."""

    name: str
    summary: str
    params: tuple[Param, ...]
    build: Callable[[dict], str | list[str]]  # checked values -> SPARQL text(s) with a {VALUES} slot
    merge: Callable[[list], tuple] | None = None  # results of several texts -> (columns, rows)

    def usage(self) -> str:
        """``name ARG [ARG=default]`` for help texts."""
        parts = [self.name]
        for p in self.params:
            parts.append(p.name.upper() if p.required else f"[{p.name.upper()}={p.default}]")
        return " ".join(parts)


# ---------------------------------------------------------------------------------------------
# arguments -> RDF terms
# ---------------------------------------------------------------------------------------------

def _convert(param: Param, value):
    """Check one argument and convert it to its Python value (CLI strings are parsed)."""
    kind = param.kind
    if kind == "category":
        if value is None and param.default is None:
            return None
        if not isinstance(value, str):
            raise InvalidInputError(f"{param.name} must be a category key (text), got {value!r}")
        return value
    if kind == "node":
        if isinstance(value, bool):
            raise InvalidInputError(f"{param.name} must be a node id (an integer), got {value!r}")
        if isinstance(value, int) or (hasattr(value, "dtype") and getattr(value, "dtype").kind in "iu"):
            v = int(value)
        elif isinstance(value, str) and value.strip().isdigit():
            v = int(value.strip())
        else:
            raise InvalidInputError(f"{param.name} must be a node id (an integer >= 0), got {value!r}")
        if v < 0:
            raise InvalidInputError(f"{param.name} must be a node id (an integer >= 0), got {v}")
        return v
    if kind == "probability":
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise InvalidInputError(f"{param.name} must be a probability in [0, 1], got {value!r}") from None
        if not (0.0 <= v <= 1.0):
            raise InvalidInputError(f"{param.name} must be a probability in [0, 1], got {value!r}")
        return v
    if kind == "hops":
        if value is None or (isinstance(value, str) and value.strip().lower() in ("none", "all", "")):
            return None
        if isinstance(value, bool):
            raise InvalidInputError(f"{param.name} must be an integer in 1..{MAX_HOPS} or None, got {value!r}")
        try:
            v = int(value) if not isinstance(value, float) or value.is_integer() else math.nan
        except (TypeError, ValueError):
            v = math.nan
        if not (isinstance(v, int) and 1 <= v <= MAX_HOPS):
            raise InvalidInputError(f"{param.name} must be an integer in 1..{MAX_HOPS} or None, got {value!r}")
        return v
    raise InvalidInputError(f"unknown parameter kind {kind!r}")  # pragma: no cover


def bind_arguments(query: NamedQuery, args: tuple = (), kwargs: dict | None = None) -> dict:
    """Match positional and keyword arguments to a query's parameters and check them.

    Raises:
        InvalidInputError: too many or unknown arguments, a missing required one, or a value
            that breaks its parameter's rule.
    """
    kwargs = dict(kwargs or {})
    if len(args) > len(query.params):
        raise InvalidInputError(f"{query.name} takes at most {len(query.params)} arguments "
                                f"({query.usage()}), got {len(args)}")
    out = {}
    for p, v in zip(query.params, args):
        if p.name in kwargs:
            raise InvalidInputError(f"{query.name}: {p.name} given twice")
        kwargs[p.name] = v
    names = {p.name for p in query.params}
    unknown = sorted(set(kwargs) - names)
    if unknown:
        raise InvalidInputError(f"{query.name} has no parameter {', '.join(unknown)} ({query.usage()})")
    for p in query.params:
        if p.name in kwargs:
            out[p.name] = _convert(p, kwargs[p.name])
        elif p.required:
            raise InvalidInputError(f"{query.name} needs {p.name} ({query.usage()})")
        else:
            out[p.name] = p.default
    return out


def render_values(bindings: dict[str, object]) -> str:
    """An inline ``VALUES (?a ?b) { (t1 t2) }`` block; values are pyoxigraph terms (serialised
    by pyoxigraph, so every quote and bracket is escaped), or None for ``UNDEF``.

    Examples:
        >>> import pyoxigraph as ox
        >>> render_values({"key": ox.Literal('a" } DROP ALL {')})
        'VALUES (?key) { ("a\\\\" } DROP ALL {") }'
    """
    import pyoxigraph as ox

    if not bindings:
        return ""
    names = " ".join(f"?{n}" for n in bindings)
    terms = []
    for n, t in bindings.items():
        if t is None:
            terms.append("UNDEF")
        elif isinstance(t, (ox.NamedNode, ox.Literal)):
            terms.append(str(t))
        else:
            raise InvalidInputError(f"binding {n} must be an RDF term, got {type(t).__name__}")
    return f"VALUES ({names}) {{ ({' '.join(terms)}) }}"


# ---------------------------------------------------------------------------------------------
# the queries
# ---------------------------------------------------------------------------------------------

def _places_of_category(v: dict) -> str:
    if v["min_probability"] >= 0.5:
        # a probability of at least 0.5 makes the category one of the place's most likely
        # ones (the probabilities sum to 1), with the place's highest probability: start from
        # those places instead of every belief of the category (the same rows, ~4x fewer lookups)
        return """SELECT ?place ?probability ?x ?y WHERE {
  {VALUES}
  ?category dash:classKey ?key .
  ?node dash:mostLikelyCategory ?category ;
        dash:maxProbability ?probability .
  FILTER(?probability >= ?min_probability)
  ?node dash:nodeId ?place ;
        dash:x ?x ;
        dash:y ?y .
}
ORDER BY DESC(?probability) ?place"""
    return """SELECT ?place ?probability ?x ?y WHERE {
  {VALUES}
  ?category dash:classKey ?key .
  ?belief dash:category ?category ;
          dash:probability ?probability .
  FILTER(?probability >= ?min_probability)
  ?node dash:hasCategoryBelief ?belief ;
        a dash:Place ;
        dash:nodeId ?place ;
        dash:x ?x ;
        dash:y ?y .
}
ORDER BY DESC(?probability) ?place"""


def _chain(hops: int) -> str:
    """Chains of exactly ``hops`` paths from ?start: ``hops - 1`` navigation paths through
    distinct places, then an exploration path to a placeholder (one plain basic graph pattern,
    which Oxigraph evaluates outward from the bound ?start)."""
    lines = ["  ?start a dash:Place ."]
    prev = "?start"
    seen = ["?start"]
    factors = []
    for i in range(1, hops):
        lines.append(f"  ?s{i} a dash:NavigationAffordance ; dash:connects {prev}, ?n{i} ; "
                     f"dash:navigabilityProbability ?q{i} .")
        lines.append(f"  FILTER(?n{i} NOT IN ({', '.join(seen)}))")
        factors.append(f"?q{i}")
        seen.append(f"?n{i}")
        prev = f"?n{i}"
    lines.append(f"  ?e dash:fromPlace {prev} ; dash:toPlaceholder ?ph ; "
                 f"dash:navigabilityProbability ?path_probability .")
    lines.append("  ?ph dash:nodeId ?placeholder ; dash:x ?x ; dash:y ?y .")
    lines.append(f"  {prev} dash:nodeId ?via .")
    product = " * ".join(factors + ["?path_probability"])
    lines.append(f"  BIND({hops} AS ?hops) BIND({product} AS ?probability)")
    return "\n".join(lines)


def _placeholders_reachable(v: dict) -> str | list[str]:
    hops = v["max_hops"]
    if hops is None:
        # the region of the start place holds exactly the places reachable over navigation
        # paths (the property path ?start dash:navigableTo* ?v, materialised: no traversal)
        return """SELECT ?placeholder ?via ?path_probability ?hops ?probability ?x ?y WHERE {
  {VALUES}
  ?start dash:inRegion ?region .
  ?e dash:frontierOf ?region ;
     dash:fromPlace ?v ;
     dash:toPlaceholder ?ph ;
     dash:navigabilityProbability ?path_probability .
  ?ph dash:nodeId ?placeholder ;
      dash:x ?x ;
      dash:y ?y .
  ?v dash:nodeId ?via .
}
ORDER BY ?placeholder ?via"""
    # one query per chain length (a UNION of the lengths would be planned without the bound
    # start and touch the whole graph); the results are merged by _merge_reachable
    return [f"""SELECT ?placeholder ?via ?path_probability ?hops ?probability ?x ?y WHERE {{
  {{VALUES}}
{_chain(h)}
}}""" for h in range(1, hops + 1)]


def _merge_reachable(results: list) -> tuple[tuple[str, ...], tuple[tuple, ...]]:
    """Per (placeholder, via): the fewest paths and the best chain probability."""
    best: dict[tuple, list] = {}
    columns = results[0].columns
    ix = {c: i for i, c in enumerate(columns)}
    if any(r[ix["hops"]] is None for res in results for r in res.rows):
        # the unbounded form (one query, no chain figures): already in its order
        return columns, tuple(r for res in results for r in res.rows)
    for res in results:
        for r in res.rows:
            key = (r[ix["placeholder"]], r[ix["via"]])
            cur = best.get(key)
            if cur is None:
                best[key] = list(r)
            else:
                cur[ix["hops"]] = min(cur[ix["hops"]], r[ix["hops"]])
                cur[ix["probability"]] = max(cur[ix["probability"]], r[ix["probability"]])
    rows = sorted((tuple(r) for r in best.values()),
                  key=lambda r: (-r[ix["probability"]], r[ix["placeholder"]], r[ix["via"]]))
    return columns, tuple(rows)


def _path_affordances(v: dict) -> str:
    return """SELECT ?path ?neighbour ?kind ?affordance ?probability ?travelled ?length ?view WHERE {
  {VALUES}
  ?path dash:connects ?node, ?other .
  FILTER(?other != ?node)
  ?path dash:navigabilityProbability ?probability ;
        dash:travelled ?travelled ;
        dash:length ?length .
  ?other dash:nodeId ?neighbour .
  BIND(IF(EXISTS { ?other a dash:Placeholder }, "placeholder", "place") AS ?kind)
  BIND(IF(EXISTS { ?path a dash:ExplorationAffordance }, "exploration", "navigation") AS ?affordance)
  OPTIONAL { ?path dash:throughView ?vw . ?vw dash:viewOf ?node . OPTIONAL { ?vw dash:viewIndex ?view } }
}
ORDER BY ?neighbour"""


def _novel_places(v: dict) -> str:
    return """SELECT ?place ?log_likelihood ?x ?y ?affordance WHERE {
  {VALUES}
  ?node a dash:Place ;
        dash:isNovel true ;
        dash:logLikelihood ?log_likelihood ;
        dash:nodeId ?place ;
        dash:x ?x ;
        dash:y ?y .
  OPTIONAL { ?affordance a dash:HumanInteractionAffordance ; dash:affordedAt ?node . }
}
ORDER BY ?log_likelihood ?place"""


def _rooms(v: dict) -> str:
    return """SELECT ?room ?category ?probability ?places ?novel WHERE {
  {VALUES}
  ?r a dash:Room ;
     dash:roomId ?room ;
     dash:placeCount ?places ;
     dash:isNovel ?novel ;
     dash:mostLikelyCategory ?c ;
     dash:hasCategoryBelief ?b .
  ?b dash:category ?c ;
     dash:probability ?probability .
  ?c dash:classKey ?category .
}
ORDER BY ?room"""


def _place_categories(v: dict) -> str:
    return """SELECT ?category ?probability ?most_likely WHERE {
  {VALUES}
  ?node dash:hasCategoryBelief ?b .
  ?b dash:category ?c ;
     dash:probability ?probability .
  ?c dash:classKey ?category .
  BIND(EXISTS { ?node dash:mostLikelyCategory ?c } AS ?most_likely)
}
ORDER BY DESC(?probability) ?category"""


NAMED_QUERIES: dict[str, NamedQuery] = {q.name: q for q in (
    NamedQuery("places_of_category", "places whose probability of a category is at least a threshold",
               (Param("category", "category", help="a known class key: corridor, doorway, small_office, large_office"),
                Param("min_probability", "probability", 0.5, "the lowest probability")),
               _places_of_category),
    NamedQuery("placeholders_reachable", "placeholders reachable from a place over navigation paths",
               (Param("place", "node", help="the node id of the start place"),
                Param("max_hops", "hops", None, f"at most this many paths (1..{MAX_HOPS}); None: any number")),
               _placeholders_reachable, _merge_reachable),
    NamedQuery("path_affordances", "the paths at a node (navigation or exploration) with their probabilities",
               (Param("place", "node", help="a node id"),),
               _path_affordances),
    NamedQuery("novel_places", "places of a category the DGSM does not know (ask a person)", (), _novel_places),
    NamedQuery("rooms", "rooms and their most likely categories",
               (Param("category", "category", None, "only rooms most likely of this class key"),),
               _rooms),
    NamedQuery("place_categories", "the category distribution of a place",
               (Param("place", "node", help="a node id"),),
               _place_categories),
)}

# which SPARQL variable each parameter binds, and how
_BIND = {
    "places_of_category": {"category": "key", "min_probability": "min_probability"},
    "placeholders_reachable": {"place": "start"},
    "path_affordances": {"place": "node"},
    "novel_places": {},
    "rooms": {"category": "category"},
    "place_categories": {"place": "node"},
}


def named_query(name: str) -> NamedQuery:
    """The named query of that name.

    Raises:
        InvalidInputError: no such query (the message lists them).
    """
    q = NAMED_QUERIES.get(name)
    if q is None:
        raise InvalidInputError(f"no named query {name!r}; the named queries are: {', '.join(NAMED_QUERIES)}")
    return q


def sparql_of(name: str, values: dict, node_iri: Callable[[int], str]) -> list[str]:
    """The SPARQL text(s) of a named query for checked argument values (one, except for
    ``placeholders_reachable`` with ``max_hops``: one per chain length; see :func:`run_named`).

    Args:
        name: the query.
        values: from :func:`bind_arguments`.
        node_iri: node id -> its minted IRI (the knowledge base's :class:`~dashkb.abox.rdf.Minter`).
    """
    import pyoxigraph as ox

    q = named_query(name)
    kinds = {p.name: p.kind for p in q.params}
    terms: dict[str, object] = {}
    for pname, var in _BIND[name].items():
        val = values.get(pname)
        if val is None:
            continue  # optional argument not given: the variable stays free
        kind = kinds[pname]
        if kind == "category":
            terms[var] = ox.Literal(val)
        elif kind == "node":
            terms[var] = ox.NamedNode(node_iri(val))
        elif kind == "probability":
            terms[var] = ox.Literal(float(val))
    texts = q.build(values)
    texts = [texts] if isinstance(texts, str) else list(texts)
    block = render_values(terms)
    return [t.replace("{VALUES}", block) for t in texts]


def run_named(name: str, args: tuple, kwargs: dict, node_iri: Callable[[int], str],
              run: Callable[[str], object]):
    """Check the arguments, build the SPARQL, run it with ``run(text) -> QueryResult`` and
    merge the parts. Returns a :class:`~dashkb.abox.store.QueryResult`."""
    from dashkb.abox.store import QueryResult

    q = named_query(name)
    values = bind_arguments(q, args, kwargs)
    results = [run(t) for t in sparql_of(name, values, node_iri)]
    if len(results) == 1 and q.merge is None:
        return results[0]
    columns, rows = q.merge(results)
    return QueryResult(columns, rows)
