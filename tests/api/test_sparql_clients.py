"""Real SPARQL clients against a live /sparql: SPARQLWrapper, rdflib's stores, Comunica."""

import csv
import io
import json
import shutil
import subprocess

import pytest
import rdflib
from rdflib.plugins.stores.sparqlstore import SPARQLStore, SPARQLUpdateStore
from SPARQLWrapper import CSV, JSON, JSONLD, TSV, TURTLE, XML, SPARQLWrapper

from tests.conftest import REPO, make_settings
from tests.harness import STORE_KINDS, running

WAITR = "https://w3id.org/waitr/ont#"
FRAMES = f"SELECT ?f ?index WHERE {{ ?f a <{WAITR}TimeFrame> ; <{WAITR}frameIndex> ?index }}"
CONSTRUCT = f"CONSTRUCT {{ ?f a <{WAITR}TimeFrame> }} WHERE {{ ?f a <{WAITR}TimeFrame> }}"
COMUNICA = REPO / "node_modules" / ".bin" / "comunica-sparql"


@pytest.fixture(scope="module", params=STORE_KINDS)
def endpoint(request, tmp_path_factory, ingested_kg):
    """The /sparql URL of a live server over a copy of the ingested store (6 frames)."""
    folder = tmp_path_factory.mktemp("clients")
    shutil.copytree(ingested_kg, folder / "kg")
    with running(make_settings(folder), request.param) as server:
        yield server.url + "/sparql"


def _wrapper(endpoint: str, method: str, fmt: str, query: str = FRAMES) -> SPARQLWrapper:
    client = SPARQLWrapper(endpoint)
    client.setMethod(method)
    client.setReturnFormat(fmt)
    client.setQuery(query)
    return client


@pytest.mark.parametrize("method", ["GET", "POST"])
def test_sparqlwrapper_select_in_every_format(endpoint, method):
    rows = _wrapper(endpoint, method, JSON).query().convert()["results"]["bindings"]
    assert sorted(int(r["index"]["value"]) for r in rows) == list(range(6))
    xml = _wrapper(endpoint, method, XML).query().convert()
    assert len(xml.getElementsByTagName("result")) == 6
    table = list(
        csv.reader(io.StringIO(_wrapper(endpoint, method, CSV).query().convert().decode()))
    )
    assert table[0] == ["f", "index"] and len(table) == 7
    tsv = _wrapper(endpoint, method, TSV).query().convert().decode().splitlines()
    assert tsv[0] == "?f\t?index" and len(tsv) == 7


@pytest.mark.parametrize("method", ["GET", "POST"])
def test_sparqlwrapper_construct_as_turtle_and_jsonld(endpoint, method):
    turtle = _wrapper(endpoint, method, TURTLE, CONSTRUCT).query().convert()
    graph = rdflib.Graph().parse(data=turtle, format="turtle")
    assert len(graph) == 6
    jsonld = _wrapper(endpoint, method, JSONLD, CONSTRUCT).query().convert()
    assert len(jsonld) == 6  # SPARQLWrapper parses JSON-LD into an rdflib Graph


def test_sparqlwrapper_ask(endpoint):
    ask = _wrapper(endpoint, "GET", JSON, f"ASK {{ ?f a <{WAITR}TimeFrame> }}")
    assert ask.query().convert()["boolean"] is True


def test_rdflib_sparqlstore_reads(endpoint):
    graph = rdflib.Graph(SPARQLStore(endpoint))
    rows = list(graph.query(FRAMES))
    assert sorted(int(index) for _, index in rows) == list(range(6))
    frame = rdflib.URIRef(str(rows[0][0]))
    assert (frame, rdflib.RDF.type, rdflib.URIRef(WAITR + "TimeFrame")) in graph


def test_rdflib_sparqlupdatestore_writes(endpoint):
    store = SPARQLUpdateStore(query_endpoint=endpoint, update_endpoint=endpoint)
    notes = rdflib.Graph(store, identifier=rdflib.URIRef("urn:waitr:test:notes"))
    triple = (rdflib.URIRef("urn:note:1"), rdflib.RDFS.comment, rdflib.Literal("checked by hand"))
    notes.add(triple)
    assert triple in notes
    found = rdflib.Graph(SPARQLStore(endpoint)).query(
        "SELECT ?c WHERE { GRAPH <urn:waitr:test:notes> { <urn:note:1> ?p ?c } }"
    )
    assert [str(row[0]) for row in found] == ["checked by hand"]
    notes.remove(triple)
    assert triple not in notes


@pytest.mark.skipif(
    not COMUNICA.exists(), reason="Comunica is not installed (make test runs npm ci)"
)
@pytest.mark.slow
def test_comunica_command_line(endpoint):
    done = subprocess.run(
        [
            str(COMUNICA),
            f"sparql@{endpoint}",
            "-q",
            FRAMES,
            "-t",
            "application/sparql-results+json",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    rows = json.loads(done.stdout)["results"]["bindings"]
    assert sorted(int(r["index"]["value"]) for r in rows) == list(range(6))
