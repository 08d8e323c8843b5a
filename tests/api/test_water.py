"""Agents are placed on the data set's own water: real HYCOM cells that a world map disagrees
about are judged as the model has them, through a live server."""

import shutil

import httpx
import numpy as np
import pytest

from app.ingest.sources import open_source
from app.land import is_ocean
from tests.conftest import REAL_SERIES, run_waitr
from tests.harness import built_once

END = "2020-11-02T08:00"  # the first five steps of the series


@pytest.fixture(scope="session")
def real_store(tmp_path_factory):
    """An on-disk store holding the first steps of the real HYCOM series as data set 'real'."""

    def build(folder):
        env = {"WAITR_STORE_URL": f"oxigraph:{folder / 'kg'}"}
        done = run_waitr("ingest", REAL_SERIES, "--dataset", "real", "--end", END, env=env)
        assert done.returncode == 0, done.stderr

    return built_once(tmp_path_factory, "real-series", build) / "kg"


def disagreements() -> tuple[dict, dict]:
    """A cell the model calls land and the world map water, and one the other way round."""
    data = open_source(str(REAL_SERIES), end=END)
    lat, lon = np.meshgrid(data.lat, data.lon, indexing="ij")
    world = is_ocean(lat, lon)
    (row, col) = np.argwhere(~data.ocean & world)[0]
    model_land = {"lat": float(data.lat[row]), "lon": float(data.lon[col])}
    # Of the model's ocean cells on the world's land, the one farthest from the grid's edge.
    cells = np.argwhere(data.ocean & ~world)
    row, col = max(cells, key=lambda c: min(c[0], c[1], lat.shape[0] - c[0], lat.shape[1] - c[1]))
    model_ocean = {"lat": float(data.lat[row]), "lon": float(data.lon[col])}
    return model_land, model_ocean


def plan(url: str, position: dict) -> httpx.Response:
    """A one-agent plan request at position."""
    body = {"agents": [{"id": "auv-0", "position": position, "speed_mps": 1.0}], "horizon": 2}
    return httpx.post(url + "/v1/plans", json=body, timeout=60)


def test_the_data_sets_own_land_and_water_decide_where_an_agent_may_start(
    live, real_store, tmp_path
):
    shutil.copytree(real_store, tmp_path / "kg-copy")
    server = live(store_url=f"oxigraph:{tmp_path / 'kg-copy'}")
    model_land, model_ocean = disagreements()

    refused = plan(server.url, model_land)
    assert refused.status_code == 422, refused.text
    where = f"agents[0].position ({model_land['lat']}, {model_land['lon']})"
    assert refused.json()["error"]["message"] == f"{where} of agent auv-0 is on land"

    accepted = plan(server.url, model_ocean)
    assert accepted.status_code == 201, accepted.text
    assert accepted.json()["agents"][0]["steps"]

    outside = plan(server.url, {"lat": 23.5, "lon": -97.0})  # open sea north of the grid
    assert outside.status_code == 422
    assert outside.json()["error"]["message"] == (
        "agents[0].position (23.5, -97.0) of agent auv-0 is outside the data set: its grid "
        "covers latitudes 20.98 to 23.02 and longitudes -98.02 to -95.98"
    )
