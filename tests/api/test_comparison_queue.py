"""The comparison queue: one runs at a time, a few may wait, and no one waits forever."""

import threading
import time

import pytest

from app.api.comparison import MAX_WAITING, Comparisons, compare
from app.config import Settings
from app.errors import BusyError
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
    key = (store.version(), "gulf", 2, 3, ("waitr",))
    cache.reports.put(key, {"dataset": "gulf"})
    cache.lock.acquire()
    try:
        assert _ask(cache, store, Settings(plan_queue_timeout_s=0.1)) == {"dataset": "gulf"}
    finally:
        cache.lock.release()
