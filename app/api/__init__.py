"""The HTTP layer (FastAPI): routes, their parameters and error bodies, security, middleware
and the browser pages.

Each module is one group of routes (plans.py, ingest.py, features/, ogc.py, comparison.py,
sparql.py, graph_store.py, health.py, the map and YASGUI pages), with deps.py for the
dependency aliases, schemas.py for path and query parameters and the error body, errors.py
for the error handlers, negotiation.py for Accept headers, html.py for what the pages share
and openapi.py for the schema. It may import every part below it; nothing below imports it
(only app.main puts it together).
"""
