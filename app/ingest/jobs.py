"""Ingest runs: a HYCOM source, read step by step -> products -> named graphs (app.kg.staging)."""

import dataclasses
import hashlib
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from app.errors import InvalidSourceError
from app.ingest.fields import HycomData, default_event_variable
from app.ingest.hycom import resample
from app.ingest.products import IngestOptions, build_products, step_durations
from app.ingest.rdf import DatasetWrite, DatasetWriter, IngestRunInfo, SourceFile, ingest_run_lines
from app.ingest.request import default_dataset_name
from app.ingest.sources import netcdf_files, open_source
from app.ingest.state import DatasetState, plan_continuation, read_state
from app.kg.graph import frame_iri
from app.kg.namespace import WAITR, graph_iri
from app.kg.store import AnyStore
from app.kg.terms import check_name, date_time, double, u
from app.kg.terms import stamp as frame_stamp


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
    mode: str = "first"  # "first": a new (or replaced) data set; "continued": added to one
    appended: list[str] = field(default_factory=list)  # stamps of frames new to the data set
    replaced: list[str] = field(default_factory=list)  # stamps of frames whose data changed
    findings: list[str] = field(default_factory=list)  # what validation noted but let through

    def as_dict(self) -> dict:
        """The report as JSON-ready data."""
        return dataclasses.asdict(self)


def source_files(source: str) -> list[SourceFile]:
    """Size and SHA-256 of each local file a source reads (none for URLs)."""
    if "://" in source:
        return []
    path = Path(source)
    paths = [path] if path.is_file() else netcdf_files(source)
    files = []
    for p in paths:
        digest = hashlib.sha256()
        with p.open("rb") as f:
            for block in iter(lambda f=f: f.read(1 << 20), b""):
                digest.update(block)
        files.append(SourceFile(str(p), p.stat().st_size, digest.hexdigest()))
    return files


def run_ingest(
    store: AnyStore,
    source: str,
    *,
    dataset: str | None = None,
    options: IngestOptions | None = None,
    progress: Callable[[float, str], None] | None = None,
    replace: bool = False,
    source_options: dict | None = None,
    label: str | None = None,
) -> IngestReport:
    """Ingest one HYCOM source into the store; on any failure the store is left as it was.

    A source for a data set already in the store continues it (new frames appended, changed
    ones replaced, the same data again changes nothing) unless replace is set, which
    ingests it afresh. progress, when given, is called with the fraction done (0..1) and the
    stage now starting. source_options go to open_source (a subset, the load limit). label
    names the source in the graph and the report when the path read is not the user's (an
    upload's spool file).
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

    dataset = check_name(dataset or default_dataset_name(str(source)))
    base = store.base_iri
    previous = None if replace else read_state(store, dataset)
    if previous is None and not replace:
        _check_no_stateless_dataset(store, dataset)
    asked = options.event_variable if options else None
    options = previous.ingest_options() if previous else (options or IngestOptions())
    # Lazily: each time step is read when it is used, so memory holds a step, not the source.
    data = open_source(
        str(source),
        event_variable=asked or options.event_variable,
        lazy=True,
        **(source_options or {}),
    )
    with data:
        source_name = label or str(source)
        data.source = source_name
        if options.frame_hours:
            anchor = np.datetime64(previous.last_time, "s") if previous else None
            data = resample(data, options.frame_hours, anchor)
        lap("open", 0.2, "compute")
        continuation = None
        if previous is not None:
            variable = asked or options.event_variable or default_event_variable(data)
            continuation = plan_continuation(previous, data, variable)
        products = build_products(
            data,
            dataset=dataset,
            options=options,
            continued=continuation.continuation if continuation else None,
            durations_s=_continued_durations(previous, data) if previous else None,
        )
        lap("compute", 0.6, "graph")
        run_id = str(uuid.uuid4())
        # Frame graphs, new or rewriting a frame, are loaded ahead of the commit one at a time
        # (a rewritten frame under a name of this run), so memory holds one frame, not all, and
        # the store's write lock is taken only by the commit, which links the data set to them.
        # Other graphs that exist already (a replaced data set's static graph) are rewritten by
        # the commit, in one step with the rest.
        rewritten: dict[str, list[str]] = {}
        quads = 0
        total = (previous is None) + len(data.times) - products.first_written
        with store.staging(run_id) as staging:
            # Listed once the staging has undone any run that failed to undo itself.
            existing = set(store.graphs())
            writer = DatasetWriter(
                products, base=base, previous=previous, taken=existing, run_id=run_id
            )
            for k, (graph, lines) in enumerate(writer.graphs()):
                if k == 0:
                    lap("graph", 0.65, "write")
                quads += len(lines)
                if graph in existing:
                    rewritten[graph] = lines
                else:
                    staging.add(graph, lines)
                if progress is not None:
                    progress(0.65 + 0.3 * (k + 1) / max(total, 1), "write")
            write = writer.finish()
            frame_graphs = {write.state.frame_graph(t, base) for t in write.state.stamps}
            if previous is None:
                # Replacing a data set: every frame graph of it not written now goes.
                prefix = graph_iri("frame", dataset, base=base) + "/"
                retired = [g for g in existing if g.startswith(prefix) and g not in frame_graphs]
            else:
                retired = [previous.frame_graph(t, base) for t in write.written]
                retired = [g for g in retired if g not in frame_graphs]
            append, patches = dict(write.appended), []
            if previous is not None:
                _check_chain(previous, write, data)
                last = np.datetime64(previous.last_time, "s")
                later = data.times[data.times > last]
                if write.written and later.size and previous.stamps[-1] not in write.written:
                    # The old last frame stays, but its end was only an estimate: now it is known.
                    end_lines, patch = _boundary_end(previous, later[0], base)
                    append.update(end_lines)
                    patches.append(patch)
            written = set(write.written)
            steps = [s for s, t in enumerate(data.times) if frame_stamp(t) in written]
            quads += sum(len(lines) for lines in [*write.graphs.values(), *append.values()])
            counts = {
                "frames": len(steps),
                "unchanged_frames": len(write.unchanged),
                "events": sum(len(products.events.steps[s].rows) for s in steps),
                "hazards": sum(len(products.hazards[s]) for s in steps),
                "waypoints": len(products.clustering.waypoints),
                "bridge_nodes": len(products.nodes) - len(products.clustering.waypoints),
                "edges": int(products.segments.a.size),
                "quads": quads,
            }
            run = IngestRunInfo(
                run_id=run_id,
                source=source_name,
                started=started,
                ended=datetime.now(UTC),
                files=[
                    dataclasses.replace(f, path=source_name if f.path == str(source) else f.path)
                    for f in source_files(str(source))
                ],
                parameters={"replace": replace, **dataclasses.asdict(options)},
            )
            report = IngestReport(
                run_id=run.run_id,
                dataset=dataset,
                source=source_name,
                event_variable=products.event_variable,
                counts=counts,
                coverage_topk=products.clustering.coverage_topk,
                seconds=seconds,
                mode="first" if previous is None else "continued",
                appended=[t for t in write.written if previous and t not in previous.stamps],
                replaced=[t for t in write.written if previous and t in previous.stamps],
                findings=list(data.findings),
            )
            if previous is not None and not write.written:
                # The same data again: nothing to write, so the graph and its version stay.
                lap("write", 1.0, "done")
                return report
            generated = [write.state.frame_graph(t, base) for t in write.written]
            if previous is None:
                generated.insert(0, graph_iri("static", dataset, base=base))
            generated += write.graphs
            prov = ingest_run_lines(products, run, generated, counts, base=base)
            append[graph_iri("prov", base=base)] = prov
            if progress is not None:
                progress(0.95, "commit")
            staging.commit(
                {**rewritten, **write.graphs},
                retire=sorted(retired),
                append=append,
                patches=patches,
            )
        lap("write", 1.0, "done")
        return report


def _check_no_stateless_dataset(store: AnyStore, dataset: str) -> None:
    """Refuse to overwrite a data set whose graphs carry no state (from an older version)."""
    if store.graph_exists(graph_iri("static", dataset, base=store.base_iri)):
        raise InvalidSourceError(
            f"data set {dataset!r} is in the graph without the state that continuing it needs "
            "(it was ingested by an older version): ingest it again with replace"
        )


def _continued_durations(previous: DatasetState, data: HycomData) -> np.ndarray:
    """Frame durations of a continuing source, its first gap measured from the data set."""
    last = np.datetime64(previous.last_time, "s")
    times = data.times
    if times[0] > last:
        times = np.concatenate([[last], times])
        return step_durations(times)[1:]
    return step_durations(times)


def _check_chain(previous: DatasetState, write: DatasetWrite, data: HycomData) -> None:
    """Refuse a source that would change frames but end before the data set does.

    The frame after its last step is measured against a step it has changed, so it would no
    longer agree with its neighbour.
    """
    end = frame_stamp(data.times[-1])
    if write.written and end < previous.stamps[-1]:
        raise InvalidSourceError(
            f"{data.source}: it changes frames {', '.join(write.written[:3])}"
            f"{'...' if len(write.written) > 3 else ''} but ends at {end}, before data set "
            f"{previous.dataset!r} does ({previous.stamps[-1]}); give a source that reaches "
            "its last step, or replace the data set"
        )


def _boundary_end(
    previous: DatasetState, next_time: np.datetime64, base: str
) -> tuple[dict[str, list[str]], str]:
    """The data set's last frame's true end, now that the next step (at next_time) is known.

    Lines to append to its graph, and the patch that removes the estimated end first.
    """
    stamp = previous.stamps[-1]
    graph = previous.frame_graph(stamp, base)
    start = np.datetime64(previous.last_time, "s")
    gap = float((next_time - start).astype("timedelta64[s]").astype(float))
    f = u(frame_iri(previous.dataset, stamp, base))
    patch = (
        f"DELETE WHERE {{ GRAPH <{graph}> {{ {f} <{WAITR.endTime}> ?end . "
        f"{f} <{WAITR.durationS}> ?duration }} }}"
    )
    lines = [
        f"{f} <{WAITR.endTime}> {date_time(next_time)} .",
        f"{f} <{WAITR.durationS}> {double(gap)} .",
    ]
    return {graph: lines}, patch
