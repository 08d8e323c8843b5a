"""The movement network: bridge lattice, segments that stay in water, currents along them."""

import numpy as np
import pytest

from app.ingest.clustering import WaypointPick
from app.ingest.events import EventSet, StepEvents
from app.ingest.network import (
    build_nodes,
    node_densities,
    segment_conditions,
    segment_lines,
    significant_changes,
)

LAT = 20.0 + 0.04 * np.arange(40)
LON = -90.0 + 0.04 * np.arange(40)


def _pick(row, col):
    return WaypointPick(1, row, col, float(LAT[row]), float(LON[col]), 3.0, 3.0, 3)


def test_bridge_lattice_skips_land_and_waypoint_cells():
    ocean = np.ones((40, 40), bool)
    ocean[:, 20:] = False  # the east half is land
    nodes = build_nodes([_pick(3, 3)], ocean, LAT, LON, spacing_deg=0.24)
    assert nodes.kind[0] == "waypoint" and (nodes.rows[0], nodes.cols[0]) == (3, 3)
    bridges = [
        (r, c) for k, r, c in zip(nodes.kind, nodes.rows, nodes.cols, strict=True) if k == "bridge"
    ]
    assert (3, 3) not in bridges  # the waypoint took that cell
    assert all(ocean[r, c] for r, c in bridges)
    assert {c for _, c in bridges} == {3, 9, 15}  # strides of 6 cells from 3, west half only
    assert len(bridges) == 7 * 3 - 1


def test_segments_avoid_land_and_carry_the_current_along_them():
    ocean = np.ones((40, 40), bool)
    ocean[0:40, 21] = False  # a wall of land between column 15 and column 27
    nodes = build_nodes([], ocean, LAT, LON, spacing_deg=0.24)
    n_steps = 2
    u = np.zeros((n_steps, 40, 40))
    u[1] = 0.3  # in step 1 an eastward current of 0.3 m/s everywhere
    v = np.zeros_like(u)
    severity = np.zeros_like(u)
    severity[1] = 0.5
    seg = segment_lines(nodes, ocean, LAT, LON, max_km=1.5 * 26.7)
    along, exposure = zip(
        *(segment_conditions(seg, u[s], v[s], severity[s]) for s in range(n_steps)), strict=True
    )
    for a, b in zip(seg.a, seg.b, strict=True):
        assert not (min(nodes.cols[a], nodes.cols[b]) < 21 < max(nodes.cols[a], nodes.cols[b])), (
            "a segment crosses the land wall"
        )
    a_rows, b_rows = nodes.rows[seg.a], nodes.rows[seg.b]
    a_cols, b_cols = nodes.cols[seg.a], nodes.cols[seg.b]
    east = [e for e in range(seg.a.size) if a_rows[e] == b_rows[e] and b_cols[e] > a_cols[e]]
    assert east, "there are east-west segments"
    e = east[0]
    assert along[0][e] == pytest.approx(0.0)
    assert along[1][e] == pytest.approx(0.3)
    assert exposure[1][e] == pytest.approx(0.5 * seg.distance_km[e])
    assert 20 < seg.distance_km[e] < 30  # 6 cells of 0.04 degree of longitude at 20-21 N


def test_densities_and_ted_significance():
    nodes = build_nodes([_pick(10, 10)], np.ones((40, 40), bool), LAT, LON, spacing_deg=10.0)
    steps = [StepEvents(np.zeros(0, int), np.zeros(0, int), np.zeros(0))]
    steps.append(StepEvents(np.array([10, 11]), np.array([10, 10]), np.ones(2)))
    steps.append(StepEvents(np.array([10, 11, 12, 39]), np.array([10, 10, 10, 39]), np.ones(4)))
    density = node_densities(nodes, EventSet(1.0, steps), LAT, LON, 20.0)
    assert density[:, 0].tolist() == [0, 2, 3]  # (39, 39) lies 200 km away
    change, significant, delta = significant_changes(density[:, :1])
    assert change[:, 0].tolist() == [2, 1]
    assert delta == pytest.approx(np.percentile([2, 1], 90))
    assert significant[:, 0].tolist() == [True, False]  # 2 > 1.9, the 90th percentile of rises


def test_segments_end_on_their_nodes_cells_on_mercator_latitudes():
    # GOMl0.04's rows narrow northwards (0.04 cos(lat)): 300 rows span 18..29.6 N.
    lat = [18.0]
    while len(lat) < 300:
        lat.append(lat[-1] + 0.04 * np.cos(np.radians(lat[-1])))
    lat = np.array(lat)
    lon = -90.0 + 0.04 * np.arange(30)
    ocean = np.ones((lat.size, lon.size), bool)
    nodes = build_nodes([], ocean, lat, lon, spacing_deg=0.25)
    lines = segment_lines(nodes, ocean, lat, lon, max_km=1.5 * 27.8)
    assert lines.a.size > 0
    assert np.array_equal(lines.rows[:, 0], nodes.rows[lines.a])
    assert np.array_equal(lines.rows[:, -1], nodes.rows[lines.b])
    assert np.array_equal(lines.cols[:, -1], nodes.cols[lines.b])
