"""A light lexical look at SPARQL text: the query form, dataset clauses, SERVICE, USING.

Oxigraph parses every query and update for real; this only finds what the protocol layer must
know before running one (which result formats fit, whether the text names its own dataset,
where `using-graph-uri` goes), without the cost of a full parser on every request. Strings,
IRIs and comments are skipped, so a keyword inside them never counts.
"""

import re
from dataclasses import dataclass

from app.errors import QueryError
from app.kg.terms import check_iri

# Longest alternatives first: long strings before short ones.
_TOKEN = re.compile(
    r"""
    (?P<space>\s+)
  | (?P<comment>\#[^\n]*)
  | (?P<string>\"\"\"(?:[^"\\]|\\.|"(?!""))*\"\"\"|'''(?:[^'\\]|\\.|'(?!''))*'''
              |"(?:[^"\\\n]|\\.)*"|'(?:[^'\\\n]|\\.)*')
  | (?P<iri><[^<>"{}|^`\\\x00-\x20]*>)
  | (?P<var>[?$][\w\u00b7\u0300-\u036f\u203f-\u2040]+)
  | (?P<pname>[A-Za-z_\u00c0-\uffff][\w.\-\u00b7\u00c0-\uffff]*:[\w.\-:%\\\u00b7\u00c0-\uffff]*
              |:[\w.\-:%\\\u00b7\u00c0-\uffff]*|_:[\w.\-]+)
  | (?P<word>[A-Za-z_]\w*)
  | (?P<open>\{) | (?P<close>\}) | (?P<semicolon>;)
  | (?P<other>.)
    """,
    re.VERBOSE | re.DOTALL,
)
QUERY_FORMS = ("SELECT", "ASK", "CONSTRUCT", "DESCRIBE")


@dataclass(frozen=True)
class Token:
    """One lexical token: its kind, text, start offset and brace depth."""

    kind: str
    text: str
    start: int
    depth: int

    @property
    def keyword(self) -> str | None:
        """The upper-cased word, for bare words only (not prefixed names or variables)."""
        return self.text.upper() if self.kind == "word" else None


def tokens(text: str) -> list[Token]:
    """The significant tokens (no spaces or comments), each with its brace depth."""
    out, depth = [], 0
    for match in _TOKEN.finditer(text):
        kind = match.lastgroup
        if kind in ("space", "comment"):
            continue
        if kind == "close":
            depth -= 1
        out.append(Token(kind, match.group(), match.start(), depth))
        if kind == "open":
            depth += 1
    return out


@dataclass(frozen=True)
class QueryShape:
    """What the protocol layer needs to know about a query before running it."""

    form: str  # SELECT, ASK, CONSTRUCT or DESCRIBE
    names_dataset: bool  # FROM or FROM NAMED
    uses_service: bool

    @property
    def is_graph(self) -> bool:
        """True when the result is RDF (CONSTRUCT, DESCRIBE) rather than solutions."""
        return self.form in ("CONSTRUCT", "DESCRIBE")


def _scan(text: str) -> tuple[str | None, bool, bool]:
    """One pass over a request's text: (its first keyword after the prologue, FROM, SERVICE).

    Every analyst query goes through this, so it makes no Token objects.
    """
    first, names_dataset, uses_service, depth = None, False, False, 0
    prologue = True
    for match in _TOKEN.finditer(text):
        kind = match.lastgroup
        if kind in ("space", "comment"):
            continue
        if kind == "word":
            word = match.group().upper()
            if prologue and word not in ("PREFIX", "BASE"):
                first, prologue = word, False
            if word == "FROM" and depth == 0:
                names_dataset = True
            elif word == "SERVICE":
                uses_service = True
        elif prologue and kind not in ("iri", "pname"):
            # Anything else before the first keyword (a brace, a variable): not a query.
            prologue = False
        if kind == "open":
            depth += 1
        elif kind == "close":
            depth -= 1
    return first, names_dataset, uses_service


def fetching_keyword(update: str) -> str | None:
    """LOAD or SERVICE if an update uses one (each makes the store fetch a URL), else None."""
    for match in _TOKEN.finditer(update):
        if match.lastgroup == "word" and match.group().upper() in ("LOAD", "SERVICE"):
            return match.group().upper()
    return None


def matches_patterns(update: str) -> bool:
    """Whether an update has a WHERE (DELETE WHERE, DELETE/INSERT ... WHERE): work that grows
    with what its patterns match, unlike data and graph operations, which grow with their text
    or one graph."""
    return any(
        match.lastgroup == "word" and match.group().upper() == "WHERE"
        for match in _TOKEN.finditer(update)
    )


def query_shape(text: str) -> QueryShape:
    """The form of a query, whether it names its dataset and whether it uses SERVICE."""
    first, names_dataset, uses_service = _scan(text)
    if first not in QUERY_FORMS:
        if first is not None:
            raise QueryError(
                "the text reads as an update, not a query: send updates by POST, as the "
                "'update' form parameter or as application/sparql-update"
            )
        raise QueryError("SPARQL syntax error: expected SELECT, ASK, CONSTRUCT or DESCRIBE")
    return QueryShape(form=first, names_dataset=names_dataset, uses_service=uses_service)


def without_trailing_semicolon(text: str) -> str:
    """The update with a final ';' removed, so further operations can follow it."""
    toks = tokens(text)
    if toks and toks[-1].kind == "semicolon":
        cut = toks[-1].start
        return text[:cut] + text[cut + 1 :]
    return text


def with_using(text: str, using: list[str], using_named: list[str]) -> str:
    """The update with USING / USING NAMED clauses before each operation's WHERE.

    The SPARQL 1.1 Protocol's using-graph-uri and using-named-graph-uri parameters mean exactly
    these clauses. An update that already has USING, USING NAMED or WITH is refused, as the
    protocol says; so is DELETE WHERE, whose short form cannot take USING.
    """
    if not using and not using_named:
        return text
    toks = tokens(text)
    clauses = " ".join(
        [f"USING {_graph_term(g, 'using-graph-uri')}" for g in using]
        + [f"USING NAMED {_graph_term(g, 'using-named-graph-uri')}" for g in using_named]
    )
    inserts = []
    for i, t in enumerate(toks):
        if t.depth != 0:
            continue
        if t.keyword in ("USING", "WITH"):
            raise QueryError(
                "using-graph-uri / using-named-graph-uri cannot be combined with USING or "
                "WITH in the update"
            )
        if t.keyword == "WHERE":
            before = toks[i - 1] if i else None
            if before is not None and before.keyword == "DELETE":
                raise QueryError(
                    "using-graph-uri cannot apply to DELETE WHERE { ... }; "
                    "write DELETE { ... } WHERE { ... }"
                )
            inserts.append(t.start)
    for start in reversed(inserts):
        text = text[:start] + clauses + " " + text[start:]
    return text


def _graph_term(graph: str, parameter: str) -> str:
    """A graph IRI from a protocol parameter as a SPARQL term; QueryError if it is not one."""
    return f"<{check_iri(graph, parameter, QueryError)}>"
