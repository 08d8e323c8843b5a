"""Planning: what a plan request does, from the graph and the holds to a held plan.

service.py orchestrates (limits, idempotency, the planning lane, the attempts); problem.py
turns a request into the planner's Problem (pure); inputs.py reads the data set's context
and pathlets from the graph, cached by version; views.py maps results and rows to what
readers see, staleness included (pure); graph_sync.py copies plans into the graph and runs
the expiry sweeper; models.py holds the request and response bodies. It may import app.kg,
app.ingest.state, app.holds, app.planner and the shared leaf modules (config, errors, geo,
water, metrics, auth, lru), never app.api, app.main or app.cli, nor app.land: agents are
placed on the data set's own water (app.water), not on a world map.
"""
