"""Content negotiation: the one parser of Accept headers, and the two ways the API reads them.

negotiate() picks among offered formats by q-value and specificity, as RFC 9110 says (the
SPARQL results and RDF graphs of /sparql and /graph-store); wants_geojson() tells the plan
routes to answer GeoJSON, which they do only for a client that names application/geo+json.
"""

import math
from typing import NamedTuple

from app.api.features.schemas import GEOJSON


class MediaRange(NamedTuple):
    """One media range of an Accept header: type and subtype in lower case, and its q."""

    kind: str
    sub: str
    q: float


def media_ranges(accept: str | None) -> list[MediaRange]:
    """The media ranges of an Accept header in order; no header (or an empty one) is */*.

    A part without "/" is skipped; a q that is no number is 0. A q of inf or nan is kept as
    written: negotiate() counts it as 0, wants_geojson() compares it as it is.
    """
    ranges = []
    for part in (accept or "*/*").split(","):
        fields = [f.strip() for f in part.split(";")]
        media = fields[0].lower()
        if "/" not in media:
            continue
        q = 1.0
        for f in fields[1:]:
            name, _, value = f.partition("=")
            if name.strip().lower() == "q":
                try:
                    q = float(value)
                except ValueError:
                    q = 0.0
        kind, _, sub = media.partition("/")
        ranges.append(MediaRange(kind, sub, q))
    return ranges


def negotiate(accept: str, offers: list[tuple[str, str]]) -> str | None:
    """The offered name whose media type the client accepts most (q-values; ties: offer order).

    Each offer takes the q of the most specific range that matches it (type/subtype, then
    type/*, then */*), as RFC 9110 says; q = 0 means not acceptable.
    """
    ranges = [(k, s, q if math.isfinite(q) else 0.0) for k, s, q in media_ranges(accept)]
    best, best_q = None, 0.0
    for media, name in offers:
        kind, _, sub = media.partition("/")
        q, specificity = 0.0, -1
        for r_kind, r_sub, r_q in ranges:
            if (r_kind, r_sub) == (kind, sub):
                s = 2
            elif r_kind == kind and r_sub == "*":
                s = 1
            elif (r_kind, r_sub) == ("*", "*"):
                s = 0
            else:
                continue
            if s > specificity:
                q, specificity = r_q, s
        if q > best_q:
            best, best_q = name, q
    return best


def wants_geojson(accept: str | None) -> bool:
    """Whether an Accept header prefers application/geo+json to JSON (only if it names it)."""
    geo, json_q, wild = 0.0, -1.0, -1.0
    for kind, sub, q in media_ranges(accept):
        media = f"{kind}/{sub}"
        if media == GEOJSON:
            geo = max(geo, q)
        elif media == "application/json":
            json_q = max(json_q, q)
        elif media in ("*/*", "application/*"):
            wild = max(wild, q)
    # Named geo+json beats a wildcard of the same weight; named JSON of the same weight wins.
    return geo > 0 and geo > json_q and geo >= wild
