"""The analysts' copy of each plan in the store (graph/plan/{id}), written off the request, and
the sweeper that expires holds and heals copies that fell behind.

The database is the source of truth. A copy reads the plan in a short transaction of its
own, writes its graph with no database transaction open (the store may be busy with a large
write for minutes), then records in another short transaction which revision the graph shows.
Writers of one plan need no lock between them: a writer whose revision is no longer the plan's
records the graph as behind (reservations.mark_graph_written), and the sweep writes it again,
so every plan's graph ends at the plan's latest revision.
"""

import logging
import queue
import threading
from collections.abc import Callable
from datetime import datetime
from typing import Protocol

from sqlalchemy.orm import Session, sessionmaker

from app.holds import repository as rsv
from app.kg.graph import plan_lines
from app.kg.namespace import graph_iri
from app.kg.store import AnyStore
from app.periodic import Periodic

log = logging.getLogger("waitr.planning")


class PlanGraphs:
    """Writes plans' graphs on a thread of its own; a request waits for its copy at most
    wait_s (then the copy goes on without it)."""

    def __init__(
        self,
        *,
        store: AnyStore,
        sessions: sessionmaker[Session],
        read_plan: Callable[[str, datetime | None], tuple[object, int]],
        wait_s: float,
    ) -> None:
        self.store = store
        self.sessions = sessions
        self.read_plan = read_plan
        self.wait_s = wait_s
        self._queue: queue.Queue = queue.Queue()
        # A daemon: a copy cut off by the process's end is one the sweep writes again.
        self._thread = threading.Thread(target=self._run, name="plan-graphs", daemon=True)
        self._thread.start()

    def copy(self, plan_id: str) -> bool:
        """Queue a plan's copy and wait for it at most wait_s: True if it was written by then."""
        done = threading.Event()
        self._queue.put((plan_id, done))
        return done.wait(self.wait_s)

    def copy_now(self, plan_id: str, now: datetime | None = None) -> None:
        """Write a plan's graph as the database has it now (best effort: failures are logged,
        and the sweep tries again)."""
        graph = graph_iri("plan", plan_id, base=self.store.base_iri)
        try:
            plan, revision = self.read_plan(plan_id, now)
            lines = plan_lines(plan.model_dump(mode="json"), base=self.store.base_iri)
            self.store.replace_graphs({graph: lines}, bump_version=False)
            with self.sessions() as session:
                rsv.mark_graph_written(session=session, plan_id=plan_id, revision=revision)
        except Exception:
            # The database holds the plan and its reservations; the graph is a copy, and a
            # client must still learn what it now holds.
            log.exception("could not copy plan %s to its graph", plan_id)

    def _run(self) -> None:
        while True:
            plan_id, done = self._queue.get()
            try:
                self.copy_now(plan_id)
            finally:
                done.set()


class Sweepable(Protocol):
    """What the sweeper calls (the planning service)."""

    def expire_reservations(self) -> int: ...

    def sync_plan_graphs(self) -> int: ...


class ExpirySweeper:
    """A thread that marks expired holds as expired every interval_s, and heals plan graphs.

    Reads never wait for it (expiry is checked at read); it makes the database and the plan
    graphs say so. Every replica runs one: the sweep is idempotent, and rows another replica
    is sweeping are skipped (FOR UPDATE SKIP LOCKED on PostgreSQL).
    """

    def __init__(self, planning: "Sweepable", interval_s: float) -> None:
        self.planning = planning
        self._loop = Periodic("expiry-sweeper", interval_s, self.sweep, at_once=False)

    def start(self) -> None:
        """Start sweeping in the background."""
        self._loop.start()

    def stop(self) -> None:
        """Stop, waiting (for a while) for a round in progress."""
        self._loop.stop()

    def sweep(self) -> None:
        """Expire what is past its time and write the plan graphs that are behind."""
        try:
            expired = self.planning.expire_reservations()
            if expired:
                log.info("marked %d held reservation(s) expired", expired)
            healed = self.planning.sync_plan_graphs()
            if healed:
                log.info("wrote %d plan graph(s) that were behind", healed)
        except Exception:
            # A database or store hiccup must not end the sweeping; the next round retries.
            log.exception("reservation expiry sweep failed")
