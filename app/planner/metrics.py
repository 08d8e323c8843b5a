"""How a plan did on the true events: coverage (each event once), ECR, distance and exposure."""

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from app.errors import InvalidRequestError
from app.geo import coverage_matrix
from app.planner.coverage import Coverage, truth_coverage
from app.planner.models import PlanResult, Problem


@dataclass
class Metrics:
    """Counts of the true events a plan covers, over frames k = 0..T, and what it travelled."""

    covered_per_frame: list[int]
    total_per_frame: list[int]
    covered: int
    total: int
    ecr: float  # covered / total, 0.0 when there are no events
    hazard_exposure: float  # summed over agents and moves
    distance_km: float  # summed over agents and moves
    covered_per_agent: dict[str, int]  # each agent's own events, overlaps counted for each


def _check(problem: Problem, result: PlanResult) -> None:
    ids = [a.id for a in problem.agents]
    if [p.agent_id for p in result.agents] != ids:
        raise InvalidRequestError("the result's agents do not match the problem's, in order")
    for plan in result.agents:
        if len(plan.nodes) != len(problem.frames):
            raise InvalidRequestError(
                f"agent {plan.agent_id}: {len(plan.nodes)} steps for {len(problem.frames)} frames"
            )


def _covered_masks(problem: Problem, result: PlanResult, truth: Coverage) -> list[np.ndarray]:
    masks = [np.zeros(len(v), dtype=bool) for v in truth.value]
    for agent, plan in zip(problem.agents, result.agents, strict=True):
        for k, node in enumerate(plan.nodes):
            masks[k][truth.covered(k, node, agent.observation_radius_km)] = True
    return masks


def evaluate(problem: Problem, result: PlanResult) -> Metrics:
    """Metrics of a plan on the problem's true events (other plans' claims are ignored)."""
    _check(problem, result)
    truth = truth_coverage(problem)
    masks = _covered_masks(problem, result, truth)
    per_frame = [int(m.sum()) for m in masks]
    totals = [len(m) for m in masks]
    covered, total = sum(per_frame), sum(totals)
    per_agent = {
        plan.agent_id: sum(
            len(truth.covered(k, node, agent.observation_radius_km))
            for k, node in enumerate(plan.nodes)
        )
        for agent, plan in zip(problem.agents, result.agents, strict=True)
    }
    return Metrics(
        covered_per_frame=per_frame,
        total_per_frame=totals,
        covered=covered,
        total=total,
        ecr=covered / total if total else 0.0,
        hazard_exposure=float(sum(sum(p.hazard_exposure) for p in result.agents)),
        distance_km=float(sum(sum(p.distance_km) for p in result.agents)),
        covered_per_agent=per_agent,
    )


def coverage_near(
    problem: Problem, result: PlanResult, nodes: Iterable[int], radius_km: float
) -> tuple[int, int]:
    """(covered, total) over the true events within radius_km of any of the given nodes."""
    _check(problem, result)
    truth = truth_coverage(problem)
    chosen = np.asarray(sorted(set(int(n) for n in nodes)), dtype=np.int64)
    if chosen.size and not (0 <= chosen[0] and chosen[-1] < len(problem.nodes)):
        raise InvalidRequestError("a node index of the restricted set is out of range")
    masks = _covered_masks(problem, result, truth)
    covered = total = 0
    for k, mask in enumerate(masks):
        near_matrix = coverage_matrix(truth.node_xyz[chosen], truth.event_xyz[k], radius_km)
        near = np.asarray(near_matrix.sum(axis=0)).ravel() > 0
        total += int(near.sum())
        covered += int((near & mask).sum())
    return covered, total


def ecr_near(problem: Problem, result: PlanResult, nodes: Iterable[int], radius_km: float) -> float:
    """ECR over the events within radius_km of the given nodes (the paper's top-K denominator)."""
    covered, total = coverage_near(problem, result, nodes, radius_km)
    return covered / total if total else 0.0
