"""Triple stores for the knowledge base's RDF view: embedded Oxigraph and a SPARQL 1.1 server.

Both stores hold named graphs and answer SPARQL; the knowledge base talks to either through
the same few methods (:class:`EmbeddedStore`, :class:`RemoteStore`):

* ``apply(graph, delete, insert)``: remove and add N-Triples lines in one graph, in one
  transaction (a SPARQL ``DELETE DATA ... ; INSERT DATA ...`` update on both stores);
* ``replace_graph(graph, lines)``: make a graph hold exactly these lines (one transaction);
* ``graph_lines(graph)``: every triple of a graph as canonical N-Triples lines;
* ``query(text, default_graphs=...)``: a SPARQL query whose default graph is the union of the
  given graphs, returned as a :class:`QueryResult`;
* ``load_tbox()``: put the ontology files into the graph ``https://dashkb.org/ontology``.

The embedded store is pyoxigraph's ``Store`` (in memory, or on disk in a folder). The remote
store speaks the SPARQL 1.1 protocol over HTTP (queries to ``{url}/query``, updates to
``{url}/update``, the paths of ``oxigraph serve``; any SPARQL 1.1 endpoint pair works) with
the standard library's urllib. :class:`~dashkb.abox.oxigraph_server.OxigraphServer` starts
and stops an ``oxigraph serve`` process (PyPI package ``oxigraph``) on a free loopback port, for
tests and for a fleet sharing one knowledge base.

Errors: a query that does not parse raises :class:`~dashkb.errors.InvalidInputError` (or
:class:`~dashkb.errors.FileFormatError` naming the file and line, for a query read from a file)
with the parser's own message; a server that cannot be reached or fails raises
:class:`~dashkb.errors.StoreError`.
"""

from __future__ import annotations

import os
import re
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from dashkb.abox.vocab import PREFIXES, TBOX_GRAPH, XSD, ontology_files
from dashkb.errors import FileFormatError, InvalidInputError, RefusedError, StoreError

__all__ = [
    "QueryResult",
    "value_from_term",
    "check_query",
    "EmbeddedStore",
    "RemoteStore",
]

_INT_TYPES = {XSD + t for t in ("integer", "int", "long", "short", "byte", "nonNegativeInteger",
                                "positiveInteger", "nonPositiveInteger", "negativeInteger",
                                "unsignedInt", "unsignedLong", "unsignedShort", "unsignedByte")}
_FLOAT_TYPES = {XSD + t for t in ("double", "float", "decimal")}
_ERROR_AT = re.compile(r"error at (\d+):(\d+)")


# ---------------------------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------------------------

def _from_int(v: str):
    return int(v)


def _from_bool(v: str):
    return v in ("true", "1")


_CONVERTERS = {**{t: _from_int for t in _INT_TYPES}, **{t: float for t in _FLOAT_TYPES},
               XSD + "boolean": _from_bool}


def value_from_term(term):
    """A Python value for an RDF term: numbers and booleans for their XSD types, the IRI text
    for an IRI, the lexical form for other literals, None for an unbound variable.

    Examples:
        >>> import pyoxigraph as ox
        >>> [value_from_term(t) for t in (ox.Literal(0.25), ox.Literal(3), ox.NamedNode("http://a/b"))]
        [0.25, 3, 'http://a/b']
    """
    import pyoxigraph as ox

    if term is None:
        return None
    kind = type(term)
    if kind is ox.Literal:
        conv = _CONVERTERS.get(term.datatype.value)
        if conv is None:
            return term.value
        try:
            return conv(term.value)
        except ValueError:
            return term.value
    if kind is ox.NamedNode:
        return term.value
    return str(term)


@dataclass(frozen=True)
class QueryResult:
    """The answer to a query: column names and rows of Python values (see :func:`value_from_term`).

    An ``ASK`` query gives one column ``ask`` and one row; a ``CONSTRUCT`` or ``DESCRIBE``
    query the columns ``subject``, ``predicate``, ``object``.
    """

    columns: tuple[str, ...]
    rows: tuple[tuple, ...]

    def __len__(self) -> int:
        return len(self.rows)

    def __iter__(self):
        return iter(self.rows)

    def column(self, name: str) -> list:
        """The values of one column."""
        i = self.columns.index(name)
        return [r[i] for r in self.rows]

    def to_dicts(self) -> list[dict]:
        """The rows as dicts column -> value."""
        return [dict(zip(self.columns, r)) for r in self.rows]

    def to_json(self) -> dict:
        """``{"columns": [...], "rows": [[...], ...]}``."""
        return {"columns": list(self.columns), "rows": [list(r) for r in self.rows]}

    def table(self, max_rows: int | None = None) -> str:
        """An aligned text table (floats with 4 significant digits).

        Examples:
            >>> print(QueryResult(("place", "p"), ((3, 0.5), (12, 0.25))).table())
            place     p
            -----  ----
                3   0.5
               12  0.25
            (2 rows)
        """
        def fmt(v) -> str:
            if v is None:
                return ""
            if isinstance(v, bool):
                return "true" if v else "false"
            if isinstance(v, float):
                return f"{v:.4g}"
            return str(v)

        rows = self.rows if max_rows is None else self.rows[:max_rows]
        cells = [[fmt(v) for v in r] for r in rows]
        widths = [max([len(c)] + [len(r[i]) for r in cells]) for i, c in enumerate(self.columns)]
        numeric = [all(isinstance(r[i], (int, float)) and not isinstance(r[i], bool)
                       for r in rows if r[i] is not None) and bool(rows) for i in range(len(self.columns))]

        def line(vals) -> str:
            return "  ".join(v.rjust(w) if num else v.ljust(w)
                             for v, w, num in zip(vals, widths, numeric)).rstrip()

        out = [line(list(self.columns)), "  ".join("-" * w for w in widths)]
        out += [line(r) for r in cells]
        more = "" if max_rows is None or len(self.rows) <= max_rows else f", {max_rows} shown"
        out.append(f"({len(self.rows)} row{'s' if len(self.rows) != 1 else ''}{more})")
        return "\n".join(out)


_ECHAR = re.compile(r'\\(u[0-9A-Fa-f]{4}|U[0-9A-Fa-f]{8}|[tbnrf"\'\\])')
_ECHARS = {"t": "\t", "b": "\b", "n": "\n", "r": "\r", "f": "\f", '"': '"', "'": "'", "\\": "\\"}
_BARE_INT = re.compile(r"^[+-]?[0-9]+$")


def _unescape(m) -> str:
    g = m.group(1)
    return chr(int(g[1:], 16)) if g[0] in "uU" else _ECHARS[g]


def _value_from_tsv(cell: str):
    """The :func:`value_from_term` value of one cell of SPARQL TSV results (terms in Turtle
    syntax: IRIs in brackets, literals quoted with ``^^datatype`` or ``@lang``, integers,
    decimals, doubles and booleans bare)."""
    if not cell:
        return None
    c = cell[0]
    if c == "<" and not cell.startswith("<<"):
        return cell[1:-1]
    if c == '"':
        end = cell.rindex('"')
        lex = cell[1:end]
        if "\\" in lex:
            lex = _ECHAR.sub(_unescape, lex)
        rest = cell[end + 1:]
        if rest.startswith("^^<"):
            conv = _CONVERTERS.get(rest[3:-1])
            if conv is not None:
                try:
                    return conv(lex)
                except ValueError:
                    return lex
        return lex
    if cell in ("true", "false"):
        return cell == "true"
    if _BARE_INT.match(cell):
        return int(cell)
    if c in "+-.0123456789":
        try:
            return float(cell)
        except ValueError:
            pass
    return cell  # a blank node or a triple term, as text


def _result_from_tsv(data: bytes) -> QueryResult:
    """SELECT results of two or more variables serialised by Oxigraph as TSV, parsed: about
    twice as fast as reading each term object (every row has a tab, so no row is empty)."""
    lines = data.decode("utf-8").split("\n")
    names = tuple(v[1:] for v in lines[0].split("\t"))
    conv = _value_from_tsv
    rows = tuple(tuple([conv(c) for c in ln.split("\t")]) for ln in lines[1:] if ln)
    return QueryResult(names, rows)


def _result_from_ox(res) -> QueryResult:
    import pyoxigraph as ox

    if isinstance(res, ox.QueryBoolean):
        return QueryResult(("ask",), ((bool(res),),))
    if isinstance(res, ox.QuerySolutions):
        names = tuple(v.value for v in res.variables)
        conv = value_from_term
        rows = tuple(tuple([conv(t) for t in sol]) for sol in res)  # terms in variable order
        return QueryResult(names, rows)
    rows = tuple((value_from_term(t.subject), value_from_term(t.predicate), value_from_term(t.object))
                 for t in res)
    return QueryResult(("subject", "predicate", "object"), rows)


# ---------------------------------------------------------------------------------------------
# syntax
# ---------------------------------------------------------------------------------------------

def _syntax_error(exc: Exception, source: str | None):
    msg = str(exc)
    m = _ERROR_AT.search(msg)
    line = int(m.group(1)) if m else None
    text = f"SPARQL syntax error: {msg}"
    if source is not None:
        return FileFormatError(text, path=source, line=line)
    where = f" (line {line})" if line is not None else ""
    return InvalidInputError(f"{text}{where}")


_SKIP = re.compile(r"""'\'\'\'(?:[^'\\]|\\.|'(?!''))*'\'\'\'|\"\"\"(?:[^"\\]|\\.|"(?!""))*\"\"\""""
                   r"""|'(?:[^'\\\n]|\\.)*'|"(?:[^"\\\n]|\\.)*"|<[^<>"{}|^`\\\x00-\x20]*>|#[^\n]*""")
_SERVICE = re.compile(r"(?<![\w:?$.\-])SERVICE(?![\w:])", re.IGNORECASE)


def service_calls(text: str) -> list[tuple[int, str]]:
    """The ``SERVICE`` clauses of a SPARQL query: ``(line, what follows the keyword)`` each.
    Strings, IRIs and comments are skipped, so ``"SERVICE"`` or a name ``ex:service`` do not count.

    Examples:
        >>> service_calls("SELECT * { SERVICE <http://example.org/sparql> { ?s ?p ?o } }")
        [(1, '<http://example.org/sparql>')]
        >>> service_calls("SELECT * { ?s rdfs:label 'SERVICE' } # SERVICE <x>")
        []
    """
    blanked = _SKIP.sub(lambda m: m.group(0) if m.group(0).startswith("<") else " " * len(m.group(0)), text)
    no_iris = _SKIP.sub(lambda m: " " * len(m.group(0)), text)
    out = []
    for m in _SERVICE.finditer(no_iris):
        rest = blanked[m.end():].split()
        what = " ".join(rest[:2]) if rest[:1] and rest[0].upper() == "SILENT" else (rest[0] if rest else "")
        out.append((text.count("\n", 0, m.start()) + 1, what))
    return out


def refuse_service(text: str, *, source: str | None = None) -> None:
    """Raise :class:`~dashkb.errors.RefusedError` when a query holds a ``SERVICE`` clause."""
    calls = service_calls(text)
    if calls:
        line, what = calls[0]
        where = f"{source}:{line}: " if source is not None else f"line {line}: "
        raise RefusedError(f"{where}SPARQL SERVICE {what} would send the query to another server over the "
                           f"network; refused (allow it with allow_service=True, on the command line "
                           f"--allow-service)")


def check_query(text: str, *, source: str | None = None, allow_service: bool = False) -> None:
    """Parse a SPARQL query (``SELECT``, ``ASK``, ``CONSTRUCT`` or ``DESCRIBE``; updates are
    refused) with Oxigraph's parser, the :data:`~dashkb.abox.vocab.PREFIXES` predeclared.

    Args:
        text: the query.
        source: the file it came from, if any (named in the error).
        allow_service: let a ``SERVICE`` clause through (it is evaluated here, on an empty store).

    Raises:
        RefusedError: the query calls a ``SERVICE`` and ``allow_service`` is false.
        FileFormatError: (with ``source``) the query does not parse; the message is the
            parser's, with the line and column, and ``.line`` is set.
        InvalidInputError: (without ``source``) the same.

    Examples:
        >>> check_query("SELECT ?p WHERE { ?p a dash:Place }")
        >>> check_query("SELECT ?p WHERE {\\n  ?p a dash:Place .\\n  FILTER( }", source="q.rq")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        dashkb.errors.FileFormatError: q.rq:3: SPARQL syntax error: error at 3:12: ...
    """
    import pyoxigraph as ox

    if not isinstance(text, str):
        raise InvalidInputError(f"a SPARQL query must be text, got {type(text).__name__}")
    if not allow_service:  # before evaluating: even an empty store would call the service
        refuse_service(text, source=source)
    try:
        # an empty store: the query is parsed (and evaluated on nothing, which is immediate)
        res = ox.Store().query(text, prefixes=PREFIXES)
        if isinstance(res, ox.QuerySolutions):
            for _ in res:
                break
    except SyntaxError as exc:
        raise _syntax_error(exc, source) from None


# ---------------------------------------------------------------------------------------------
# stores
# ---------------------------------------------------------------------------------------------

def _data_update(graph: str, delete: list[str], insert: list[str]) -> str:
    parts = []
    if delete:
        parts.append("DELETE DATA { GRAPH <%s> {\n%s\n} }" % (graph, "\n".join(delete)))
    if insert:
        parts.append("INSERT DATA { GRAPH <%s> {\n%s\n} }" % (graph, "\n".join(insert)))
    return " ;\n".join(parts)


def _tbox_ntriples() -> str:
    """Both ontology files as N-Triples (blank nodes as ``_:`` labels)."""
    import pyoxigraph as ox

    triples = []
    for path in ontology_files():
        try:
            triples += list(ox.parse(path=str(path), format=ox.RdfFormat.TURTLE))
        except SyntaxError as exc:
            raise FileFormatError(f"not valid Turtle: {exc}", path=str(path)) from None
    return "\n".join(f"{t} ." for t in triples)


class EmbeddedStore:
    """An in-process Oxigraph store (pyoxigraph), in memory or on disk.

    Args:
        path: a folder for an on-disk store (created if absent), or None for memory.
    """

    def __init__(self, path: str | os.PathLike | None = None):
        import pyoxigraph as ox

        self.path = None if path is None else Path(path)
        try:
            self.store = ox.Store(None if path is None else str(path))
        except OSError as exc:
            raise StoreError(f"cannot open the Oxigraph store in {path}: {exc}") from None

    def __repr__(self) -> str:
        return f"EmbeddedStore({'memory' if self.path is None else str(self.path)})"

    @property
    def name(self) -> str:
        return "embedded" if self.path is None else f"embedded:{self.path}"

    def apply(self, graph: str, delete: Iterable[str] = (), insert: Iterable[str] = ()) -> None:
        import pyoxigraph as ox

        delete, insert = list(delete), list(insert)
        if not delete and not insert:
            return
        if not delete:
            # insert only: the N-Triples parser is faster than the update parser
            self.store.load("\n".join(insert), format=ox.RdfFormat.N_TRIPLES, to_graph=ox.NamedNode(graph))
            return
        self.store.update(_data_update(graph, delete, insert))

    def replace_graph(self, graph: str, lines: Iterable[str]) -> None:
        import pyoxigraph as ox

        text = "\n".join(lines)
        self.store.update(f"DROP SILENT GRAPH <{graph}>")
        if text:
            self.store.load(text, format=ox.RdfFormat.N_TRIPLES, to_graph=ox.NamedNode(graph))

    def graph_lines(self, graph: str) -> set[str]:
        import pyoxigraph as ox

        g = ox.NamedNode(graph)
        return {f"{q.subject} {q.predicate} {q.object} ." for q in self.store.quads_for_pattern(None, None, None, g)}

    def dump_graph(self, graph: str, path: str | os.PathLike) -> None:
        """Write one graph as N-Triples (UTF-8) to a file."""
        import pyoxigraph as ox

        self.store.dump(str(path), format=ox.RdfFormat.N_TRIPLES, from_graph=ox.NamedNode(graph))

    def load_graph(self, graph: str, path: str | os.PathLike) -> None:
        """Replace one graph by the N-Triples of a file.

        Raises:
            FileFormatError: the file is not valid N-Triples (the graph is then left empty).
        """
        import pyoxigraph as ox

        self.store.update(f"DROP SILENT GRAPH <{graph}>")
        try:
            self.store.load(path=str(path), format=ox.RdfFormat.N_TRIPLES, to_graph=ox.NamedNode(graph))
        except (SyntaxError, ValueError) as exc:
            m = _ERROR_AT.search(str(exc)) or re.search(r"line (\d+)", str(exc))
            raise FileFormatError(f"not valid N-Triples: {exc}", path=str(path),
                                  line=int(m.group(1)) if m else None) from None

    def graph_size(self, graph: str) -> int:
        res = self.store.query(f"SELECT (COUNT(*) AS ?n) WHERE {{ GRAPH <{graph}> {{ ?s ?p ?o }} }}")
        return int(next(iter(res))["n"].value)

    def size(self) -> int:
        """All quads of the store."""
        return len(self.store)

    def query(self, text: str, *, default_graphs: Iterable[str] = (), source: str | None = None) -> QueryResult:
        import pyoxigraph as ox

        graphs = [ox.NamedNode(g) for g in default_graphs]
        kwargs: dict = {"default_graph": graphs or None}
        if graphs and self._holds_only(graphs):
            # the same dataset, and Oxigraph plans joins over "all graphs" much better than
            # over a list of graphs (10-100x on VALUES-bound queries)
            kwargs = {"use_default_graph_as_union": True}
        try:
            res = self.store.query(text, prefixes=PREFIXES, **kwargs)
            if isinstance(res, ox.QuerySolutions) and len(res.variables) > 1:
                return _result_from_tsv(res.serialize(format=ox.QueryResultsFormat.TSV))
            return _result_from_ox(res)
        except SyntaxError as exc:
            raise _syntax_error(exc, source) from None
        except OSError as exc:  # a SERVICE call (allowed by the caller) that failed, while evaluating
            reason = " ".join(str(exc).split()) or type(exc).__name__
            raise StoreError(f"a SPARQL SERVICE call of {source or 'the query'} failed: {reason}") from None

    def _holds_only(self, graphs) -> bool:
        """Whether the store's quads all lie in these named graphs (none in the default graph)."""
        import pyoxigraph as ox

        names = set(graphs)
        if any(g not in names for g in self.store.named_graphs()):
            return False
        return next(iter(self.store.quads_for_pattern(None, None, None, ox.DefaultGraph())), None) is None

    def load_tbox(self) -> None:
        self.store.update(f"DROP SILENT GRAPH <{TBOX_GRAPH}> ;\nINSERT DATA {{ GRAPH <{TBOX_GRAPH}> {{\n"
                          f"{_tbox_ntriples()}\n}} }}")

    def close(self) -> None:
        self.store = None


class RemoteStore:
    """A SPARQL 1.1 server reached over the SPARQL protocol (HTTP, urllib).

    Args:
        url: the server's base URL, e.g. ``http://127.0.0.1:7878``.
        query_path: the query endpoint below ``url`` (Oxigraph: ``/query``).
        update_path: the update endpoint below ``url`` (Oxigraph: ``/update``).
        timeout: [s] per request.
    """

    def __init__(self, url: str, *, query_path: str = "/query", update_path: str = "/update",
                 timeout: float = 120.0):
        u = urllib.parse.urlparse(url)
        if u.scheme not in ("http", "https") or not u.netloc:
            raise InvalidInputError(f"a SPARQL server URL must be http(s)://host:port, got {url!r}")
        self.url = url.rstrip("/")
        self.query_url = self.url + query_path
        self.update_url = self.url + update_path
        self.timeout = float(timeout)

    def __repr__(self) -> str:
        return f"RemoteStore({self.url})"

    @property
    def name(self) -> str:
        return f"remote:{self.url}"

    def _post(self, url: str, body: bytes, content_type: str, accept: str | None = None) -> tuple[bytes, str]:
        headers = {"Content-Type": content_type}
        if accept:
            headers["Accept"] = accept
        req = urllib.request.Request(url, data=body, headers=headers, method="POST")
        try:
            with urllib.request.urlopen(req, timeout=self.timeout) as resp:
                return resp.read(), resp.headers.get("Content-Type", "")
        except urllib.error.HTTPError as exc:
            detail = exc.read().decode("utf-8", "replace").strip()
            raise StoreError(f"SPARQL server {url} answered HTTP {exc.code}: {detail[:2000]}") from None
        except (urllib.error.URLError, OSError) as exc:
            reason = getattr(exc, "reason", exc)
            raise StoreError(f"cannot reach the SPARQL server {url}: {reason}") from None

    def update(self, text: str) -> None:
        """Run a SPARQL update."""
        self._post(self.update_url, text.encode("utf-8"), "application/sparql-update")

    def apply(self, graph: str, delete: Iterable[str] = (), insert: Iterable[str] = ()) -> None:
        delete, insert = list(delete), list(insert)
        if delete or insert:
            self.update(_data_update(graph, delete, insert))

    def replace_graph(self, graph: str, lines: Iterable[str]) -> None:
        lines = list(lines)
        text = f"DROP SILENT GRAPH <{graph}>"
        if lines:
            text += " ;\n" + _data_update(graph, [], lines)
        self.update(text)

    def _query_raw(self, text: str, default_graphs: Iterable[str]):
        import pyoxigraph as ox

        form = [("query", text)] + [("default-graph-uri", g) for g in default_graphs]
        body, ctype = self._post(self.query_url, urllib.parse.urlencode(form).encode("utf-8"),
                                 "application/x-www-form-urlencoded",
                                 "application/sparql-results+json, application/n-triples;q=0.9")
        ctype = ctype.split(";")[0].strip().lower()
        if ctype == "application/sparql-results+json":
            return ox.parse_query_results(body, format=ox.QueryResultsFormat.JSON)
        if ctype == "application/n-triples":
            return ox.parse(body, format=ox.RdfFormat.N_TRIPLES)
        raise StoreError(f"SPARQL server {self.query_url} answered with unexpected content type {ctype!r}")

    def ping(self) -> None:
        """Ask the server an empty question; StoreError when it does not answer."""
        self._query_raw("ASK { }", ())

    def graph_lines(self, graph: str) -> set[str]:
        triples = self._query_raw(f"CONSTRUCT {{ ?s ?p ?o }} WHERE {{ GRAPH <{graph}> {{ ?s ?p ?o }} }}", ())
        return {f"{t} ." for t in triples}

    def dump_graph(self, graph: str, path: str | os.PathLike) -> None:
        """Write one graph as N-Triples (UTF-8) to a file (a CONSTRUCT, written as received)."""
        form = [("query", f"CONSTRUCT {{ ?s ?p ?o }} WHERE {{ GRAPH <{graph}> {{ ?s ?p ?o }} }}")]
        body, ctype = self._post(self.query_url, urllib.parse.urlencode(form).encode("utf-8"),
                                 "application/x-www-form-urlencoded", "application/n-triples")
        if ctype.split(";")[0].strip().lower() != "application/n-triples":
            raise StoreError(f"SPARQL server {self.query_url} answered a CONSTRUCT with {ctype!r}")
        with open(path, "wb") as f:
            f.write(body)

    def load_graph(self, graph: str, path: str | os.PathLike) -> None:
        """Replace one graph by the N-Triples of a file (one update).

        Raises:
            FileFormatError: the file is not valid N-Triples (checked locally first).
        """
        import pyoxigraph as ox

        try:
            text = Path(path).read_text(encoding="utf-8")
            for _ in ox.parse(text, format=ox.RdfFormat.N_TRIPLES):
                pass
        except (SyntaxError, ValueError) as exc:  # UnicodeDecodeError is a ValueError
            m = _ERROR_AT.search(str(exc))
            raise FileFormatError(f"not valid N-Triples: {exc}", path=str(path),
                                  line=int(m.group(1)) if m else None) from None
        self.replace_graph(graph, [ln for ln in text.splitlines() if ln.strip()])

    def graph_size(self, graph: str) -> int:
        res = self._query_raw(f"SELECT (COUNT(*) AS ?n) WHERE {{ GRAPH <{graph}> {{ ?s ?p ?o }} }}", ())
        return int(next(iter(res))["n"].value)

    def size(self) -> int:
        """All quads of the store (every named graph and the default graph)."""
        res = self._query_raw("SELECT (COUNT(*) AS ?n) WHERE { { ?s ?p ?o } UNION { GRAPH ?g { ?s ?p ?o } } }", ())
        return int(next(iter(res))["n"].value)

    def query(self, text: str, *, default_graphs: Iterable[str] = (), source: str | None = None) -> QueryResult:
        # parse locally first: the parser's message and line, without a round trip
        # (a query with SERVICE is not tried locally: that would call the service from here)
        if not service_calls(text):
            check_query(text, source=source)
        # the prefixes go on the query's first line, so line numbers stay the user's
        prologue = " ".join(f"PREFIX {p}: <{u}>" for p, u in PREFIXES.items())
        return _result_from_ox(self._query_raw(prologue + " " + text, list(default_graphs)))

    def load_tbox(self) -> None:
        self.update(f"DROP SILENT GRAPH <{TBOX_GRAPH}> ;\nINSERT DATA {{ GRAPH <{TBOX_GRAPH}> {{\n"
                    f"{_tbox_ntriples()}\n}} }}")

    def close(self) -> None:
        pass
