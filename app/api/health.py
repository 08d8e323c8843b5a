"""/healthz and /readyz; /metrics for Prometheus."""

from fastapi import APIRouter, Request
from fastapi.responses import PlainTextResponse, Response
from sqlalchemy import text

from app.api.errors import error_response
from app.metrics import CONTENT_TYPE

router = APIRouter(tags=["health"])


@router.get("/healthz")
async def healthz() -> dict:
    """The process is up (answered on the event loop: no thread for a liveness probe)."""
    return {"status": "ok"}


@router.get("/readyz")
def readyz(request: Request):
    """The store and the database answer."""
    state = request.app.state
    try:
        state.store.query("ASK { ?s ?p ?o }")
        with state.engine.connect() as connection:
            connection.execute(text("SELECT 1"))
    except Exception as exc:  # noqa: BLE001 - any failure means not ready
        return error_response(503, "not_ready", f"not ready: {exc}")
    return {"status": "ready", "kg_version": str(state.store.version())}


@router.get(
    "/metrics",
    response_class=PlainTextResponse,
    responses={200: {"description": "the Prometheus text exposition format (version 0.0.4)"}},
)
def metrics(request: Request) -> Response:
    """This process's metrics in the Prometheus text format (each replica serves its own)."""
    # A plain def: the reservations gauge reads the database, off the event loop.
    return Response(request.app.state.metrics.render(), media_type=CONTENT_TYPE)
