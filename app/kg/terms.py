"""N-Triples terms for writing quads fast; every user-supplied string goes through pyoxigraph."""

import math
import re
from datetime import UTC, datetime

import numpy as np
import pyoxigraph as ox

from app.errors import InvalidRequestError, WaitrError

XSD = "http://www.w3.org/2001/XMLSchema#"
RDF_TYPE = "<http://www.w3.org/1999/02/22-rdf-syntax-ns#type>"
WKT = "<http://www.opengis.net/ont/geosparql#wktLiteral>"

# What outside values may look like; the API declares these (so OpenAPI shows them) and the
# code below checks them again with fullmatch (Python's "$" would let a final newline in).
# A name that becomes part of IRIs (data sets).
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"
# An id that a client chooses (agents) or that names a record (plans, reservations, jobs).
ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._~-]{0,99}$"
# An absolute IRI: a scheme, then none of what RFC 3987 forbids: space, <>"{}|\^`, C0 and C1
# controls, and the bidirectional formatting characters (LRM, RLM, LRE..RLO).
IRI_PATTERN = r'^[A-Za-z][A-Za-z0-9+.-]*:[^\x00-\x20<>"{}|\\^`\x7f-\x9f\u200e\u200f\u202a-\u202e]+$'
IRI_MAX_LENGTH = 4096
_NAME = re.compile(NAME_PATTERN)
_IRI = re.compile(IRI_PATTERN)


def u(iri: str) -> str:
    """An IRI that the code built itself, in N-Triples form."""
    return f"<{iri}>"


def safe_iri(iri: str) -> str:
    """An IRI from outside, validated and escaped by pyoxigraph."""
    try:
        return str(ox.NamedNode(iri))
    except ValueError as exc:
        raise InvalidRequestError(f"not a valid IRI: {iri!r}") from exc


def check_iri(value: str, what: str = "IRI", error: type[WaitrError] = InvalidRequestError) -> str:
    """An absolute IRI from outside (IRI_PATTERN, then pyoxigraph), or error naming what."""
    valid = (
        isinstance(value, str)
        and len(value) <= IRI_MAX_LENGTH
        and _IRI.fullmatch(value) is not None
    )
    if valid:
        try:
            ox.NamedNode(value)
        except ValueError:
            valid = False
    if not valid:
        raise error(
            f"{what} {_shown(value)} is not an absolute IRI (RFC 3987)",
            details={"field": what, "pattern": IRI_PATTERN},
        )
    return value


def string(value: str) -> str:
    """A plain string literal, escaped by pyoxigraph."""
    return str(ox.Literal(value))


def double(value: float) -> str:
    """An xsd:double literal; NaN and infinities are refused, never written."""
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"refusing to write a non-finite number: {value}")
    return f'"{value!r}"^^<{XSD}double>'


def integer(value: int) -> str:
    """An xsd:integer literal."""
    return f'"{int(value)}"^^<{XSD}integer>'


def boolean(value: bool) -> str:
    """An xsd:boolean literal."""
    return f'"{"true" if value else "false"}"^^<{XSD}boolean>'


def date_time(value: datetime | np.datetime64) -> str:
    """An xsd:dateTime literal in UTC with a Z."""
    return f'"{iso(value)}"^^<{XSD}dateTime>'


def wkt(text: str) -> str:
    """A GeoSPARQL WKT literal."""
    return f'"{text}"^^{WKT}'


def iso(value: datetime | np.datetime64) -> str:
    """ISO 8601 UTC with a Z, to the second."""
    if isinstance(value, np.datetime64):
        value = value.astype("datetime64[s]").astype(datetime).replace(tzinfo=UTC)
    if value.tzinfo is None:
        value = value.replace(tzinfo=UTC)
    return value.astimezone(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def stamp(value: datetime | np.datetime64) -> str:
    """The frame stamp YYYYMMDDTHHMMZ used in frame IRIs."""
    return iso(value)[:16].replace("-", "").replace(":", "") + "Z"


def check_name(name: str, what: str = "dataset") -> str:
    """A name that becomes part of IRIs: letters, digits, '_', '.', '-' (at most 64)."""
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise InvalidRequestError(
            f"invalid {what} name {_shown(name)}: use letters, digits, '_', '.', '-' "
            "(1-64 characters, the first a letter or digit)",
            details={"field": what, "pattern": NAME_PATTERN},
        )
    return name


def _shown(value: object) -> str:
    """A refused value as an error message shows it: escaped, and cut when long."""
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."
