"""/sparql: SPARQL 1.1 queries by GET and POST, results by Oxigraph's writers."""

from fastapi import APIRouter, Request, Response
from fastapi.concurrency import run_in_threadpool

from app.api.deps import StoreDep
from app.api.errors import error_response
from app.api.schemas import ErrorOut
from app.errors import QueryError
from app.kg.queries import inspect_query
from app.kg.results import GRAPH_FORMATS, RESULT_FORMATS, is_graph_result, serialize

router = APIRouter(tags=["sparql"])

BY_MEDIA = {media: name for name, (_, media) in RESULT_FORMATS.items()}
BY_MEDIA.update({media: name for name, (_, media) in GRAPH_FORMATS.items()})
BY_MEDIA["application/json"] = "json"
FORMAT_ALIASES = {"ttl": "turtle", "nt": "ntriples", "rdfxml": "xml", "json-ld": "jsonld"}


def _accepted(accept: str) -> list[str]:
    """Media types of an Accept header, best first (q-values honoured)."""
    ranked = []
    for position, part in enumerate(accept.split(",")):
        fields = [f.strip() for f in part.split(";")]
        q = 1.0
        for f in fields[1:]:
            if f.startswith("q="):
                try:
                    q = float(f[2:])
                except ValueError:
                    q = 0.0
        if fields[0] and q > 0:
            ranked.append((-q, position, fields[0].lower()))
    return [media for _, _, media in sorted(ranked)]


def _choose(accept: str, graph: bool, explicit: str | None) -> str | None:
    """The output format: an explicit format= wins, then the Accept header, then JSON/Turtle."""
    if explicit:
        return FORMAT_ALIASES.get(explicit.lower(), explicit.lower())
    table = GRAPH_FORMATS if graph else RESULT_FORMATS
    for media in _accepted(accept or "*/*"):
        if media in ("*/*", "application/*", "text/*"):
            return "turtle" if graph else "json"
        name = BY_MEDIA.get(media)
        if name in table and table[name][1] == media or (media == "application/json" and not graph):
            return name
    return None


def _execute(store, query: str, accept: str, fmt: str | None) -> tuple[bytes, str] | None:
    """Check, run and serialise one query in a worker thread."""
    names_graphs, uses_service = inspect_query(query)
    if uses_service:
        # Federated queries would make this server fetch any URL an anonymous caller names.
        raise QueryError("SERVICE (federated query) is not allowed on this endpoint")
    # The union of all graphs is the default graph unless the query names its own dataset.
    return _run(store, query, not names_graphs, accept, fmt)


def _run(store, query: str, union: bool, accept: str, fmt: str | None):
    """Run and serialise in a frame of its own, so Oxigraph's results die on this thread."""
    # The query parser's cached exceptions keep the caller's frame alive until the garbage
    # collector runs, on whatever thread; Oxigraph's results must not live in that frame.
    results = store.query(query, union_default=union)
    chosen = _choose(accept, is_graph_result(results), fmt)
    if chosen is None:
        return None
    try:
        # Oxigraph evaluates lazily: errors of evaluation surface while serialising.
        return serialize(results, chosen)
    except (OSError, RuntimeError, ValueError) as exc:
        message = f"the query failed while running: {exc}"
    del results
    raise QueryError(message)


async def _answer(store, query: str | None, request: Request, fmt: str | None) -> Response:
    """Run one query in a worker thread and answer with its serialised results."""
    if not query:
        return error_response(400, "query_error", "missing the 'query' parameter")
    accept = request.headers.get("accept", "")
    answer = await run_in_threadpool(_execute, store, query, accept, fmt)
    if answer is None:
        return error_response(406, "not_acceptable", "no result format matches the Accept header")
    body, media = answer
    return Response(body, media_type=media, headers={"Vary": "Accept"})


RESPONSES = {
    200: {"description": "query results (SPARQL JSON, XML, CSV, TSV; Turtle etc. for graphs)"},
    400: {"model": ErrorOut, "description": "missing or malformed query"},
    406: {"model": ErrorOut, "description": "no acceptable result format"},
    415: {"model": ErrorOut, "description": "unsupported request media type"},
}


@router.get("/sparql", responses=RESPONSES)
async def sparql_get(
    request: Request, store: StoreDep, query: str | None = None, format: str | None = None
):
    """A SPARQL query in the query string; the default graph is the union of all graphs."""
    return await _answer(store, query, request, format)


@router.post("/sparql", responses=RESPONSES)
async def sparql_post(request: Request, store: StoreDep):
    """A SPARQL query, form-encoded or sent directly as application/sparql-query."""
    media = request.headers.get("content-type", "").split(";")[0].strip().lower()
    fmt = request.query_params.get("format")
    if media == "application/sparql-query":
        try:
            text = (await request.body()).decode("utf-8")
        except UnicodeDecodeError:
            return error_response(400, "query_error", "the query is not valid UTF-8")
        return await _answer(store, text, request, fmt)
    if media == "application/x-www-form-urlencoded":
        form = await request.form()
        query = form.get("query")
        return await _answer(store, query, request, fmt or form.get("format"))
    return error_response(
        415,
        "unsupported_media_type",
        "send application/sparql-query or application/x-www-form-urlencoded",
    )
