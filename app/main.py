"""The FastAPI application: create_app(settings) opens the store and the database."""

import asyncio
import logging
import re
from contextlib import asynccontextmanager
from functools import partial
from pathlib import Path

from fastapi import Depends, FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.staticfiles import StaticFiles
from sqlalchemy.engine import make_url
from sqlalchemy.exc import ArgumentError

from app.api import comparison, graph_store, health, ingest, map_page, ogc, plans, sparql
from app.api import errors as api_errors
from app.api.features import routes as features
from app.api.middleware import BodyLimit, CrossSiteGuard, RequestLog
from app.api.openapi import complete_schema
from app.api.security import KeyRing, authorize
from app.auth import any_active_key
from app.config import Settings, get_settings
from app.db import make_engine, session_factory, upgrade
from app.demo import ensure_demo_data
from app.ingest.state import link_committed_frames
from app.ingest.worker import IngestWorker
from app.kg.analyst import LocalAnalyst, RemoteAnalyst
from app.kg.ontology import ensure_tbox
from app.kg.open_store import open_configured_store
from app.kg.remote import RemoteStore
from app.metrics import Metrics
from app.planning.graph_sync import ExpirySweeper
from app.planning.service import PlanningService
from app.planning.warmup import InputWarmer

log = logging.getLogger("waitr")
STATIC = Path(__file__).resolve().parent / "api" / "static"


def open_analyst(store, settings: Settings):
    """The engine that runs analysts' SPARQL queries on this store."""
    if isinstance(store, RemoteStore):
        return RemoteAnalyst(store, workers=settings.sparql_max_concurrent)
    # Next to an on-disk store, so that its snapshots are hard links on the same file system.
    folder = f"{store.path}.analyst" if store.path else None
    return LocalAnalyst(store, workers=settings.sparql_max_concurrent, folder=folder)


def shown_url(url: str) -> str:
    """A URL fit for the log: any password in it masked."""
    try:
        return make_url(url).render_as_string(hide_password=True)
    except ArgumentError:
        # Not a database URL (a store's oxigraph:PATH or http URL): mask user:password@.
        return re.sub(r"//[^/@]*@", "//***@", url)


def create_app(settings: Settings | None = None) -> FastAPI:
    """The service; its lifespan opens the store and migrates the database."""
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        store = open_configured_store(settings)
        link_committed_frames(store)
        ensure_tbox(store)
        if settings.demo:
            ensure_demo_data(store, settings)
        upgrade(settings.database_url)
        engine = make_engine(settings.database_url, settings.database_lock_wait_s)
        with session_factory(engine)() as session:
            closed = any_active_key(session=session)
        app.state.keys = KeyRing(
            session_factory(engine), cache_s=settings.auth_cache_s, closed=closed
        )
        if not closed:
            log.warning(
                "no API keys: the service is open to everyone who can reach it "
                "(make one with 'waitr keys create --role admin')"
            )
        app.state.settings = settings
        app.state.store = store
        app.state.analyst = open_analyst(store, settings)
        app.state.engine = engine
        app.state.planning = PlanningService(
            store=store, sessions=session_factory(engine), settings=settings, metrics=metrics
        )
        metrics.watch_active_reservations(app.state.planning.count_active_reservations)
        app.state.ingest = IngestWorker(
            store=store, sessions=session_factory(engine), settings=settings, metrics=metrics
        )
        app.state.ingest.start()
        app.state.sweeper = ExpirySweeper(app.state.planning, settings.reservation_sweep_s)
        app.state.sweeper.start()
        region = partial(comparison.prepare_region, app.state.comparisons, store, settings)
        app.state.warmer = InputWarmer(app.state.planning.inputs, settings, also=[region])
        if settings.warm_inputs:
            app.state.warmer.start()
        shown = shown_url(settings.store_url), shown_url(settings.database_url)
        log.info("store %s, database %s", *shown)
        try:
            yield
        finally:
            # First: the running ingest still writes the store and the database.
            await asyncio.to_thread(app.state.ingest.stop)
            await asyncio.to_thread(app.state.sweeper.stop)
            await asyncio.to_thread(app.state.warmer.stop)
            # A running optimum solve reads the store: it ends (or is left) before the store shuts.
            await asyncio.to_thread(app.state.comparisons.stop)
            await app.state.analyst.close()
            engine.dispose()
            store.close()

    app = FastAPI(
        title="WAITR-KG",
        version="0.1.0",
        description="Knowledge-graph path planning for AUV fleets over HYCOM data (WAITR).",
        lifespan=lifespan,
        # Every route checks its caller against security.ROUTE_ROLES.
        dependencies=[Depends(authorize)],
    )
    # Before the lifespan: the request log counts requests from the first one on.
    metrics = app.state.metrics = Metrics()
    # Caches of the comparison and OGC routes: per app, so that test apps never share them.
    app.state.comparisons = comparison.Comparisons()
    app.state.ogc_features = ogc.FeatureCache()
    api_errors.install(app)
    # Added first, so that it runs inside CORS (and every middleware added later).
    app.add_middleware(sparql.SparqlLane)
    app.add_middleware(BodyLimit, settings=settings)
    origins = [o.strip() for o in settings.cors_origins.split(",") if o.strip()]
    # Inside CORS, so that a listed origin's preflight is answered before any check.
    app.add_middleware(CrossSiteGuard, allowed_origins=origins)
    if origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=origins,
            allow_methods=["GET", "HEAD", "POST", "PUT", "DELETE", "OPTIONS"],
            allow_headers=["Accept", "Authorization", "Content-Type", "Idempotency-Key"],
            expose_headers=["X-Result-Rows", "X-Request-ID", "Location", "Idempotent-Replayed"],
            max_age=600,
        )
    # Outermost: every request, refused ones too, gets an id and a line in the log.
    app.add_middleware(RequestLog, enabled=settings.access_log, metrics=metrics)
    app.mount("/static", StaticFiles(directory=STATIC, check_dir=False), name="static")
    app.include_router(health.router)
    app.include_router(plans.router)
    app.include_router(ingest.router)
    app.include_router(sparql.router)
    app.include_router(graph_store.router)
    app.include_router(features.router)
    app.include_router(map_page.router)
    app.include_router(comparison.router)
    app.include_router(ogc.router)
    complete_schema(app)
    features.document_geojson(app)
    return app
