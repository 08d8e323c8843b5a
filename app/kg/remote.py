"""RemoteStore: the store interface over a SPARQL 1.1 Protocol and Graph Store Protocol server.

Tested against Oxigraph's server (`oxigraph serve`: /query, /update, /store). Every write is one
SPARQL update request, which Oxigraph's server runs in one transaction; requests stream their
bodies and answers. Oxigraph's server reports an error met while it streams an answer (a query
past `--timeout-s`) by appending the message to a 200 answer, so answers are checked at their
end before they count as complete.
"""

import itertools
import threading
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from urllib.parse import urlsplit, urlunsplit

import httpx
import pyoxigraph as ox

from app.errors import NotFoundError, QueryError, QueryTimeoutError, StoreError, WaitrError
from app.kg.namespace import BASE_IRI, graph_iri
from app.kg.shared_store import (
    SharedStore,
    clear_graph_update,
    graph_node,
    graph_write_update,
    lexical,
)

# SELECT and ASK answer in the first type, CONSTRUCT and DESCRIBE in the second.
QUERY_ACCEPT = "application/sparql-results+json, application/n-triples;q=0.9"
TSV = "text/tab-separated-values"
# What Oxigraph's server appends to an answer when --timeout-s stops the query.
CANCELLED = b"The SPARQL operation has been cancelled"
# Held back at the end of a streamed answer until the stream is known to have ended cleanly.
TAIL_BYTES = 256
# stream_query reads this much (or the whole answer) before the caller sees a byte, so errors
# at the start of an answer still become proper error responses.
PREFETCH_BYTES = 64 * 1024
LINES_PER_CHUNK = 20_000
# How a complete document of each kind ends; other media types are not checked.
DOCUMENT_ENDS = {
    "application/sparql-results+json": (b"}",),
    "application/json": (b"}", b"]"),
    "application/ld+json": (b"}", b"]"),
    "application/sparql-results+xml": (b">",),
    "application/rdf+xml": (b">",),
    "application/n-triples": (b".",),
    "application/n-quads": (b".",),
    "text/turtle": (b".",),
    "application/trig": (b".", b"}"),
    "text/n3": (b".", b"}"),
}


class RemoteTriples:
    """A CONSTRUCT or DESCRIBE result read from a server: an iterator of pyoxigraph Triples."""

    def __init__(self, body: bytes, format: ox.RdfFormat) -> None:
        self._triples = (quad.triple for quad in ox.parse(body, format))

    def __iter__(self) -> "RemoteTriples":
        return self

    def __next__(self) -> ox.Triple:
        return next(self._triples)

    def serialize(self, output=None, format: ox.RdfFormat | None = None) -> bytes | None:
        """The triples written by Oxigraph's serialiser, as QueryTriples.serialize does."""
        return ox.serialize(self._triples, output, format)


class RemoteStore(SharedStore):
    """A SPARQL server as the knowledge-graph store (the interface of EmbeddedStore)."""

    def __init__(
        self,
        url: str,
        *,
        base_iri: str = BASE_IRI,
        query_url: str | None = None,
        update_url: str | None = None,
        gsp_url: str | None = None,
        timeout_s: float = 300.0,
    ) -> None:
        root = url.rstrip("/")
        # Oxigraph server's endpoints unless told otherwise.
        self.query_url = query_url or f"{root}/query"
        self.update_url = update_url or f"{root}/update"
        self.gsp_url = gsp_url or f"{root}/store"
        self.base_iri = base_iri
        self.meta_graph = graph_iri("meta", base=base_iri)
        self.path = None  # nothing on this machine's disk
        self.timeout_s = timeout_s
        self._client = httpx.Client(timeout=httpx.Timeout(timeout_s, connect=10.0))
        self._write_lock = threading.Lock()

    # Reading

    def query(
        self,
        sparql: str,
        *,
        union_default: bool = True,
        default_graph=None,
        named_graphs=None,
    ):
        """Run a SPARQL query on the server; results as pyoxigraph's own types."""
        if union_default and (default_graph or named_graphs):
            raise ValueError("union_default=False is needed with default_graph or named_graphs")
        params = _dataset_params(union_default, default_graph, named_graphs)
        with self._post_query(sparql, params, QUERY_ACCEPT, self.timeout_s) as response:
            with self._reaching(self.query_url, self.timeout_s):
                body = response.read()
        media = _media_type(response)
        _check_end(body[-TAIL_BYTES:], media, self.query_url)
        graph_format = ox.RdfFormat.from_media_type(media)
        if graph_format is not None:
            return RemoteTriples(body, graph_format)
        results_format = ox.QueryResultsFormat.from_media_type(media)
        if results_format is None:
            raise StoreError(f"the SPARQL server at {_safe(self.query_url)} answered in {media}")
        try:
            return ox.parse_query_results(body, results_format)
        except SyntaxError as exc:
            raise StoreError(f"unreadable results from {_safe(self.query_url)}: {exc}") from exc

    def select_lexical(
        self,
        sparql: str,
        *,
        union_default: bool = True,
        default_graph=None,
        named_graphs=None,
    ) -> Iterator[list[str | None]]:
        """A SELECT's rows as lexical forms, for queries that bind only IRIs and numbers.

        The server writes TSV and the rows are split as they arrive, without a Python object
        per term: this is what pathlet extraction reads.
        """
        params = _dataset_params(union_default, default_graph, named_graphs)
        with (
            self._post_query(sparql, params, TSV, self.timeout_s) as response,
            self._reaching(self.query_url, self.timeout_s),
        ):
            lines = _text_lines(response.iter_bytes(), self.query_url)
            header = next(lines, None)
            width = header.count("\t") + 1 if header is not None else 0
            for line in lines:
                cells = line.split("\t")
                if len(cells) != width:
                    raise StoreError(f"a broken TSV row from {_safe(self.query_url)}: {line!r}")
                yield [lexical(cell) for cell in cells]

    @contextmanager
    def stream_query(
        self,
        sparql: str,
        media_type: str,
        *,
        union_default: bool = True,
        default_graphs: list[str] | None = None,
        named_graphs: list[str] | None = None,
        timeout_s: float | None = None,
    ) -> Iterator[tuple[str, Iterator[bytes]]]:
        """The server's answer in media_type as (content type, byte chunks), streamed.

        media_type is sent as the Accept header, so a list ("application/sparql-results+json,
        text/turtle") lets the server pick by query form; the content type says which it took.
        union_default applies when no graphs are named. Errors in the first PREFETCH_BYTES of
        the answer (the server's 4xx: QueryError; past timeout_s or the server's own limit:
        QueryTimeoutError; anything else: StoreError) are raised before a byte is yielded; later
        ones are raised by the iterator. timeout_s bounds the whole answer.
        """
        union = union_default and not default_graphs and not named_graphs
        params = _dataset_params(union, default_graphs, named_graphs)
        seconds = self.timeout_s if timeout_s is None else timeout_s
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        with self._post_query(sparql, params, media_type, seconds, QueryTimeoutError) as response:
            content_type = response.headers.get("content-type", media_type)
            chunks = self._relay(response, _media_type(response), deadline, seconds)
            head, size = [], 0
            for chunk in chunks:
                head.append(chunk)
                size += len(chunk)
                if size >= PREFETCH_BYTES:
                    break
            yield content_type, itertools.chain(head, chunks)

    def graphs(self) -> list[str]:
        """IRIs of every named graph."""
        rows = self.select(
            "SELECT ?g WHERE { GRAPH ?g { } FILTER(isIRI(?g)) }", union_default=False
        )
        return sorted(row["g"] for row in rows)

    def __len__(self) -> int:
        rows = self.select(
            "SELECT (COUNT(*) AS ?n) WHERE { { ?s ?p ?o } UNION { GRAPH ?g { ?s ?p ?o } } }",
            union_default=False,
        )
        return int(rows[0]["n"])

    # Writing

    def _write_within(
        self, body: str | list[bytes], timeout_s: float | None, *, heavy: bool, caller: bool
    ) -> None:
        """Send an update whose caller holds the write lock; past timeout_s, QueryTimeoutError.

        The deadline bounds the wait for the answer only: Oxigraph's server applies
        --timeout-s to queries, and an update goes on when its connection closes, so the
        error says it may still be applied rather than claim it was stopped.
        """
        try:
            self._update(body, caller=caller, seconds=timeout_s)
        except QueryTimeoutError:
            raise QueryTimeoutError(
                f"the update ran past its {timeout_s:g} s deadline; the SPARQL server at "
                f"{_safe(self.update_url)} may still apply it"
            ) from None

    def _replace(
        self, replaced: list[str], lines: dict[str, list[str]], patches: list[str]
    ) -> None:
        """Apply the patches, drop the replaced graphs and write the lines: one update request."""
        self._update(_replace_body(replaced, lines, patches))

    def load_turtle(self, path: Path, graph: str) -> None:
        """Replace a graph with a Turtle file's content (the ontology into tbox)."""
        triples = ox.parse(path.read_bytes(), ox.RdfFormat.TURTLE)
        ntriples = ox.serialize(triples, format=ox.RdfFormat.N_TRIPLES)
        with self._write_lock:
            self._update(graph_write_update(graph, ntriples or b"", replace=True))

    # Graph Store Protocol

    def graph_exists(self, graph: str | None) -> bool:
        """True if the named graph exists (None, the default graph, always does)."""
        with self._request("HEAD", _gsp_target(self.gsp_url, graph)) as response:
            if response.status_code == 404:
                return False
            self._check_status(response, self.gsp_url)
            return True

    def dump_graph(self, graph: str | None, format: ox.RdfFormat) -> bytes:
        """One graph's triples in an RDF format; NotFoundError if it does not exist."""
        headers = {"accept": format.media_type}
        with self._request("GET", _gsp_target(self.gsp_url, graph), headers=headers) as response:
            if response.status_code == 404:
                raise NotFoundError(f"graph {graph} does not exist")
            self._check_status(response, self.gsp_url)
            with self._reaching(self.gsp_url, self.timeout_s):
                body = response.read()
        media = _media_type(response)
        _check_end(body[-TAIL_BYTES:], media, self.gsp_url)
        sent = ox.RdfFormat.from_media_type(media)
        if sent != format:
            # The server chose another format: convert rather than hand over the wrong one.
            body = ox.serialize(ox.parse(body, sent), format=format) if sent else None
            if body is None:
                raise StoreError(f"the graph store at {_safe(self.gsp_url)} answered in {media}")
        return body

    def close(self) -> None:
        """Close the connections to the server."""
        self._client.close()

    # Internals

    def _update(
        self, body: str | Iterable[bytes], *, caller: bool = False, seconds: float | None = None
    ) -> None:
        """One SPARQL update request; caller marks text from outside this module, seconds a
        deadline for the answer (QueryTimeoutError past it; default: the store's timeout)."""
        content = body.encode() if isinstance(body, str) else body
        headers = {"content-type": "application/sparql-update"}
        if seconds is None:
            limit, timeout_error = self.timeout_s, StoreError
        else:
            limit, timeout_error = seconds, QueryTimeoutError
        with self._reaching(self.update_url, limit, timeout_error):
            response = self._client.post(
                self.update_url,
                content=content,
                headers=headers,
                timeout=httpx.Timeout(limit, connect=min(limit, 10.0)),
            )
        if response.status_code >= 400:
            # The service's own updates are never the client's fault: those are StoreErrors.
            raise _refusal(response, self.update_url, blame_query=caller, what="update")

    @contextmanager
    def _post_query(
        self,
        sparql: str,
        params: list[tuple[str, str]],
        accept: str,
        seconds: float,
        timeout_error: type[WaitrError] = StoreError,
    ) -> Iterator[httpx.Response]:
        """A query sent to the server (POST, the query as the body), its answer streamed."""
        request = self._client.build_request(
            "POST",
            self.query_url,
            params=params,
            content=sparql.encode("utf-8"),
            headers={"content-type": "application/sparql-query", "accept": accept},
            timeout=httpx.Timeout(seconds, connect=10.0),
        )
        with self._reaching(self.query_url, seconds, timeout_error):
            response = self._client.send(request, stream=True)
        try:
            if response.status_code >= 400:
                with self._reaching(self.query_url, seconds, timeout_error):
                    response.read()
                raise _refusal(response, self.query_url, blame_query=True, what="query")
            yield response
        finally:
            response.close()

    @contextmanager
    def _request(self, method: str, url: str, **kwargs) -> Iterator[httpx.Response]:
        """One request with its answer streamed, transport failures as StoreErrors."""
        with self._reaching(url, self.timeout_s):
            response = self._client.send(
                self._client.build_request(method, url, **kwargs), stream=True
            )
        try:
            yield response
        finally:
            response.close()

    def _check_status(self, response: httpx.Response, url: str) -> None:
        """Raise the domain error for an error status."""
        if response.status_code >= 400:
            with self._reaching(url, self.timeout_s):
                response.read()
            raise _refusal(response, url, blame_query=False, what="request")

    def _relay(
        self, response: httpx.Response, media: str, deadline: float | None, seconds: float
    ) -> Iterator[bytes]:
        """The answer's bytes, its last TAIL_BYTES held back until the end is checked."""
        pending = b""
        with self._reaching(self.query_url, seconds, QueryTimeoutError):
            for chunk in response.iter_bytes():
                pending += chunk
                if deadline is not None and time.monotonic() > deadline:
                    raise QueryTimeoutError(f"the query ran past its {seconds:g} s deadline")
                if len(pending) > TAIL_BYTES:
                    yield pending[:-TAIL_BYTES]
                    pending = pending[-TAIL_BYTES:]
        _check_end(pending, media, self.query_url)
        if pending:
            yield pending

    @contextmanager
    def _reaching(
        self, url: str, seconds: float, timeout_error: type[WaitrError] = StoreError
    ) -> Iterator[None]:
        """Transport failures as domain errors that name the server."""
        try:
            yield
        except httpx.TimeoutException as exc:
            raise timeout_error(
                f"the SPARQL server at {_safe(url)} did not answer within {seconds:g} s"
            ) from exc
        except httpx.HTTPError as exc:
            raise StoreError(f"cannot reach the SPARQL server at {_safe(url)}: {exc}") from exc


def _dataset_params(union: bool, default_graphs, named_graphs) -> list[tuple[str, str]]:
    """The protocol's dataset parameters (union-default-graph is Oxigraph's own)."""
    params = [("default-graph-uri", g) for g in _iris(default_graphs)]
    params += [("named-graph-uri", g) for g in _iris(named_graphs)]
    if union:
        params.append(("union-default-graph", ""))
    return params


def _iris(graphs) -> list[str]:
    """Graph IRIs from None, one IRI or NamedNode, or a list of them."""
    if graphs is None:
        return []
    if isinstance(graphs, str | ox.NamedNode):
        graphs = [graphs]
    iris = []
    for g in graphs:
        if isinstance(g, ox.NamedNode):
            iris.append(g.value)
        elif isinstance(g, str):
            iris.append(graph_node(g).value)
        else:
            raise ValueError(f"a SPARQL server takes graphs by IRI only, not {g!r}")
    return iris


def _replace_body(
    drops: list[str], lines: dict[str, list[str]], patches: list[str] = ()
) -> Iterator[bytes]:
    """Patches, DROPs and one INSERT DATA of replace_graphs, encoded a slice of lines at a time."""
    yield "".join(f"{patch} ;\n" for patch in patches).encode()
    yield "".join(f"{clear_graph_update(g, g in lines)} ;\n" for g in drops).encode()
    yield b"INSERT DATA {\n"
    for graph, graph_lines in lines.items():
        yield f"GRAPH <{graph}> {{\n".encode()
        for start in range(0, len(graph_lines), LINES_PER_CHUNK):
            yield ("\n".join(graph_lines[start : start + LINES_PER_CHUNK]) + "\n").encode()
        yield b"}\n"
    yield b"}"


def _text_lines(chunks: Iterable[bytes], url: str) -> Iterator[str]:
    """A text answer's lines as they arrive; a last line without its newline is checked."""
    rest = b""
    for chunk in chunks:
        rest += chunk
        cut = rest.rfind(b"\n")
        if cut >= 0:
            yield from rest[:cut].decode("utf-8").splitlines()
            rest = rest[cut + 1 :]
    if rest.rstrip().endswith(CANCELLED):
        raise QueryTimeoutError(f"the query ran past the time limit of {_safe(url)}")
    if rest:
        yield rest.decode("utf-8")


def _check_end(tail: bytes, media: str, url: str) -> None:
    """Raise if an answer ends in an error the server appended instead of a document's end."""
    end = tail.rstrip()
    if end.endswith(CANCELLED):
        raise QueryTimeoutError(f"the query ran past the time limit of {_safe(url)}")
    ends = DOCUMENT_ENDS.get(media)
    if end and ends and not end.endswith(ends):
        message = end[-200:].decode("utf-8", errors="replace")
        raise StoreError(f"the answer from {_safe(url)} broke off: ...{message}")


def _refusal(response: httpx.Response, url: str, *, blame_query: bool, what: str) -> WaitrError:
    """The domain error for a server's error answer, with the server's message."""
    status = response.status_code
    message = " ".join(response.text.split())[:2000] or response.reason_phrase
    lowered = message.lower()
    if status == 504 or "cancelled" in lowered or "timed out" in lowered:
        return QueryTimeoutError(f"the {what} ran past the time limit of {_safe(url)}: {message}")
    if blame_query and status in (400, 406):
        return QueryError(f"the SPARQL server refused the {what}: {message}")
    return StoreError(
        f"the SPARQL server at {_safe(url)} answered {status} to the {what}: {message}"
    )


def _media_type(response: httpx.Response) -> str:
    """The answer's media type without parameters."""
    return response.headers.get("content-type", "").split(";")[0].strip().lower()


def _gsp_target(gsp_url: str, graph: str | None) -> str:
    """The graph store URL of one graph (?graph=IRI) or of the default graph (?default)."""
    joiner = "&" if "?" in gsp_url else "?"
    if graph is None:
        return f"{gsp_url}{joiner}default"
    return str(httpx.URL(gsp_url, params={"graph": graph_node(graph).value}))


def _safe(url: str) -> str:
    """A URL for messages: without user name and password."""
    parts = urlsplit(url)
    if "@" not in parts.netloc:
        return url
    return urlunsplit(parts._replace(netloc=parts.netloc.rsplit("@", 1)[1]))
