"""Planner wall time at three scales and how it grows: `python bench/bench_planner.py`.

Issue 3's targets (on the project's 2-core machine): WAITR plans the paper scale in under 20 ms,
the medium scale in under 300 ms and the large scale in under 3 s. **The target is judged on
WAITR's WARM time** (Problem.reach_cache already holding the frames' reach tables, as the service
runs from its second request on, since it keeps the cache across requests while the graph version
is unchanged); the cold time (cache emptied before every run, so the per-frame Dijkstra tables
are built inside the timed call) is printed next to it. Every time is the best (minimum) of
several repeats: other processes on a shared machine only ever add time.

How the synthetic problems are built (everything seeded, default seed 0; `build_problem`):

- Nodes. A bridge lattice every `spacing_deg` (0.25 degree, the service's default
  bridge_spacing_deg) of `rows x cols` points from the south-west corner (`lat0`, `lon0`) in the
  Gulf of Mexico, plus 20 waypoints. Waypoints are placed as PR does (ALGORITHMS.md): greedy
  maximum coverage of all frames' events within r = 55.6 km over candidate sites at the centres of
  the lattice cells (half a spacing off the lattice, so no waypoint coincides with a bridge node),
  in rank order first, bridge nodes after, as app.ingest.network orders them. With no lattice
  (`rows = 0`), the waypoints are placed the same way over candidates every 0.125 degree of the
  box.
- Edges. Every pair of nodes at most `neighbour_factor` x spacing apart (default 1.5: the 8
  lattice neighbours, as app.ingest.products builds segments), both directions. For the
  waypoint-only graph the limit is one frame's reach (86.4 km, ALGORITHMS.md's traversal edge).
  distance_km is the great-circle length.
- Frames. `n_frames` frames (k = 0..T, T = n_frames - 1) of 24 h each (the synthetic default).
  Per frame a current field: a slow uniform drift (0.1 m/s, direction turning by frame) plus one
  rotating eddy (peak 0.9 m/s at 40 km from its centre) per event blob; current_along_mps of
  a -> b is the field at the edge's midpoint projected on a -> b (b -> a gets the negative), so
  edges against a strong eddy are not traversable at 1 m/s. Hazard severity is ALGORITHMS.md's
  min(1, (speed - 0.5) / 0.5) for speeds >= 0.5 m/s: node_hazard at the node, hazard_exposure of
  an edge = mean severity at its two ends and midpoint x km.
- Events. Drifting blobs: one per 2.5 square degrees of box (at least 3), each random-walking
  about 25 km a day, and with probability 0.15 per frame jumping to a new place (an eddy shed, a
  front that jumps: where look-ahead pays). Events per frame: 5% of the cells of the HYCOM
  GOMu0.04 grid (0.04 degree) in the box (ALGORITHMS.md's 95th-percentile threshold), each an
  offset N(0, 0.3 degree) from a random blob, snapped to the 0.04 degree grid and de-duplicated
  (an event is a cell). Frame 0 has events too.
- Agents. 1 m/s (86.4 km per frame), r = 55.6 km, starting on the top waypoints in rank order,
  then on seeded random distinct bridge nodes when there are more agents than waypoints. No
  recovery points, no endurance, no blocked nodes; predictor "forecast".

Scales:

- paper: the eastern Gulf box lat 23..28, lon -90..-84 (bench_quality's box), 3 agents, horizon
  6 (7 frames), in three node layouts: `paper` = the 20 waypoints only; `paper+lattice0.5` = plus
  a 0.5 degree bridge lattice (11 x 13); `paper+lattice0.25` = plus the service's 0.25 degree
  lattice (21 x 25 = 545 nodes: the graph `waitr evaluate` plans on for this box).
- medium: 200 nodes = 20 waypoints + a 10 x 18 lattice (2.5 x 4.5 degrees), 10 agents, 24 frames.
- large: 2,000 nodes = 20 waypoints + a 36 x 55 lattice (9 x 13.75 degrees), 50 agents, 48 frames.

Planners: waitr (its defaults, as the service runs it), waitr-round (with the re-planning
round whatever the team's size: its score next to waitr's is what the round buys), waitr-1pass
(one sequential pass without the greedy guard: the plans of WAITR before issue 19;
bench_planner_versus.py times the code of any revision), greedy (the paper's) and
greedy-reachable. Each planner line has the ratio of its warm time to greedy's measured in the
same run (the peer).

Sweeps at the medium scale, one dimension at a time, the rest as medium: agents 2..40, horizon
(frames) 6..48, edges (neighbour_factor 1.05, 1.5, 2.3, 2.9, 3.2: 4, 8, 20, 24 and 36 lattice
neighbours) and nodes (lattice rows 5..40, the box growing with them). The waypoints follow each
point's events (PR over all its frames), so a sweep point's graph may differ by a few edges from
medium's. Each sweep ends with a line of exponents: the slope
of a least-squares fit of log(time) on log(size) (agents, frames, directed edges, nodes), for the
warm and the cold time of each planner.

Each scale line also carries a digest of the plans (sha1 of every agent's nodes) and their summed
score, so that speed-ups can be checked to leave the results unchanged.
"""

import argparse
import hashlib
import json
import math
import sys
import time
from dataclasses import dataclass
from datetime import datetime, timedelta

import networkx as nx
import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from app.planner.greedy import plan_greedy, plan_greedy_reachable
from app.planner.models import Agent, Frame, Node, PlanResult, Problem
from app.planner.waitr import plan_waitr

EARTH_RADIUS_KM = 6371.0088
KM_PER_DEG = EARTH_RADIUS_KM * math.pi / 180.0
RADIUS_KM = 55.6
SPEED_MPS = 1.0
FRAME_S = 86_400.0
REACH_KM = SPEED_MPS * FRAME_S / 1000.0
HYCOM_STEP_DEG = 0.04
EVENT_FRACTION = 0.05
N_WAYPOINTS = 20
START = datetime(2024, 1, 1)

PLANNERS = (
    ("waitr", plan_waitr, {}),
    # The plans before the re-planning rounds and the greedy guard (issue 19): what they cost.
    ("waitr-1pass", plan_waitr, {"iterations": 1, "guard": False}),
    # The re-planning round, a default for up to 3 agents only: what it costs and buys beyond.
    ("waitr-round", plan_waitr, {"iterations": 2}),
    ("greedy", plan_greedy, {}),
    ("greedy-reachable", plan_greedy_reachable, {}),
)
PEER = "greedy"
TARGET_PLANNER = "waitr"


@dataclass(frozen=True)
class Scale:
    """One synthetic layout (see the module docstring)."""

    name: str
    lat0: float
    lon0: float
    lat_span: float  # degrees of the box
    lon_span: float
    rows: int  # lattice rows x cols every spacing_deg; 0 = waypoints only
    cols: int
    spacing_deg: float
    n_agents: int
    n_frames: int
    target_ms: float | None
    neighbour_factor: float = 1.5


PAPER_BOX = (23.0, -90.0, 5.0, 6.0)
SCALES = (
    Scale("paper", *PAPER_BOX, 0, 0, 0.25, 3, 7, 20.0),
    Scale("paper+lattice0.5", *PAPER_BOX, 11, 13, 0.5, 3, 7, 20.0),
    Scale("paper+lattice0.25", *PAPER_BOX, 21, 25, 0.25, 3, 7, 20.0),
    Scale("medium", 24.0, -90.0, 2.5, 4.5, 10, 18, 0.25, 10, 24, 300.0),
    Scale("large", 21.0, -95.0, 9.0, 13.75, 36, 55, 0.25, 50, 48, 3000.0),
)
MEDIUM = SCALES[3]


def _unit(lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
    la, lo = np.radians(lat), np.radians(lon)
    return np.column_stack((np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)))


def _chord(km: float) -> float:
    return 2.0 * math.sin(km / EARTH_RADIUS_KM / 2.0)


def _km(lat1, lon1, lat2, lon2):
    la1, lo1, la2, lo2 = map(np.radians, (lat1, lon1, lat2, lon2))
    h = np.sin((la2 - la1) / 2) ** 2 + np.cos(la1) * np.cos(la2) * np.sin((lo2 - lo1) / 2) ** 2
    return 2 * EARTH_RADIUS_KM * np.arcsin(np.sqrt(h))


def _n_blobs(scale: Scale) -> int:
    """One event blob (and one eddy) per 2.5 square degrees of box, at least 3."""
    return max(3, round(scale.lat_span * scale.lon_span / 2.5))


def _events(scale: Scale, rng: np.random.Generator) -> list[np.ndarray]:
    """Drifting, sometimes jumping blobs; 5% of the box's 0.04 degree cells per frame."""
    lo = np.array([scale.lat0, scale.lon0])
    hi = lo + (scale.lat_span, scale.lon_span)
    n_blobs = _n_blobs(scale)
    cells = (scale.lat_span / HYCOM_STEP_DEG) * (scale.lon_span / HYCOM_STEP_DEG)
    per_frame = round(EVENT_FRACTION * cells)
    centres = rng.uniform(lo, hi, size=(n_blobs, 2))
    frames = []
    for _ in range(scale.n_frames):
        blob = centres[rng.integers(n_blobs, size=per_frame)]
        ev = np.clip(blob + rng.normal(0.0, 0.3, blob.shape), lo, hi)
        ev = np.unique(np.round(ev / HYCOM_STEP_DEG) * HYCOM_STEP_DEG, axis=0)
        frames.append(ev)
        centres = np.clip(centres + rng.normal(0.0, 25.0 / KM_PER_DEG, centres.shape), lo, hi)
        jump = rng.random(n_blobs) < 0.15
        centres[jump] = rng.uniform(lo, hi, size=(int(jump.sum()), 2))
    return frames


def _waypoints(scale: Scale, events: list[np.ndarray]) -> np.ndarray:
    """PR: greedy maximum coverage of all frames' events over the candidate sites."""
    if scale.rows:
        step = scale.spacing_deg
        lat = scale.lat0 + step * (np.arange(scale.rows - 1) + 0.5)
        lon = scale.lon0 + step * (np.arange(scale.cols - 1) + 0.5)
    else:
        step = 0.125
        lat = scale.lat0 + step * (np.arange(round(scale.lat_span / step)) + 0.5)
        lon = scale.lon0 + step * (np.arange(round(scale.lon_span / step)) + 0.5)
    site = np.array(np.meshgrid(lat, lon, indexing="ij")).reshape(2, -1).T
    ev = np.concatenate(events)
    pairs = cKDTree(_unit(*site.T)).sparse_distance_matrix(
        cKDTree(_unit(*ev.T)), _chord(RADIUS_KM), output_type="ndarray"
    )
    cover = sp.csr_matrix(
        (np.ones(len(pairs)), (pairs["i"], pairs["j"])), shape=(len(site), len(ev))
    )
    left = np.ones(len(ev))
    picks = []
    for _ in range(N_WAYPOINTS):
        gain = cover @ left
        gain[picks] = -1.0
        best = int(np.argmax(gain))  # ties: the lowest index
        picks.append(best)
        left[cover[best].indices] = 0.0
    return site[picks]


def _current(scale: Scale, k: int, centres: np.ndarray, lat: np.ndarray, lon: np.ndarray):
    """(east, north) m/s at points: a turning uniform drift plus one eddy per blob centre."""
    angle = 0.7 * k
    u = np.full(lat.shape, 0.1 * math.cos(angle))
    v = np.full(lat.shape, 0.1 * math.sin(angle))
    for i, (clat, clon) in enumerate(centres):
        dy = (lat - clat) * KM_PER_DEG
        dx = (lon - clon) * KM_PER_DEG * math.cos(math.radians(clat))
        dist = np.hypot(dx, dy)
        speed = 0.9 * (dist / 40.0) * np.exp(0.5 * (1.0 - (dist / 40.0) ** 2))
        sign = 1.0 if i % 2 == 0 else -1.0  # warm and cold eddies
        with np.errstate(invalid="ignore", divide="ignore"):
            u += np.where(dist > 0, sign * speed * (-dy / dist), 0.0)
            v += np.where(dist > 0, sign * speed * (dx / dist), 0.0)
    return u, v


def _severity(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.clip((np.hypot(u, v) - 0.5) / 0.5, 0.0, 1.0)


def build_problem(scale: Scale, seed: int = 0) -> Problem:
    """The synthetic problem of a scale (see the module docstring)."""
    rng = np.random.default_rng(seed)
    events = _events(scale, rng)
    wp = _waypoints(scale, events)
    if scale.rows:
        lat = scale.lat0 + scale.spacing_deg * np.arange(scale.rows)
        lon = scale.lon0 + scale.spacing_deg * np.arange(scale.cols)
        grid = np.array(np.meshgrid(lat, lon, indexing="ij")).reshape(2, -1).T
        pos = np.concatenate([wp, grid])
        max_km = scale.neighbour_factor * scale.spacing_deg * KM_PER_DEG
    else:
        pos = wp
        max_km = REACH_KM
    kinds = ["waypoint"] * len(wp) + ["bridge"] * (len(pos) - len(wp))
    nodes = [Node(f"n{i}", float(a), float(b), kinds[i]) for i, (a, b) in enumerate(pos)]
    n = len(nodes)
    pairs = cKDTree(_unit(*pos.T)).query_pairs(_chord(max_km), output_type="ndarray")
    pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    a, b = pairs[:, 0], pairs[:, 1]
    dist = _km(pos[a, 0], pos[a, 1], pos[b, 0], pos[b, 1])
    mid = (pos[a] + pos[b]) / 2.0
    east = (pos[b, 1] - pos[a, 1]) * np.cos(np.radians(mid[:, 0]))
    north = pos[b, 0] - pos[a, 0]
    norm = np.hypot(east, north)
    east, north = east / norm, north / norm
    # The eddies: their own seeded centres (as many as event blobs), drifting like the blobs.
    eddy_rng = np.random.default_rng(seed + 1)
    lo = np.array([scale.lat0, scale.lon0])
    hi = lo + (scale.lat_span, scale.lon_span)
    eddies = eddy_rng.uniform(lo, hi, size=(_n_blobs(scale), 2))
    frames = []
    for k in range(scale.n_frames):
        un, vn = _current(scale, k, eddies, pos[:, 0], pos[:, 1])
        um, vm = _current(scale, k, eddies, mid[:, 0], mid[:, 1])
        along = um * east + vm * north
        sev_n = _severity(un, vn)
        expo = (sev_n[a] + sev_n[b] + _severity(um, vm)) / 3.0 * dist
        g = nx.DiGraph()
        g.add_nodes_from(range(n))
        for i, j, d, c, x in zip(
            a.tolist(), b.tolist(), dist.tolist(), along.tolist(), expo.tolist(), strict=True
        ):
            g.add_edge(i, j, distance_km=d, hazard_exposure=x, current_along_mps=c)
            g.add_edge(j, i, distance_km=d, hazard_exposure=x, current_along_mps=-c)
        stamp = (START + timedelta(seconds=k * FRAME_S)).strftime("%Y-%m-%dT%H:%M:%SZ")
        frames.append(Frame(k, stamp, FRAME_S, g, sev_n, events[k]))
        eddies = np.clip(eddies + eddy_rng.normal(0.0, 25.0 / KM_PER_DEG, eddies.shape), lo, hi)
    starts = list(range(min(scale.n_agents, len(wp))))
    if scale.n_agents > len(starts):
        extra = rng.choice(np.arange(len(wp), n), size=scale.n_agents - len(starts), replace=False)
        starts += sorted(int(s) for s in extra)
    agents = [Agent(f"auv{i}", int(s), SPEED_MPS, RADIUS_KM) for i, s in enumerate(starts)]
    return Problem(nodes, frames, agents)


def _digest(result: PlanResult) -> tuple[str, float]:
    h = hashlib.sha1()
    for plan in result.agents:
        h.update((plan.agent_id + ":" + ",".join(map(str, plan.nodes)) + ";").encode())
    return h.hexdigest()[:12], round(sum(p.score for p in result.agents), 6)


def _best_ms(planner, problem: Problem, kwargs: dict, repeats: int, *, cold: bool) -> float:
    times = []
    for _ in range(repeats):
        if cold:
            problem.reach_cache.clear()
        start = time.perf_counter()
        planner(problem, **kwargs)
        times.append(time.perf_counter() - start)
    return 1000.0 * min(times)


def measure(problem: Problem, repeats: int) -> dict[str, dict]:
    """Cold and warm best-of-repeats ms per planner, and each planner's plan digest."""
    out = {}
    for name, planner, kwargs in PLANNERS:
        cold = _best_ms(planner, problem, kwargs, repeats, cold=True)
        warm = _best_ms(planner, problem, kwargs, repeats, cold=False)  # cache left by cold runs
        digest, score = _digest(planner(problem, **kwargs))
        out[name] = {"cold_ms": cold, "warm_ms": warm, "digest": digest, "score": score}
    return out


def _sizes(problem: Problem) -> dict:
    return {
        "nodes": len(problem.nodes),
        "waypoints": sum(n.kind == "waypoint" for n in problem.nodes),
        "directed_edges": problem.frames[0].graph.number_of_edges(),
        "agents": len(problem.agents),
        "frames": len(problem.frames),
        "horizon": len(problem.frames) - 1,
        "events_per_frame": round(float(np.mean([len(f.events) for f in problem.frames])), 1),
    }


def emit(record: dict) -> None:
    """One JSON line on stdout, flushed."""
    print(json.dumps(record), flush=True)


def run_scale(scale: Scale, repeats: int, seed: int) -> None:
    """Time every planner at one scale and print one line per planner."""
    problem = build_problem(scale, seed)
    sizes = _sizes(problem)
    res = measure(problem, repeats)
    peer = res[PEER]["warm_ms"]
    for name, r in res.items():
        record = {"bench": "planner", "scale": scale.name, "planner": name, **sizes}
        record.update(
            cold_ms=round(r["cold_ms"], 2),
            warm_ms=round(r["warm_ms"], 2),
            repeats=repeats,
            peer=PEER if name != PEER else None,
            warm_ratio_to_peer=round(r["warm_ms"] / peer, 3) if name != PEER else None,
            cold_ratio_to_peer=(
                round(r["cold_ms"] / res[PEER]["cold_ms"], 3) if name != PEER else None
            ),
            plans_sha1=r["digest"],
            score=r["score"],
        )
        if name == TARGET_PLANNER:
            record.update(
                target_ms=scale.target_ms,
                target_on="warm_ms",
                meets_target=bool(r["warm_ms"] < scale.target_ms),
            )
        emit(record)


def _fit(x: list[float], y: list[float]) -> float:
    """Slope of the least-squares line log(y) = a + b log(x)."""
    slope, _ = np.polyfit(np.log(x), np.log(y), 1)
    return round(float(slope), 3)


SWEEPS = {
    "agents": ("agents", [{"n_agents": v} for v in (2, 5, 10, 20, 40)]),
    "horizon": ("frames", [{"n_frames": v} for v in (6, 12, 24, 48)]),
    "edges": ("directed_edges", [{"neighbour_factor": v} for v in (1.05, 1.5, 2.3, 2.9, 3.2)]),
    "nodes": ("nodes", [{"rows": v, "lat_span": v * 0.25} for v in (5, 10, 20, 40)]),
}


def run_sweep(name: str, repeats: int, seed: int) -> None:
    """Time every planner over one dimension at the medium scale; print the points and the fit."""
    size_key, points = SWEEPS[name]
    xs, times = [], {p: {"cold_ms": [], "warm_ms": []} for p, _, _ in PLANNERS}
    for change in points:
        scale = Scale(**{**MEDIUM.__dict__, "name": f"medium/{name}", "target_ms": None, **change})
        problem = build_problem(scale, seed)
        sizes = _sizes(problem)
        res = measure(problem, repeats)
        xs.append(sizes[size_key])
        for p, r in res.items():
            times[p]["cold_ms"].append(r["cold_ms"])
            times[p]["warm_ms"].append(r["warm_ms"])
        emit(
            {
                "bench": "planner_sweep",
                "sweep": name,
                **sizes,
                **{
                    f"{p}_{kind}": round(r[kind], 2)
                    for p, r in res.items()
                    for kind in ("warm_ms", "cold_ms")
                },
            }
        )
    emit(
        {
            "bench": "planner_sweep_fit",
            "sweep": name,
            "size": size_key,
            "sizes": xs,
            "fit": "least squares of log(ms) on log(size), best-of-repeats times",
            **{
                f"{p}_{kind}_exponent": _fit(xs, times[p][kind])
                for p in times
                for kind in ("warm_ms", "cold_ms")
            },
        }
    )


def main(argv: list[str] | None = None) -> None:
    """Scales, then sweeps; JSON lines on stdout."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="best of N (paper scale: 4 x N)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scales", nargs="*", default=[s.name for s in SCALES])
    parser.add_argument("--sweeps", nargs="*", default=list(SWEEPS))
    args = parser.parse_args(argv)
    for scale in SCALES:
        if scale.name in args.scales:
            small = scale.name.startswith("paper")
            run_scale(scale, args.repeats * (4 if small else 1), args.seed)
    for name in args.sweeps:
        run_sweep(name, args.repeats, args.seed)


if __name__ == "__main__":
    main(sys.argv[1:])
