"""The paper's evaluation protocol over a whole scenario: receding horizon, the optimum, scores.

A scenario is every frame of a data set with its movement graphs and true events, the top-K
waypoints (the denominator of the paper's ECR) and the agents' start nodes. Each planner but the
oracle runs with a receding horizon: at frame t = 0..F-2 it plans over frames t..min(t+T, F-1)
from where the agents are, and only the first move (p_1) is executed. The oracle plans the whole
episode at once, with the true events, and is the upper bound. The agents' realised paths over
all F frames are what is scored, on the true events, each event counted once.
"""

import math
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from app.errors import InvalidRequestError, NoDataError
from app.planner import PLANNERS, run_planner
from app.planner.coverage import Coverage, truth_coverage
from app.planner.models import Agent, Frame, Node, PlanResult, Problem
from app.planner.movement import entry, reach_table
from app.planner.objective import agent_plan
from app.planner.predictors import PREDICTORS

# Planners whose move into frame t+1 depends on frame t only: a horizon-1 window gives exactly
# the move a longer one would, at a fraction of the cost.
MYOPIC = frozenset({"greedy", "greedy-reachable"})
# Planners that see the whole episode at once instead of a receding window.
WHOLE_EPISODE = frozenset({"oracle"})
# The k of the paper's Table 2.
TOPK = (1, 5, 10, 20)
# Past frames the "blend" predictor's climatology is built from, at most.
HISTORY_FRAMES = 14
# The target sets of ALGORITHMS.md: the events near the top-K waypoints, or every event.
TARGETS = ("waypoints", "all")


@dataclass(frozen=True)
class PlannerSpec:
    """One planner run of an evaluation: a label, a registered planner, its predictor, options.

    predictor None means the evaluation's default predictor.
    """

    label: str
    planner: str
    predictor: str | None = None
    options: dict = field(default_factory=dict, hash=False)


def parse_spec(text: str) -> PlannerSpec:
    """A PlannerSpec from "name" or "name@predictor" (e.g. "waitr@persistence")."""
    if not isinstance(text, str) or not text.strip():
        raise InvalidRequestError(f"a planner name must be a non-empty string, got {text!r}")
    name, _, predictor = text.strip().partition("@")
    return PlannerSpec(text.strip(), name.strip(), predictor.strip() or None)


@dataclass
class Scenario:
    """A whole episode: nodes, every frame, the top-K waypoint nodes and the agents' starts."""

    nodes: list[Node]
    frames: list[Frame]
    waypoints: list[int]  # node indices of the top-K waypoints, in rank order
    starts: list[int]  # node index of each agent at frame 0
    agent_ids: list[str] | None = None  # default auv-1, auv-2, ...
    speed_mps: float = 1.0
    radius_km: float = 55.6

    def ids(self) -> list[str]:
        """The agents' ids."""
        return self.agent_ids or [f"auv-{i + 1}" for i in range(len(self.starts))]


@dataclass
class PlannerRun:
    """What one planner's realised paths did on the true events over the whole episode.

    covered / total count the target set's events (the headline: see Evaluation.target);
    *_other count the other set's (every event, or those near the top-K waypoints).
    """

    label: str
    planner: str
    # None when no predictor decides the moves: the greedies look at the current frame's true
    # events only, the oracle at the true events of the whole episode.
    predictor: str | None
    paths: list[list[int]]  # per agent, its node at each frame 0..F-1
    per_frame: list[int]
    total_per_frame: list[int]
    per_frame_other: list[int]
    total_per_frame_other: list[int]
    covered: int
    total: int
    covered_other: int
    total_other: int
    ecr: float
    ecr_other: float
    hazard_exposure: float
    distance_km: float
    seconds: float  # wall time of the planner calls
    planner_calls: int
    # covered / the oracle's covered: the oracle maximises exactly the target set's events, so
    # <= 1 when it proved optimality
    ratio_to_oracle: float | None = None
    stats: dict = field(default_factory=dict)  # the oracle's: objective, bound, gap, status, ...


@dataclass
class Evaluation:
    """Every planner run of one scenario, with the scenario's event counts.

    target names the set every planner pursued and the headline counts (total, covered, ecr);
    other_target the set of the *_other counts.
    """

    target: str
    other_target: str
    frames: int
    horizon: int
    gamma: float
    predictor: str
    radius_km: float
    agent_ids: list[str]
    starts: list[int]
    waypoints: list[int]
    total: int
    total_other: int
    total_per_frame: list[int]
    total_per_frame_other: list[int]
    total_all: int  # every event: the denominator of Table 2's shares
    coverage_topk: dict[str, int]  # "k" -> events within the radius of the top-k waypoints
    runs: dict[str, PlannerRun]


def check_number(name: str, value: object, *, low: float, high: float = math.inf) -> float:
    """A finite number in (low, high], or InvalidRequestError naming it."""
    ok = not isinstance(value, bool) and isinstance(value, int | float) and math.isfinite(value)
    if not ok or not low < value <= high:
        bounds = f"in ({low}, {high}]" if math.isfinite(high) else f"> {low}"
        raise InvalidRequestError(f"{name} must be a number {bounds}, got {value!r}")
    return float(value)


def check_specs(specs: Sequence[PlannerSpec | str], default_predictor: str) -> list[PlannerSpec]:
    """The specs as PlannerSpecs, each planner and predictor known, labels unique."""
    if isinstance(specs, str) or not specs:
        raise InvalidRequestError("name at least one planner to evaluate")
    parsed = [s if isinstance(s, PlannerSpec) else parse_spec(s) for s in specs]
    check_predictor(default_predictor)
    for spec in parsed:
        if spec.planner not in PLANNERS:
            known = ", ".join(sorted(PLANNERS))
            raise InvalidRequestError(f"unknown planner {spec.planner!r}; known: {known}")
        if spec.predictor is not None:
            check_predictor(spec.predictor)
    labels = [s.label for s in parsed]
    if len(set(labels)) != len(labels):
        raise InvalidRequestError(f"a planner is named twice: {', '.join(labels)}")
    return parsed


def check_target(target: object) -> str:
    """The target set's name, or InvalidRequestError naming the valid ones."""
    if target not in TARGETS:
        raise InvalidRequestError(
            f"unknown target {target!r}; choose {' or '.join(repr(t) for t in TARGETS)}",
            details={"field": "target", "value": target},
        )
    return str(target)


def check_predictor(name: str) -> None:
    """Raise InvalidRequestError unless a predictor of that name is registered."""
    if name not in PREDICTORS:
        known = ", ".join(sorted(PREDICTORS))
        raise InvalidRequestError(f"unknown predictor {name!r}; known: {known}")


def _check_scenario(scenario: Scenario) -> None:
    n, frames = len(scenario.nodes), scenario.frames
    if len(frames) < 2:
        raise NoDataError(
            f"the scenario has {len(frames)} frame(s): at least two are needed to move at all"
        )
    if not scenario.starts:
        raise InvalidRequestError("the scenario has no agents")
    for name, indices in (("start", scenario.starts), ("waypoint", scenario.waypoints)):
        for i in indices:
            if not (isinstance(i, int | np.integer) and 0 <= i < n):
                raise InvalidRequestError(f"{name} node {i!r} is outside 0..{n - 1}")
    if len(set(scenario.starts)) != len(scenario.starts):
        raise InvalidRequestError("two agents start on the same node")
    if len(set(scenario.ids())) != len(scenario.starts):
        raise InvalidRequestError("agent ids must be unique, one per start")
    check_number("speed_mps", scenario.speed_mps, low=0.0)
    check_number("radius_km", scenario.radius_km, low=0.0)


class _Protocol:
    """The shared state of one evaluation: scenario, problem settings, reach tables, truth."""

    def __init__(
        self, scenario: Scenario, horizon: int, settings: dict, target: str, reach_cache: dict
    ):
        self.scenario = scenario
        self.horizon = horizon
        self.settings = settings
        self.cache = reach_cache
        nodes = scenario.nodes
        # Every planning step values the same events: those near the top-K waypoints or all.
        self.targets = (
            np.array([(nodes[w].lat, nodes[w].lon) for w in scenario.waypoints], dtype=float)
            if target == "waypoints"
            else None
        )
        self.episode = self.problem(scenario.frames, scenario.starts, settings["predictor"])
        self.truth = truth_coverage(self.episode)
        near = near_masks(self.truth, scenario.waypoints, scenario.radius_km)
        every = [np.ones(len(v), dtype=bool) for v in self.truth.value]
        self.sets = (near, every) if target == "waypoints" else (every, near)

    def agents(self, positions: Iterable[int]) -> list[Agent]:
        s = self.scenario
        return [
            Agent(i, int(p), s.speed_mps, s.radius_km)
            for i, p in zip(s.ids(), positions, strict=True)
        ]

    def problem(
        self,
        frames: list[Frame],
        positions: Iterable[int],
        predictor: str,
        past: Sequence[Frame] = (),
    ) -> Problem:
        options = {k: v for k, v in self.settings.items() if k != "predictor"}
        return Problem(
            nodes=self.scenario.nodes,
            frames=frames,
            agents=self.agents(positions),
            predictor=predictor,
            reach_cache=self.cache,
            previous_events=past[-1].events if past else None,
            history=[f.events for f in past],
            targets=self.targets,
            target_radius_km=self.scenario.radius_km,
            **options,
        )

    def predictor(self, spec: PlannerSpec) -> str | None:
        """The predictor a spec's planner uses, or None when it uses none."""
        if spec.planner in MYOPIC | WHOLE_EPISODE:
            return None
        return spec.predictor or self.settings["predictor"]

    def receding(self, spec: PlannerSpec) -> tuple[list[list[int]], float, int]:
        """Realised paths of a receding-horizon run: plan from frame t, execute p_1, repeat."""
        frames = self.scenario.frames
        last = len(frames) - 1
        horizon = 1 if spec.planner in MYOPIC else self.horizon
        predictor = spec.predictor or self.settings["predictor"]  # greedy: only for its scores
        paths = [[int(s)] for s in self.scenario.starts]
        seconds = 0.0
        for t in range(last):
            window = frames[t : min(t + horizon, last) + 1]
            # Frames before t are history by then: ted's trend and blend's climatology.
            past = frames[max(0, t - HISTORY_FRAMES) : t]
            problem = self.problem(window, (p[-1] for p in paths), predictor, past)
            started = time.perf_counter()
            result = run_planner(problem, spec.planner, **spec.options)
            seconds += time.perf_counter() - started
            for path, plan in zip(paths, result.agents, strict=True):
                path.append(int(plan.nodes[1]))
        return paths, seconds, last

    def whole(self, spec: PlannerSpec, time_limit_s: float) -> tuple[list[list[int]], float, dict]:
        """The oracle's paths over the whole episode, maximising the target set's true events."""
        # The problem's targets make the optimum value exactly the headline's events: then no
        # planner can beat it on that ECR.
        problem = self.problem(
            self.scenario.frames, self.scenario.starts, self.settings["predictor"]
        )
        options = {"time_limit_s": time_limit_s, **spec.options}
        started = time.perf_counter()
        result = run_planner(problem, spec.planner, **options)
        seconds = time.perf_counter() - started
        return [list(map(int, p.nodes)) for p in result.agents], seconds, dict(result.stats)

    def score(
        self,
        label: str,
        planner: str,
        predictor: str | None,
        paths: list[list[int]],
        seconds: float,
        calls: int,
    ) -> PlannerRun:
        """The PlannerRun of realised paths on the true events."""
        result = realised_result(self.episode, self.truth, paths, label)
        masks = covered_masks(self.truth, paths, self.scenario.radius_km)
        chosen, other = self.sets
        per_frame = [int((m & s).sum()) for m, s in zip(masks, chosen, strict=True)]
        per_frame_other = [int((m & s).sum()) for m, s in zip(masks, other, strict=True)]
        totals = [int(s.sum()) for s in chosen]
        totals_other = [int(s.sum()) for s in other]
        covered, total = sum(per_frame), sum(totals)
        covered_other, total_other = sum(per_frame_other), sum(totals_other)
        return PlannerRun(
            label=label,
            planner=planner,
            predictor=predictor,
            paths=paths,
            per_frame=per_frame,
            total_per_frame=totals,
            per_frame_other=per_frame_other,
            total_per_frame_other=totals_other,
            covered=covered,
            total=total,
            covered_other=covered_other,
            total_other=total_other,
            ecr=covered / total if total else 0.0,
            ecr_other=covered_other / total_other if total_other else 0.0,
            hazard_exposure=float(sum(sum(p.hazard_exposure) for p in result.agents)),
            distance_km=float(sum(sum(p.distance_km) for p in result.agents)),
            seconds=seconds,
            planner_calls=calls,
        )


def score_paths(
    scenario: Scenario, paths: list[list[int]], *, target: str = "waypoints", label: str = "given"
) -> PlannerRun:
    """Paths chosen elsewhere (per agent, its node at each frame) scored on the scenario's true
    events exactly as evaluate_scenario scores a planner's realised paths (planner "given")."""
    _check_scenario(scenario)
    protocol = _Protocol(scenario, 1, {"predictor": "forecast"}, check_target(target), {})
    return protocol.score(label, "given", None, paths, 0.0, 0)


def near_masks(truth: Coverage, waypoints: Sequence[int], radius_km: float) -> list[np.ndarray]:
    """Per frame, which true events lie within radius_km of any of the waypoints."""
    chosen = np.asarray(sorted({int(w) for w in waypoints}), dtype=np.int64)
    masks = []
    for k in range(len(truth.value)):
        matrix = truth.matrix(k, radius_km)[chosen]
        masks.append(np.asarray(matrix.sum(axis=0)).ravel() > 0)
    return masks


def covered_masks(truth: Coverage, paths: list[list[int]], radius_km: float) -> list[np.ndarray]:
    """Per frame, which true events some agent sees from where its path has it."""
    masks = [np.zeros(len(v), dtype=bool) for v in truth.value]
    for path in paths:
        for k, node in enumerate(path):
            masks[k][truth.covered(k, node, radius_km)] = True
    return masks


def realised_result(
    episode: Problem, truth: Coverage, paths: list[list[int]], label: str
) -> PlanResult:
    """The realised paths as a PlanResult over the episode, moves checked against the frames."""
    plans = []
    for agent, path in zip(episode.agents, paths, strict=True):
        if len(path) != len(episode.frames) or path[0] != agent.start:
            raise InvalidRequestError(f"{label}: agent {agent.id}'s path does not fit the episode")
        tables = [reach_table(episode, k, agent.speed_mps) for k in range(len(path) - 1)]
        for k, table in enumerate(tables):
            if entry(table, path[k], path[k + 1]) < 0:
                raise InvalidRequestError(
                    f"{label}: agent {agent.id} moved {path[k]} -> {path[k + 1]} in frame "
                    f"{episode.frames[k].index}, which it cannot reach in that frame"
                )
        plans.append(agent_plan(episode, agent, path, truth, tables))
    return PlanResult(label, plans)


def topk_counts(truth: Coverage, waypoints: Sequence[int], radius_km: float) -> dict[str, int]:
    """Table 2: events (all frames) within radius_km of the top-k waypoints, for the paper's k."""
    ks = sorted({k for k in TOPK if k <= len(waypoints)} | ({len(waypoints)} - {0}))
    return {
        str(k): int(sum(m.sum() for m in near_masks(truth, waypoints[:k], radius_km))) for k in ks
    }


def _ratio(value: int, optimum: int) -> float | None:
    if optimum > 0:
        return value / optimum
    # Nothing to cover: everyone is optimal. Something covered past a zero "optimum" can only
    # mean the oracle stopped at its time limit: no ratio then.
    return 1.0 if value == 0 else None


def evaluate_scenario(
    scenario: Scenario,
    planners: Sequence[PlannerSpec | str],
    *,
    horizon: int = 6,
    gamma: float = 0.9,
    predictor: str = "forecast",
    oracle_time_limit_s: float = 60.0,
    lam: float = 0.01,
    alpha: float = 1.0,
    beta: float = 1.0,
    mu: float = 10.0,
    confidence_decay: float = 0.9,
    forecast_error_km: float = 0.0,
    target: str = "waypoints",
    reach_cache: dict | None = None,
) -> Evaluation:
    """Run the paper's protocol for each planner over the scenario and score the realised paths.

    target: the events every planner pursues and the headline counts ("waypoints": those near
    the top-K waypoints; "all"). reach_cache is Problem.reach_cache, shared by every planning
    step; pass a dict to keep it.
    """
    specs = check_specs(planners, predictor)
    target = check_target(target)
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
        raise InvalidRequestError(f"horizon must be an integer >= 1, got {horizon!r}")
    check_number("gamma", gamma, low=0.0, high=1.0)
    time_limit = check_number("oracle_time_limit_s", oracle_time_limit_s, low=0.0)
    _check_scenario(scenario)
    settings = {
        "gamma": gamma,
        "predictor": predictor,
        "lam": lam,
        "alpha": alpha,
        "beta": beta,
        "mu": mu,
        "confidence_decay": confidence_decay,
        "forecast_error_km": forecast_error_km,
    }
    cache = {} if reach_cache is None else reach_cache
    protocol = _Protocol(scenario, horizon, settings, target, cache)
    runs: dict[str, PlannerRun] = {}
    for spec in specs:
        if spec.planner in WHOLE_EPISODE:
            paths, seconds, stats = protocol.whole(spec, time_limit)
            run = protocol.score(
                spec.label, spec.planner, protocol.predictor(spec), paths, seconds, 1
            )
            run.stats = stats
        else:
            paths, seconds, calls = protocol.receding(spec)
            run = protocol.score(
                spec.label, spec.planner, protocol.predictor(spec), paths, seconds, calls
            )
        runs[spec.label] = run
    optimum = next((r for r in runs.values() if r.planner in WHOLE_EPISODE), None)
    if optimum is not None:
        for run in runs.values():
            run.ratio_to_oracle = _ratio(run.covered, optimum.covered)
    chosen, other = protocol.sets
    return Evaluation(
        target=target,
        other_target=next(t for t in TARGETS if t != target),
        frames=len(scenario.frames),
        horizon=horizon,
        gamma=gamma,
        predictor=predictor,
        radius_km=scenario.radius_km,
        agent_ids=scenario.ids(),
        starts=[int(s) for s in scenario.starts],
        waypoints=[int(w) for w in scenario.waypoints],
        total=int(sum(m.sum() for m in chosen)),
        total_other=int(sum(m.sum() for m in other)),
        total_per_frame=[int(m.sum()) for m in chosen],
        total_per_frame_other=[int(m.sum()) for m in other],
        total_all=int(sum(len(v) for v in protocol.truth.value)),
        coverage_topk=topk_counts(protocol.truth, scenario.waypoints, scenario.radius_km),
        runs=runs,
    )
