"""`waitr serve --demo`: an empty store gets the demo scenario once, then plans at once."""

import httpx
import pytest

from app.demo import ensure_demo_data
from tests.conftest import run_waitr


@pytest.mark.slow
def test_the_demo_is_ingested_once_and_plannable(live, tmp_path):
    server = live(demo=True)
    datasets = httpx.get(
        server.url + "/sparql",
        params={"query": "SELECT ?d WHERE { ?d a <https://w3id.org/waitr/ont#Dataset> }"},
    ).json()["results"]["bindings"]
    assert [b["d"]["value"] for b in datasets] == ["https://w3id.org/waitr/id/dataset/gulf-demo"]
    body = {"agents": [{"id": "a", "position": {"lat": 25.5, "lon": -86.5}, "speed_mps": 1.0}]}
    plan = httpx.post(server.url + "/v1/plans", json=body, timeout=120)
    assert plan.status_code == 201, plan.text
    # The demo starts today: the plan starts at today's frame and spans the default horizon.
    assert plan.json()["horizon"] == 6 and plan.json()["dataset"] == "gulf-demo"
    # A second start finds the store filled and ingests nothing.
    state = server.app.state
    assert ensure_demo_data(state.store, state.settings) is None
    assert httpx.get(server.url + "/readyz").json()["kg_version"] == plan.json()["kg_version"]


@pytest.mark.slow
def test_serve_refuses_a_public_address_without_insecure(tmp_path):
    done = run_waitr("serve", "--host", "0.0.0.0", env={"WAITR_STORE_URL": "memory:"})
    assert done.returncode == 2 and "--insecure" in done.stderr
