"""WAITR-KG: planning AUV routes over a knowledge graph of a changing ocean.

The parts, bottom up (tests/test_import_graph.py holds each to what it may import): the
leaves (errors, config, geo, land, water, lru, logs, metrics); planner, the pure planners; db, the
relational schema, with holds (plans and reservations) and auth (API keys) on it; kg, the RDF
stores and the queries over them; ingest, HYCOM data into the graph; planning, a plan request
end to end; evaluation and demo; then the entry points: api (HTTP), main (the application)
and cli (`waitr`).
"""
