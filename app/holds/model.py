"""What the holds repository takes and gives: plan, agent, step and hold specs to store, the
one projection of a stored reservation (Hold), and the one rule of when a hold counts.

Plain values, no database access: the planning code and its unit tests use them as they are.
"""

from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

from pydantic import BaseModel, ConfigDict

from app.db import new_id


def is_live(status: str, expires_at: datetime, now: datetime) -> bool:
    """The expiry rule: a hold counts while it is held and its expiry is still ahead.

    A hold past its expiry counts as expired from that instant, swept or not (the repository
    writes the same rule in SQL, next to its `_live`).
    """
    return status == "held" and expires_at > now


def iso(value: datetime) -> str:
    """A time as the API writes it: ISO 8601 in UTC with a Z."""
    return value.astimezone(UTC).isoformat().replace("+00:00", "Z")


class Hold(BaseModel):
    """A stored reservation as readers see it: its status with expiry applied at read (the
    API serves it as it is, as ReservationOut)."""

    model_config = ConfigDict(frozen=True)

    id: str
    plan_id: str
    agent_id: str
    waypoint: str
    start: datetime
    end: datetime
    status: str
    expires_at: datetime

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready, keyed as ReservationConflictError details are."""
        return {
            "reservation_id": self.id,
            "plan_id": self.plan_id,
            "agent_id": self.agent_id,
            "waypoint": self.waypoint,
            "start": iso(self.start),
            "end": iso(self.end),
            "status": self.status,
            "expires_at": iso(self.expires_at),
        }


@dataclass(frozen=True, kw_only=True)
class PlanSpec:
    """The plan row to store: who planned it, on what, and the API request and response."""

    planner: str
    dataset: str | None = None
    kg_version: str | None = None
    request: dict[str, Any] | None = None
    response: dict[str, Any] | None = None
    id: str = field(default_factory=new_id)
    # A client's Idempotency-Key: a second plan with it is not stored, the first is returned.
    idempotency_key: str | None = None
    request_hash: str | None = None
    # The API key that asked for the plan ("" in an open service); keys are scoped to it.
    owner_key_id: str = ""


@dataclass(frozen=True, kw_only=True)
class AgentSpec:
    """An agent as the plan request describes it (upserted into the agent table)."""

    id: str
    speed_mps: float
    observation_radius_km: float | None = None


@dataclass(frozen=True, kw_only=True)
class StepSpec:
    """One planned step of one agent."""

    agent_id: str
    step_index: int
    frame_index: int
    frame_time: datetime
    waypoint: str
    lat: float
    lon: float
    expected_events: float = 0.0
    hazard_exposure: float = 0.0


@dataclass(frozen=True)
class HoldRequest:
    """A reservation to take: agent_id holds waypoint for [start, end).

    id is chosen here rather than by the database so the caller can put the reservation ids
    into the response body it stores with the plan.
    """

    agent_id: str
    waypoint: str
    start: datetime
    end: datetime
    id: str = field(default_factory=new_id)
    expires_at: datetime | None = None  # None: now + the plan's ttl_s

    def as_held(self, plan_id: str) -> Hold:
        """The Hold this request becomes once plan_id holds it (expires_at must be set)."""
        return Hold(
            id=self.id,
            plan_id=plan_id,
            agent_id=self.agent_id,
            waypoint=self.waypoint,
            start=self.start,
            end=self.end,
            status="held",
            expires_at=self.expires_at,
        )

    def as_dict(self, plan_id: str) -> dict[str, Any]:
        """JSON-ready, keyed as ReservationConflictError details are."""
        return {
            "reservation_id": self.id,
            "plan_id": plan_id,
            "agent_id": self.agent_id,
            "waypoint": self.waypoint,
            "start": iso(self.start),
            "end": iso(self.end),
        }
