"""N-Triples terms for writing quads fast; every user-supplied string goes through pyoxigraph."""

import math
import re
from datetime import UTC, datetime

import numpy as np
import pyoxigraph as ox

from app.errors import InvalidRequestError

XSD = "http://www.w3.org/2001/XMLSchema#"
RDF_TYPE = "<http://www.w3.org/1999/02/22-rdf-syntax-ns#type>"
WKT = "<http://www.opengis.net/ont/geosparql#wktLiteral>"
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


def u(iri: str) -> str:
    """An IRI that the code built itself, in N-Triples form."""
    return f"<{iri}>"


def safe_iri(iri: str) -> str:
    """An IRI from outside, validated and escaped by pyoxigraph."""
    try:
        return str(ox.NamedNode(iri))
    except ValueError as exc:
        raise InvalidRequestError(f"not a valid IRI: {iri!r}") from exc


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
    if not isinstance(name, str) or not NAME_PATTERN.match(name):
        raise InvalidRequestError(
            f"invalid {what} name {name!r}: use letters, digits, '_', '.', '-' (1-64 characters)"
        )
    return name
