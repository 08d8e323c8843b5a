"""Plans made before an ingest that changed their frames are reported stale, and re-plan."""

from datetime import datetime

import pytest
import xarray as xr

from app.db import make_engine, session_factory, upgrade
from app.errors import InvalidRequestError
from app.ingest.jobs import run_ingest
from app.kg.store import EmbeddedStore
from app.planning.models import PlanRequest
from app.planning.service import PlanningService
from app.planning.warmup import InputWarmer
from tests.conftest import REAL_SERIES, make_settings
from tests.kg.test_continuation import write_steps


@pytest.fixture
def files(tmp_path):
    """The series' first 12 steps, the same with weaker currents from step 4 on, and the rest."""
    with xr.open_dataset(REAL_SERIES, decode_times=False) as ds:
        series = ds.load()
    changed = series.isel(time=slice(0, 12)).copy(deep=True)
    changed["water_u"][4:] = changed["water_u"][4:] * 0.3
    return {
        "head": write_steps(series, slice(0, 12), tmp_path / "head.nc"),
        "changed": write_steps(changed, slice(None), tmp_path / "changed.nc"),
        "tail": write_steps(series, slice(12, None), tmp_path / "tail.nc"),
    }


@pytest.fixture
def service(tmp_path, files):
    settings = make_settings(tmp_path, store_url="memory:")
    upgrade(settings.database_url)
    store = EmbeddedStore(None)
    run_ingest(store, files["head"], dataset="gulf")
    sessions = session_factory(make_engine(settings.database_url))
    return PlanningService(store=store, sessions=sessions, settings=settings)


def plan_over_head(service: PlanningService):
    """Two agents over frames 3..7 of the head."""
    frames = service.store.select(
        "PREFIX w: <https://w3id.org/waitr/ont#> SELECT ?t WHERE { ?f a w:TimeFrame ; "
        "w:frameIndex 3 ; w:startTime ?t }"
    )
    request = {"agents": service.default_agents(2), "horizon": 4, "start": str(frames[0]["t"])}
    return service.create_plan(PlanRequest.model_validate(request))


def test_a_plan_is_fresh_until_its_frames_change(service, files):
    plan = plan_over_head(service)
    assert not plan.stale
    assert all(s.node_events is not None for a in plan.agents for s in a.steps)
    # New frames after the plan's window leave it as it was.
    run_ingest(service.store, files["tail"], dataset="gulf")
    assert not service.get_plan(plan.id).stale


def test_changed_frames_make_a_plan_stale(service, files):
    plan = plan_over_head(service)
    report = run_ingest(service.store, files["changed"], dataset="gulf")
    assert report.replaced
    seen = service.get_plan(plan.id)
    assert seen.stale and seen.stale_steps
    steps = {(a.agent_id, s.frame): s for a in plan.agents for s in a.steps}
    for stale in seen.stale_steps:
        step = steps[(stale.agent_id, stale.frame)]
        assert stale.events_then == step.node_events != stale.events_now
        assert stale.frame >= 4  # frames before the change keep their events


def test_replan_replaces_a_stale_plan_and_passes_its_holds_on(service, files):
    plan = plan_over_head(service)
    run_ingest(service.store, files["changed"], dataset="gulf")
    new = service.replan(plan.id)
    assert new.replaces == plan.id and not new.stale
    old = service.get_plan(plan.id)
    assert old.status == "released"
    assert {r.status for r in old.reservations} == {"released"}
    assert {r.status for r in new.reservations} == {"held"}
    # The old plan's holds were not in the new one's way: the agents start where they did.
    held_before = {(r.agent_id, r.waypoint, r.start) for r in plan.reservations}
    held_now = {(r.agent_id, r.waypoint, r.start) for r in new.reservations}
    assert held_before & held_now
    with pytest.raises(InvalidRequestError, match="only an active plan can be re-planned"):
        service.replan(plan.id)


def test_a_plan_whose_pathlet_was_read_while_an_ingest_committed_reads_it_again(
    service, files, monkeypatch
):
    from app.planning import inputs as planning

    reads = []
    real = planning.fetch_pathlet

    def fetch_then_commit(*args, **kwargs):
        pathlet = real(*args, **kwargs)
        reads.append(args[2][0].graph)
        if len(reads) == 1:
            # The ingest commits just after this read: the frame graphs it read are retired.
            run_ingest(service.store, files["changed"], dataset="gulf")
        return pathlet

    monkeypatch.setattr(planning, "fetch_pathlet", fetch_then_commit)
    before = service.store.version()
    plan = plan_over_head(service)
    assert len(reads) == 2
    # Read again on the graph the ingest left, and made on it.
    assert int(plan.kg_version) == service.store.version() > before
    assert not plan.stale


def frame_start(service: PlanningService, index: int) -> str:
    """The start time of the head's frame index."""
    frames = service.store.select(
        "PREFIX w: <https://w3id.org/waitr/ont#> SELECT ?t WHERE { ?f a w:TimeFrame ; "
        f"w:frameIndex {index} ; w:startTime ?t }}"
    )
    return str(frames[0]["t"])


def test_while_a_continuation_is_prepared_plans_take_its_longer_window(service, files):
    # The warm-up prepared frames 8..11, the head's last: the default horizon is cut there.
    start = frame_start(service, 8)
    warmer = InputWarmer(service.inputs, service.settings)
    warmer.prepare(now=datetime.fromisoformat(start))
    old = service.store.version()
    request = PlanRequest.model_validate({"agents": service.default_agents(2), "start": start})
    before = service.create_plan(request)
    assert before.kg_version == str(old) and before.horizon == 3
    service.delete_plan(before.id)

    run_ingest(service.store, files["tail"], dataset="gulf")
    # The prepared version still covers the request, but the new one has more frames for it:
    # the plan is made on those, not cut where the old data ended.
    after = service.create_plan(request)
    assert after.kg_version == str(service.store.version()) != str(old)
    assert after.horizon == service.settings.horizon


def test_a_replan_is_made_on_the_graph_as_it_is_now(service, files):
    warmer = InputWarmer(service.inputs, service.settings)
    warmer.prepare()
    plan = plan_over_head(service)
    run_ingest(service.store, files["changed"], dataset="gulf")
    assert service.inputs.pinned_version(service.store.version()) == int(plan.kg_version)
    new = service.replan(plan.id)
    assert new.kg_version == str(service.store.version()) != plan.kg_version
    assert not new.stale
