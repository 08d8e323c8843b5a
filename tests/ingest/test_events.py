"""Events, hazards, disc sums and PR/WPR clustering on grids worked out by hand."""

import numpy as np
import pytest

from app.errors import InvalidRequestError
from app.geo import disc_mask, disc_sum, haversine_km
from app.ingest.clustering import select_waypoints
from app.ingest.events import (
    cell_edges,
    compute_events,
    exact_percentile,
    find_hazards,
    footprint_wkt,
    hazard_severity,
)
from app.ingest.fields import Steps
from tests.ingest.helpers import event_set

LAT = 20.0 + 0.04 * np.arange(60)
LON = -90.0 + 0.04 * np.arange(80)


def test_disc_sum_matches_brute_force():
    rng = np.random.default_rng(1)
    grid = (rng.random((LAT.size, LON.size)) < 0.1).astype(float)
    sums = disc_sum(grid, LAT, LON, 30.0)
    lat2, lon2 = np.meshgrid(LAT, LON, indexing="ij")
    for i, j in [(0, 0), (30, 40), (59, 79), (5, 70), (45, 3)]:
        inside = haversine_km(LAT[i], LON[j], lat2, lon2) <= 30.0
        assert sums[i, j] == grid[inside].sum()


def test_events_are_changes_above_the_percentile():
    values = np.zeros((3, 2, 2))
    values[1] = [[0.0, 1.0], [0.0, 0.0]]  # one cell jumps by 1 between steps 0 and 1
    values[2] = [[0.0, 1.0], [3.0, 0.0]]  # another jumps by 3 between steps 1 and 2
    ocean = np.ones((2, 2), bool)
    events = compute_events(values, ocean, theta=0.5)
    assert events.steps[0].rows.size == 0  # step 0 has no earlier step
    assert list(zip(events.steps[1].rows, events.steps[1].cols, strict=True)) == [(0, 1)]
    assert list(zip(events.steps[2].rows, events.steps[2].cols, strict=True)) == [(1, 0)]
    assert events.steps[2].values.tolist() == [3.0]
    # The default threshold: 95th percentile of the 8 differences (six 0, one 1, one 3).
    assert compute_events(values, ocean).theta == pytest.approx(np.percentile([0] * 6 + [1, 3], 95))


def test_land_cells_never_hold_events():
    values = np.zeros((2, 2, 2))
    values[1, 0, 0] = 5.0
    ocean = np.array([[False, True], [True, True]])
    assert compute_events(values, ocean, theta=0.1).total == 0


def test_single_step_has_no_events_and_no_threshold():
    events = compute_events(np.zeros((1, 3, 3)), np.ones((3, 3), bool))
    assert events.theta is None and events.total == 0 and len(events.steps) == 1


def test_hazard_severity_and_regions():
    assert hazard_severity(np.array([0.4, 0.5, 0.75, 1.0, 2.0]), 0.5).tolist() == [
        0.0,
        0.0,
        0.5,
        1.0,
        1.0,
    ]
    speed = np.zeros((5, 6))
    speed[0:2, 0:2] = 0.8  # one region of four cells
    speed[4, 5] = 1.2  # a lone cell
    hazards = find_hazards(speed, np.ones((5, 6), bool), LAT[:5], LON[:6], 0.5)
    assert sorted(h.cell_count for h in hazards) == [1, 4]
    big = max(hazards, key=lambda h: h.cell_count)
    assert big.severity == pytest.approx(0.6) and big.max_speed_mps == pytest.approx(0.8)
    assert big.lat == pytest.approx(LAT[0:2].mean())
    # Its outline: the four cells' square, corners halfway between cell centres.
    lat_edges, lon_edges = cell_edges(LAT[:5]), cell_edges(LON[:6])
    assert big.wkt == (
        f"POLYGON(({lon_edges[0]:.4f} {lat_edges[0]:.4f}, {lon_edges[2]:.4f} {lat_edges[0]:.4f}, "
        f"{lon_edges[2]:.4f} {lat_edges[2]:.4f}, {lon_edges[0]:.4f} {lat_edges[2]:.4f}, "
        f"{lon_edges[0]:.4f} {lat_edges[0]:.4f}))"
    )


def _outline(mask: list[str]) -> str:
    """footprint_wkt of a mask drawn as text rows ('#' a cell), on a 1 degree grid from 0."""
    cells = np.array([[ch == "#" for ch in row] for row in mask])
    rows, cols = cells.shape
    return footprint_wkt(cells, cell_edges(np.arange(rows, dtype=float)),
                         cell_edges(np.arange(cols, dtype=float)))  # fmt: skip


def _polygons(wkt: str) -> list[list[list[tuple[float, float]]]]:
    """A POLYGON or MULTIPOLYGON's polygons, each a list of rings of (x, y)."""
    body = wkt.removeprefix("MULTIPOLYGON").removeprefix("POLYGON")
    polygons = body[1:-1].split(")), ((") if wkt.startswith("MULTI") else [body[1:-1]]
    found = []
    for polygon in polygons:
        rings = polygon.strip("()").split("), (")
        found.append(
            [[tuple(map(float, p.split())) for p in ring.strip("()").split(", ")] for ring in rings]
        )
    return found


def _area(ring) -> float:
    return 0.5 * sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(ring, ring[1:], strict=False))


@pytest.mark.parametrize(
    "mask, polygons, holes, cells",
    [
        (["##.", ".#.", ".##"], 1, 0, 5),  # an S: one outline, not its hull
        (["###", "#.#", "###"], 1, 1, 8),  # a ring of cells: an outline and its hole
        (["#.", ".#"], 2, 0, 2),  # corner to corner: two squares
        (["#..#", "####"], 1, 0, 6),  # a U
    ],
)
def test_a_hazard_outline_is_the_union_of_its_cells(mask, polygons, holes, cells):
    found = _polygons(_outline(mask))
    assert len(found) == polygons
    assert sum(len(rings) - 1 for rings in found) == holes
    for rings in found:
        assert all(ring[0] == ring[-1] for ring in rings)  # closed
    # The outer rings' area less the holes' is the cells' area: exact, no hull.
    total = sum(abs(_area(rings[0])) - sum(abs(_area(r)) for r in rings[1:]) for rings in found)
    assert total == pytest.approx(cells)


def test_a_hazard_outline_follows_uneven_latitudes():
    lat = np.array([20.0, 20.04, 20.1])  # Mercator-like: the spacing grows
    edges = cell_edges(lat)
    assert edges.tolist() == pytest.approx([19.98, 20.02, 20.07, 20.13])
    wkt = footprint_wkt(np.ones((3, 1), bool), edges, cell_edges(np.array([-90.0])))
    assert "19.9800" in wkt and "20.1300" in wkt


def test_pr_greedy_coverage_takes_the_densest_cluster_first_and_removes_it():
    # Cluster A: 6 events around (10, 10); cluster B: 4 events around (10, 60), 200 km away.
    a = [(10, 10), (10, 11), (11, 10)]
    b = [(10, 60), (11, 60)]
    events = event_set([a + b, a])
    ocean = np.ones((LAT.size, LON.size), bool)
    result = select_waypoints(events, ocean, LAT, LON, k=5, radius_km=20.0, beta=0.0)
    assert [w.covered_events for w in result.waypoints] == [6, 2]  # then nothing is left
    first, second = result.waypoints
    assert haversine_km(first.lat, first.lon, LAT[10], LON[10]) <= 20.0
    assert haversine_km(second.lat, second.lon, LAT[10], LON[60]) <= 20.0
    assert first.pr_score == 6 and second.pr_score == 2
    assert result.total_events == 8
    assert result.coverage_topk == {"1": 75.0, "5": 100.0, "10": 100.0, "20": 100.0}


def test_wpr_weighs_hazard_risk_against_events():
    a = [(10, 10), (10, 11), (11, 10)]
    b = [(10, 60), (11, 60)]
    events = event_set([a + b])
    ocean = np.ones((LAT.size, LON.size), bool)
    severity = np.zeros((LAT.size, LON.size))
    severity[:, :35] = 1.0  # cluster A sits in strong currents
    pr = select_waypoints(events, ocean, LAT, LON, k=1, radius_km=20.0, beta=0.0)
    wpr = select_waypoints(
        events, ocean, LAT, LON, k=1, radius_km=20.0, mean_severity=severity, beta=2.0
    )
    assert pr.waypoints[0].col < 35 and wpr.waypoints[0].col >= 35
    assert wpr.waypoints[0].wpr_score == pytest.approx(2.0)  # 2 events, no risk there


def test_resampling_keeps_the_steps_nearest_each_period():
    from app.ingest.fields import HycomData
    from app.ingest.hycom import resample

    hours = np.array([0, 5, 10, 15, 20, 25, 30, 35, 40, 45, 50])
    times = np.datetime64("2020-11-01T12:00:00") + hours.astype("timedelta64[h]")
    values = hours.astype(float)[:, None, None] * np.ones((1, 2, 2))
    data = HycomData(
        LAT[:2],
        LON[:2],
        times,
        0.0,
        {"water_u": values, "water_v": values},
        np.ones((2, 2), bool),
        "x",
    )
    daily = resample(data, 24.0)
    # 24 h is nearest to 25 h, 48 h to 50 h.
    assert daily.fields["water_u"][:, 0, 0].tolist() == [0.0, 25.0, 50.0]
    assert daily.times.tolist() == [times[0].item(), times[5].item(), times[10].item()]


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_the_two_pass_percentile_is_numpys_to_the_bit(dtype):
    rng = np.random.default_rng(5)
    for trial in range(400):
        n = int(rng.integers(1, 2000))
        shapes = [
            rng.random(n),
            np.abs(rng.normal(size=n)) * 10.0 ** int(rng.integers(-6, 6)),
            rng.integers(0, 4, n) * 0.001,  # many ties, as int16 packing gives
            np.concatenate([np.zeros(n), rng.random(2)]),
        ]
        values = shapes[trial % 4].astype(dtype)
        q = float(rng.choice([95.0, 50.0, 0.0, 100.0, rng.random() * 100]))
        chunks = [np.append(c, np.nan).astype(dtype) for c in np.array_split(values, 3)]
        assert exact_percentile(lambda chunks=chunks: iter(chunks), q) == float(
            np.percentile(values, q)
        ), (trial, q)
    assert exact_percentile(lambda: iter([np.array([np.nan], dtype)]), 95.0) is None
    for q in (-1.0, 100.5, float("nan")):
        with pytest.raises(InvalidRequestError, match="percentile must be within 0..100"):
            exact_percentile(lambda: iter([np.ones(3, dtype)]), q)


def test_events_of_steps_made_one_at_a_time_equal_those_of_the_array():
    rng = np.random.default_rng(9)
    values = rng.normal(20.0, 2.0, (7, 30, 40)).astype(np.float32)
    ocean = rng.random((30, 40)) > 0.2
    made = []
    steps = Steps(7, lambda s: made.append(s) or values[s].copy())
    streamed, whole = compute_events(steps, ocean), compute_events(values, ocean)
    assert streamed.theta == whole.theta
    assert streamed.theta == float(np.percentile(np.abs(np.diff(values, axis=0))[:, ocean], 95))
    for a, b in zip(streamed.steps, whole.steps, strict=True):
        assert np.array_equal(a.rows, b.rows) and np.array_equal(a.values, b.values)
    assert made == list(range(7)) * 3  # two passes for the threshold, one for the events


def test_disc_sums_over_a_window_count_the_cells_of_the_whole_grid():
    # float32 longitudes are not evenly spaced: 0.04 steps come out 0.03998 or 0.04004.
    lat = (24.0 + 0.0365 * np.arange(50) * (1 + 0.002 * np.arange(50))).astype(np.float32)
    lon = (-88.0 + 0.04 * np.arange(70)).astype(np.float32).astype(float)
    lat = lat.astype(float)
    grid = (np.random.default_rng(2).random((50, 70)) < 0.3).astype(float)
    whole = disc_sum(grid, lat, lon, 55.6)
    window = disc_sum(grid[5:45, 8:62], lat[5:45], lon[8:62], 55.6)
    assert np.array_equal(whole[20:30, 25:45], window[15:25, 17:37])
    lat2, lon2 = np.meshgrid(lat, lon, indexing="ij")
    for row, col in [(25, 35), (0, 0), (49, 69), (10, 60)]:
        mask = disc_mask(lat, lon, row, col, 55.6)
        assert whole[row, col] == grid[mask].sum()
        distance = haversine_km(lat[row], lon[col], lat2, lon2)
        assert (distance[mask] <= 55.6 + 1e-3).all() and (distance[~mask] > 55.6 - 1e-3).all()


def test_every_waypoint_is_a_cell_of_its_own_on_an_uneven_grid():
    lat = 24.0 + 0.0365 * np.arange(60) * (1 + 0.001 * np.arange(60))
    lon = (-90.0 + 0.04 * np.arange(80)).astype(np.float32).astype(float)
    values = np.zeros((3, 60, 80))
    values[1, 20:40, 20:60] = 1.0  # one block of events, fewer cells than waypoints wanted
    events = compute_events(values, np.ones((60, 80), bool), theta=0.5)
    picks = select_waypoints(
        events, np.ones((60, 80), bool), lat, lon, k=40, radius_km=55.6
    ).waypoints
    cells = [(p.row, p.col) for p in picks]
    assert len(cells) == len(set(cells))
    assert sum(p.covered_events for p in picks) == events.total
