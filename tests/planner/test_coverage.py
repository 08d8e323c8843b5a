"""Coverage's node values stay exact when claims and new values update only the rows they touch."""

import numpy as np
import pytest

from app.planner import coverage
from app.planner.coverage import belief_coverage
from tests.planner.helpers import lattice_problem

RADIUS_KM = 12.0


def _full_product(cov) -> np.ndarray:
    """Node values from scratch: the stacked matrix times the values, nothing carried over."""
    n = len(cov.node_xyz)
    return (cov.stacked(RADIUS_KM) @ cov.flat).reshape(len(cov.value), n)


@pytest.mark.parametrize("rows_only", [True, False])
@pytest.mark.parametrize("seed", range(6))
def test_node_values_after_claims_and_new_values_equal_a_full_product(monkeypatch, seed, rows_only):
    # rows_only: every update takes the row-by-row way; else the full product's.
    monkeypatch.setattr(coverage, "INCREMENTAL_FLOOR", 0 if rows_only else 10**9)
    monkeypatch.setattr(coverage, "INCREMENTAL_SHARE", 0 if rows_only else 8)
    problem = lattice_problem(seed, n_side=8, horizon=5)
    rng = np.random.default_rng(seed)
    cov = belief_coverage(problem)
    cov.all_node_values(RADIUS_KM)
    n = len(problem.nodes)
    for _ in range(4):
        path = [int(i) for i in rng.integers(n, size=len(problem.frames))]
        fork = cov.fork()
        fork.claim_path(path, RADIUS_KM)
        assert np.array_equal(fork.all_node_values(RADIUS_KM), _full_product(fork))
        # The claim changed the fork only.
        assert np.array_equal(cov.all_node_values(RADIUS_KM), _full_product(cov))
        halved = cov.with_flat(np.where(rng.random(len(cov.flat)) < 0.3, cov.flat / 2, cov.flat))
        assert np.array_equal(halved.all_node_values(RADIUS_KM), _full_product(halved))
        cov = fork
    assert cov.flat.sum() < belief_coverage(problem).flat.sum()  # the claims took events


def test_claims_nobody_reads_leave_the_values_to_be_brought_up_to_date(monkeypatch):
    monkeypatch.setattr(coverage, "INCREMENTAL_FLOOR", 0)
    monkeypatch.setattr(coverage, "INCREMENTAL_SHARE", 0)
    problem = lattice_problem(3, n_side=8, horizon=5)
    cov = belief_coverage(problem)
    before = cov.all_node_values(RADIUS_KM)
    for i in range(5):
        cov.claim_path([i] * len(problem.frames), RADIUS_KM)
    after = cov.all_node_values(RADIUS_KM)
    assert not np.array_equal(before, after)
    assert np.array_equal(after, _full_product(cov))
