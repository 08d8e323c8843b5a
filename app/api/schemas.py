"""The v1 API's own parameters and bodies: ids and IRIs in paths and query strings, and the
error body (plan bodies are app.planning.models)."""

from typing import Annotated

from fastapi import Path, Query
from pydantic import AfterValidator, BaseModel

from app.errors import InvalidRequestError
from app.kg.terms import ID_PATTERN, IRI_MAX_LENGTH, IRI_PATTERN, check_iri
from app.planning.models import ID_RULE


def _absolute_iri(value: str | None) -> str | None:
    """The value if it is an absolute IRI (pyoxigraph agrees); a ValueError otherwise."""
    if value is None:
        return None
    try:
        return check_iri(value)
    except InvalidRequestError as exc:
        raise ValueError(exc.message) from None


# Ids and IRIs in paths and query strings; the same patterns as the bodies (app.kg.terms).
PlanIdPath = Annotated[str, Path(pattern=ID_PATTERN, description=f"a plan id: {ID_RULE}")]
ReservationIdPath = Annotated[
    str, Path(pattern=ID_PATTERN, description=f"a reservation id: {ID_RULE}")
]
JobIdPath = Annotated[str, Path(pattern=ID_PATTERN, description=f"an ingest job id: {ID_RULE}")]
AgentIdQuery = Annotated[
    str | None, Query(pattern=ID_PATTERN, description=f"an agent id: {ID_RULE}")
]
PlanIdQuery = Annotated[str | None, Query(pattern=ID_PATTERN, description=f"a plan id: {ID_RULE}")]
IriQuery = Annotated[
    str | None,
    Query(
        pattern=IRI_PATTERN,
        max_length=IRI_MAX_LENGTH,
        description="an absolute IRI (RFC 3987)",
    ),
    AfterValidator(_absolute_iri),
]


class ErrorBody(BaseModel):
    """The inside of every error response."""

    code: str
    message: str
    details: object | None = None


class ErrorOut(BaseModel):
    """Every 4xx and 5xx answer: {"error": {"code", "message", "details"}}."""

    error: ErrorBody
