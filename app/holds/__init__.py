"""Holds: the reservations that keep two agents off one waypoint at one time, and the plan rows
they belong to, in the database.

model.py is the plain data (specs to store, the Hold projection, the expiry rule);
repository.py the SQL, the only code that reads or writes those tables; unit.py the one
transaction a plan attempt reads and writes in. It may import app.db, app.errors and the
standard library and SQLAlchemy; nothing of the graph, the planner, the service or the API.
"""
