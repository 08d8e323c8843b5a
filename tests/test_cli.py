"""The `waitr` command as a user runs it: ingest of real and synthetic data, bad input."""

import json

import numpy as np
import pyoxigraph as ox
import pytest

from app.errors import StoreError
from app.kg.store import EmbeddedStore
from tests.conftest import REAL_FILES, REAL_SERIES, REAL_SMALL, run_waitr
from tests.harness import free_port

pytestmark = pytest.mark.process


def waitr(*args, store, db=None):
    """Run `waitr ARGS` in a subprocess against the given store folder (and database)."""
    env = {"WAITR_STORE_URL": f"oxigraph:{store}"}
    if db:
        env["WAITR_DATABASE_URL"] = f"sqlite:///{db}"
    return run_waitr(*args, env=env)


def snapshot(store_dir) -> set[str]:
    """Every quad of a closed store folder."""
    store = ox.Store(str(store_dir))
    quads = {str(q) for q in store}
    del store
    return quads


@pytest.mark.slow
@pytest.mark.parametrize("path", REAL_FILES, ids=lambda p: p.name)
def test_ingest_each_real_extract(tmp_path, hycom_dir, path):
    result = waitr("ingest", path, "--json", store=tmp_path / "kg")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    counts = report["counts"]
    assert report["event_variable"] == "current_speed"  # the extracts hold currents only
    assert counts["quads"] > 0 and counts["hazards"] > 0
    assert set(report["coverage_topk"]) == {"1", "5", "10", "20"}
    if path == REAL_SERIES:
        assert counts["frames"] == 44 and counts["events"] > 0
        # A 2 x 2 degree box: fewer than 20 discs of 55.6 km cover every event.
        assert 1 <= counts["waypoints"] < 20 and report["coverage_topk"]["20"] == 100.0
        assert 0 < report["coverage_topk"]["1"] <= report["coverage_topk"]["5"]
    else:
        # One time step: its currents and hazards, but no change yet, so no events.
        assert counts["frames"] == 1 and counts["events"] == 0 and counts["waypoints"] == 0


def test_ingest_prints_counts_and_the_topk_table(tmp_path, small_synth):
    result = waitr("ingest", small_synth, "--dataset", "demo-small", store=tmp_path / "kg")
    assert result.returncode == 0, result.stderr
    assert "as data set demo-small (event variable water_temp): 6 frames" in result.stdout
    for k in (1, 5, 10, 20):
        assert f"top-{k:>2}:" in result.stdout


@pytest.mark.slow
def test_reingest_replaces_the_data_set_without_duplicates(tmp_path, hycom_dir):
    store = tmp_path / "kg"
    assert waitr("ingest", REAL_SERIES, "--dataset", "s", store=store).returncode == 0
    first = {q for q in snapshot(store) if "/graph/prov" not in q and "/graph/meta" not in q}
    assert waitr("ingest", REAL_SERIES, "--dataset", "s", store=store).returncode == 0
    second = {q for q in snapshot(store) if "/graph/prov" not in q and "/graph/meta" not in q}
    assert first == second


def _bad_files(tmp_path):
    empty = tmp_path / "empty.nc"
    empty.write_bytes(b"")
    truncated = tmp_path / "truncated.nc"
    truncated.write_bytes(REAL_SMALL.read_bytes()[:5000])
    text = tmp_path / "notes.nc"
    text.write_text("these are not ocean currents\n")
    lfs = tmp_path / "pointer.nc"
    lfs.write_text("version https://git-lfs.github.com/spec/v1\noid sha256:abc\nsize 12\n")
    no_vars = tmp_path / "novars.nc"
    import xarray as xr

    with xr.open_dataset(REAL_SMALL) as ds:
        ds[["water_v"]].to_netcdf(no_vars)
    return {
        "missing": (tmp_path / "nothing-here.nc", "not found"),
        "empty": (empty, "empty"),
        "truncated": (truncated, "truncated"),
        "not netcdf": (text, "not"),
        "lfs pointer": (lfs, "LFS"),
        "no water_u": (no_vars, "water_u"),
    }


@pytest.mark.slow
def test_bad_input_is_one_line_on_stderr_exit_2_and_the_store_unchanged(tmp_path, hycom_dir):
    store = tmp_path / "kg"
    assert waitr("ingest", REAL_SMALL, "--dataset", "before", store=store).returncode == 0
    before = snapshot(store)
    for name, (path, words) in _bad_files(tmp_path).items():
        result = waitr("ingest", path, "--dataset", "bad", store=store)
        assert result.returncode == 2, (name, result.stderr)
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1, (name, result.stderr)
        assert lines[0].startswith("waitr ingest: ") and words.lower() in lines[0].lower(), name
        assert result.stdout == ""
        assert snapshot(store) == before, name


def test_a_failed_ingest_into_a_fresh_store_leaves_it_empty(tmp_path):
    store = tmp_path / "fresh"
    missing = waitr("ingest", tmp_path / "nothing.nc", store=store)
    assert missing.returncode == 2
    assert snapshot(store) == set()


@pytest.mark.slow
def test_bad_arguments(tmp_path, small_synth):
    store = tmp_path / "kg"
    wrong_variable = waitr("ingest", small_synth, "--event-variable", "chlorophyll", store=store)
    assert wrong_variable.returncode == 2 and "chlorophyll" in wrong_variable.stderr
    bad_name = waitr("ingest", small_synth, "--dataset", "a b/c", store=store)
    assert bad_name.returncode == 2 and "dataset name" in bad_name.stderr
    no_store = waitr("sparql", "SELECT * WHERE { ?s ?p ?o }", store=tmp_path / "none")
    assert no_store.returncode == 2 and "no store at" in no_store.stderr
    missing = waitr("sparql", f"@{tmp_path / 'no-such.rq'}", store=store)
    assert missing.returncode == 2 and "no-such.rq" in missing.stderr
    assert waitr("serve", "--host", "0.0.0.0", store=store).returncode == 2


@pytest.mark.slow
def test_serve_with_a_bad_database_or_store_says_so_in_one_line_and_exits_3(tmp_path):
    port = str(free_port())
    sqlite = f"sqlite:///{tmp_path / 'w.db'}"
    cases = [
        ("postgresql+psycopg://mc:secret@127.0.0.1:1/x", "memory:", "the database", "refused"),
        ("nosuchdb://x", "memory:", "the database", "nosuchdb"),
        (sqlite, "http://127.0.0.1:1", "the store", "cannot reach"),
        (sqlite, "ftp://x", "the store", "expected oxigraph:PATH"),
    ]
    for database, store, what, why in cases:
        env = {"WAITR_DATABASE_URL": database, "WAITR_STORE_URL": store}
        done = run_waitr("serve", "--port", port, env=env)
        assert done.returncode == 3, (database, store, done.stderr)
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1, done.stderr
        assert lines[0].startswith(f"waitr serve: cannot use {what} at ") and why in lines[0]
        assert "secret" not in lines[0]


@pytest.mark.slow
def test_bad_plan_input(tmp_path, small_synth):
    store, db = tmp_path / "kg", tmp_path / "w.db"
    assert waitr("ingest", small_synth, store=store).returncode == 0
    agents_file = tmp_path / "agents.json"
    for content, words in (
        ("not json", "not valid JSON"),
        ('[{"id": "a", "position": {"lat": 95, "lon": 0}, "speed_mps": 1}]', "agents.0.position"),
    ):
        agents_file.write_text(content)
        result = waitr("plan", "--agents-file", agents_file, store=store, db=db)
        assert result.returncode == 2 and words in result.stderr, result.stderr
        assert len(result.stderr.strip().splitlines()) == 1
    zero = waitr("plan", "--horizon", "0", store=store, db=db)
    assert zero.returncode == 2 and "horizon" in zero.stderr
    missing = waitr("plan", "--agents-file", tmp_path / "none.json", store=store, db=db)
    assert missing.returncode == 2 and "none.json" in missing.stderr


@pytest.mark.slow
def test_synth_plan_and_sparql_commands(tmp_path):
    store, db = tmp_path / "kg", tmp_path / "w.db"
    out = tmp_path / "s.nc"
    synth = waitr(
        "synth", out, "--seed", "5", "--frames", "3", "--hours-per-frame", "12", store=store
    )
    assert synth.returncode == 0 and out.exists()
    assert waitr("ingest", out, "--dataset", "s", store=store).returncode == 0
    plan = waitr("plan", "--agents", "2", "--json", store=store, db=db)
    assert plan.returncode == 0, plan.stderr
    body = json.loads(plan.stdout)
    assert [a["agent_id"] for a in body["agents"]] == ["auv-1", "auv-2"]
    assert body["horizon"] == 2 and len(body["reservations"]) == 6
    query = "SELECT (COUNT(*) AS ?n) WHERE { ?s a <https://w3id.org/waitr/ont#Reservation> }"
    counted = waitr("sparql", query, "--format", "csv", store=store)
    assert counted.returncode == 0 and counted.stdout.splitlines() == ["n", "6"]
    bad = waitr("sparql", "SELECT WHERE {", store=store)
    assert bad.returncode == 2 and "syntax error" in bad.stderr


def test_sparql_reads_a_store_another_process_has_open(tmp_path):
    path = tmp_path / "kg"
    writer = EmbeddedStore(str(path))
    writer.update("INSERT DATA { GRAPH <urn:g> { <urn:a> <urn:p> 1 } }")
    # The service holds the store like this: no second writer can open it.
    with pytest.raises(StoreError):
        EmbeddedStore(str(path))
    query = "SELECT ?o WHERE { <urn:a> <urn:p> ?o }"
    read = waitr("sparql", query, "--format", "csv", store=path)
    assert read.returncode == 0 and read.stdout.splitlines() == ["o", "1"], read.stderr
    writer.update("INSERT DATA { GRAPH <urn:g> { <urn:a> <urn:p> 2 } }")
    read = waitr("sparql", query, "--format", "csv", store=path)
    assert sorted(read.stdout.splitlines()) == ["1", "2", "o"]
    writer.close()


@pytest.mark.slow
def test_ingest_continues_a_data_set_or_replaces_it(tmp_path):
    store, head, tail = tmp_path / "kg", tmp_path / "head.nc", tmp_path / "tail.nc"
    box = ["--lat", "24", "26", "--lon", "-88", "-86"]
    assert (
        waitr("synth", head, "--frames", "4", "--start", "2024-03-01", store=store).returncode == 0
    )
    assert (
        waitr("synth", tail, "--frames", "3", "--start", "2024-03-05", store=store).returncode == 0
    )
    first = waitr("ingest", head, "--dataset", "g", *box, "--json", store=store)
    assert first.returncode == 0, first.stderr
    assert json.loads(first.stdout)["mode"] == "first"
    done = waitr("ingest", tail, "--dataset", "g", *box, store=store)
    assert done.returncode == 0, done.stderr
    assert "continued data set g: 3 frames appended, 0 replaced, 0 unchanged" in done.stdout
    again = json.loads(waitr("ingest", tail, "--dataset", "g", *box, "--json", store=store).stdout)
    assert again["counts"]["frames"] == 0 and again["counts"]["unchanged_frames"] == 2
    fresh = json.loads(
        waitr("ingest", tail, "--dataset", "g", *box, "--replace", "--json", store=store).stdout
    )
    assert fresh["mode"] == "first" and fresh["counts"]["frames"] == 3
    # Outside the box asked for nothing is read: the subset is all the graph holds.
    rows = json.loads(
        waitr(
            "sparql",
            "PREFIX w: <https://w3id.org/waitr/ont#> SELECT (MAX(?lat) AS ?top) "
            "WHERE { ?p a w:PointOfInterest ; w:lat ?lat }",
            store=store,
        ).stdout
    )
    assert float(rows["results"]["bindings"][0]["top"]["value"]) <= 26.0


@pytest.mark.slow
def test_synth_writes_each_flavour_and_ingest_reads_it(tmp_path):
    for flavour in ("GOMl0.04", "GLBy0.08"):
        path = tmp_path / f"{flavour}.nc"
        made = waitr("synth", path, "--frames", "3", "--flavour", flavour, store=tmp_path / "kg")
        assert made.returncode == 0, made.stderr
        done = waitr(
            "ingest",
            path,
            "--dataset",
            flavour.replace(".", ""),
            "--lat",
            "24",
            "27",
            "--lon",
            "-90",
            "-86",
            "--json",
            store=tmp_path / "kg",
        )
        assert done.returncode == 0, done.stderr
        assert json.loads(done.stdout)["counts"]["frames"] == 3


def test_a_load_over_the_configured_limit_is_refused(tmp_path, hycom_dir):
    # An ingest reads a step at a time: one step of REAL_SERIES's currents takes 21 kB.
    done = run_waitr(
        "ingest",
        REAL_SERIES,
        env={"WAITR_STORE_URL": f"oxigraph:{tmp_path / 'kg'}", "WAITR_MAX_LOAD_BYTES": "10000"},
    )
    assert done.returncode == 2 and "max_load_bytes" in done.stderr
    assert "(2,601 cells)" in done.stderr  # refused before its fields were read


def _declared_grid(path, n: int):
    """A netCDF4 file declaring n x n cells of three float32 fields, with no data written."""
    import netCDF4

    with netCDF4.Dataset(path, "w") as ds:
        for name, size in (("time", 2), ("depth", 1), ("lat", n), ("lon", n)):
            ds.createDimension(name, size)
        axes = {"time": [0.0, 24.0], "depth": [0.0]}
        axes |= {"lat": 18 + 12 * np.arange(n) / n, "lon": -98 + 17 * np.arange(n) / n}
        for name, values in axes.items():
            var = ds.createVariable(name, "f8", (name,))
            var[:] = values
        ds["time"].units = "hours since 2000-01-01 00:00:00"
        for name in ("water_u", "water_v", "water_temp"):
            ds.createVariable(
                name, "f4", ("time", "depth", "lat", "lon"), chunksizes=(1, 1, 500, 500)
            )
    return path


@pytest.mark.slow
def test_a_grid_too_large_for_the_load_limit_is_refused_before_its_fields_are_read(tmp_path):
    env = {"WAITR_STORE_URL": f"oxigraph:{tmp_path / 'kg'}", "WAITR_MAX_LOAD_BYTES": str(1024**3)}
    done = run_waitr("ingest", _declared_grid(tmp_path / "8000.nc", 8000), env=env)
    assert done.returncode == 2, done.stderr
    # The grid's own count, not the ocean's: the scan of the fields never began.
    assert "(64,000,000 cells) needs about" in done.stderr and "max_load_bytes" in done.stderr
    del env["WAITR_MAX_LOAD_BYTES"]  # the default, 8 GiB
    done = run_waitr("ingest", _declared_grid(tmp_path / "20000.nc", 20000), env=env)
    assert done.returncode == 2 and "(400,000,000 cells) needs about" in done.stderr
    assert snapshot(tmp_path / "kg") == set()


@pytest.mark.slow
def test_synth_writes_the_box_asked_for(tmp_path):
    out = tmp_path / "box.nc"
    box = ["--lat", "24.5", "25.5", "--lon", "-87.5", "-86.5"]
    made = waitr("synth", out, "--frames", "2", *box, store=tmp_path / "kg")
    assert made.returncode == 0, made.stderr
    import xarray as xr

    with xr.open_dataset(out) as ds:
        lat, lon = ds["lat"].values, ds["lon"].values
    assert 24.5 < lat.min() and lat.max() < 25.5
    assert -87.5 < lon.min() and lon.max() < -86.5
    # All of the box, not a part of it: its grid reaches within one step (0.04 degree) of each edge.
    assert lat.min() < 24.54 and lat.max() > 25.46
    assert lon.min() < -87.46 and lon.max() > -86.54


@pytest.mark.parametrize(
    ("box", "words"),
    [
        (["--lat", "26", "24"], "increasing"),
        (["--lon", "-86", "-86"], "increasing"),
        (["--lat", "40", "45"], "fewer than 2 points"),  # north of the Gulf
        (["--lon", "-87", "-86.99"], "fewer than 2 points"),  # narrower than a grid step
    ],
)
def test_synth_refuses_a_bad_box(tmp_path, box, words):
    out = tmp_path / "box.nc"
    result = waitr("synth", out, *box, store=tmp_path / "kg")
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("waitr synth: ") and words in lines[0]
    assert result.stdout == "" and not out.exists()


@pytest.mark.slow
def test_evaluate_uses_daily_frames_unless_told_native(hycom_dir):
    # The 5-hourly extract: 44 steps, or 9 frames a day apart (each the step nearest to it).
    args = ("evaluate", REAL_SERIES, "--planners", "greedy")
    daily = run_waitr(*args)
    assert daily.returncode == 0, daily.stderr
    first = daily.stdout.splitlines()[0]
    assert ": event variable current_speed, 9 frames of " in first
    assert "h (resampled to 24 h), " in first and "target waypoints" in first
    native = run_waitr(*args, "--frame-hours", "native", "--target", "all")
    assert native.returncode == 0, native.stderr
    first = native.stdout.splitlines()[0]
    assert " 44 frames of 5.0 h (native), " in first and "target all" in first
    report = json.loads(run_waitr(*args, "--json").stdout)
    assert report["frames"] == 9 and report["frame_mode"] == "resampled to 24 h"
    report = json.loads(run_waitr(*args, "--frame-hours", "native", "--json").stdout)
    assert report["frames"] == 44 and report["frame_mode"] == "native"
    assert report["frame_hours"] == 5.0


@pytest.mark.parametrize("value", ["daily", "0", "nan"])
def test_evaluate_refuses_frame_hours_that_are_not_a_positive_number(hycom_dir, value):
    result = run_waitr("evaluate", REAL_SERIES, "--frame-hours", value)
    assert result.returncode == 2 and result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("waitr evaluate: frame_hours must be")
