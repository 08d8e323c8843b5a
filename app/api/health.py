"""/healthz and /readyz; /metrics for Prometheus."""

import logging

from fastapi import APIRouter, Request
from fastapi.responses import PlainTextResponse, Response
from sqlalchemy import text

from app.api.errors import error_response
from app.metrics import CONTENT_TYPE

router = APIRouter(tags=["health"])
log = logging.getLogger("waitr")


@router.get("/healthz")
async def healthz() -> dict:
    """The process is up (answered on the event loop: no thread for a liveness probe)."""
    return {"status": "ok"}


@router.get("/readyz")
def readyz(request: Request):
    """The store and the database answer, the database as a plan would use it, and (with
    WAITR_WARM_INPUTS) the first preparation of the planner's inputs has ended.

    A caller without a key learns which dependency is down; an admin's key also gets the
    cause, which is always in the log.
    """
    state = request.app.state
    checks = {
        "store": lambda: state.store.query("ASK { ?s ?p ?o }"),
        # The tables a plan writes, through the engine plans use: ready means plans work.
        "database": lambda: _read_tables(state.engine),
    }
    causes = {}
    for name, check in checks.items():
        try:
            check()
        except Exception as exc:  # noqa: BLE001 - any failure means not ready
            causes[name] = " ".join(str(exc).split())[:500]
            log.warning("not ready: the %s failed: %s", name, causes[name])
    warmer = state.warmer
    if not causes and state.settings.warm_inputs and not warmer.prepared_once:
        # The first plan would read the pathlet itself: a replica is ready once it need not.
        return error_response(
            503,
            "not_ready",
            "not ready: the planner inputs are being prepared",
            {"planner_inputs": warmer.status()},
        )
    if not causes:
        return {
            "status": "ready",
            "kg_version": str(state.store.version()),
            "planner_inputs": warmer.status(),
        }
    details: dict = {name: "unavailable" if name in causes else "ok" for name in checks}
    if _is_admin(request):
        details["causes"] = causes
    down = " and the ".join(causes)
    verb = "is" if len(causes) == 1 else "are"
    return error_response(503, "not_ready", f"not ready: the {down} {verb} unavailable", details)


def _read_tables(engine) -> None:
    with engine.connect() as connection:
        connection.execute(text("SELECT 1 FROM plan LIMIT 1"))
        connection.execute(text("SELECT 1 FROM reservation LIMIT 1"))


def _is_admin(request: Request) -> bool:
    """Whether the request carries an admin's key the service already knows (no lookup: the
    database may be the one that is down)."""
    header = request.headers.get("authorization")
    if header is None:
        return False
    try:
        caller = request.app.state.keys.cached(header)
    except Exception:  # noqa: BLE001 - an unknown or malformed key is no admin
        return False
    return caller is not None and caller.may("admin")


@router.get(
    "/metrics",
    response_class=PlainTextResponse,
    responses={200: {"description": "the Prometheus text exposition format (version 0.0.4)"}},
)
def metrics(request: Request) -> Response:
    """This process's metrics in the Prometheus text format (each replica serves its own)."""
    # A plain def: the reservations gauge reads the database, off the event loop.
    return Response(request.app.state.metrics.render(), media_type=CONTENT_TYPE)
