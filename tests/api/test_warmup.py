"""Planner inputs prepared before anyone asks (app.planning.warmup): on a real store, the first
plan finds them cached, a new graph version is prepared again and never served the old one's,
and /readyz waits for the first preparation."""

import httpx
import pytest

from app.api.comparison import Comparisons, prepare_region
from app.db import make_engine, session_factory, upgrade
from app.kg.store import EmbeddedStore
from app.planning import inputs as planning_inputs
from app.planning.inputs import PlanningInputs
from app.planning.models import PlanRequest
from app.planning.problem import plan_window
from app.planning.service import PlanningService
from app.planning.warmup import READY, STARTING, InputWarmer
from tests.conftest import make_settings
from tests.harness import LiveServer

NOW = None  # the small data set is an archive: plans start at its first frame


@pytest.fixture
def warm(ingested_copy, tmp_path):
    """A store over a copy of the small data set, its PlanningInputs and their InputWarmer."""
    store = EmbeddedStore(ingested_copy.removeprefix("oxigraph:"))
    settings = make_settings(tmp_path, warm_inputs=True)
    inputs = PlanningInputs(store, settings)
    yield store, inputs, InputWarmer(inputs, settings)
    store.close()


@pytest.fixture
def warm_service(ingested_copy, tmp_path):
    """A PlanningService over a copy of the small data set (SQLite), and an InputWarmer of its
    inputs that the test runs round by round."""
    store = EmbeddedStore(ingested_copy.removeprefix("oxigraph:"))
    settings = make_settings(tmp_path, warm_inputs=True)
    upgrade(settings.database_url)
    engine = make_engine(settings.database_url)
    service = PlanningService(store=store, sessions=session_factory(engine), settings=settings)
    yield service, InputWarmer(service.inputs, settings)
    engine.dispose()
    store.close()


def request_at(store, horizon=None, speed=1.0, radius=None) -> PlanRequest:
    """A one-agent request at the data set's top waypoint."""
    (top,) = store.select(
        "PREFIX w: <https://w3id.org/waitr/ont#> SELECT ?lat ?lon WHERE { "
        "?p a w:Waypoint ; w:rank 1 ; w:lat ?lat ; w:lon ?lon }"
    )
    position = {"lat": float(top["lat"]), "lon": float(top["lon"])}
    agent = {"id": "a", "position": position, "speed_mps": speed}
    if radius is not None:
        agent["observation_radius_km"] = radius
    return PlanRequest.model_validate({"agents": [agent], "horizon": horizon})


def inputs_for(inputs, request):
    """What a plan of request reads now: (its planner input, the graph version)."""
    version = inputs.store.version()
    context = inputs.context(version, None)
    window = plan_window(context.frames, None, request.horizon, inputs.settings.horizon, NOW)
    return inputs.planner_input(context, window, None, request, version), version


def test_before_its_first_round_it_is_not_yet_prepared(warm):
    _, _, warmer = warm
    assert warmer.status() == {"state": STARTING, "kg_version": None, "seconds": None}
    assert not warmer.prepared_once


def test_a_prepared_version_serves_the_first_plan_with_its_reach_tables(warm):
    store, inputs, warmer = warm
    warmer.prepare()
    status = warmer.status()
    assert status["state"] == READY and status["kg_version"] == store.version()
    assert warmer.prepared_once and status["seconds"] > 0
    assert (inputs.cache.hits, inputs.cache.misses) == (0, 1)  # its own read

    found, _ = inputs_for(inputs, request_at(store))
    assert (inputs.cache.hits, inputs.cache.misses) == (1, 1)
    # The default horizon (6) over the archive's six steps: five moves, each with its table.
    assert len(found.frames) == 6
    assert set(found.reach_cache) == {(f.index, 1.0) for f in found.frames[:-1]}


def test_a_shorter_horizon_takes_the_first_frames_of_the_prepared_window(warm):
    store, inputs, warmer = warm
    warmer.prepare()
    full, _ = inputs_for(inputs, request_at(store))
    short, _ = inputs_for(inputs, request_at(store, horizon=2))
    assert (inputs.cache.hits, inputs.cache.misses) == (2, 1)
    assert [f.index for f in short.frames] == [f.index for f in full.frames[:3]]
    assert short.nodes is full.nodes and short.reach_cache is full.reach_cache


def test_a_new_version_is_prepared_again_and_plans_never_get_the_old_ones(warm):
    store, inputs, warmer = warm
    warmer.prepare()
    before, old = inputs_for(inputs, request_at(store))
    warmer.prepare()  # nothing new: nothing read
    assert inputs.cache.misses == 1

    store.update("INSERT DATA { GRAPH <urn:test:other> { <urn:a> <urn:b> <urn:c> } }")
    new = store.version()
    assert new != old
    # A plan that comes before the warmer's next round reads the new version itself.
    after, seen = inputs_for(inputs, request_at(store))
    assert seen == new and after is not before and inputs.cache.misses == 2
    # The plan's agent reaches over most of the data set, so it read all of it: the warmer's
    # next round finds that and reads nothing more.
    warmer.prepare()
    assert warmer.status()["kg_version"] == new and inputs.cache.misses == 2
    again, _ = inputs_for(inputs, request_at(store))
    assert again.nodes is after.nodes and again.frames is not before.frames


def test_plans_stay_on_the_prepared_version_while_a_newer_one_is_prepared(warm_service):
    service, warmer = warm_service
    store, inputs = service.store, service.inputs
    warmer.prepare()
    old = store.version()
    first = service.create_plan(request_at(store))
    assert first.kg_version == str(old) and inputs.cache.misses == 1
    service.delete_plan(first.id)

    store.update("INSERT DATA { GRAPH <urn:test:other> { <urn:a> <urn:b> <urn:c> } }")
    new = store.version()
    # Until the warmer's next round, a plan its inputs cover stays on them, and says so.
    pinned = service.create_plan(request_at(store))
    assert pinned.kg_version == str(old) and inputs.cache.misses == 1
    assert [s.waypoint for s in pinned.agents[0].steps] == [
        s.waypoint for s in first.agents[0].steps
    ]
    service.delete_plan(pinned.id)
    # One they do not cover (another observation radius) misses them, then reads the new
    # version whole.
    other = service.create_plan(request_at(store, radius=7.5))
    assert other.kg_version == str(new) and inputs.cache.misses == 3
    service.delete_plan(other.id)

    warmer.prepare()
    assert inputs.prepared_version == new
    # The old version's inputs are dropped: at most two versions are held, and only meanwhile.
    assert {key[0] for key in inputs.contexts._items} == {new}
    assert {key[0][0] for key in inputs.cache._items} == {new}
    after = service.create_plan(request_at(store))
    assert after.kg_version == str(new)


def test_plans_leave_the_prepared_version_if_the_next_takes_too_long(warm, monkeypatch):
    store, inputs, warmer = warm
    warmer.prepare()
    old = store.version()
    store.update("INSERT DATA { GRAPH <urn:test:other> { <urn:a> <urn:b> <urn:c> } }")
    assert inputs.pinned_version(store.version()) == old
    monkeypatch.setattr(planning_inputs, "PIN_AT_MOST_S", 0.0)
    assert inputs.pinned_version(store.version()) is None


def test_a_new_versions_comparison_region_replaces_the_old_ones(warm):
    store, inputs, _ = warm
    comparisons = Comparisons()
    try:
        prepare_region(comparisons, store, inputs.settings, "small", store.version())
        store.update("INSERT DATA { GRAPH <urn:test:other> { <urn:a> <urn:b> <urn:c> } }")
        prepare_region(comparisons, store, inputs.settings, "small", store.version())
        assert [key[0] for key in comparisons.regions._items] == [store.version()]
    finally:
        comparisons.stop()


def test_an_empty_store_is_ready_with_nothing_to_prepare(tmp_path):
    store = EmbeddedStore(None)
    settings = make_settings(tmp_path, warm_inputs=True)
    inputs = PlanningInputs(store, settings)
    warmer = InputWarmer(inputs, settings)
    warmer.prepare()
    assert warmer.status() == {"state": READY, "kg_version": store.version(), "seconds": 0.0}
    assert (inputs.cache.hits, inputs.cache.misses) == (0, 0)


def test_readyz_reports_the_prepared_inputs_and_the_first_plan_finds_them(ingested_copy, tmp_path):
    settings = make_settings(tmp_path, store_url=ingested_copy, warm_inputs=True)
    from app.main import create_app

    with LiveServer(create_app(settings)) as server:
        while (ready := httpx.get(server.url + "/readyz")).status_code == 503:
            body = ready.json()["error"]
            assert body["message"] == "not ready: the planner inputs are being prepared"
        assert ready.status_code == 200, ready.text
        body = ready.json()
        assert body["planner_inputs"]["state"] == READY
        assert str(body["planner_inputs"]["kg_version"]) == body["kg_version"]
        request = request_at(server.app.state.store)
        agents = [a.model_dump(exclude_none=True) for a in request.agents]
        plan = httpx.post(server.url + "/v1/plans", json={"agents": agents}, timeout=60)
        assert plan.status_code == 201, plan.text
        assert str(plan.json()["kg_version"]) == body["kg_version"]
        cache = server.app.state.planning.inputs.cache
        assert (cache.hits, cache.misses) == (1, 1)  # the warmer's read, then the plan's hit
        # The comparison's whole region was read ahead too.
        regions = server.app.state.comparisons.regions
        key = (int(body["kg_version"]), "small", settings.observation_radius_km, settings.waypoints)
        assert regions.get(key) is not None
