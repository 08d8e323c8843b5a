"""Who may call what: the role each route needs, and the caller a request's key proves.

One table, ROUTE_ROLES, says what role each route needs; a route missing from it needs admin,
so a new route is closed until someone decides. /sparql checks inside its handlers, because a
query and an update arrive on the same route (and its fast lane skips FastAPI's dependencies).
"""

import threading
import time

from fastapi import Request
from fastapi.concurrency import run_in_threadpool

from app import auth
from app.auth import ANONYMOUS, OPEN, Caller, key_digest
from app.errors import ForbiddenError, UnauthorizedError

PUBLIC = None

# (method, route path) -> the least role that may call it; PUBLIC for anyone.
ROUTE_ROLES: dict[tuple[str, str], str | None] = {
    ("GET", "/healthz"): PUBLIC,
    ("GET", "/readyz"): PUBLIC,
    ("GET", "/metrics"): "analyst",
    ("GET", "/"): PUBLIC,  # the live map page; its data requests carry the key
    ("GET", "/sparql"): PUBLIC,  # checked in the handler: query analyst, update admin
    ("POST", "/sparql"): PUBLIC,  # likewise
    ("GET", "/v1/plans/{plan_id}"): "analyst",
    ("GET", "/v1/reservations"): "analyst",
    ("GET", "/v1/reservations/{reservation_id}"): "analyst",
    ("GET", "/v1/ingest"): "analyst",
    ("GET", "/v1/ingest/{job_id}"): "analyst",
    ("GET", "/v1/waypoints"): "analyst",
    ("GET", "/v1/datasets"): "analyst",
    ("GET", "/v1/frames"): "analyst",
    ("GET", "/v1/hazards"): "analyst",
    ("GET", "/v1/events"): "analyst",
    ("GET", "/v1/pathlet"): "analyst",
    ("GET", "/v1/comparison"): "analyst",
    ("GET", "/ogc"): "analyst",
    ("GET", "/ogc/conformance"): "analyst",
    ("GET", "/ogc/collections"): "analyst",
    ("GET", "/ogc/collections/{collection_id}"): "analyst",
    ("GET", "/ogc/collections/{collection_id}/items"): "analyst",
    ("GET", "/ogc/collections/{collection_id}/items/{feature_id}"): "analyst",
    ("GET", "/graph-store"): "analyst",
    ("HEAD", "/graph-store"): "analyst",
    ("POST", "/v1/plans"): "planner",
    ("POST", "/v1/plans/{plan_id}/replan"): "planner",
    ("DELETE", "/v1/plans/{plan_id}"): "planner",
    ("DELETE", "/v1/reservations/{reservation_id}"): "planner",
    ("POST", "/v1/ingest"): "admin",
    ("PUT", "/graph-store"): "admin",
    ("POST", "/graph-store"): "admin",
    ("DELETE", "/graph-store"): "admin",
}

# The scope entry where the caller is kept, for the request log.
CALLER_SCOPE_KEY = "waitr.caller"


class KeyRing:
    """Finds the caller of a key in the database, remembering answers for a few seconds.

    Once a key has existed the ring stays closed (closed: keys existed at start): revoking
    the last key must not open the service to everyone (a restart decides afresh, and then
    refuses a public address). Answers are kept by the key's digest, never the key.
    """

    def __init__(self, sessions, *, cache_s: float, closed: bool) -> None:
        self.sessions = sessions
        self.cache_s = cache_s
        self._callers: dict[str, tuple[float, Caller | None]] = {}
        self._closed = closed
        self._closed_checked = float("-inf")
        self._lock = threading.Lock()

    def cached(self, authorization: str | None) -> Caller | None:
        """The caller from memory alone, or None if the database must be asked."""
        now = time.monotonic()
        if authorization is None:
            if self._closed:
                raise _missing_key()
            if now - self._closed_checked < self.cache_s:
                return OPEN
            return None
        hit = self._callers.get(key_digest(_bearer(authorization)))
        if hit is None or now - hit[0] >= self.cache_s:
            return None
        if hit[1] is None:
            raise _unknown_key()
        return hit[1]

    def caller(self, authorization: str | None) -> Caller:
        """The caller an Authorization header proves; OPEN while no key exists."""
        known = self.cached(authorization)
        if known is not None:
            return known
        now = time.monotonic()
        if authorization is None:
            with self.sessions() as session:
                closed = auth.any_active_key(session=session)
            with self._lock:
                self._closed = self._closed or closed
                self._closed_checked = now
            if closed:
                raise _missing_key()
            return OPEN
        key = _bearer(authorization)
        with self.sessions() as session:
            found = auth.find_caller(session=session, key=key)
        with self._lock:
            if len(self._callers) > 10_000:
                self._callers.clear()  # a flood of made-up keys must not grow memory
            self._callers[key_digest(key)] = (now, found)
            self._closed = self._closed or found is not None
        if found is None:
            raise _unknown_key()
        return found


def _bearer(authorization: str) -> str:
    """The key of an 'Authorization: Bearer KEY' header."""
    scheme, _, key = authorization.strip().partition(" ")
    key = key.strip()
    if scheme.lower() != "bearer" or not key:
        raise UnauthorizedError("the Authorization header must be 'Bearer <API key>'")
    return key


def _missing_key() -> UnauthorizedError:
    """The 401 for a request without a key to a service that has keys."""
    return UnauthorizedError(
        "this service needs an API key: send 'Authorization: Bearer <key>' "
        "(an admin makes one with 'waitr keys create')"
    )


def _unknown_key() -> UnauthorizedError:
    """The 401 for a key the database does not know, or knows as revoked."""
    return UnauthorizedError("the API key is unknown or revoked")


def _ring(request: Request) -> KeyRing:
    """The app's KeyRing."""
    return request.app.state.keys


def check_role(caller: Caller, role: str | None, action: str) -> None:
    """Refuse (403) a caller whose role is below role."""
    if role is not None and not caller.may(role):
        raise ForbiddenError(
            f"{action} needs the {role} role; this key ({caller.name}) is {caller.role}"
        )


def authorize(request: Request) -> Caller:
    """The app-wide dependency: the caller, checked against ROUTE_ROLES."""
    route = request.scope.get("route")
    path = getattr(route, "path", request.url.path)
    role = ROUTE_ROLES.get((request.method, path), "admin")
    if role is PUBLIC:
        return ANONYMOUS
    caller = _ring(request).caller(request.headers.get("authorization"))
    request.scope[CALLER_SCOPE_KEY] = caller
    check_role(caller, role, f"{request.method} {path}")
    return caller


async def authorize_async(request: Request, role: str, action: str) -> Caller:
    """As authorize, for handlers that decide the role themselves (/sparql)."""
    ring = _ring(request)
    header = request.headers.get("authorization")
    caller = ring.cached(header) or await run_in_threadpool(ring.caller, header)
    request.scope[CALLER_SCOPE_KEY] = caller
    check_role(caller, role, action)
    return caller


def caller_of(request: Request) -> Caller:
    """The caller that authorize found for this request (anonymous if none was asked for)."""
    return request.scope.get(CALLER_SCOPE_KEY, ANONYMOUS)
