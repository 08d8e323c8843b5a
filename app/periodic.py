"""A daemon thread that runs one task at an interval until it is stopped."""

import logging
import threading
from collections.abc import Callable

log = logging.getLogger("waitr")


class Periodic:
    """Runs task every interval_s on a thread of its own (first at once if at_once)."""

    def __init__(
        self, name: str, interval_s: float, task: Callable[[], None], *, at_once: bool
    ) -> None:
        self.interval_s = interval_s
        self.task = task
        self.at_once = at_once
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    @property
    def stopping(self) -> bool:
        """Whether stop() was called: a long task ends early when it sees this."""
        return self._stop.is_set()

    def start(self) -> None:
        """Start running the task in the background."""
        self._thread.start()

    def stop(self, timeout_s: float = 30) -> None:
        """Stop, waiting (for at most timeout_s) for a task in progress."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=timeout_s)

    def _run(self) -> None:
        if self.at_once:
            self._run_once()
        while not self._stop.wait(self.interval_s):
            self._run_once()

    def _run_once(self) -> None:
        try:
            self.task()
        except Exception:
            # One failed round must not end the thread: the next one tries again.
            log.exception("a round of %s failed", self._thread.name)
