"""Service configuration from WAITR_* environment variables (and a .env file)."""

from functools import lru_cache

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Every setting of the service; each can be set as WAITR_<NAME>."""

    model_config = SettingsConfigDict(
        env_prefix="WAITR_", env_file=".env", extra="ignore", populate_by_name=True
    )

    store_url: str = Field("oxigraph:./var/kg", description="oxigraph:PATH, memory:, or http(s)://")
    store_query_url: str | None = None
    store_update_url: str | None = None
    store_gsp_url: str | None = None
    database_url: str = "sqlite:///./var/waitr.db"
    base_iri: str = "https://w3id.org/waitr/"
    sparql_timeout_s: float = 30.0
    sparql_max_rows: int = 100_000
    sparql_max_concurrent: int = Field(2, ge=1, description="analyst queries running at once")
    cors_origins: str = ""
    log_level: str = "INFO"
    access_log: bool = Field(True, description="log one line per HTTP request (the request log)")
    demo: bool = Field(False, description="ingest the demo scenario at start if the store is empty")
    demo_dir: str = "./var/demo"
    host: str = "127.0.0.1"
    port: int = 8000

    # Security (README "Security").
    auth_cache_s: float = Field(
        5.0, ge=0, description="how long a key's lookup is remembered (a revocation's delay)"
    )
    max_body_kb: int = Field(
        1024, gt=0, description="largest request body (uploads have their own limits), KiB"
    )
    max_agents: int = Field(50, ge=1, description="agents in one plan request")
    max_horizon: int = Field(48, ge=1, description="frames one plan may span")
    sparql_max_query_chars: int = Field(
        100_000, gt=0, description="longest SPARQL query or update text"
    )
    graph_store_max_upload_mb: float = Field(
        256.0, gt=0, description="largest RDF body sent to /graph-store, in MiB"
    )
    log_format: str = Field("json", pattern="^(json|text)$", description="json or text logs")

    # Planner defaults (ALGORITHMS.md).
    horizon: int = Field(6, ge=1)
    gamma: float = Field(0.9, gt=0, le=1)
    # 0.001: at 0.01 the distance cost held WAITR to 0.974 of the optimum on a box where 0.001
    # reaches 0.990 (bench_quality); of its 28 cases one lost, by 0.001 of the optimum.
    lambda_: float = Field(0.001, ge=0, alias="WAITR_LAMBDA", description="per km travelled")
    alpha: float = 1.0
    beta: float = 1.0
    mu: float = Field(10.0, ge=0, description="km of weight per unit of hazard exposure")
    confidence_decay: float = Field(0.9, gt=0, le=1, description="c0 of the predictors")
    observation_radius_km: float = Field(55.6, gt=0)
    oracle_time_limit_s: float = Field(20.0, gt=0, description="the MILP's time limit per plan")
    reservation_ttl_s: int = Field(86_400, gt=0)
    reservation_sweep_s: float = Field(
        30.0, gt=0, description="how often expired holds are marked expired in the background"
    )
    warm_inputs: bool = Field(
        True,
        description="prepare the planner's inputs of each new graph version in the background "
        "(the default data set's whole pathlet over the default window, and its reach tables); "
        "/readyz waits for the first",
    )
    warm_speeds_mps: list[float] = Field(
        [1.0], description="agent speeds whose reach tables are prepared ahead (m/s)"
    )
    plan_concurrency: int = Field(
        1, ge=1, description="plans made at once in one process (more processes plan in parallel)"
    )
    plan_queue_timeout_s: float = Field(
        60.0, gt=0, description="how long a plan request waits for its turn before a 503"
    )
    store_lock_wait_s: float = Field(
        10.0,
        gt=0,
        description="how long a Graph Store write or SPARQL update waits for another write "
        "of the store (an ingest's commit) before a 503",
    )
    database_lock_wait_s: float = Field(
        30.0,
        gt=0,
        description="how long a database write waits for a lock another holds before a 503",
    )
    plan_graph_wait_s: float = Field(
        0.5,
        ge=0,
        description="how long a plan request waits for its graph's copy in the store (the "
        "copy goes on after)",
    )
    plan_attempts: int = Field(
        3,
        ge=1,
        description="plans tried per request when concurrent plans take its waypoints; the "
        "last one locks out other holds while it plans, so it cannot lose",
    )

    # Ingest defaults (ALGORITHMS.md).
    waypoints: int = Field(20, ge=1)
    event_percentile: float = Field(95.0, gt=0, lt=100)
    hazard_speed_mps: float = Field(0.5, gt=0)
    bridge_spacing_deg: float = Field(0.25, gt=0)
    nominal_speed_mps: float = Field(1.0, gt=0, description="AUV speed for stored travel times")
    max_load_bytes: int = Field(8 * 1024**3, gt=0)

    # Ingest jobs of POST /v1/ingest.
    ingest_upload_dir: str = Field("./var/uploads", description="where uploads wait for their job")
    ingest_max_upload_mb: float = Field(1024.0, gt=0, description="largest upload, in MiB")
    ingest_allow_urls: bool = Field(
        True, description="POST /v1/ingest may name http(s) and OPeNDAP sources"
    )
    ingest_source_roots: str = Field(
        "", description="':'-separated folders POST /v1/ingest may read paths under (empty: any)"
    )
    ingest_stale_after_s: float = Field(
        60.0, gt=0, description="a job whose heartbeat is this old has lost its process"
    )


@lru_cache
def get_settings() -> Settings:
    """The process-wide settings, read once from the environment."""
    return Settings()
