"""The WAITR objective S(p) of ALGORITHMS.md, shared by every planner so scores compare."""

import numpy as np

from app.planner.coverage import Coverage
from app.planner.models import Agent, AgentPlan, Problem
from app.planner.movement import ReachTable, entry


def step_rewards(problem: Problem, agent: Agent, cov: Coverage) -> np.ndarray:
    """(frames, nodes) undiscounted reward: alpha * W_hat - beta * node hazard."""
    rewards = problem.alpha * cov.all_node_values(agent.observation_radius_km)
    if problem.beta:
        rewards = rewards - problem.beta * np.array([f.node_hazard for f in problem.frames], float)
    return rewards


def move_costs(problem: Problem, table: ReachTable) -> np.ndarray:
    """R = distance_km + mu * hazard_exposure of every move in a reach table."""
    return table.distance_km + problem.mu * table.hazard_exposure


def agent_plan(
    problem: Problem, agent: Agent, path: list[int], cov: Coverage, tables: list[ReachTable]
) -> AgentPlan:
    """An agent's path with its believed events, moves and score S(p) under cov's values."""
    expected = cov.path_values(path, agent.observation_radius_km)
    distance, exposure = [0.0], [0.0]
    for k in range(len(path) - 1):
        e = entry(tables[k], path[k], path[k + 1])
        distance.append(float(tables[k].distance_km[e]))
        exposure.append(float(tables[k].hazard_exposure[e]))
    discount = problem.gamma ** np.arange(len(path))
    hazard = np.array([problem.frames[k].node_hazard[n] for k, n in enumerate(path)], float)
    # A move k -> k+1 is discounted like frame k; the entries at 0 are the start's (none).
    moves = np.array(distance[1:]) + problem.mu * np.array(exposure[1:])
    score = float(
        discount @ (problem.alpha * expected - problem.beta * hazard)
        - problem.lam * (discount[: len(moves)] @ moves)
    )
    return AgentPlan(
        agent_id=agent.id,
        nodes=[int(n) for n in path],
        expected_events=[float(w) for w in expected],
        hazard_exposure=exposure,
        distance_km=distance,
        score=score,
    )


def claim_path(cov: Coverage, agent: Agent, path: list[int]) -> None:
    """Make the events an agent covers along its path worth nothing to later agents."""
    cov.claim_path(path, agent.observation_radius_km)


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
