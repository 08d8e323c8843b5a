"""/v1/plans and /v1/reservations; plans as JSON, or as GeoJSON for Accept: application/geo+json."""

from typing import Annotated, Literal

from fastapi import APIRouter, Header, Query, Request, Response, status

from app.api.deps import CallerDep, PlanningDep
from app.api.features.builders import plan_collection
from app.api.features.routes import geojson_content
from app.api.features.schemas import GeoJSONResponse, PlanCollection
from app.api.negotiation import wants_geojson
from app.api.schemas import (
    AgentIdQuery,
    ErrorOut,
    IriQuery,
    PlanIdPath,
    PlanIdQuery,
    ReservationIdPath,
)
from app.planning.models import AwareIsoTime, PlanOut, PlanRequest, ReservationOut

ERRORS = {
    404: {"model": ErrorOut, "description": "no such plan or reservation"},
    409: {"model": ErrorOut, "description": "no data ingested, or the waypoints are held"},
    422: {"model": ErrorOut, "description": "invalid request (the field is named)"},
}

router = APIRouter(prefix="/v1", tags=["plans"], responses=ERRORS)


IdempotencyKey = Annotated[
    str | None,
    Header(
        alias="Idempotency-Key",
        min_length=1,
        max_length=200,
        pattern=r"^[\x21-\x7e]+$",
        description="a key of the client's choosing: a request sent again with it returns the "
        "first response and holds nothing more",
    ),
]


# The plan routes answer JSON (PlanOut), or GeoJSON (PlanCollection) when Accept asks for it.
NEGOTIATED = "a plan: JSON by default, a FeatureCollection for Accept: application/geo+json"


def _negotiated(plan: PlanOut, request: Request, response: Response, code: int):
    """The plan as the request's Accept header asks: PlanOut, or its GeoJSON with the headers."""
    # Caches must keep the two forms of one URL apart.
    response.headers["Vary"] = "Accept"
    if not wants_geojson(request.headers.get("accept")):
        return plan
    headers = {k: v for k, v in response.headers.items() if k != "content-length"}
    return GeoJSONResponse(plan_collection(plan), status_code=code, headers=headers)


@router.post(
    "/plans",
    status_code=status.HTTP_201_CREATED,
    response_model=PlanOut,
    responses={201: geojson_content(PlanCollection, NEGOTIATED)},
)
def create_plan(
    body: PlanRequest,
    request: Request,
    response: Response,
    planning: PlanningDep,
    caller: CallerDep,
    key: IdempotencyKey = None,
) -> PlanOut:
    """Plan for the agents and hold each step's waypoint for its frame."""
    plan = planning.create_plan(body, idempotency_key=key, owner=caller.key_id)
    response.headers["Location"] = f"/v1/plans/{plan.id}"
    if plan.replayed:
        response.headers["Idempotent-Replayed"] = "true"
    return _negotiated(plan, request, response, status.HTTP_201_CREATED)


@router.get(
    "/plans/{plan_id}",
    response_model=PlanOut,
    responses={200: geojson_content(PlanCollection, NEGOTIATED)},
)
def get_plan(
    plan_id: PlanIdPath, request: Request, response: Response, planning: PlanningDep
) -> PlanOut:
    """A plan with its reservations as they stand now."""
    return _negotiated(planning.get_plan(plan_id), request, response, status.HTTP_200_OK)


@router.post(
    "/plans/{plan_id}/replan",
    status_code=status.HTTP_201_CREATED,
    response_model=PlanOut,
    responses={201: geojson_content(PlanCollection, NEGOTIATED)},
)
def replan(
    plan_id: PlanIdPath,
    request: Request,
    response: Response,
    planning: PlanningDep,
    caller: CallerDep,
) -> PlanOut:
    """Plan again over the graph as it is now; the old plan's holds are released atomically."""
    plan = planning.replan(plan_id, caller=caller)
    response.headers["Location"] = f"/v1/plans/{plan.id}"
    return _negotiated(plan, request, response, status.HTTP_201_CREATED)


@router.delete("/plans/{plan_id}", status_code=status.HTTP_204_NO_CONTENT)
def delete_plan(plan_id: PlanIdPath, planning: PlanningDep, caller: CallerDep) -> Response:
    """Release a plan and its reservations (a planner's own; any plan for an admin)."""
    planning.delete_plan(plan_id, caller=caller)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.get("/reservations", response_model=list[ReservationOut])
def list_reservations(
    planning: PlanningDep,
    agent_id: AgentIdQuery = None,
    waypoint: IriQuery = None,
    plan_id: PlanIdQuery = None,
    active: bool | None = None,
    state: Annotated[
        Literal["held", "released", "expired"] | None,
        Query(alias="status", description="as it stands now: held past expiry counts as expired"),
    ] = None,
    start: Annotated[
        AwareIsoTime | None, Query(description="reservations ending after this time")
    ] = None,
    end: Annotated[
        AwareIsoTime | None, Query(description="reservations starting before this time")
    ] = None,
    limit: Annotated[int, Query(ge=1, le=10_000)] = 1000,
) -> list[ReservationOut]:
    """Reservations by agent, waypoint, plan, status, and overlap with [start, end)."""
    return planning.list_reservations(
        agent_id=agent_id,
        waypoint=waypoint,
        plan_id=plan_id,
        active=active,
        status=state,
        start=start,
        end=end,
        limit=limit,
    )


@router.get("/reservations/{reservation_id}", response_model=ReservationOut)
def get_reservation(reservation_id: ReservationIdPath, planning: PlanningDep) -> ReservationOut:
    """One reservation as it stands now."""
    return planning.get_reservation(reservation_id)


@router.delete("/reservations/{reservation_id}", status_code=status.HTTP_204_NO_CONTENT)
def delete_reservation(
    reservation_id: ReservationIdPath, planning: PlanningDep, caller: CallerDep
) -> Response:
    """Release one reservation; the rest of its plan keeps holding."""
    planning.delete_reservation(reservation_id, caller=caller)
    return Response(status_code=status.HTTP_204_NO_CONTENT)
