"""Planner inputs prepared before anyone asks: a thread that, for each graph version (and each
new current frame), reads the default data set's whole pathlet over the default window and
builds its reach tables, so that the first plan finds them cached (and runs the service's
further preparations, such as the comparison's whole region). Until a new version is
prepared, plans that the previous one's inputs cover stay on it (PlanningInputs.mark_prepared)."""

import logging
import threading
import time
from collections.abc import Callable, Sequence
from datetime import UTC, datetime

from app.config import Settings
from app.errors import WaitrError
from app.memory import release_freed_memory
from app.periodic import Periodic
from app.planner.movement import build_reach_table
from app.planning.inputs import GraphMoved, PlanningInputs
from app.planning.problem import plan_window

log = logging.getLogger("waitr.planning")

# How often the thread looks for a new graph version or a new current frame.
POLL_S = 1.0
STARTING, WARMING, READY, FAILED = "starting", "warming", "ready", "failed"


class InputWarmer:
    """Prepares PlanningInputs for the newest graph version in the background.

    status() says what it has done: `ready` once the inputs of the version it last saw are
    cached (or there is nothing to prepare), `warming` while it reads them, `failed` when that
    read failed (plans then read their own, as without it).
    """

    def __init__(
        self,
        inputs: PlanningInputs,
        settings: Settings,
        *,
        also: Sequence[Callable[[str, int], None]] = (),
        poll_s: float = POLL_S,
    ) -> None:
        self.inputs = inputs
        self.settings = settings
        self.also = also  # more to prepare for (data set, version): the comparison's region
        self._state = STARTING
        self._version: int | None = None  # the version of the last completed preparation
        self._seconds: float | None = None
        self._done_key: tuple | None = None
        self._lock = threading.Lock()
        self._loop = Periodic("input-warmer", poll_s, self.prepare, at_once=True)

    def start(self) -> None:
        """Start preparing in the background."""
        self._loop.start()

    def stop(self) -> None:
        """Stop, waiting (for a while) for a round in progress."""
        self._loop.stop()

    def status(self) -> dict:
        """The state, the graph version last prepared and how long that took."""
        with self._lock:
            return {"state": self._state, "kg_version": self._version, "seconds": self._seconds}

    @property
    def prepared_once(self) -> bool:
        """Whether a first preparation has ended (ready or failed): the service is warm."""
        with self._lock:
            return self._version is not None or self._state in (READY, FAILED)

    def prepare(self, now: datetime | None = None) -> None:
        """Prepare the inputs of the current version and window, unless already done."""
        try:
            version = self.inputs.store.version()
            target = self._target(version, now or _now())
        except WaitrError as exc:
            self._set(FAILED, None, None, f"cannot read the graph: {exc.message}")
            return
        if target is None:
            # Nothing to plan over (no data set, or one step only): nothing to prepare.
            self.inputs.mark_prepared(version)
            self._set(READY, version, 0.0)
            return
        context, window = target
        key = (version, context.dataset, tuple(f.index for f in window))
        if key == self._done_key:
            return
        self._set(WARMING, self._version, self._seconds)
        began = time.perf_counter()
        try:
            self._prepare(version, context, window)
        except GraphMoved:
            return  # a newer version committed meanwhile: the next round prepares that one
        except Exception as exc:  # noqa: BLE001 - a failed preparation must not end the thread
            log.exception("preparing the planner inputs of version %s failed", version)
            self.inputs.mark_prepared(version)  # plans read their own inputs of it
            self._set(FAILED, self._version, None, str(exc))
            self._done_key = key
            return
        self._done_key = key
        release_freed_memory()  # the read's transient results, so that idle means small
        self._set(READY, version, round(time.perf_counter() - began, 3))
        log.info("planner inputs of graph version %s ready in %.2f s", version, self._seconds)

    def _target(self, version: int, now: datetime):
        """The default data set's context and the window a plan made now with the defaults
        would use, or None when there is nothing to plan over."""
        try:
            # As a plan that names no data set finds it (cached under its name too).
            context = self.inputs.context(version, None)
            return context, plan_window(context.frames, None, None, self.settings.horizon, now)
        except WaitrError:
            return None

    def _prepare(self, version: int, context, window) -> None:
        """Read the whole data set's pathlet over the window and build its reach tables."""
        s = self.settings
        if context.extent is None:
            self.inputs.mark_prepared(version)  # no node to plan over: nothing to prepare
            return
        before = context.frames[window[0].index - 1] if window[0].index > 0 else None
        found = self.inputs.pathlet(
            context, window, before, [context.extent], s.observation_radius_km, version
        )
        n = len(found.nodes)
        for speed in s.warm_speeds_mps:
            for frame in found.frames[:-1]:
                if self._loop.stopping:
                    return
                table = (frame.index, float(speed))  # as movement.reach_table keys it
                if table not in found.reach_cache:
                    found.reach_cache[table] = build_reach_table(frame, n, speed)
        if self.inputs.store.version() != version:
            raise GraphMoved()  # what was read may mix two versions: the next round reads it
        # Plans may move to this version now; the further preparations are not theirs.
        self.inputs.mark_prepared(version)
        for prepare in self.also:
            if not self._loop.stopping:
                prepare(context.dataset, version)

    def _set(self, state: str, version, seconds, problem: str | None = None) -> None:
        with self._lock:
            self._state, self._version, self._seconds = state, version, seconds
        if problem:
            log.warning("planner inputs not prepared: %s", problem)


def _now() -> datetime:
    return datetime.now(UTC)
