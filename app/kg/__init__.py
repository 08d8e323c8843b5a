"""The knowledge graph: the RDF stores and everything that reads or writes them as RDF.

The stores (store.py embedded Oxigraph, remote.py a SPARQL 1.1 server, shared_store.py what
both share, open_store.py the one a URL names), bulk staging and update rehearsals, the
ontology and its SHACL shapes, terms and IRIs, plan and agent quads (graph.py), the service's
queries and pathlets (queries.py, pathlets.py), SPARQL text checks and the analysts' query
workers. It may import app.errors, app.geo, app.lru and app.planner (the planner's node and
frame types, which pathlets are cut into); never app.ingest, app.planning or an entry point.
"""
