"""PREP cluster tours: each waypoint's covered event cells, ordered into a short open tour."""

import itertools

import numpy as np
import pytest

from app.errors import InvalidRequestError
from app.geo import haversine_km
from app.ingest.clustering import (
    cluster_tour,
    path_length,
    select_waypoints,
    tour_order,
    two_opt,
)
from tests.ingest.helpers import event_set

LAT = 20.0 + 0.04 * np.arange(60)
LON = -90.0 + 0.04 * np.arange(80)


def _distances(lats, lons) -> np.ndarray:
    lats, lons = np.asarray(lats, float), np.asarray(lons, float)
    return haversine_km(lats[:, None], lons[:, None], lats[None, :], lons[None, :])


def _crosses(p, q, r, s) -> bool:
    """Whether segments pq and rs cross properly (in the plane of lon, lat)."""

    def orient(a, b, c):
        return np.sign((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))

    return orient(p, q, r) * orient(p, q, s) < 0 and orient(r, s, p) * orient(r, s, q) < 0


def test_points_on_a_line_are_visited_in_order():
    # Shuffled points east of the start along one parallel: the tour sweeps them west to east.
    lons = np.array([-89.5, -89.9, -89.1, -89.7, -89.3])
    lats = np.full(5, 24.0)
    order, length = tour_order(24.0, -90.0, lats, lons)
    assert order == list(np.argsort(lons))
    stops = np.r_[-90.0, np.sort(lons)]
    legs = haversine_km(24.0, stops[:-1], 24.0, stops[1:])
    assert length == pytest.approx(float(legs.sum()), rel=1e-9)


def test_from_the_middle_of_a_line_the_tour_does_the_near_side_first():
    # Start at 0; points at -1 (near side) and +2, +3: going west first costs 1 + 3 + 1 = 5
    # units, going east first 3 + 4 = 7.
    lons = -90.0 + 0.1 * np.array([3.0, -1.0, 2.0])
    order, length = tour_order(24.0, -90.0, np.full(3, 24.0), lons)
    assert order == [1, 2, 0]
    unit = float(haversine_km(24.0, -90.0, 24.0, -89.9))
    assert length == pytest.approx(5 * unit, rel=1e-3)


def test_two_opt_removes_a_crossing():
    # A unit square start (0,0) -> (1,1) -> (1,0) -> (0,1): its first and last legs cross.
    pts = [(0.0, 0.0), (1.0, 1.0), (1.0, 0.0), (0.0, 1.0)]
    lons = [-90.0 + 0.5 * x for x, _ in pts]
    lats = [24.0 + 0.5 * y for _, y in pts]
    dist = _distances(lats, lons)
    crossing = np.array([0, 1, 2, 3])
    coords = [(lons[i], lats[i]) for i in range(4)]
    assert _crosses(coords[0], coords[1], coords[2], coords[3])
    fixed = two_opt(dist, crossing)
    assert fixed[0] == 0 and sorted(fixed) == [0, 1, 2, 3]
    assert path_length(dist, fixed) < path_length(dist, crossing) - 1.0
    legs = [(coords[a], coords[b]) for a, b in itertools.pairwise(fixed)]
    for (p, q), (r, s) in itertools.combinations(legs, 2):
        assert not _crosses(p, q, r, s)


def test_local_search_is_near_the_optimum_on_small_random_sets():
    rng = np.random.default_rng(7)
    ratios = []
    for _ in range(8):
        lats = 24.0 + rng.random(6)
        lons = -90.0 + rng.random(6)
        order, length = tour_order(24.5, -89.5, lats, lons)
        dist = _distances(np.r_[24.5, lats], np.r_[-89.5, lons])
        best = min(
            path_length(dist, [0, *(p + 1 for p in perm)])
            for perm in itertools.permutations(range(6))
        )
        assert sorted(order) == list(range(6))
        assert length == pytest.approx(path_length(dist, [0, *(p + 1 for p in order)]))
        assert length >= best - 1e-9
        ratios.append(length / best)
    # 2-opt and Or-opt are local searches: optimal on most of these, within 10% on all.
    assert sum(r < 1 + 1e-9 for r in ratios) >= 6
    assert max(ratios) <= 1.1


def test_tour_of_nothing_and_of_one_point():
    assert tour_order(24.0, -90.0, np.zeros(0), np.zeros(0)) == ([], 0.0)
    order, length = tour_order(24.0, -90.0, np.array([24.0]), np.array([-90.0]))
    assert order == [0] and length == 0.0


def test_cluster_tour_keeps_the_heaviest_cells_with_their_weights():
    removed = np.zeros((LAT.size, LON.size))
    removed[10, 10] = 3.0
    removed[10, 12] = 1.0
    removed[10, 14] = 2.0
    removed[10, 16] = 1.0
    members, length = cluster_tour(removed, LAT, LON, float(LAT[10]), float(LON[10]))
    assert [(m.row, m.col, m.weight) for m in members] == [
        (10, 10, 3),
        (10, 12, 1),
        (10, 14, 2),
        (10, 16, 1),
    ]
    assert length == pytest.approx(float(haversine_km(LAT[10], LON[10], LAT[10], LON[16])))
    # The cap keeps the heaviest cells; of the two of weight 1 the lower column wins the tie.
    capped, _ = cluster_tour(removed, LAT, LON, float(LAT[10]), float(LON[10]), max_members=3)
    assert [(m.col, m.weight) for m in capped] == [(10, 3), (12, 1), (14, 2)]


def _two_clusters():
    a = [(10, 10), (10, 11), (11, 10), (12, 12)]
    b = [(10, 60), (11, 60)]
    return event_set([a + b, a, [(10, 10)]]), np.ones((LAT.size, LON.size), bool)


def test_each_pick_gets_the_cells_it_covered_as_its_cluster():
    events, ocean = _two_clusters()
    result = select_waypoints(events, ocean, LAT, LON, k=5, radius_km=20.0, beta=0.0)
    first, second = result.waypoints
    # Cell (10, 10) holds three events (one per step), the rest of cluster A one or two.
    assert sum(m.weight for m in first.cluster) == first.covered_events == 9
    assert sum(m.weight for m in second.cluster) == second.covered_events == 2
    assert {(m.row, m.col) for m in first.cluster} == {(10, 10), (10, 11), (11, 10), (12, 12)}
    assert {(m.row, m.col) for m in second.cluster} == {(10, 60), (11, 60)}
    assert dict(((m.row, m.col), m.weight) for m in first.cluster)[(10, 10)] == 3
    for pick in result.waypoints:
        # The tour length is the walk from the waypoint through the members in order.
        lats = [pick.lat] + [m.lat for m in pick.cluster]
        lons = [pick.lon] + [m.lon for m in pick.cluster]
        walk = sum(
            float(haversine_km(lats[i], lons[i], lats[i + 1], lons[i + 1]))
            for i in range(len(lats) - 1)
        )
        assert pick.tour_length_km == pytest.approx(walk)
        assert pick.prep_score == pytest.approx(
            sum(m.weight for m in pick.cluster) - 0.01 * pick.tour_length_km
        )
    assert result.max_members == 50 and result.tour_lambda == 0.01
    assert result.prep_objective == pytest.approx(first.prep_score + second.prep_score)


def test_cluster_cap_and_lambda_are_respected():
    events, ocean = _two_clusters()
    result = select_waypoints(
        events, ocean, LAT, LON, k=5, radius_km=20.0, beta=0.0, max_members=2, tour_lambda=0.5
    )
    first = result.waypoints[0]
    assert len(first.cluster) == 2
    assert first.cluster[0].weight == 3  # the heaviest cell is always kept
    assert first.covered_events == 9  # coverage is unchanged by the cap
    assert first.prep_score == pytest.approx(
        sum(m.weight for m in first.cluster) - 0.5 * first.tour_length_km
    )
    with pytest.raises(InvalidRequestError):
        select_waypoints(events, ocean, LAT, LON, k=1, radius_km=20.0, max_members=0)


def test_a_big_cluster_stays_bounded_and_deterministic():
    rng = np.random.default_rng(11)
    cells = {(int(r), int(c)) for r, c in rng.integers(5, 25, size=(300, 2))}
    steps = [sorted(cells), sorted(cells)[::3]]
    events = event_set(steps)
    ocean = np.ones((LAT.size, LON.size), bool)
    runs = [
        select_waypoints(events, ocean, LAT, LON, k=3, radius_km=60.0, beta=0.0) for _ in range(2)
    ]
    for pick in runs[0].waypoints:
        assert 1 <= len(pick.cluster) <= 50
        assert len({(m.row, m.col) for m in pick.cluster}) == len(pick.cluster)
    assert runs[0].waypoints == runs[1].waypoints
    # No tour leg pair crosses after 2-opt (planar check on a small box is enough here).
    first = runs[0].waypoints[0]
    pts = [(first.lon, first.lat)] + [(m.lon, m.lat) for m in first.cluster]
    legs = list(itertools.pairwise(pts))
    for (i, (p, q)), (j, (r, s)) in itertools.combinations(enumerate(legs), 2):
        if j > i + 1:
            assert not _crosses(p, q, r, s), (i, j)
