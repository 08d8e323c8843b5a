"""/sparql: the SPARQL 1.1 Protocol (query and update), formats by negotiation, limits.

Queries run in the analyst engine (app.kg.analyst: worker processes on a store snapshot, with a
deadline and a row limit); updates run on the store itself, those with patterns rehearsed first
under the same deadline (app.kg.rehearsal). A bare GET answers the service
description, or the YASGUI page for browsers.
"""

import math
import os
import time
from dataclasses import dataclass, field

import pyoxigraph as ox
from fastapi import APIRouter, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse, HTMLResponse
from starlette.background import BackgroundTask
from starlette.exceptions import HTTPException

from app.api.errors import domain_error, error_response, http_error
from app.api.middleware import ROUTE_SCOPE_KEY
from app.api.negotiation import negotiate
from app.api.schemas import ErrorOut
from app.api.security import authorize_async, caller_of, check_role
from app.api.sparql_page import yasgui_page
from app.errors import QueryError, TooLargeError, WaitrError
from app.kg.analyst import QueryJob
from app.kg.service_description import describe
from app.kg.sparql_text import fetching_keyword, query_shape, with_using
from app.kg.terms import check_iri

router = APIRouter(tags=["sparql"])

SOLUTIONS = [
    ("application/sparql-results+json", "json"),
    ("application/json", "json"),
    ("application/sparql-results+xml", "xml"),
    ("application/xml", "xml"),
    ("text/xml", "xml"),
    ("text/csv", "csv"),
    ("text/tab-separated-values", "tsv"),
]
GRAPHS = [
    ("text/turtle", "turtle"),
    ("application/x-turtle", "turtle"),
    ("application/n-triples", "ntriples"),
    ("text/plain", "ntriples"),
    ("application/rdf+xml", "xml"),
    ("application/ld+json", "jsonld"),
    ("application/json", "jsonld"),
]
SOLUTION_MEDIA = {
    "json": "application/sparql-results+json",
    "xml": "application/sparql-results+xml",
    "csv": "text/csv; charset=utf-8",
    "tsv": "text/tab-separated-values; charset=utf-8",
}
GRAPH_MEDIA = {
    "turtle": "text/turtle; charset=utf-8",
    "ntriples": "application/n-triples",
    "xml": "application/rdf+xml",
    "jsonld": "application/ld+json",
}
GRAPH_WRITERS = {
    "turtle": ox.RdfFormat.TURTLE,
    "ntriples": ox.RdfFormat.N_TRIPLES,
    "xml": ox.RdfFormat.RDF_XML,
    "jsonld": ox.RdfFormat.JSON_LD,
}
# format= names (and aliases) for each kind of result.
SOLUTION_NAMES = {"json": "json", "xml": "xml", "csv": "csv", "tsv": "tsv"}
GRAPH_NAMES = {
    "turtle": "turtle",
    "ttl": "turtle",
    "ntriples": "ntriples",
    "nt": "ntriples",
    "xml": "xml",
    "rdfxml": "xml",
    "rdf": "xml",
    "jsonld": "jsonld",
    "json-ld": "jsonld",
    "json": "jsonld",
}
QUERY_MEDIA = "application/sparql-query"
UPDATE_MEDIA = "application/sparql-update"
FORM_MEDIA = "application/x-www-form-urlencoded"
LIST_PARAMS = ("default-graph-uri", "named-graph-uri", "using-graph-uri", "using-named-graph-uri")
VARY = {"Vary": "Accept"}


@dataclass
class Params:
    """The protocol parameters of one request, from the URL and a form body."""

    query: str | None = None
    update: str | None = None
    formats: list[str] = field(default_factory=list)
    timeout: str | None = None
    lists: dict[str, list[str]] = field(default_factory=dict)


def _collect(url_items: list[tuple[str, str]], body_items: list[tuple[str, str]]) -> Params:
    """Merge URL and body parameters; QueryError for repeats and conflicting datasets."""
    params = Params()
    # Some clients (SPARQLWrapper) send format= twice, as a name and as a media type.
    params.formats = list(dict.fromkeys(v for k, v in url_items + body_items if k == "format"))
    for name in ("query", "update", "timeout"):
        values = [v for k, v in url_items + body_items if k == name]
        if len(values) > 1:
            raise QueryError(f"the {name!r} parameter is given {len(values)} times; give it once")
        setattr(params, name, values[0] if values else None)
    for name in LIST_PARAMS:
        in_url = [v for k, v in url_items if k == name]
        in_body = [v for k, v in body_items if k == name]
        if in_url and in_body and set(in_url) != set(in_body):
            raise QueryError(
                f"{name} is given in the URL and in the body with different graphs; give it once"
            )
        params.lists[name] = in_body or in_url
    # Checked here, for every request: the engines take these as given.
    for name in ("default-graph-uri", "named-graph-uri"):
        for graph in params.lists[name]:
            check_iri(graph, name, QueryError)
    return params


def _timeout(request: Request, params: Params) -> float:
    """The request's deadline in seconds: the server's, or lower if the request asks."""
    limit = request.app.state.settings.sparql_timeout_s
    if params.timeout is None or params.timeout == "":
        return limit
    try:
        asked = float(params.timeout)
    except ValueError:
        asked = math.nan
    if not math.isfinite(asked) or asked <= 0:
        raise QueryError(f"timeout must be a positive number of seconds, got {params.timeout!r}")
    return min(asked, limit)


def _named_format(value: str, graph: bool) -> str | None:
    """The format a format= value names (a name or a media type), or QueryError."""
    wanted = value.strip().lower()
    offers = GRAPHS if graph else SOLUTIONS
    if "/" in wanted:
        return negotiate(wanted, offers)
    names = GRAPH_NAMES if graph else SOLUTION_NAMES
    if wanted not in names:
        kinds = "CONSTRUCT/DESCRIBE" if graph else "SELECT/ASK"
        raise QueryError(
            f"format {value!r} does not fit a {kinds} result; "
            f"use one of {', '.join(sorted(set(names)))}"
        )
    return names[wanted]


def _choose_format(request: Request, params: Params, graph: bool) -> str | None:
    """The result format: format= (names or media types) first, then the Accept header."""
    if params.formats:
        chosen = {_named_format(v, graph) for v in params.formats}
        if len(chosen) > 1:
            raise QueryError(f"format= names different formats: {', '.join(params.formats)}")
        return chosen.pop()
    return negotiate(request.headers.get("accept", ""), GRAPHS if graph else SOLUTIONS)


async def _query(request: Request, params: Params) -> Response:
    """Run one query through the analyst engine and answer with its results."""
    text = params.query
    _check_length(request, text, "query")
    shape = query_shape(text)
    if shape.uses_service:
        # Federated queries would make this server fetch any URL an anonymous caller names.
        raise QueryError("SERVICE (federated query) is not allowed on this endpoint")
    fmt = _choose_format(request, params, shape.is_graph)
    if fmt is None:
        kinds = "RDF" if shape.is_graph else "SPARQL results"
        return error_response(
            406,
            "not_acceptable",
            f"no {kinds} format matches the Accept header "
            f"{request.headers.get('accept', '')!r}; offered: "
            + ", ".join(m for m, _ in (GRAPHS if shape.is_graph else SOLUTIONS)),
            headers=VARY,
        )
    settings = request.app.state.settings
    default, named = params.lists["default-graph-uri"], params.lists["named-graph-uri"]
    protocol_dataset = bool(default or named)
    job = QueryJob(
        query=text,
        format=fmt,
        form=shape.form,
        # The union of all graphs is the default graph unless the request or the query names
        # a dataset; the protocol's dataset wins over the query's FROM, as the spec says.
        union=not (protocol_dataset or shape.names_dataset),
        default_graphs=default if protocol_dataset else None,
        named_graphs=named if protocol_dataset else None,
        timeout_s=_timeout(request, params),
        max_rows=settings.sparql_max_rows,
    )
    answer = await _measured(request, job.form.lower(), request.app.state.analyst.run(job))
    media = (GRAPH_MEDIA if shape.is_graph else SOLUTION_MEDIA)[fmt]
    headers = {**VARY, "X-Result-Rows": str(answer.rows)}
    if answer.body is not None:
        return Response(answer.body, media_type=media, headers=headers)
    return FileResponse(
        answer.path,
        media_type=media,
        headers=headers,
        background=BackgroundTask(os.unlink, answer.path),
    )


async def _update(request: Request, params: Params) -> Response:
    """Run one update on the store (one transaction) within its deadline and answer 204."""
    check_role(caller_of(request), "admin", "a SPARQL update")
    _check_length(request, params.update, "update")
    fetching = fetching_keyword(params.update)
    if fetching is not None:
        # The store would fetch whatever URL the update names, from inside the network.
        raise QueryError(
            f"{fetching} is not allowed in updates on this endpoint: it would make the server "
            "fetch a URL; send the data to /graph-store instead"
        )
    text = with_using(
        params.update,
        params.lists["using-graph-uri"],
        params.lists["using-named-graph-uri"],
    )
    wait_s = request.app.state.settings.store_lock_wait_s
    store = request.app.state.store
    timeout_s = _timeout(request, params)
    await _measured(request, "update", run_in_threadpool(store.update, text, wait_s, timeout_s))
    return Response(status_code=204)


async def _measured(request: Request, kind: str, work):
    """Await a query's or update's work in its engine, counted and timed in the metrics."""
    started = time.perf_counter()
    outcome = "cancelled"  # the client hung up, and the work with it
    try:
        result = await work
        outcome = "ok"
        return result
    except WaitrError as exc:
        outcome = exc.code
        raise
    except Exception:
        outcome = "error"
        raise
    finally:
        request.app.state.metrics.sparql_finished(
            kind=kind, outcome=outcome, seconds=time.perf_counter() - started
        )


def _check_length(request: Request, text: str, what: str) -> None:
    """Refuse (413) a query or update text over the configured length."""
    limit = request.app.state.settings.sparql_max_query_chars
    if len(text) > limit:
        raise TooLargeError(
            f"the {what} is {len(text)} characters, over this endpoint's {limit} "
            "(WAITR_SPARQL_MAX_QUERY_CHARS); load data through /graph-store instead"
        )


def _wants_page(request: Request) -> bool:
    """True for a browser's GET of the bare endpoint: it gets the YASGUI page."""
    if "query" in request.query_params or "update" in request.query_params:
        return False
    accept = request.headers.get("accept", "")
    offers = [("text/html", "html"), *[o for o in GRAPHS if o[0] != "text/plain"]]
    # Browsers list text/html first and */* last: HTML only when asked for by name.
    return "text/html" in accept.lower() and negotiate(accept, offers) == "html"


def _page(request: Request) -> Response:
    """The YASGUI page: public, for its queries carry the key themselves."""
    settings = request.app.state.settings
    page = yasgui_page(
        str(request.url_for("sparql_get")),
        timeout_s=settings.sparql_timeout_s,
        max_rows=settings.sparql_max_rows,
    )
    return HTMLResponse(page, headers=VARY)


async def _description(request: Request) -> Response:
    """The service description, in an RDF format by negotiation."""
    accept = request.headers.get("accept", "")
    fmt = negotiate(accept, GRAPHS)
    if fmt is None:
        return error_response(406, "not_acceptable", "no RDF format matches", headers=VARY)
    settings = request.app.state.settings
    graphs = await run_in_threadpool(request.app.state.store.graphs)
    triples = describe(
        str(request.url_for("sparql_get")),
        graphs,
        timeout_s=settings.sparql_timeout_s,
        max_rows=settings.sparql_max_rows,
        updates=True,
    )
    body = ox.serialize(triples, format=GRAPH_WRITERS[fmt])
    return Response(body, media_type=GRAPH_MEDIA[fmt], headers=VARY)


RESPONSES = {
    200: {"description": "query results (SPARQL JSON, XML, CSV, TSV; Turtle etc. for graphs)"},
    204: {"description": "the update was applied"},
    400: {"model": ErrorOut, "description": "malformed query or parameters, too many rows"},
    405: {"model": ErrorOut, "description": "update sent by GET"},
    406: {"model": ErrorOut, "description": "no acceptable result format"},
    415: {"model": ErrorOut, "description": "unsupported request media type"},
    503: {"model": ErrorOut, "description": "timed out, or every query slot busy"},
}


@router.get("/sparql", responses=RESPONSES, name="sparql_get")
async def sparql_get(request: Request):
    """A query in the URL; no query: the service description (or YASGUI for browsers)."""
    if _wants_page(request):
        return _page(request)
    # Strangers get nothing else, not even a parse of their parameters.
    await authorize_async(request, "analyst", "a SPARQL request")
    params = _collect(list(request.query_params.multi_items()), [])
    if params.update is not None:
        return error_response(
            405,
            "method_not_allowed",
            "updates must be sent by POST (form-encoded 'update' or application/sparql-update)",
            headers={"Allow": "GET, POST"},
        )
    if params.query is None:
        _timeout(request, params)  # a malformed timeout is refused even here
        return await _description(request)
    return await _query(request, params)


@router.post("/sparql", responses=RESPONSES)
async def sparql_post(request: Request):
    """A query or update, form-encoded or sent directly (application/sparql-query|update)."""
    # Before the body is read: strangers get nothing, not even a parse. Updates need admin.
    await authorize_async(request, "analyst", "a SPARQL request")
    media = request.headers.get("content-type", "").split(";")[0].strip().lower()
    url_items = list(request.query_params.multi_items())
    if media in (QUERY_MEDIA, UPDATE_MEDIA):
        try:
            text = (await request.body()).decode("utf-8")
        except UnicodeDecodeError:
            return error_response(400, "query_error", "the request body is not valid UTF-8")
        if any(k in ("query", "update") for k, _ in url_items):
            raise QueryError("the body holds the request: do not also give 'query' or 'update'")
        params = _collect(url_items, [])
        if media == QUERY_MEDIA:
            params.query = text
            return await _query(request, params)
        params.update = text
        return await _update(request, params)
    if media == FORM_MEDIA:
        form = await request.form()
        params = _collect(url_items, [(k, v) for k, v in form.multi_items() if isinstance(v, str)])
        if params.query is not None and params.update is not None:
            raise QueryError("give either 'query' or 'update', not both")
        if params.query is not None:
            return await _query(request, params)
        if params.update is not None:
            return await _update(request, params)
        raise QueryError("missing the 'query' or 'update' parameter")
    return error_response(
        415,
        "unsupported_media_type",
        f"unsupported request media type {media or '(none)'!r}: send {QUERY_MEDIA}, "
        f"{UPDATE_MEDIA} or {FORM_MEDIA}",
    )


class SparqlLane:
    """ASGI middleware that serves /sparql itself, ahead of FastAPI's routing.

    FastAPI's per-request machinery (routing, dependency solving, its exception middleware)
    costs about 0.13 ms here, a quarter of a whole lookup on `oxigraph serve`, so analysts'
    queries skip it. The routes above stay registered: they document /sparql in the OpenAPI
    schema, and the lane calls them, so both ways share every line of the protocol.
    """

    def __init__(self, app) -> None:
        self.app = app

    async def __call__(self, scope, receive, send) -> None:
        """Answer /sparql; pass everything else on."""
        if scope["type"] != "http" or scope["path"] != "/sparql":
            await self.app(scope, receive, send)
            return
        scope[ROUTE_SCOPE_KEY] = "/sparql"  # routing, which would name it, is skipped
        request = Request(scope, receive)
        try:
            if request.method == "GET":
                response = await sparql_get(request)
            elif request.method == "POST":
                response = await sparql_post(request)
            else:
                response = error_response(
                    405,
                    "method_not_allowed",
                    f"{request.method} is not allowed on /sparql: use GET or POST",
                    headers={"Allow": "GET, POST"},
                )
        except WaitrError as exc:
            response = domain_error(exc)
        except HTTPException as exc:
            # Starlette's own refusals, such as a form over its size or field limits.
            response = http_error(exc)
        await response(scope, receive, send)
