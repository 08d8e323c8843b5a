"""The ingest: HYCOM data in, a data set's named graphs out, and the jobs that run it.

What readers hand on (fields.py: HycomData, without a reader), reading sources (hycom.py,
sources.py, synth.py: only these load xarray and netCDF4), what a request names (request.py),
the products (events, clustering, network, products.py), the graph writers and continuation
state (rdf.py, state.py), ingest runs (jobs.py), and ingest jobs: their rows in the database
(job_store.py, the one home of the ingest_job queries), a worker's process identity
(worker_identity.py), the service's worker thread (worker.py) and the job of a `waitr ingest`
run (recorded.py). The service imports no reader until a job runs (tests/test_import_graph.py).
It may import app.kg, app.db, app.errors, app.config, app.geo, app.land (the synthesiser's
world map), app.water, app.memory and app.metrics; never app.api, app.holds,
app.planning, app.demo or app.main: the routes of app.api.ingest call down into it, and the
holds are not the ingest's.
"""
