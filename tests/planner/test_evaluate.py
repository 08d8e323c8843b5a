"""The evaluation protocol: receding horizon, the whole-episode oracle, and the scores."""

import numpy as np
import pytest

from app.errors import InvalidRequestError, NoDataError
from app.planner import PLANNERS, movement
from app.planner.coverage import truth_coverage
from app.planner.evaluate import (
    PlannerSpec,
    Scenario,
    evaluate_scenario,
    parse_spec,
    realised_result,
    score_paths,
)
from app.planner.greedy import plan_greedy, plan_greedy_reachable
from app.planner.metrics import coverage_near, evaluate
from app.planner.models import Agent, AgentPlan, Frame, PlanResult, Problem
from tests.planner.helpers import frames_for, lattice_graph, lattice_nodes, line_graph, nodes_at

ALL = ["waitr", "waitr@persistence", "waitr@ted", "greedy", "greedy-reachable", "oracle"]


def line_scenario(n, starts, events_by_frame, *, waypoints=None, radius_km=4.0):
    """Nodes 0..n-1 on a line 10 km apart, one hop per frame at 1 m/s, all of them waypoints."""
    nodes = nodes_at([10.0 * i for i in range(n)])
    frames = frames_for(line_graph(n), n, events_by_frame)
    return Scenario(
        nodes,
        frames,
        waypoints=list(range(n)) if waypoints is None else waypoints,
        starts=starts,
        radius_km=radius_km,
    )


def lattice_scenario(seed, n_side=5, n_frames=6, n_agents=3, n_waypoints=6):
    """An 8-neighbour lattice 10 km apart with one step per frame; random events on nodes and
    between them; random waypoints, agents on the first of them. Frame 0 has no events."""
    rng = np.random.default_rng(seed)
    n = n_side * n_side
    g = lattice_graph(n_side, nodes_first=True)
    nodes = lattice_nodes(n_side)
    frames = []
    for k in range(n_frames):
        m = 0 if k == 0 else int(rng.integers(3, 12))
        events = rng.uniform(0.0, 0.09 * (n_side - 1), size=(m, 2))
        hazard = np.where(rng.random(n) < 0.1, rng.random(n), 0.0)
        frames.append(Frame(k, f"t{k}", 15_000.0, g, hazard, events))
    waypoints = [int(i) for i in rng.choice(n, size=n_waypoints, replace=False)]
    return Scenario(nodes, frames, waypoints=waypoints, starts=waypoints[:n_agents], radius_km=8.0)


def test_look_ahead_beyond_the_horizon_and_the_optimum_by_hand():
    # Line 0..6 (0..60 km), one agent at node 3, radius 4 km (a node sees its own events only).
    # Frame 2: 1 event at node 5; frame 4: 5 events at node 1. Both cannot be had: reaching 5 at
    # frame 2 leaves 4 hops to node 1 in 2 frames.
    # - WAITR, horizon 2: at t = 0 only frame 2's event is in view, so it heads right (4), then
    #   to 5 at t = 1; from then on node 1 is out of reach: path 3,4,5,5,5, covered [0,0,1,0,0].
    # - WAITR, horizon 4: sees both; 5 * (0.9 * 0.9)^4 = 2.15 beats (0.9 * 0.9)^2 = 0.66: left.
    # - greedy (paper): only its own node is in range and it has no events then: it stays.
    # - oracle: the 5 events.
    scenario = line_scenario(7, [3], [[], [], [50.0], [], [10.0] * 5])
    short = evaluate_scenario(scenario, ["waitr", "greedy", "oracle"], horizon=2)
    w, g, o = (short.runs[x] for x in ("waitr", "greedy", "oracle"))
    assert w.paths == [[3, 4, 5, 5, 5]]
    assert w.per_frame == [0, 0, 1, 0, 0] and w.covered == 1
    assert g.paths == [[3, 3, 3, 3, 3]] and g.covered == 0
    assert o.per_frame == [0, 0, 0, 0, 5] and o.covered == 5
    assert o.paths[0][4] == 1
    assert o.stats["gap"] == 0 and o.stats["status"] == "optimal"
    assert (short.total, short.total_all) == (6, 6)
    assert short.total_per_frame == [0, 0, 1, 0, 5]
    assert w.ecr == pytest.approx(1 / 6) and o.ecr == pytest.approx(5 / 6)
    assert w.ratio_to_oracle == pytest.approx(0.2)
    assert g.ratio_to_oracle == 0.0 and o.ratio_to_oracle == 1.0
    # Realised distance: two 10 km hops; the oracle at least two (distance costs it nothing).
    assert w.distance_km == pytest.approx(20.0) and o.distance_km >= 20.0 - 1e-9
    assert w.planner_calls == 4 and o.planner_calls == 1
    assert (w.predictor, g.predictor, o.predictor) == ("forecast", None, None)

    long = evaluate_scenario(scenario, ["waitr"], horizon=4)
    # At node 1 by frame 4 (moving late is cheaper: the km cost is discounted too).
    assert long.runs["waitr"].paths[0][4] == 1
    assert long.runs["waitr"].per_frame == [0, 0, 0, 0, 5]
    assert long.runs["waitr"].ratio_to_oracle is None  # no oracle in this run


def test_both_denominators_and_the_topk_table_by_hand():
    # Line 0..4, two agents at 0 and 4; the only waypoints are nodes 0 and 1 (radius 4 km).
    # Frame 1: events at nodes 0, 1, 4. Frame 2: events at nodes 1, 3, 3.
    # Near the waypoints: frame 1 {0, 1}, frame 2 {1}: total 3; all events: 6.
    # Top-1 (node 0): 1 event; top-2: 3.
    scenario = line_scenario(
        5, [0, 4], [[], [0.0, 10.0, 40.0], [10.0, 30.0, 30.0]], waypoints=[0, 1]
    )
    ev = evaluate_scenario(scenario, ["oracle", "greedy"], horizon=2)
    assert ev.coverage_topk == {"1": 1, "2": 3}
    assert (ev.total, ev.total_all) == (3, 6)
    assert ev.total_per_frame == [0, 2, 1] and ev.total_per_frame_other == [0, 3, 3]
    o, g = ev.runs["oracle"], ev.runs["greedy"]
    # The oracle maximises the near events: in frame 1 only the agent at 0 can be near a
    # waypoint, at node 0 or 1 (one event either way), then at node 1 in frame 2: 2 of 3.
    assert o.covered == 2 and o.ecr == pytest.approx(2 / 3) and o.paths[0][2] == 1
    # Greedy stays (nothing is in range at frame 0): frame 1 it sees node 0 and node 4.
    assert g.paths == [[0, 0, 0], [4, 4, 4]]
    assert g.per_frame == [0, 1, 0] and g.per_frame_other == [0, 2, 0]
    assert (g.covered, g.covered_other) == (1, 2)
    assert g.ecr == pytest.approx(1 / 3) and g.ecr_other == pytest.approx(2 / 6)


class Spy:
    """A planner that records what it is asked and moves every agent one node right."""

    def __init__(self):
        self.calls = []

    def __call__(self, problem: Problem) -> PlanResult:
        self.calls.append(
            (
                [f.index for f in problem.frames],
                [a.start for a in problem.agents],
                problem.previous_events,
            )
        )
        plans = []
        for a in problem.agents:
            nodes = [a.start + k for k in range(len(problem.frames))]
            zeros = [0.0] * len(nodes)
            plans.append(AgentPlan(a.id, nodes, zeros, zeros, zeros, 0.0))
        return PlanResult("spy", plans)


def test_given_paths_score_as_the_protocol_scores_a_planners():
    # Standing still on the line above: agent 0 sees frame 1's event at node 0 and agent 4 the
    # one at node 4; only the first is near a waypoint.
    scenario = line_scenario(
        5, [0, 4], [[], [0.0, 10.0, 40.0], [10.0, 30.0, 30.0]], waypoints=[0, 1]
    )
    stay = [[0, 0, 0], [4, 4, 4]]
    near = score_paths(scenario, stay, label="hold")
    assert (near.label, near.planner, near.predictor) == ("hold", "given", None)
    assert (near.covered, near.total, near.covered_other, near.total_other) == (1, 3, 2, 6)
    assert score_paths(scenario, stay, target="all").covered == 2
    # A planner's realised paths score what its run in the protocol scored.
    for target in ("waypoints", "all"):
        ev = evaluate_scenario(lattice_scenario(2), ["waitr", "greedy"], horizon=3, target=target)
        for run in ev.runs.values():
            again = score_paths(lattice_scenario(2), run.paths, target=target)
            assert (again.per_frame, again.per_frame_other) == (run.per_frame, run.per_frame_other)
            assert again.distance_km == pytest.approx(run.distance_km)


def test_receding_horizon_executes_one_move_per_frame(monkeypatch):
    spy = Spy()
    monkeypatch.setitem(PLANNERS, "spy", spy)
    # 10 nodes, 6 frames, horizon 3: the agent plans at t = 0..4, each plan over t..min(t+3, 5).
    scenario = line_scenario(10, [0], [[]] + [[float(10 * k)] for k in range(1, 6)])
    ev = evaluate_scenario(scenario, ["spy"], horizon=3)
    windows = [c[0] for c in spy.calls]
    assert windows == [[0, 1, 2, 3], [1, 2, 3, 4], [2, 3, 4, 5], [3, 4, 5], [4, 5]]
    # Each plan starts where the previous plan's first move took the agent: one move executed.
    assert [c[1] for c in spy.calls] == [[0], [1], [2], [3], [4]]
    assert ev.runs["spy"].paths == [[0, 1, 2, 3, 4, 5]]
    assert ev.runs["spy"].planner_calls == 5
    # The frame before t is given as history (for ted), none at t = 0.
    assert spy.calls[0][2] is None
    assert np.allclose(spy.calls[2][2], scenario.frames[1].events)
    # The agent walks onto each frame's event: all 5 covered.
    assert ev.runs["spy"].per_frame == [0, 1, 1, 1, 1, 1]


def test_a_move_out_of_reach_is_refused(monkeypatch):
    class Jumper(Spy):
        def __call__(self, problem):
            result = super().__call__(problem)
            for plan in result.agents:
                plan.nodes = [plan.nodes[0]] + [plan.nodes[0] + 2] * (len(plan.nodes) - 1)
            return result

    monkeypatch.setitem(PLANNERS, "jumper", Jumper())
    scenario = line_scenario(8, [0], [[], [], []])
    with pytest.raises(InvalidRequestError, match="cannot reach"):
        evaluate_scenario(scenario, ["jumper"])


@pytest.mark.parametrize("target", ["waypoints", "all"])
@pytest.mark.parametrize("name", ["greedy", "greedy-reachable"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_greedy_through_the_loop_is_greedy_over_the_episode(name, seed, target):
    scenario = lattice_scenario(seed)
    ev = evaluate_scenario(scenario, [name], horizon=6, target=target)
    agents = [
        Agent(f"auv-{i + 1}", s, 1.0, scenario.radius_km) for i, s in enumerate(scenario.starts)
    ]
    nodes = scenario.nodes
    targets = [(nodes[w].lat, nodes[w].lon) for w in scenario.waypoints]
    episode = Problem(
        nodes,
        scenario.frames,
        agents,
        targets=np.array(targets) if target == "waypoints" else None,
        target_radius_km=scenario.radius_km,
    )
    whole = (plan_greedy if name == "greedy" else plan_greedy_reachable)(episode)
    assert ev.runs[name].paths == [p.nodes for p in whole.agents]


@pytest.mark.parametrize("seed", range(8))
def test_the_oracle_is_never_beaten_and_the_counts_add_up(seed):
    scenario = lattice_scenario(seed)
    ev = evaluate_scenario(scenario, ALL, horizon=3, oracle_time_limit_s=30)
    oracle = ev.runs["oracle"]
    assert oracle.stats["status"] == "optimal" and oracle.stats["gap"] == 0
    assert oracle.stats["objective"] == pytest.approx(oracle.covered)
    agents = [
        Agent(i, s, scenario.speed_mps, scenario.radius_km)
        for i, s in zip(scenario.ids(), scenario.starts, strict=True)
    ]
    episode = Problem(scenario.nodes, scenario.frames, agents)
    truth = truth_coverage(episode)
    for label, run in ev.runs.items():
        assert run.covered <= oracle.covered, label
        assert run.ratio_to_oracle <= 1 + 1e-9, label
        assert sum(run.per_frame) == run.covered and sum(run.per_frame_other) == run.covered_other
        assert run.total_per_frame == ev.total_per_frame
        assert run.total_per_frame_other == ev.total_per_frame_other
        assert (run.total, run.total_other) == (ev.total, ev.total_all)
        assert all(c <= t for c, t in zip(run.per_frame, run.total_per_frame, strict=True))
        assert run.covered <= run.covered_other <= run.total_other and run.total <= run.total_other
        assert len(run.paths) == 3 and all(len(p) == len(scenario.frames) for p in run.paths)
        # Agents never share a node.
        for k in range(len(scenario.frames)):
            assert len({p[k] for p in run.paths}) == 3
        # The same counts as the metrics module's, from the realised paths.
        result = realised_result(episode, truth, run.paths, label)
        assert coverage_near(episode, result, scenario.waypoints, scenario.radius_km) == (
            run.covered,
            run.total,
        )
        metrics = evaluate(episode, result)
        assert metrics.covered_per_frame == run.per_frame_other
        assert metrics.distance_km == pytest.approx(run.distance_km)
        assert metrics.hazard_exposure == pytest.approx(run.hazard_exposure)
    assert sum(ev.total_per_frame) == ev.total
    assert ev.coverage_topk[str(len(scenario.waypoints))] == ev.total


def test_reach_tables_are_built_once_per_frame(monkeypatch):
    built = []
    original = movement.build_reach_table

    def counting(frame, n_nodes, speed_mps):
        built.append(frame.index)
        return original(frame, n_nodes, speed_mps)

    monkeypatch.setattr(movement, "build_reach_table", counting)
    scenario = lattice_scenario(3, n_frames=7)
    cache: dict = {}
    evaluate_scenario(scenario, ["waitr", "greedy", "oracle"], horizon=3, reach_cache=cache)
    # Frames 0..5 have a move out of them; each table is built once for all planners and steps.
    assert sorted(built) == [0, 1, 2, 3, 4, 5]
    # Besides the tables, the dict keeps coverage matrices, by frame and stacked, and the events'
    # unit vectors (keyed by their coordinates).
    matrices = ("coverage", "stacked", "xyz")
    assert {key for key in cache if key[0] not in matrices} == {(k, 1.0) for k in range(6)}


def test_no_events_scores_zero_with_ratio_one():
    ev = evaluate_scenario(line_scenario(3, [0], [[], [], []]), ["waitr", "oracle"])
    assert ev.runs["waitr"].ecr == 0.0 and ev.runs["waitr"].ratio_to_oracle == 1.0
    assert ev.total == ev.total_all == 0


def test_specs():
    assert parse_spec("waitr@persistence") == PlannerSpec(
        "waitr@persistence", "waitr", "persistence"
    )
    assert parse_spec(" greedy ") == PlannerSpec("greedy", "greedy", None)
    spec = PlannerSpec("waitr-3", "waitr", options={"iterations": 3})
    ev = evaluate_scenario(lattice_scenario(1), [spec, "oracle"], horizon=3)
    assert ev.runs["waitr-3"].covered <= ev.runs["oracle"].covered


@pytest.mark.parametrize(
    ("planners", "options", "message"),
    [
        (["dijkstra"], {}, "known: greedy, greedy-reachable, oracle, waitr"),
        (["waitr@crystal-ball"], {}, "unknown predictor"),
        (["waitr", "waitr"], {}, "named twice"),
        ([], {}, "at least one planner"),
        (["waitr"], {"horizon": 0}, "horizon"),
        (["waitr"], {"gamma": 1.5}, "gamma"),
        (["waitr"], {"predictor": "nope"}, "unknown predictor"),
        (["oracle"], {"oracle_time_limit_s": 0}, "oracle_time_limit_s"),
    ],
)
def test_bad_input(planners, options, message):
    with pytest.raises(InvalidRequestError, match=message):
        evaluate_scenario(line_scenario(3, [0], [[], []]), planners, **options)


def test_bad_scenarios():
    with pytest.raises(NoDataError):
        evaluate_scenario(line_scenario(3, [0], [[]]), ["waitr"])
    with pytest.raises(InvalidRequestError, match="same node"):
        evaluate_scenario(line_scenario(3, [0, 0], [[], []]), ["waitr"])
    with pytest.raises(InvalidRequestError, match="outside"):
        evaluate_scenario(line_scenario(3, [0], [[], []], waypoints=[7]), ["waitr"])
