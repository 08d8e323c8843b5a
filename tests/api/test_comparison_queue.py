"""The comparison queue: one runs at a time, a few may wait, and no one waits forever.

And the optimum's worker: one solve at a time in the background, a bounded queue and results.
"""

import threading
import time

import pytest

from app.api.comparison import (
    MAX_WAITING,
    PENDING,
    Comparisons,
    Optima,
    compare,
    solve_optimum,
    with_optimum,
)
from app.config import Settings
from app.errors import BusyError, NoFeasiblePlanError
from app.kg.store import EmbeddedStore
from app.planner.evaluate import PlannerSpec


@pytest.fixture
def store():
    """An empty in-memory store: these requests never get as far as reading it."""
    store = EmbeddedStore()
    yield store
    store.close()


def _ask(cache, store, settings):
    return compare(
        cache, store, "gulf", agents=2, horizon=3,
        specs=[PlannerSpec("waitr", "waitr")], settings=settings,
    )  # fmt: skip


def test_a_request_that_waits_past_the_queue_timeout_is_told_busy(store):
    cache = Comparisons()
    settings = Settings(plan_queue_timeout_s=0.2)
    cache.lock.acquire()  # another comparison is computing
    try:
        started = time.monotonic()
        with pytest.raises(BusyError):
            _ask(cache, store, settings)
        assert 0.2 <= time.monotonic() - started < 5
    finally:
        cache.lock.release()
    assert cache.waiting == 0


def test_a_full_queue_refuses_at_once(store):
    cache = Comparisons()
    settings = Settings(plan_queue_timeout_s=30)
    cache.lock.acquire()
    waiters = [
        threading.Thread(target=_refused_later, args=(cache, store, settings))
        for _ in range(MAX_WAITING)
    ]
    for thread in waiters:
        thread.start()
    deadline = time.monotonic() + 10
    while cache.waiting < MAX_WAITING and time.monotonic() < deadline:
        time.sleep(0.01)
    try:
        assert cache.waiting == MAX_WAITING
        started = time.monotonic()
        with pytest.raises(BusyError):
            _ask(cache, store, settings)
        assert time.monotonic() - started < 1  # refused without waiting
    finally:
        cache.lock.release()
    for thread in waiters:
        thread.join(timeout=30)
    assert cache.waiting == 0


def _refused_later(cache, store, settings):
    """A waiter: once the lock is free it computes on the empty store, which has no data set."""
    try:
        _ask(cache, store, settings)
    except Exception:  # noqa: BLE001 - any answer will do; the test counts the waiters
        pass


def test_a_cached_report_is_answered_while_another_computes(store):
    cache = Comparisons()
    key = (store.version(), "gulf", 2, 3, "waypoints", ("waitr",))
    cache.reports.put(key, {"dataset": "gulf"})
    cache.lock.acquire()
    try:
        assert _ask(cache, store, Settings(plan_queue_timeout_s=0.1)) == {"dataset": "gulf"}
    finally:
        cache.lock.release()


def _until(condition, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


def test_optima_solve_one_at_a_time_and_refuse_past_the_queue():
    optima = Optima(queue_size=1, cache_size=2)
    release = threading.Event()
    running = []

    def solve(name):
        def run():
            running.append(name)
            release.wait(10)
            return {"status": "optimal", "covered": len(running)}

        return run

    try:
        assert optima.lookup("a", solve("a")) == PENDING  # taken by the worker
        _until(lambda: running == ["a"])
        assert optima.lookup("b", solve("b")) == PENDING  # queued
        assert optima.lookup("c", solve("c")) == PENDING  # refused: the queue is full
        assert optima.lookup("a", solve("a")) == PENDING  # asked again: not queued twice
        release.set()
        _until(lambda: optima.lookup("b", solve("b")) != PENDING)
        assert running == ["a", "b"]
        assert optima.lookup("a", solve("a")) == {"status": "optimal", "covered": 1}
        # "c" was refused, so asking again queues it now.
        assert optima.lookup("c", solve("c")) == PENDING
        _until(lambda: optima.lookup("c", solve("c")) != PENDING)
        assert running == ["a", "b", "c"]
        # At most cache_size results are kept: "b", the least recently asked for, went.
        assert optima.lookup("a", solve("a")) != PENDING
        assert optima.lookup("b", solve("b")) == PENDING
    finally:
        release.set()
        optima.stop(timeout_s=10)
    assert not optima.alive
    assert optima.lookup("d", solve("d")) == PENDING  # stopped: nothing more is solved


def test_a_failed_solve_is_an_answer_not_an_error():
    optima = Optima()

    def infeasible():
        raise NoFeasiblePlanError("no joint plan")

    def broken():
        raise RuntimeError("internal detail")

    try:
        optima.lookup("x", infeasible)
        optima.lookup("y", broken)
        _until(lambda: optima.lookup("y", broken) != PENDING)
        assert optima.lookup("x", infeasible) == {"status": "failed", "message": "no joint plan"}
        failed = optima.lookup("y", broken)
        assert failed["status"] == "failed" and "internal detail" not in failed["message"]
    finally:
        optima.stop()


def test_an_optimum_of_an_old_graph_version_is_not_solved(store):
    result = solve_optimum(Comparisons(), store, "gulf", store.version() + 1, 2, "all", Settings())
    assert result["status"] == "failed" and "graph changed" in result["message"]


def test_each_planner_gets_its_share_of_the_optimum_without_touching_the_cache():
    report = {"total": 10, "planners": {"waitr": {"covered": 6}, "greedy": {"covered": 0}}}
    pending = with_optimum(report, PENDING)
    assert pending["optimum"] == PENDING
    assert [p["ratio_to_optimum"] for p in pending["planners"].values()] == [None, None]
    ready = with_optimum(report, {"status": "optimal", "covered": 8})
    assert [p["ratio_to_optimum"] for p in ready["planners"].values()] == [0.75, 0.0]
    assert report == {"total": 10, "planners": {"waitr": {"covered": 6}, "greedy": {"covered": 0}}}
    nothing = with_optimum(report, {"status": "optimal", "covered": 0})
    assert [p["ratio_to_optimum"] for p in nothing["planners"].values()] == [None, 1.0]
