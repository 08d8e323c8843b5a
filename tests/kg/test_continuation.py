"""Live updates: a source that continues a data set appends its frames; the same data again
changes nothing; a source that cannot continue it is refused and changes nothing."""

import numpy as np
import pytest
import xarray as xr

from app.errors import InvalidSourceError
from app.ingest.jobs import run_ingest
from app.ingest.products import IngestOptions
from app.ingest.sources import open_source
from app.ingest.state import read_state, read_water, state_graph
from app.kg.store import EmbeddedStore
from tests.conftest import REAL_LARGE, REAL_SERIES
from tests.kg.test_ingest_conforms import check_graphs

KEPT_ENCODING = ("dtype", "scale_factor", "add_offset", "_FillValue", "missing_value", "units")
W = "https://w3id.org/waitr/ont#"
SPLIT = 20  # the first part holds steps 0..19 of the 44


def write_steps(series: xr.Dataset, steps: slice, path) -> str:
    """Some time steps of the real series as a file of their own, packed as the original."""
    part = series.isel(time=steps)
    for var in part.variables.values():
        var.encoding = {k: v for k, v in var.encoding.items() if k in KEPT_ENCODING}
    part.to_netcdf(path)
    return str(path)


@pytest.fixture(scope="module")
def parts(tmp_path_factory):
    """The series in parts: head (0..19), tail (20..43), overlap (19..43), early (5..15)."""
    folder = tmp_path_factory.mktemp("parts")
    with xr.open_dataset(REAL_SERIES, decode_times=False) as ds:
        series = ds.load()
    # A gap of 15 h instead of 5 h where the head ends: the head's last frame must learn its
    # true end from what continues it (an estimate from the step before would say 5 h).
    series["time"] = series["time"] + xr.where(np.arange(series.sizes["time"]) >= SPLIT, 10.0, 0)
    return {
        "head": write_steps(series, slice(0, SPLIT), folder / "head.nc"),
        "tail": write_steps(series, slice(SPLIT, None), folder / "tail.nc"),
        "overlap": write_steps(series, slice(SPLIT - 1, None), folder / "overlap.nc"),
        "early": write_steps(series, slice(5, 15), folder / "early.nc"),
    }


def quads(store: EmbeddedStore) -> set[tuple[str, str, str, str]]:
    """Every quad outside the provenance and version graphs (which every write changes)."""
    rows = store.select(
        "SELECT ?s ?p ?o ?g WHERE { GRAPH ?g { ?s ?p ?o } "
        "FILTER(!CONTAINS(STR(?g), '/graph/prov') && !CONTAINS(STR(?g), '/graph/meta')) }"
    )
    return {(str(r["s"]), str(r["p"]), str(r["o"]), str(r["g"])) for r in rows}


def frames(store: EmbeddedStore, dataset: str) -> list[tuple[str, int, float]]:
    """(start time, frame index, duration) of each frame of a data set, in time order."""
    rows = store.select(
        f"PREFIX w: <{W}> SELECT ?start ?index ?duration WHERE {{ ?f a w:TimeFrame ; "
        f"w:dataset ?d ; w:startTime ?start ; w:frameIndex ?index ; w:durationS ?duration . "
        f'?d <http://www.w3.org/2000/01/rdf-schema#label> "{dataset}" }} ORDER BY ?start'
    )
    return [(str(r["start"]), int(r["index"]), float(r["duration"])) for r in rows]


@pytest.fixture(scope="module")
def continued(parts):
    """A store with the head ingested, then the tail appended."""
    store = EmbeddedStore(None)
    run_ingest(store, parts["head"], dataset="gulf")
    before = store.version()
    report = run_ingest(store, parts["tail"], dataset="gulf")
    return store, report, before


def test_the_same_data_again_writes_nothing(parts):
    store = EmbeddedStore(None)
    run_ingest(store, parts["head"], dataset="gulf")
    version, before = store.version(), quads(store)
    report = run_ingest(store, parts["head"], dataset="gulf")
    assert report.mode == "continued"
    assert report.counts["frames"] == 0 and report.counts["unchanged_frames"] == SPLIT - 1
    assert store.version() == version
    assert quads(store) == before


def test_a_continuation_appends_frames_in_order(continued):
    store, report, before = continued
    assert report.mode == "continued"
    assert len(report.appended) == 44 - SPLIT and report.replaced == []
    assert store.version() > before
    listed = frames(store, "gulf")
    assert [index for _, index, _ in listed] == list(range(44))
    # The head's last frame now ends where the tail begins, no longer at an estimate.
    starts = [np.datetime64(start.replace("Z", "")) for start, _, _ in listed]
    gap = (starts[SPLIT] - starts[SPLIT - 1]) / np.timedelta64(1, "s")
    assert gap == 15 * 3600 and listed[SPLIT - 1][2] == pytest.approx(gap)


def test_the_first_new_frame_is_measured_against_the_last_old_step(continued):
    store, _, _ = continued
    state = read_state(store, "gulf")
    with xr.open_dataset(REAL_SERIES) as ds:
        speed = np.hypot(ds.water_u.isel(depth=0), ds.water_v.isel(depth=0)).values
    ocean = np.isfinite(speed).all(axis=0)
    change = np.abs(speed[SPLIT] - speed[SPLIT - 1])
    rows, cols = np.nonzero(ocean & (change >= state.theta))
    expected = {(int(r), int(c)) for r, c in zip(rows, cols, strict=True)}
    stamp = state.stamps[SPLIT]
    rows = store.select(
        f"PREFIX w: <{W}> SELECT ?poi WHERE {{ GRAPH <https://w3id.org/waitr/graph/frame/gulf/"
        f"{stamp}> {{ ?poi a w:PointOfInterest }} }}"
    )
    found = set()
    for row in rows:
        cell = str(row["poi"]).rsplit("/", 1)[1]  # r12c34
        r, c = cell[1:].split("c")
        found.add((int(r), int(c)))
    assert expected and found == expected


def test_temporal_edges_cross_the_boundary(continued):
    store, _, _ = continued
    state = read_state(store, "gulf")
    before, after = state.stamps[SPLIT - 1], state.stamps[SPLIT]
    rows = store.select(
        f"PREFIX w: <{W}> SELECT ?change WHERE {{ ?t a w:TemporalEdge ; w:densityChange ?change ;"
        f" w:source ?s ; w:target ?e . FILTER(CONTAINS(STR(?s), '/{before}/') && "
        f"CONTAINS(STR(?e), '/{after}/')) }}"
    )
    assert len(rows) == len(state.picks)
    n = len(state.picks)  # the waypoints come first among the nodes
    pairs = zip(state.densities[before][:n], state.densities[after][:n], strict=True)
    expected = sorted(b - a for a, b in pairs)
    assert sorted(int(r["change"]) for r in rows) == expected


def test_an_overlapping_source_gives_the_same_graph_as_an_appending_one(parts, continued):
    appended, _, _ = continued
    store = EmbeddedStore(None)
    run_ingest(store, parts["head"], dataset="gulf")
    report = run_ingest(store, parts["overlap"], dataset="gulf")
    assert len(report.appended) == 44 - SPLIT
    assert quads(store) == quads(appended)


def test_the_state_keeps_the_grids_water_as_the_model_has_it(continued):
    store, _, _ = continued
    water, data = read_water(store, "gulf"), open_source(str(REAL_SERIES))
    assert np.array_equal(water.lat, data.lat) and np.array_equal(water.lon, data.lon)
    assert np.array_equal(water.ocean, data.ocean)
    assert 0 < water.ocean.sum() < water.ocean.size  # the real coast: both kinds of cell


def test_a_data_set_stored_without_its_water_gains_it_when_continued(parts):
    # As a store written before the mask was kept: the state graph without its line.
    store = EmbeddedStore(None)
    run_ingest(store, parts["head"], dataset="gulf")
    graph = state_graph("gulf", base=store.base_iri)
    store.update(f"DELETE WHERE {{ GRAPH <{graph}> {{ ?d <{W}waterMask> ?mask }} }}")
    assert read_water(store, "gulf") is None
    run_ingest(store, parts["tail"], dataset="gulf")
    assert np.array_equal(read_water(store, "gulf").ocean, open_source(str(REAL_SERIES)).ocean)


def test_older_data_again_changes_nothing(parts, continued):
    store, _, _ = continued
    version, before = store.version(), quads(store)
    for name in ("head", "early", "overlap"):
        report = run_ingest(store, parts[name], dataset="gulf")
        assert report.counts["frames"] == 0, name
    assert store.version() == version and quads(store) == before


def test_a_source_that_cannot_continue_is_refused_and_changes_nothing(parts, tmp_path):
    store = EmbeddedStore(None)
    run_ingest(store, parts["head"], dataset="gulf")
    version, before = store.version(), quads(store)
    with pytest.raises(InvalidSourceError, match="grid or land mask differs"):
        run_ingest(store, str(REAL_LARGE), dataset="gulf")
    # Steps 5..15 with changed values: it would change frames but ends before the data set.
    with xr.open_dataset(parts["early"], decode_times=False) as ds:
        changed = ds.load()
    changed["water_u"][1:] = changed["water_u"][1:] * 0.5
    path = write_steps(changed, slice(None), tmp_path / "changed.nc")
    with pytest.raises(InvalidSourceError, match="before data set 'gulf' does"):
        run_ingest(store, path, dataset="gulf")
    assert store.version() == version and quads(store) == before


def test_replace_ingests_afresh(parts):
    store = EmbeddedStore(None)
    run_ingest(store, parts["head"], dataset="gulf")
    report = run_ingest(store, parts["tail"], dataset="gulf", replace=True)
    assert report.mode == "first"
    assert len(frames(store, "gulf")) == 44 - SPLIT


def test_the_graphs_a_continuation_writes_conform(continued):
    store, _, _ = continued
    state = read_state(store, "gulf")
    base = "https://w3id.org/waitr/graph/"
    names = [
        f"{base}frame/gulf/{state.stamps[SPLIT - 1]}",  # the old last frame, with its true end
        f"{base}frame/gulf/{state.stamps[SPLIT]}",  # the first new frame
        f"{base}temporal/gulf",
        f"{base}prov",
    ]
    check_graphs(store, names)


def test_a_changed_base_step_is_refused(parts, tmp_path):
    store = EmbeddedStore(None)
    run_ingest(store, parts["head"], dataset="gulf")
    version = store.version()
    with xr.open_dataset(parts["overlap"], decode_times=False) as ds:
        changed = ds.load()
    changed["water_u"][0] = changed["water_u"][0] * 0.5  # the step the head already has
    path = write_steps(changed, slice(None), tmp_path / "changed.nc")
    with pytest.raises(InvalidSourceError, match="its first step, .* differs from that of data"):
        run_ingest(store, path, dataset="gulf")
    assert store.version() == version


def test_a_last_step_changed_where_no_event_shows_is_still_written(parts, tmp_path):
    store = EmbeddedStore(None)
    run_ingest(store, parts["head"], dataset="gulf")
    with xr.open_dataset(parts["head"], decode_times=False) as ds:
        revised = ds.load()
    ocean = np.isfinite(revised["water_u"].values[:, 0]).all(axis=0)
    last = read_state(store, "gulf").stamps[-1]
    events = store.select(
        f"PREFIX w: <{W}> SELECT ?poi WHERE {{ GRAPH <https://w3id.org/waitr/graph/frame/gulf/"
        f"{last}> {{ ?poi a w:PointOfInterest }} }}"
    )
    event_cells = {str(row["poi"]).rsplit("/", 1)[1] for row in events}
    # A cell that holds no event in the last frame: its frame graph stays the same.
    r, c = next((int(r), int(c)) for r, c in np.argwhere(ocean) if f"r{r}c{c}" not in event_cells)
    revised["water_u"][-1, 0, r, c] = revised["water_u"][-1, 0, r, c] + 0.001  # one packed unit
    report = run_ingest(
        store, write_steps(revised, slice(None), tmp_path / "rev.nc"), dataset="gulf"
    )
    state = read_state(store, "gulf")
    assert report.replaced == [state.stamps[SPLIT - 1]]
    # The next source is measured against the revised step, as one ingest of it all would be.
    u, v = revised["water_u"].values[-1, 0], revised["water_v"].values[-1, 0]
    speed = np.hypot(u.astype("f4"), v.astype("f4"))
    assert state.last_field().reshape(speed.shape)[r, c] == pytest.approx(float(speed[r, c]))


def test_a_resampled_data_set_keeps_its_spacing_when_continued(tmp_path):
    with xr.open_dataset(REAL_SERIES, decode_times=False) as ds:
        series = ds.load()
    head = write_steps(series, slice(0, SPLIT), tmp_path / "head.nc")
    # Starts 15 h after the head's last 10-hourly frame: resampling from its own first step
    # would put every new frame 5 h off the data set's spacing.
    tail = write_steps(series, slice(SPLIT + 1, None), tmp_path / "tail.nc")
    store = EmbeddedStore(None)
    run_ingest(store, head, dataset="gulf", options=IngestOptions(frame_hours=10))
    report = run_ingest(store, tail, dataset="gulf")
    assert report.appended
    starts = [np.datetime64(start.replace("Z", "")) for start, _, _ in frames(store, "gulf")]
    hours = [(t - starts[0]) / np.timedelta64(1, "h") for t in starts]
    assert all(h % 10 == 0 for h in hours), hours
    # The head's frames end at 90 h; the tail's first step is at 105 h, so 110 h comes next.
    assert hours[SPLIT // 2 - 1 : SPLIT // 2 + 1] == [90.0, 110.0]
