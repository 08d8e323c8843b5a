"""Request dependencies: the services that the lifespan opened."""

from typing import Annotated

from fastapi import Depends, Request

from app.api.security import authorize
from app.auth import Caller
from app.config import Settings
from app.kg.remote import RemoteStore
from app.kg.store import EmbeddedStore
from app.planning.service import PlanningService


def get_planning(request: Request) -> PlanningService:
    """The planning service of this app."""
    return request.app.state.planning


def get_store(request: Request) -> EmbeddedStore | RemoteStore:
    """The knowledge-graph store of this app."""
    return request.app.state.store


def get_app_settings(request: Request) -> Settings:
    """The settings this app was created with."""
    return request.app.state.settings


PlanningDep = Annotated[PlanningService, Depends(get_planning)]
StoreDep = Annotated[EmbeddedStore | RemoteStore, Depends(get_store)]
SettingsDep = Annotated[Settings, Depends(get_app_settings)]
# The app runs authorize on every route; FastAPI reuses its answer for this alias.
CallerDep = Annotated[Caller, Depends(authorize)]
