"""ASGI middleware: request ids, the request log and request metrics; request body limits."""

import logging
import re
import time
import uuid

from starlette.datastructures import Headers
from starlette.exceptions import HTTPException
from starlette.requests import ClientDisconnect
from starlette.routing import Match

from app.api.errors import database_is_down, database_unavailable, error_response
from app.api.security import CALLER_SCOPE_KEY
from app.config import Settings
from app.logs import request_id
from app.metrics import Metrics

log = logging.getLogger("waitr.http")

# A client's X-Request-ID is kept if it is a plain token; anything else is replaced.
CLIENT_REQUEST_ID = re.compile(r"^[A-Za-z0-9._:-]{1,128}$")
# Where a handler that bypasses routing (the /sparql lane) names its route for the metrics.
ROUTE_SCOPE_KEY = "waitr.route"
UNMATCHED = "unmatched"


def route_of(scope) -> str:
    """The route template a request went to (never its raw path), or 'unmatched'."""
    named = scope.get(ROUTE_SCOPE_KEY)
    if named is not None:
        return named
    route = scope.get("route")
    if route is not None:
        return route.path
    if "router" in scope:
        return UNMATCHED  # the router ran and found nothing
    # Refused before routing (a body over its limit, a CORS preflight): the route it was for.
    app = scope.get("app")
    for candidate in getattr(getattr(app, "router", None), "routes", ()):
        if candidate.matches(scope)[0] is not Match.NONE:
            return getattr(candidate, "path", UNMATCHED)
    return UNMATCHED


class RequestLog:
    """Gives each request an id (echoed as X-Request-ID) and logs one line when it ends.

    An exception no handler took is logged here with its traceback, and the client gets the
    JSON error body with the request id, so that an operator can find the traceback. With
    metrics, it counts and times every request by route template and status.
    """

    def __init__(self, app, *, enabled: bool = True, metrics: Metrics | None = None) -> None:
        self.app = app
        self.enabled = enabled
        self.metrics = metrics

    async def __call__(self, scope, receive, send) -> None:
        """Serve the request with its id in the log context and in the response."""
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        given = Headers(scope=scope).get("x-request-id") or ""
        rid = given if CLIENT_REQUEST_ID.fullmatch(given) else uuid.uuid4().hex
        token = request_id.set(rid)
        started = time.perf_counter()
        status = None

        async def send_with_id(message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
                message["headers"] = [*message.get("headers", []), (b"x-request-id", rid.encode())]
            await send(message)

        try:
            await self.app(scope, receive, send_with_id)
        except ClientDisconnect:
            # The client hung up while its body was read: nobody is left to answer.
            status = status or 499
            log.info("client disconnected during %s %s", scope["method"], scope["path"])
        except Exception as exc:
            # A database that cannot answer now is a 503 on every route (the key's lookup
            # too), logged by database_unavailable without a traceback.
            down = status is None and database_is_down(exc)
            if not down:
                log.exception("unhandled error on %s %s", scope["method"], scope["path"])
            if status is not None:
                raise  # the response has begun: the server can only drop the connection
            response = (
                database_unavailable(exc)
                if down
                else error_response(500, "internal_error", f"internal server error ({rid})")
            )
            await response(scope, receive, send_with_id)
        finally:
            seconds = time.perf_counter() - started
            if self.metrics is not None:
                self.metrics.request_finished(
                    method=scope["method"], route=route_of(scope), status=status, seconds=seconds
                )
            if self.enabled:
                self._log(scope, status, seconds)
            request_id.reset(token)

    def _log(self, scope, status: int | None, seconds: float) -> None:
        """The request's line: never its key, nor its query string (it may hold a query)."""
        caller = scope.get(CALLER_SCOPE_KEY)
        client = scope.get("client")
        log.info(
            "%s %s %s",
            scope["method"],
            scope["path"],
            status,
            extra={
                "method": scope["method"],
                "path": scope["path"],
                "status": status,
                "duration_ms": round(seconds * 1000, 2),
                "role": caller.role if caller else None,
                "key_name": caller.name or None if caller else None,
                "client": client[0] if client else None,
            },
        )


class BodyTooLarge(HTTPException):
    """Raised from receive when a body grows past its limit (handled as the JSON 413)."""

    def __init__(self, limit: int) -> None:
        super().__init__(413, f"the request body is over this service's limit of {limit} bytes")


class BodyLimit:
    """Refuses (413) request bodies over their limit, before or while they are read.

    Graph Store writes have their own (larger) limit; ingest uploads are streamed to disk by
    their route, which enforces WAITR_INGEST_MAX_UPLOAD_MB itself.
    """

    def __init__(self, app, *, settings: Settings) -> None:
        self.app = app
        self.body_bytes = settings.max_body_kb * 1024
        self.graph_bytes = int(settings.graph_store_max_upload_mb * 1024**2)

    def limit(self, method: str, path: str) -> int | None:
        """The largest body this request may send, or None for no limit here."""
        if path == "/v1/ingest" and method == "POST":
            return None
        if path == "/graph-store" and method in ("PUT", "POST"):
            return self.graph_bytes
        return self.body_bytes

    async def __call__(self, scope, receive, send) -> None:
        """Pass the request on with a receive that counts its body."""
        limit = self.limit(scope.get("method", ""), scope.get("path", ""))
        if scope["type"] != "http" or limit is None:
            await self.app(scope, receive, send)
            return
        declared = Headers(scope=scope).get("content-length")
        if (
            declared is not None
            and declared.isascii()
            and declared.isdigit()
            and int(declared) > limit
        ):
            response = error_response(
                413,
                "payload_too_large",
                f"the request body is {declared} bytes, over this service's limit of {limit}",
            )
            await response(scope, receive, send)
            return
        seen = 0

        async def counted():
            nonlocal seen
            message = await receive()
            seen += len(message.get("body", b""))
            if seen > limit:
                raise BodyTooLarge(limit)
            return message

        await self.app(scope, counted, send)


# Methods that change state: a browser sends them from any page without asking first when they
# look like a form (urlencoded, multipart, text/plain), so they are checked here.
WRITE_METHODS = frozenset({"POST", "PUT", "DELETE", "PATCH"})
DEFAULT_PORTS = {"http": "80", "https": "443"}


def _netloc(scheme: str, host: str) -> str:
    """host[:port] lower-cased, without the scheme's default port."""
    host = host.strip().lower()
    default = DEFAULT_PORTS.get(scheme)
    if default and host.endswith(f":{default}"):
        host = host[: -len(default) - 1]
    return host


class CrossSiteGuard:
    """Refuses (403) a write sent by a browser from another site's page, keys or no keys.

    A write is cross-site when Sec-Fetch-Site says so, or when its Origin is neither this
    service's own (the host the request was sent to: Host, or X-Forwarded-Host behind a proxy)
    nor one of WAITR_CORS_ORIGINS. Clients that are not browsers send neither header and pass.
    """

    def __init__(self, app, *, allowed_origins: list[str]) -> None:
        self.app = app
        self.allowed = {o.rstrip("/").lower() for o in allowed_origins}

    def refusal(self, scope) -> str | None:
        """Why the request is refused, or None."""
        if scope["type"] != "http" or scope.get("method") not in WRITE_METHODS:
            return None
        headers = Headers(scope=scope)
        origin = headers.get("origin")
        if headers.get("sec-fetch-site", "").lower() == "cross-site":
            return f"a write from the page of {origin or 'another site'} is refused"
        if origin is None:
            return None
        origin = origin.strip().rstrip("/").lower()
        if origin in self.allowed:
            return None
        scheme, _, host = origin.partition("://")
        # Behind a proxy the Host may be the proxy's view: a page cannot set X-Forwarded-Host
        # on a request it sends without asking first, so it counts as the host sent to.
        sent_to = headers.get("x-forwarded-host") or headers.get("host") or ""
        own = sent_to.split(",")[0]
        if host and _netloc(scheme, host) == _netloc(scheme, own):
            return None
        return (
            f"a write from the page of {origin} is refused: not this service's origin nor in "
            "WAITR_CORS_ORIGINS"
        )

    async def __call__(self, scope, receive, send) -> None:
        """Answer 403 for a cross-site write; pass anything else on."""
        reason = self.refusal(scope)
        if reason is None:
            await self.app(scope, receive, send)
            return
        response = error_response(403, "cross_site_request", reason)
        await response(scope, receive, send)
