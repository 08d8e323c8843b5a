"""SPARQL results serialised with Oxigraph's own writers."""

import pyoxigraph as ox

from app.errors import InvalidRequestError

RESULT_FORMATS = {
    "json": (ox.QueryResultsFormat.JSON, "application/sparql-results+json"),
    "xml": (ox.QueryResultsFormat.XML, "application/sparql-results+xml"),
    "csv": (ox.QueryResultsFormat.CSV, "text/csv"),
    "tsv": (ox.QueryResultsFormat.TSV, "text/tab-separated-values"),
}
GRAPH_FORMATS = {
    "turtle": (ox.RdfFormat.TURTLE, "text/turtle"),
    "ntriples": (ox.RdfFormat.N_TRIPLES, "application/n-triples"),
    "xml": (ox.RdfFormat.RDF_XML, "application/rdf+xml"),
    "jsonld": (ox.RdfFormat.JSON_LD, "application/ld+json"),
}


def is_graph_result(results) -> bool:
    """True for CONSTRUCT and DESCRIBE results (triples), False for SELECT and ASK."""
    # By exclusion: a remote store's triples are not pyoxigraph's QueryTriples.
    return not isinstance(results, ox.QuerySolutions | ox.QueryBoolean)


def serialize(results, fmt: str) -> tuple[bytes, str]:
    """Results in the named format (json, xml, csv, tsv; turtle, ntriples, jsonld for graphs)."""
    if is_graph_result(results):
        if fmt in ("json", "csv", "tsv"):
            fmt = "turtle"
        if fmt not in GRAPH_FORMATS:
            raise InvalidRequestError(f"format {fmt!r} does not fit a graph result")
        writer, media = GRAPH_FORMATS[fmt]
    else:
        if fmt not in RESULT_FORMATS:
            raise InvalidRequestError(f"format {fmt!r} does not fit SELECT or ASK results")
        writer, media = RESULT_FORMATS[fmt]
    return results.serialize(format=writer), media
