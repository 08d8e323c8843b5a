"""The ingest: HYCOM data in, a data set's named graphs out, and the jobs that run it.

Reading sources (hycom.py, sources.py, synth.py), the products (events, clustering, network,
products.py), the graph writers and continuation state (rdf.py, state.py), ingest runs
(jobs.py), and ingest jobs: their rows in the database (job_store.py, the one home of the
ingest_job queries), the service's worker thread (worker.py) and the job of a `waitr ingest`
run (recorded.py). It may import app.kg, app.db, app.errors, app.config, app.geo, app.land
(the synthesiser's world map), app.water and app.metrics; never app.api, app.holds,
app.planning, app.demo or app.main: the routes of app.api.ingest call down into it, and the
holds are not the ingest's.
"""
