"""Schemathesis fuzzes every operation of a live `waitr serve`, as each role and with no key.

The service runs as a child process over a copy of the ingested synthetic store, with one API
key per role in a fresh database (SQLite, and PostgreSQL with WAITR_TEST_DATABASE_URL); the
schemathesis command line runs `--checks all` (but the unsound checks of
tests/fuzz_support.EXCLUDED_CHECKS) with a fixed seed, once per caller. Every response must
be documented and conform to the schema, none may be a 5xx, and the server's log must hold no
traceback. bench/fuzz.sh runs the same with many more examples.
"""

import pytest

from tests.fuzz_support import CALLERS, fuzz_service, server_log

pytestmark = pytest.mark.slow

SEED = 20261215
# Per operation and phase: about 900 requests per caller (the coverage phase sends its own
# boundary cases besides), 3,500 in all, in about a minute.
MAX_EXAMPLES = 5
MIN_REQUESTS = 1000


def test_every_operation_as_every_caller(ingested_kg, empty_db_url, tmp_path):
    """Zero failed checks, zero 5xx, over at least MIN_REQUESTS generated requests."""
    runs = fuzz_service(ingested_kg, empty_db_url, tmp_path, max_examples=MAX_EXAMPLES, seed=SEED)
    total = sum(run.requests for run in runs)
    print(f"\nfuzz: {total} requests:", *(run.line() for run in runs), sep="\n  ")
    assert [run.caller for run in runs] == [role or "anonymous" for role in CALLERS]
    for run in runs:
        assert not run.failures, f"{run.caller}: {dict(run.failures)}\n{run.output[-20000:]}"
        assert run.exit_code == 0, f"{run.caller}: exit {run.exit_code}\n{run.output[-20000:]}"
        # A 5xx, or a request the server never answered.
        broken = {s: n for s, n in run.statuses.items() if s == "no response" or s >= 500}
        assert not broken, f"{run.caller}: {broken}\n{run.output[-20000:]}"
    by_caller = {run.caller: run.statuses for run in runs}
    # Each caller was refused where it should be: a stranger 401, lower roles 403.
    assert by_caller["anonymous"][401] > 0
    assert by_caller["analyst"][403] > 0 and by_caller["planner"][403] > 0
    # Plans were made and released, not only refused: the fuzzer reached the planner.
    assert by_caller["planner"][201] > 0 and by_caller["admin"][201] > 0
    # No exception that no handler expected, not even in a background ingest job.
    log = server_log(tmp_path)
    assert "Traceback" not in log, log[-20000:]
    assert total >= MIN_REQUESTS
