"""The ontology in the store's tbox graph."""

from app.kg.namespace import ONTOLOGY_IRI, ONTOLOGY_VERSION, graph_iri
from app.kg.store import ONTOLOGY_DIR, AnyStore

OWL_VERSION_IRI = "http://www.w3.org/2002/07/owl#versionIRI"


def ensure_tbox(store: AnyStore) -> bool:
    """Load ontology/waitr.ttl into graph/tbox unless this version is there; True if loaded."""
    tbox = graph_iri("tbox", base=store.base_iri)
    present = store.query(
        f"ASK {{ GRAPH <{tbox}> {{ <{ONTOLOGY_IRI}> <{OWL_VERSION_IRI}> "
        f"<{ONTOLOGY_IRI}/{ONTOLOGY_VERSION}> }} }}",
        union_default=False,
    )
    if bool(present):
        return False
    store.load_turtle(ONTOLOGY_DIR / "waitr.ttl", tbox)
    return True
