"""Ingest runs: HYCOM source -> products -> named graphs, written in one transaction."""

import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from app.ingest.hycom import resample
from app.ingest.products import IngestOptions, build_products
from app.ingest.sources import open_source
from app.kg.graph import IngestRunInfo, ingest_run_lines, products_to_graphs
from app.kg.namespace import graph_iri
from app.kg.store import AnyStore
from app.kg.terms import check_name


@dataclass
class IngestReport:
    """What one ingest run did: its id, counts and the Table-2 coverage of its waypoints."""

    run_id: str
    dataset: str
    source: str
    event_variable: str
    counts: dict[str, int]
    coverage_topk: dict[str, float]
    seconds: dict[str, float] = field(default_factory=dict)

    def as_dict(self) -> dict:
        """The report as JSON-ready data."""
        return {
            "run_id": self.run_id,
            "dataset": self.dataset,
            "source": self.source,
            "event_variable": self.event_variable,
            "counts": self.counts,
            "coverage_topk": self.coverage_topk,
            "seconds": self.seconds,
        }


def default_dataset_name(source: str) -> str:
    """A data-set name from a file name: its stem with unsafe characters replaced."""
    stem = Path(source).name.split(".")[0] or "dataset"
    cleaned = "".join(ch if ch.isalnum() or ch in "_.-" else "-" for ch in stem)
    return cleaned.strip("-_.")[:64] or "dataset"


def run_ingest(
    store: AnyStore,
    source: str,
    *,
    dataset: str | None = None,
    options: IngestOptions | None = None,
    progress: Callable[[float, str], None] | None = None,
) -> IngestReport:
    """Ingest one HYCOM source into the store; on any failure the store is left as it was.

    progress, when given, is called with the fraction done (0..1) and the stage now starting.
    """
    started = datetime.now(UTC)
    clock = [time.perf_counter()]
    seconds: dict[str, float] = {}

    def lap(name: str, done: float, next_stage: str) -> None:
        now = time.perf_counter()
        seconds[name] = round(now - clock[0], 3)
        clock[0] = now
        if progress is not None:
            progress(done, next_stage)

    if progress is not None:
        progress(0.0, "open")

    options = options or IngestOptions()
    dataset = check_name(dataset or default_dataset_name(str(source)))
    data = open_source(str(source), event_variable=options.event_variable)
    if options.frame_hours:
        data = resample(data, options.frame_hours)
    lap("open", 0.2, "compute")
    products = build_products(data, dataset=dataset, options=options)
    lap("compute", 0.6, "graph")
    base = store.base_iri
    graphs = products_to_graphs(products, base=base)
    stale = [
        g
        for g in store.graphs()
        if g.startswith(graph_iri("frame", dataset, base=base) + "/") and g not in graphs
    ]
    counts = {
        "frames": products.n_steps,
        "events": products.events.total,
        "hazards": sum(len(h) for h in products.hazards),
        "waypoints": len(products.clustering.waypoints),
        "bridge_nodes": len(products.nodes) - len(products.clustering.waypoints),
        "edges": int(products.segments.a.size),
        "quads": sum(len(lines) for lines in graphs.values()),
    }
    run = IngestRunInfo(str(uuid.uuid4()), str(source), started, datetime.now(UTC))
    prov = ingest_run_lines(products, run, list(graphs), counts, base=base)
    lap("graph", 0.8, "write")
    store.replace_graphs(graphs, drop=stale, append={graph_iri("prov", base=base): prov})
    lap("write", 1.0, "done")
    return IngestReport(
        run_id=run.run_id,
        dataset=dataset,
        source=str(source),
        event_variable=products.event_variable,
        counts=counts,
        coverage_topk=products.clustering.coverage_topk,
        seconds=seconds,
    )
