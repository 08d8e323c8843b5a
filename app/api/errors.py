"""Domain errors and framework errors as HTTP statuses with one JSON error body."""

import logging

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy import exc as sa_exc
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

from app import errors

log = logging.getLogger("waitr.http")

STATUS = {
    errors.InvalidSourceError: 422,
    errors.InvalidRequestError: 422,
    errors.NoDataError: 409,
    errors.NotFoundError: 404,
    errors.ReservationConflictError: 409,
    errors.NoFeasiblePlanError: 409,
    errors.QueryError: 400,
    errors.StoreError: 503,
    errors.QueryTimeoutError: 503,
    errors.BusyError: 503,
    errors.TooManyRowsError: 400,
    errors.ProtocolError: 400,
    errors.UnauthorizedError: 401,
    errors.ForbiddenError: 403,
    errors.TooLargeError: 413,
}
# RFC 6750: a 401 names the scheme the client should use.
# How long a client told to come back (503) should wait.
RETRY_AFTER_S = 5
HEADERS = {
    errors.UnauthorizedError: {"WWW-Authenticate": 'Bearer realm="waitr"'},
    # Every "busy" is over soon: a plan's turn, a query slot, the store's write lock.
    errors.BusyError: {"Retry-After": str(RETRY_AFTER_S)},
}


# SQLSTATEs of PostgreSQL that mean "not now": a lock not granted within its wait, the server
# shutting down or starting, too many connections; class 08 is a lost connection.
_PG_NOT_NOW = {"55P03", "57P01", "57P02", "57P03", "53300"}
# SQLite's own "not now": another writer kept the lock past the wait, the file went away.
_SQLITE_NOT_NOW = ("database is locked", "unable to open database file", "disk i/o error")


def database_is_down(exc: BaseException) -> bool:
    """Whether a database error means the database cannot answer now (no server, a dropped
    connection, a lock held past its wait, a full pool), rather than a fault of ours."""
    if isinstance(exc, sa_exc.TimeoutError):
        return True  # no pooled connection came free in time
    if not isinstance(exc, sa_exc.DBAPIError):
        return False
    if exc.connection_invalidated:
        return True
    sqlstate = getattr(exc.orig, "sqlstate", None)
    if sqlstate is not None:
        return sqlstate in _PG_NOT_NOW or sqlstate.startswith("08")
    if isinstance(exc, sa_exc.OperationalError):
        text = str(exc.orig).lower()
        # psycopg's failures to connect carry no SQLSTATE: the server never answered.
        return any(t in text for t in _SQLITE_NOT_NOW) or "connection" in text
    return isinstance(exc, sa_exc.InterfaceError)


def database_unavailable(exc: Exception):
    """The 503 for a database that cannot answer now; the driver's text goes to the log only."""
    log.warning("the database is unavailable: %s", " ".join(str(exc).split())[:500])
    return error_response(
        503,
        "database_unavailable",
        "the database is unavailable or busy; try again shortly",
        headers={"Retry-After": str(RETRY_AFTER_S)},
    )


def error_response(status: int, code: str, message: str, details=None, headers=None):
    """The JSON error body of DESIGN.md: {"error": {"code", "message", "details"}}."""
    body = {"error": {"code": code, "message": message, "details": details}}
    return JSONResponse(body, status_code=status, headers=headers)


def domain_error(exc: errors.WaitrError):
    """A domain error as its status and the JSON error body."""
    return error_response(
        STATUS.get(type(exc), 400),
        exc.code,
        exc.message,
        exc.details,
        headers=HEADERS.get(type(exc)),
    )


def http_error(exc: StarletteHTTPException):
    """A framework HTTP error (404, 405, a form over its limits) as the JSON error body."""
    code = {404: "not_found", 405: "method_not_allowed", 413: "payload_too_large"}.get(
        exc.status_code, "http_error"
    )
    return error_response(exc.status_code, code, str(exc.detail), headers=exc.headers)


def allowed_methods(request: Request) -> list[str]:
    """Every method the routes of this request's path take, sorted."""
    methods: set[str] = set()
    for route in flat_routes(request.app.router.routes):
        match, _ = route.matches(request.scope)
        if match is not Match.NONE:
            methods |= getattr(route, "methods", None) or set()
    return sorted(methods)


def flat_routes(routes):
    """The routes, with those of included routers in their place (FastAPI keeps them apart)."""
    for route in routes:
        if hasattr(route, "original_router"):
            yield from flat_routes(route.original_router.routes)
        else:
            yield route


def _field(loc) -> str:
    """A validation location as a dotted field path, without the 'body' prefix."""
    parts = [str(p) for p in loc if p not in ("body", "query", "path")]
    return ".".join(parts) or "body"


def install(app: FastAPI) -> None:
    """Register the handlers that turn every error into the JSON error body."""

    @app.exception_handler(errors.WaitrError)
    async def _domain(request: Request, exc: errors.WaitrError):
        return domain_error(exc)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError):
        problems = [
            {"field": _field(e["loc"]), "message": e["msg"], "type": e["type"]}
            for e in exc.errors()
        ]
        summary = "; ".join(f"{p['field']}: {p['message']}" for p in problems)
        return error_response(422, "validation_error", f"invalid request: {summary}", problems)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException):
        if exc.status_code == 405:
            # Starlette's Allow names the methods of the first route of the path only.
            allow = ", ".join(allowed_methods(request))
            exc = StarletteHTTPException(405, exc.detail, {**(exc.headers or {}), "Allow": allow})
        return http_error(exc)
