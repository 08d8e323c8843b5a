"""One plan attempt's transaction over plans and holds: the holds it is planned around, then
the write that holds it."""

from datetime import datetime

from sqlalchemy.orm import Session, sessionmaker

from app.holds import repository
from app.holds.model import Hold


class HoldsUnit:
    """A session for one attempt to plan and hold; used as a context manager.

    exclusive: the holds are locked when they are first read, and stay locked until the plan
    is held in the same transaction, so that attempt cannot lose a race for a waypoint.
    Nothing is locked before that read: the pathlet, which may take seconds, comes first.
    Otherwise the read and the write are transactions of their own, and a plan that took a
    waypoint in between makes the write a ReservationConflictError.
    """

    def __init__(self, sessions: sessionmaker[Session], *, exclusive: bool = False) -> None:
        self.sessions = sessions
        self.exclusive = exclusive
        self.session: Session | None = None

    def __enter__(self) -> "HoldsUnit":
        self.session = self.sessions()
        return self

    def __exit__(self, *exc_info) -> None:
        self.session.close()

    def others(
        self, *, start: datetime, end: datetime, now: datetime, replaces: str | None
    ) -> tuple[list[Hold], dict[str, float | None]]:
        """Others' holds over [start, end) (not those of the plan replaced), and the
        observation radius of each of their agents."""
        if self.exclusive:
            repository.lock_holds(session=self.session)
        holds = repository.active_holds(
            session=self.session, start=start, end=end, now=now, exclude_plan_id=replaces
        )
        agents = repository.get_agents(session=self.session, agent_ids={h.agent_id for h in holds})
        radius = {i: a.observation_radius_km for i, a in agents.items()}
        if not self.exclusive:
            # End the read: planning may take seconds, and an open transaction would hold
            # its snapshot (and, on PostgreSQL, table locks a migration waits for) meanwhile.
            self.session.rollback()
        return holds, radius

    def hold_plan(self, **spec):
        """Store the plan and take its holds (repository.hold_plan) in this unit's session."""
        return repository.hold_plan(session=self.session, **spec)
