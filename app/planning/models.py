"""What a plan request asks for and what the planning service answers (pydantic v2).

The HTTP layer (app.api) serves these bodies as they are, and the CLI builds them too; they
live with the service so that nothing below app.api imports it.
"""

from datetime import datetime
from typing import Annotated, Literal

from pydantic import (
    AwareDatetime,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    PrivateAttr,
    field_validator,
    model_validator,
)

from app.holds.model import Hold
from app.kg.terms import ID_PATTERN, NAME_PATTERN

PlannerName = Literal["waitr", "greedy", "greedy-reachable", "oracle"]
PredictorName = Literal["forecast", "persistence", "ted", "blend", "station", "oracle"]
TargetName = Literal["waypoints", "all"]

ID_RULE = "letters, digits, '.', '_', '~', '-' (1-100, the first a letter or digit)"
NAME_RULE = "letters, digits, '_', '.', '-' (1-64, the first a letter or digit)"
# Below this an agent barely moves in a frame (4.3 km a day): a plan for it is a typo's.
MIN_SPEED_MPS = 0.05
MAX_SPEED_MPS = 10.0


def _not_a_number(value):
    """The value unless it is a number: pydantic would read one as a Unix time."""
    try:
        float(value)
    except (TypeError, ValueError):
        return value
    raise ValueError("a time is ISO 8601 with a time zone, such as 2024-01-02T00:00:00Z")


# A time as the API takes it: an ISO 8601 string, as the schema says (never a number).
IsoTime = Annotated[datetime, BeforeValidator(_not_a_number)]
AwareIsoTime = Annotated[AwareDatetime, BeforeValidator(_not_a_number)]


class Position(BaseModel):
    """A point in WGS 84 degrees."""

    model_config = ConfigDict(extra="forbid", strict=True)

    lat: float = Field(ge=-90, le=90)
    lon: float = Field(ge=-180, le=180)


class AgentIn(BaseModel):
    """One AUV to plan for."""

    model_config = ConfigDict(extra="forbid", strict=True)

    id: str = Field(pattern=ID_PATTERN, description=f"the agent's id: {ID_RULE}")
    position: Position
    speed_mps: float = Field(ge=MIN_SPEED_MPS, le=MAX_SPEED_MPS)
    observation_radius_km: float | None = Field(None, gt=0, le=500)
    recovery: Position | None = Field(None, description="where the plan must end")
    endurance_h: float | None = Field(
        None, gt=0, le=24 * 365, description="hours the agent can keep moving from the start"
    )


class PlanRequest(BaseModel):
    """POST /v1/plans."""

    # Strict: JSON true is not 1, nor "2" a number, as the schema says (FastAPI validates the
    # parsed body in Python mode, whose lax rules would take them).
    model_config = ConfigDict(extra="forbid", populate_by_name=True, strict=True)

    # Hard ceilings; the service's own limits (WAITR_MAX_AGENTS, WAITR_MAX_HORIZON) are lower.
    agents: list[AgentIn] = Field(min_length=1, max_length=1000)
    planner: PlannerName = "waitr"
    dataset: str | None = Field(
        None, pattern=NAME_PATTERN, description=f"a data-set name: {NAME_RULE}"
    )
    start: IsoTime | None = Field(None, strict=False)  # an ISO 8601 string, as JSON has it
    horizon: int | None = Field(None, ge=1, le=1000)
    gamma: float | None = Field(None, gt=0, le=1)
    lambda_: float | None = Field(None, ge=0, alias="lambda")
    alpha: float | None = Field(None, ge=0)
    beta: float | None = Field(None, ge=0)
    predictor: PredictorName = "forecast"
    target: TargetName = Field(
        "waypoints",
        description="the events worth observing: those within the observation radius of the "
        "top-K waypoints (the paper's POIs), or all",
    )
    reserve: bool = True
    reservation_ttl_s: int | None = Field(None, gt=0, le=30 * 86_400)

    @field_validator("agents")
    @classmethod
    def _unique_ids(cls, agents: list[AgentIn]) -> list[AgentIn]:
        ids = [a.id for a in agents]
        duplicates = sorted({i for i in ids if ids.count(i) > 1})
        if duplicates:
            raise ValueError(f"duplicate agent ids: {', '.join(duplicates)}")
        return agents

    @model_validator(mode="after")
    def _aware_start(self) -> "PlanRequest":
        if self.start is not None and self.start.tzinfo is None:
            raise ValueError("start must carry a time zone (for example 2024-01-02T00:00:00Z)")
        return self


class StepOut(BaseModel):
    """Where an agent is in one frame of its plan."""

    frame: int
    time: datetime
    waypoint: str
    kind: str
    lat: float
    lon: float
    expected_events: float
    hazard_exposure: float
    distance_km: float
    significant: bool = Field(
        False, description="TED flagged this waypoint as dynamically significant in this frame"
    )
    node_events: int | None = Field(
        None,
        description="events within the data set's observation radius of this node in this "
        "frame, when the plan was made (what GET compares to tell a stale plan)",
    )


class AgentPlanOut(BaseModel):
    """One agent's part of a plan."""

    agent_id: str
    speed_mps: float
    observation_radius_km: float
    start_offset_km: float = Field(description="from the requested position to the start node")
    steps: list[StepOut]
    expected_events: float
    score: float


class ReservationOut(Hold):
    """A hold of one waypoint for one interval by one agent."""


class StaleStep(BaseModel):
    """A step whose node has gained or lost events since the plan was made."""

    agent_id: str
    frame: int
    time: datetime
    waypoint: str
    events_then: int
    events_now: int | None = Field(description="null: the frame or node is no longer in the graph")


class PlanOut(BaseModel):
    """A plan as POST /v1/plans and GET /v1/plans/{id} return it."""

    id: str
    planner: str
    predictor: str
    target: str = "waypoints"
    dataset: str
    status: str
    kg_version: str
    created_at: datetime
    start: datetime
    horizon: int
    agents: list[AgentPlanOut]
    reservations: list[ReservationOut]
    solver: dict | None = Field(
        None, description="oracle only: status, objective, bound, gap and seconds of the MILP"
    )
    stale: bool = Field(
        False,
        description="an ingest since the plan was made changed the events at some of its steps "
        "(POST /v1/plans/{id}/replan plans again)",
    )
    stale_steps: list[StaleStep] = Field(default_factory=list)
    replaces: str | None = Field(None, description="the plan this one re-planned")
    # Set on the first response returned again for a retried Idempotency-Key (a header says so).
    _replayed: bool = PrivateAttr(False)

    @property
    def replayed(self) -> bool:
        """Whether this is a stored first response returned again."""
        return self._replayed

    def mark_replayed(self) -> None:
        """Mark this as a stored first response returned again."""
        self._replayed = True
