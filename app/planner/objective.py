"""The WAITR objective S(p) of ALGORITHMS.md, shared by every planner so scores compare."""

import numpy as np

from app.planner.coverage import Coverage
from app.planner.models import Agent, AgentPlan, Problem
from app.planner.movement import ReachTable, entry


def step_rewards(problem: Problem, agent: Agent, cov: Coverage) -> list[np.ndarray]:
    """Undiscounted per-node reward of each frame: alpha * W_hat - beta * node hazard."""
    r = agent.observation_radius_km
    return [
        problem.alpha * cov.node_values(k, r) - problem.beta * np.asarray(f.node_hazard, float)
        for k, f in enumerate(problem.frames)
    ]


def move_costs(problem: Problem, table: ReachTable) -> np.ndarray:
    """R = distance_km + mu * hazard_exposure of every move in a reach table."""
    return table.distance_km + problem.mu * table.hazard_exposure


def agent_plan(
    problem: Problem, agent: Agent, path: list[int], cov: Coverage, tables: list[ReachTable]
) -> AgentPlan:
    """An agent's path with its believed events, moves and score S(p) under cov's values."""
    r = agent.observation_radius_km
    expected, distance, exposure = [], [0.0], [0.0]
    score = 0.0
    for k, node in enumerate(path):
        w = cov.value_at(k, node, r)
        expected.append(w)
        discount = problem.gamma**k
        hazard = float(problem.frames[k].node_hazard[node])
        score += discount * (problem.alpha * w - problem.beta * hazard)
        if k + 1 < len(path):
            e = entry(tables[k], node, path[k + 1])
            d, x = float(tables[k].distance_km[e]), float(tables[k].hazard_exposure[e])
            distance.append(d)
            exposure.append(x)
            score -= problem.lam * discount * (d + problem.mu * x)
    return AgentPlan(
        agent_id=agent.id,
        nodes=[int(n) for n in path],
        expected_events=expected,
        hazard_exposure=exposure,
        distance_km=distance,
        score=score,
    )


def claim_path(cov: Coverage, agent: Agent, path: list[int]) -> None:
    """Make the events an agent covers along its path worth nothing to later agents."""
    for k, node in enumerate(path):
        cov.claim_node(k, node, agent.observation_radius_km)


def sequential_plans(
    problem: Problem,
    order: list[int],
    paths: dict[int, list[int]],
    cov: Coverage,
    tables: dict[float, list[ReachTable]],
) -> list[AgentPlan]:
    """AgentPlans scored in turn: each agent's events exclude those of the agents before it.

    The scores then add up to the team's objective, each event counted once.
    """
    cov = cov.fork()
    plans: dict[int, AgentPlan] = {}
    for a in order:
        agent = problem.agents[a]
        plans[a] = agent_plan(problem, agent, paths[a], cov, tables[agent.speed_mps])
        claim_path(cov, agent, paths[a])
    return [plans[a] for a in range(len(problem.agents))]
