"""The FastAPI application: create_app(settings) opens the store and the database."""

import logging
from contextlib import asynccontextmanager

from fastapi import FastAPI

from app.api import errors as api_errors
from app.api import features, health, plans, sparql
from app.config import Settings, get_settings
from app.db import make_engine, session_factory, upgrade
from app.demo import ensure_demo_data
from app.kg.ontology import ensure_tbox
from app.kg.store import open_store
from app.planning import PlanningService

log = logging.getLogger("waitr")


def create_app(settings: Settings | None = None) -> FastAPI:
    """The service; its lifespan opens the store and migrates the database."""
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        store = open_store(settings.store_url, base_iri=settings.base_iri)
        ensure_tbox(store)
        if settings.demo:
            ensure_demo_data(store, settings)
        upgrade(settings.database_url)
        engine = make_engine(settings.database_url)
        app.state.settings = settings
        app.state.store = store
        app.state.engine = engine
        app.state.planning = PlanningService(
            store=store, sessions=session_factory(engine), settings=settings
        )
        log.info("store %s, database %s", settings.store_url, settings.database_url)
        try:
            yield
        finally:
            engine.dispose()
            store.close()

    app = FastAPI(
        title="WAITR-KG",
        version="0.1.0",
        description="Knowledge-graph path planning for AUV fleets over HYCOM data (WAITR).",
        lifespan=lifespan,
    )
    api_errors.install(app)
    app.include_router(health.router)
    app.include_router(plans.router)
    app.include_router(sparql.router)
    app.include_router(features.router)
    return app
