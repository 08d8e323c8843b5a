"""/v1/plans and /v1/reservations."""

from fastapi import APIRouter, Response, status

from app.api.deps import PlanningDep
from app.api.schemas import ErrorOut, PlanOut, PlanRequest, ReservationOut

ERRORS = {
    404: {"model": ErrorOut, "description": "no such plan or reservation"},
    409: {"model": ErrorOut, "description": "no data ingested, or the waypoints are held"},
    422: {"model": ErrorOut, "description": "invalid request (the field is named)"},
}

router = APIRouter(prefix="/v1", tags=["plans"], responses=ERRORS)


@router.post("/plans", status_code=status.HTTP_201_CREATED, response_model=PlanOut)
def create_plan(body: PlanRequest, response: Response, planning: PlanningDep) -> PlanOut:
    """Plan for the agents and hold each step's waypoint for its frame."""
    plan = planning.create_plan(body)
    response.headers["Location"] = f"/v1/plans/{plan.id}"
    return plan


@router.get("/plans/{plan_id}", response_model=PlanOut)
def get_plan(plan_id: str, planning: PlanningDep) -> PlanOut:
    """A plan with its reservations as they stand now."""
    return planning.get_plan(plan_id)


@router.post("/plans/{plan_id}/replan", status_code=status.HTTP_201_CREATED, response_model=PlanOut)
def replan(plan_id: str, response: Response, planning: PlanningDep) -> PlanOut:
    """Plan again over the graph as it is now; the old plan's holds are released atomically."""
    plan = planning.replan(plan_id)
    response.headers["Location"] = f"/v1/plans/{plan.id}"
    return plan


@router.delete("/plans/{plan_id}", status_code=status.HTTP_204_NO_CONTENT)
def delete_plan(plan_id: str, planning: PlanningDep) -> Response:
    """Release a plan and its reservations."""
    planning.delete_plan(plan_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.get("/reservations", response_model=list[ReservationOut])
def list_reservations(
    planning: PlanningDep,
    agent_id: str | None = None,
    waypoint: str | None = None,
    active: bool | None = None,
) -> list[ReservationOut]:
    """Reservations, filtered by agent, waypoint and whether they still hold."""
    return planning.list_reservations(agent_id=agent_id, waypoint=waypoint, active=active)
