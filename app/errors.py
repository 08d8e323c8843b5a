"""Domain exceptions: raised by domain code, mapped to HTTP statuses in app.api.errors."""


class WaitrError(Exception):
    """Base class of every error the service reports to its users."""

    code = "error"

    def __init__(self, message: str, *, details: object = None) -> None:
        super().__init__(message)
        self.message = message
        self.details = details


class InvalidSourceError(WaitrError):
    """An ingest source is missing, unreadable or not HYCOM-like data."""

    code = "invalid_source"


class InvalidRequestError(WaitrError):
    """A request is well-formed but cannot be satisfied as asked (bad value, unknown name)."""

    code = "invalid_request"


class NoDataError(WaitrError):
    """Planning was asked for but no data set (or no frame) is in the graph."""

    code = "no_data"


class NotFoundError(WaitrError):
    """A plan, reservation, job or data set that does not exist."""

    code = "not_found"


class ReservationConflictError(WaitrError):
    """Another plan holds a (waypoint, interval) that this plan needs."""

    code = "reservation_conflict"


class NoFeasiblePlanError(WaitrError):
    """No plan exists under the current reservations and movement limits."""

    code = "no_feasible_plan"


class StoreError(WaitrError):
    """The knowledge-graph store failed or rejected an operation."""

    code = "store_error"


class QueryError(WaitrError):
    """A SPARQL query or update is malformed."""

    code = "query_error"


class QueryTimeoutError(WaitrError):
    """A SPARQL query ran past its deadline and was stopped."""

    code = "query_timeout"


class BusyError(WaitrError):
    """Every analyst query slot stayed taken until the request's deadline."""

    code = "busy"


class TooManyRowsError(WaitrError):
    """A query's result is larger than the endpoint's row limit."""

    code = "too_many_rows"


class ProtocolError(WaitrError):
    """A request breaks the HTTP protocol it uses (a missing or doubled parameter)."""

    code = "bad_request"


class UnauthorizedError(WaitrError):
    """A request without an API key, or with one that is unknown or revoked."""

    code = "unauthorized"


class ForbiddenError(WaitrError):
    """The caller's role, or ownership, does not allow the request."""

    code = "forbidden"


class TooLargeError(WaitrError):
    """A request body, upload or query text over its configured limit."""

    code = "payload_too_large"


def failure_reason(exc: BaseException) -> str:
    """The one-line reason a job failed, as its users read it (never a traceback)."""
    if isinstance(exc, WaitrError):
        text = exc.message
    elif isinstance(exc, OSError) and exc.strerror:
        text = f"{exc.strerror}: {exc.filename}" if exc.filename else exc.strerror
    else:
        text = f"unexpected {type(exc).__name__}: {exc}"
    return " ".join(text.split())[:1000]
