"""A job row for an ingest outside the service (`waitr ingest`), so that it is on record too."""

import logging
import threading

from app.config import Settings
from app.db import make_engine, session_factory, upgrade
from app.ingest.job_store import (
    claim_job,
    create_job,
    fail_jobs_of_dead_workers,
    mark_interrupted_jobs_failed,
    update_job,
)
from app.ingest.worker_identity import this_worker, worker_is_dead

log = logging.getLogger(__name__)


class RecordedRun:
    """The ingest job of one CLI run: running while it runs, then succeeded or failed.

    A heartbeat thread writes its progress; when the process is killed the heartbeat stops,
    and the service's sweep (or the next CLI run) fails the job as interrupted.
    """

    def __init__(self, settings: Settings, source: str, dataset: str) -> None:
        upgrade(settings.database_url)
        self._engine = make_engine(settings.database_url)
        self.sessions = session_factory(self._engine)
        with self.sessions() as session:
            # What a service does at start-up: jobs whose process died are failed, not left.
            fail_jobs_of_dead_workers(session=session, is_dead=worker_is_dead)
            mark_interrupted_jobs_failed(
                session=session, stale_after_s=settings.ingest_stale_after_s
            )
            self.job_id = create_job(
                session=session, source=source, dataset=dataset, worker=this_worker()
            ).id
            claim_job(session=session, job_id=self.job_id)
        self.fraction = 0.0
        self._beat_s = settings.ingest_stale_after_s / 4
        self._stopping = threading.Event()
        self._heart = threading.Thread(target=self._beat, name="ingest-heartbeat", daemon=True)
        self._heart.start()

    def progress(self, fraction: float, stage: str) -> None:
        """Note how far the run is (the heartbeat writes it)."""
        self.fraction = max(self.fraction, min(fraction, 1.0))

    def succeeded(self, dataset: str, counts: dict) -> None:
        """The run wrote its data: the job succeeded, with its counts."""
        self._end(status="succeeded", progress=1.0, dataset=dataset, counts=counts)

    def failed(self, reason: str) -> None:
        """The run failed and left the graph as it was: the job failed, with the reason."""
        try:
            self._end(status="failed", error=reason)
        except Exception:  # noqa: BLE001
            # The run's own error is the one its user must read. The job's heartbeat has
            # stopped, so a later sweep fails it as interrupted.
            log.debug("ingest job %s: could not record its failure", self.job_id, exc_info=True)

    def _end(self, **outcome) -> None:
        self._stopping.set()
        self._heart.join()
        try:
            with self.sessions() as session:
                update_job(session=session, job_id=self.job_id, **outcome)
        finally:
            self._engine.dispose()

    def _beat(self) -> None:
        while not self._stopping.wait(self._beat_s):
            try:
                with self.sessions() as session:
                    update_job(session=session, job_id=self.job_id, progress=self.fraction)
            except Exception:  # noqa: BLE001 - the next beat may reach the database again
                log.exception("ingest job %s: could not write its heartbeat", self.job_id)
