"""A bounded, thread-safe map that forgets its least recently used entries: the service's one
in-memory cache (planning contexts and pathlets, comparison reports, OGC feature pages)."""

import threading
from collections import OrderedDict
from collections.abc import Callable


class LRUCache:
    """At most size entries; get and put from any thread; hits and misses counted."""

    def __init__(self, size: int = 8) -> None:
        self.size = size
        self.hits = 0
        self.misses = 0
        self._items: OrderedDict = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key):
        """The cached value for key, or None."""
        with self._lock:
            if key in self._items:
                self.hits += 1
                self._items.move_to_end(key)
                return self._items[key]
            self.misses += 1
            return None

    def forget(self, stale: Callable[[object], bool]) -> None:
        """Drop every entry whose key stale() says is no longer wanted."""
        with self._lock:
            for key in [k for k in self._items if stale(k)]:
                del self._items[key]

    def put(self, key, value) -> None:
        """Remember value for key, forgetting the least recently used beyond size."""
        with self._lock:
            self._items[key] = value
            self._items.move_to_end(key)
            while len(self._items) > self.size:
                self._items.popitem(last=False)
