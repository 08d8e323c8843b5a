"""/healthz and /readyz."""

from fastapi import APIRouter, Request
from sqlalchemy import text

from app.api.errors import error_response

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
