"""/graph-store: the SPARQL 1.1 Graph Store HTTP Protocol (indirect graph identification)."""

import pyoxigraph as ox
from fastapi import APIRouter, Request, Response
from fastapi.concurrency import run_in_threadpool

from app.api.errors import error_response
from app.api.negotiation import negotiate
from app.api.schemas import ErrorOut
from app.api.sparql import GRAPH_MEDIA, GRAPH_WRITERS, GRAPHS, VARY
from app.errors import InvalidRequestError, ProtocolError
from app.kg.terms import check_iri

router = APIRouter(tags=["sparql"])

# Request bodies: media type -> parser format. Not text/plain, N-Triples' old name: a page on
# another site can send that without asking first.
READERS = {
    "text/turtle": ox.RdfFormat.TURTLE,
    "application/x-turtle": ox.RdfFormat.TURTLE,
    "application/n-triples": ox.RdfFormat.N_TRIPLES,
    "application/rdf+xml": ox.RdfFormat.RDF_XML,
    "application/ld+json": ox.RdfFormat.JSON_LD,
}
RESPONSES = {
    200: {"description": "the graph (Turtle, N-Triples, RDF/XML or JSON-LD by negotiation)"},
    201: {"description": "the graph was created"},
    204: {"description": "the graph was replaced, merged into or deleted"},
    400: {"model": ErrorOut, "description": "no graph named, or malformed RDF"},
    404: {"model": ErrorOut, "description": "no such graph"},
    406: {"model": ErrorOut, "description": "no acceptable RDF format"},
    415: {"model": ErrorOut, "description": "unsupported RDF media type"},
    503: {"model": ErrorOut, "description": "another write held the store past its wait"},
}


def _graph(request: Request) -> str | None:
    """The graph a request names: ?graph=IRI, or None for ?default."""
    params = request.query_params
    graphs = params.getlist("graph")
    has_default = "default" in params
    if has_default == bool(graphs) or len(graphs) > 1:
        raise ProtocolError("name one graph: ?graph=IRI, or ?default for the default graph")
    if has_default:
        return None
    # A malformed request in this protocol: 400, as for a missing graph parameter.
    return check_iri(graphs[0], "graph", ProtocolError)


def _missing(graph: str | None) -> Response:
    return error_response(404, "not_found", f"no graph {graph} in the store")


async def _read(request: Request, head: bool) -> Response:
    store = request.app.state.store
    graph = _graph(request)
    fmt = negotiate(request.headers.get("accept", ""), GRAPHS)
    if fmt is None:
        return error_response(406, "not_acceptable", "no RDF format matches", headers=VARY)
    if graph is not None and not await run_in_threadpool(store.graph_exists, graph):
        return _missing(graph)
    body = await run_in_threadpool(store.dump_graph, graph, GRAPH_WRITERS[fmt])
    headers = {**VARY, "Content-Length": str(len(body))}
    return Response(b"" if head else body, media_type=GRAPH_MEDIA[fmt], headers=headers)


@router.get("/graph-store", responses=RESPONSES)
async def graph_get(request: Request):
    """A named graph (?graph=IRI) or the default graph (?default) as RDF."""
    return await _read(request, head=False)


@router.head("/graph-store", responses=RESPONSES)
async def graph_head(request: Request):
    """As GET, without the body."""
    return await _read(request, head=True)


async def _write(request: Request, merge: bool) -> Response:
    store = request.app.state.store
    graph = _graph(request)
    media = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if media not in READERS:
        return error_response(
            415,
            "unsupported_media_type",
            f"unsupported RDF media type {media or '(none)'!r}; send one of " + ", ".join(READERS),
        )
    data = await request.body()
    write = store.post_graph if merge else store.put_graph
    settings = request.app.state.settings
    wait_s, timeout_s = settings.store_lock_wait_s, settings.sparql_timeout_s
    try:
        created = await run_in_threadpool(write, graph, data, READERS[media], wait_s, timeout_s)
    except InvalidRequestError as exc:
        # Malformed RDF is a bad request in this protocol (nothing was written).
        return error_response(400, "bad_request", exc.message)
    return Response(status_code=201 if created else 204)


@router.put("/graph-store", responses=RESPONSES)
async def graph_put(request: Request):
    """Replace a graph with the request's RDF (201 when it did not exist)."""
    return await _write(request, merge=False)


@router.post("/graph-store", responses=RESPONSES)
async def graph_post(request: Request):
    """Merge the request's RDF into a graph (201 when it did not exist)."""
    return await _write(request, merge=True)


@router.delete("/graph-store", responses=RESPONSES)
async def graph_delete(request: Request):
    """Remove a graph (404 when there is none)."""
    graph = _graph(request)
    wait_s = request.app.state.settings.store_lock_wait_s
    if not await run_in_threadpool(request.app.state.store.delete_graph, graph, wait_s):
        return _missing(graph)
    return Response(status_code=204)
