"""The demo scenario of `waitr serve --demo`: a synthetic Gulf, ingested once."""

from __future__ import annotations

import logging
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING

from app.config import Settings
from app.kg.pathlets import list_datasets
from app.kg.store import AnyStore

if TYPE_CHECKING:
    from app.ingest.jobs import IngestReport

log = logging.getLogger("waitr.demo")

DEMO_DATASET = "gulf-demo"
DEMO_SEED = 7
DEMO_STEPS = 8


def ensure_demo_data(store: AnyStore, settings: Settings) -> IngestReport | None:
    """On an empty store, synthesise a week of Gulf data from today and ingest it."""
    if list_datasets(store):
        return None
    # Imported here: only an empty store needs the synthesiser (and its land mask), the
    # readers and the ingest.
    from app.ingest.jobs import run_ingest
    from app.ingest.products import ingest_options
    from app.ingest.synth import write_synthetic

    today = datetime.now(UTC).strftime("%Y-%m-%dT00:00:00")
    path = Path(settings.demo_dir) / f"{DEMO_DATASET}.nc"
    path.parent.mkdir(parents=True, exist_ok=True)
    log.info("empty store: writing the demo scenario to %s", path)
    write_synthetic(path, seed=DEMO_SEED, frames=DEMO_STEPS, hours_per_frame=24.0, start=today)
    report = run_ingest(store, str(path), dataset=DEMO_DATASET, options=ingest_options(settings))
    log.info("demo data set ingested: %s", report.counts)
    return report
