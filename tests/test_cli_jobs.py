"""`waitr ingest` records each run as an ingest job, as the service does for its own."""

import pytest

from tests.conftest import recorded_jobs, run_waitr

pytestmark = pytest.mark.process


def test_a_cli_ingest_is_recorded_with_its_counts(tmp_path, small_synth):
    database = f"sqlite:///{tmp_path / 'jobs.db'}"
    env = {"WAITR_STORE_URL": f"oxigraph:{tmp_path / 'kg'}", "WAITR_DATABASE_URL": database}
    done = run_waitr("ingest", small_synth, "--dataset", "small", "--json", env=env)
    assert done.returncode == 0, done.stderr
    (job,) = recorded_jobs(database)
    assert (job.status, job.progress, job.dataset, job.source) == (
        "succeeded",
        1.0,
        "small",
        str(small_synth),
    )
    assert job.counts["frames"] == 6 and job.counts["run_id"] and job.error is None
    assert job.finished_at is not None


def test_a_failed_cli_ingest_is_recorded_with_its_reason(tmp_path):
    database = f"sqlite:///{tmp_path / 'jobs.db'}"
    env = {"WAITR_STORE_URL": f"oxigraph:{tmp_path / 'kg'}", "WAITR_DATABASE_URL": database}
    empty = tmp_path / "empty.nc"
    empty.write_bytes(b"")
    done = run_waitr("ingest", empty, env=env)
    assert done.returncode == 2
    (job,) = recorded_jobs(database)
    assert job.status == "failed" and job.dataset == "empty"
    # The reason on record is the one line the user saw.
    assert job.error and job.error in done.stderr


def test_a_failure_that_cannot_be_recorded_leaves_the_runs_own_error(tmp_path):
    from sqlalchemy import create_engine, text

    from app.ingest.recorded import RecordedRun
    from tests.conftest import make_settings

    settings = make_settings(tmp_path)
    record = RecordedRun(settings, "source.nc", "gulf")
    engine = create_engine(settings.database_url)
    with engine.begin() as connection:
        connection.execute(text("DROP TABLE ingest_job"))
    engine.dispose()
    record.failed("the source is broken")  # must not raise: the caller raises the real error
