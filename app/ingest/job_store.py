"""Ingest jobs in the database: record, claim, update, read, keep alive and fail the lost.

The one home of the ingest_job table's queries (its model, IngestJob, is in app.db with the
rest of the schema). The service's worker (app.ingest.worker), `waitr ingest`
(app.ingest.recorded) and the /v1/ingest routes use it. Write functions commit, each in a write
transaction of its own (BEGIN IMMEDIATE on SQLite), as the writes of app.holds.repository do.
"""

from __future__ import annotations

from collections.abc import Callable, Collection
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from app.db import JOB_STATUSES, IngestJob, begin_write, new_id, require_aware, utcnow
from app.errors import NotFoundError

_INTERRUPTED = "interrupted: the process running this job stopped before it finished"


def create_job(
    *,
    session: Session,
    source: str,
    dataset: str | None = None,
    worker: str | None = None,
    now: datetime | None = None,
) -> IngestJob:
    """Record a new queued ingest job, with the process that will run it if known."""
    now = require_aware(now or utcnow(), "now")
    begin_write(session)
    try:
        job = IngestJob(
            id=new_id(),
            status="queued",
            progress=0.0,
            source=source,
            dataset=dataset,
            created_at=now,
            updated_at=now,
            worker=worker,
        )
        session.add(job)
        session.commit()
    except BaseException:
        session.rollback()
        raise
    return job


def update_job(
    *,
    session: Session,
    job_id: str,
    status: str | None = None,
    progress: float | None = None,
    dataset: str | None = None,
    counts: dict[str, Any] | None = None,
    error: str | None = None,
    now: datetime | None = None,
) -> IngestJob:
    """Update a job's status, progress, counts or error; finished_at is set when it ends."""
    now = require_aware(now or utcnow(), "now")
    if status is not None and status not in JOB_STATUSES:
        raise ValueError(f"unknown job status {status!r}; expected one of {JOB_STATUSES}")
    if progress is not None and not 0.0 <= progress <= 1.0:
        raise ValueError(f"progress must be within [0, 1], got {progress}")
    begin_write(session)
    try:
        job = session.get(IngestJob, job_id)
        if job is None:
            raise NotFoundError(f"no ingest job {job_id}")
        if status is not None:
            job.status = status
            if status in ("succeeded", "failed"):
                job.finished_at = now
            if status == "succeeded":
                # A job swept as interrupted that then finished: its data is in the graph.
                job.error = None
                if progress is None:
                    job.progress = 1.0
        if progress is not None:
            job.progress = progress
        if dataset is not None:
            job.dataset = dataset
        if counts is not None:
            job.counts = dict(counts)
        if error is not None:
            job.error = error
        job.updated_at = now
        session.commit()
    except BaseException:
        session.rollback()
        raise
    return job


def get_job(*, session: Session, job_id: str) -> IngestJob:
    """One ingest job."""
    job = session.get(IngestJob, job_id)
    if job is None:
        raise NotFoundError(f"no ingest job {job_id}")
    return job


def mark_interrupted_jobs_failed(
    *, session: Session, stale_after_s: float | None = None, now: datetime | None = None
) -> int:
    """Fail queued or running jobs whose process died; return how many.

    With stale_after_s, only jobs not updated for that long: with several replicas sharing a
    database, one replica starting must not fail the jobs another is still running.
    """
    now = require_aware(now or utcnow(), "now")
    query = update(IngestJob).where(IngestJob.status.in_(("queued", "running")))
    if stale_after_s is not None:
        query = query.where(IngestJob.updated_at <= now - timedelta(seconds=stale_after_s))
    begin_write(session)
    try:
        result = session.execute(
            query.values(status="failed", error=_INTERRUPTED, finished_at=now, updated_at=now),
            execution_options={"synchronize_session": "fetch"},
        )
        session.commit()
    except BaseException:
        session.rollback()
        raise
    return result.rowcount


def fail_jobs_of_dead_workers(
    *, session: Session, is_dead: Callable[[str], bool], now: datetime | None = None
) -> int:
    """Fail queued or running jobs whose worker is_dead says has ended; return how many.

    Sooner than mark_interrupted_jobs_failed: a service restarted where its predecessor ran
    fails that one's jobs at start-up, without waiting for their heartbeat to go stale.
    """
    now = require_aware(now or utcnow(), "now")
    live = IngestJob.status.in_(("queued", "running"))
    try:
        rows = session.execute(
            select(IngestJob.id, IngestJob.worker).where(live, IngestJob.worker.is_not(None))
        ).all()
    finally:
        session.rollback()
    dead = [row.id for row in rows if is_dead(row.worker)]
    if not dead:
        return 0
    begin_write(session)
    try:
        result = session.execute(
            update(IngestJob)
            .where(IngestJob.id.in_(dead), live)
            .values(status="failed", error=_INTERRUPTED, finished_at=now, updated_at=now),
            execution_options={"synchronize_session": False},
        )
        session.commit()
    except BaseException:
        session.rollback()
        raise
    return result.rowcount


def list_jobs(*, session: Session, limit: int = 20) -> list[IngestJob]:
    """The most recent ingest jobs, newest first."""
    query = select(IngestJob).order_by(IngestJob.created_at.desc(), IngestJob.id).limit(limit)
    return list(session.scalars(query))


def claim_job(*, session: Session, job_id: str, now: datetime | None = None) -> bool:
    """Move a queued job to running; False if it is no longer queued (failed as interrupted)."""
    claimed = _update_jobs(
        session,
        update(IngestJob)
        .where(IngestJob.id == job_id, IngestJob.status == "queued")
        .values(status="running", progress=0.0, updated_at=now or utcnow()),
    )
    return claimed == 1


def touch_jobs(*, session: Session, job_ids: Collection[str], now: datetime | None = None) -> int:
    """Refresh the heartbeat (updated_at) of those jobs still queued or running; return how many."""
    if not job_ids:
        return 0
    return _update_jobs(
        session,
        update(IngestJob)
        .where(IngestJob.id.in_(list(job_ids)), IngestJob.status.in_(("queued", "running")))
        .values(updated_at=now or utcnow()),
    )


def _update_jobs(session: Session, statement: Any) -> int:
    """Run one UPDATE of ingest_job in a write transaction of its own; return the row count."""
    begin_write(session)
    try:
        result = session.execute(statement, execution_options={"synchronize_session": False})
        session.commit()
    except BaseException:
        session.rollback()
        raise
    return result.rowcount


__all__ = [
    "claim_job",
    "create_job",
    "fail_jobs_of_dead_workers",
    "get_job",
    "list_jobs",
    "mark_interrupted_jobs_failed",
    "touch_jobs",
    "update_job",
]
