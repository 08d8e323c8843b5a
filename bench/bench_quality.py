"""Planning quality (JSON lines): `python bench/bench_quality.py [--seeds 20]`.

The paper's protocol (app.planner.evaluate through app.evaluation, so on exactly the graph the
service plans on): 3 agents starting on the top-3 WPR waypoints, horizon 6, gamma 0.9, radius
55.6 km, 20 waypoints, receding horizon for WAITR and the greedies, the MILP optimum over the
whole episode. Scenarios:

- 20 seeded synthetic data sets (app.ingest.synth, seeds 1..20), each 8 daily steps over the
  eastern Gulf box lat 23..28, lon -90..-84. Why this box and frame count: 8 steps are 8 frames,
  frame 0 without events (nothing came before it) and 7 with events, as in the paper's Table 3
  (frames 0..6) and ALGORITHMS.md's paper scale for the optimum (20 waypoints, 3 agents, 7
  frames); T = 6 then spans the whole episode at t = 0. The box holds the Loop Current, its
  shed eddy and moving fronts (events that appear far from where they were, where look-ahead
  pays), gives PR/WPR its 20 waypoints, and with the 0.25 degree bridge lattice about 540 nodes:
  daily frames at 1 m/s reach 86 km, so agents travel between waypoints over several frames.
  A larger box (the whole Loop region, 1,100+ nodes) makes the MILP the bottleneck.
- the real 44-step extract in ../shared/data/hycom/ (5-hourly, 2 x 2 degrees, event variable
  current_speed) at the protocol's 24 h frames (ALGORITHMS.md: frames default to 24 h,
  resampling finer HYCOM steps), which is in the means; and once more at its native 5 h frames,
  reported on its own line (there a 1 m/s AUV travels 18 km a frame, less than one lattice
  edge, so planners can barely move and differ little).

Planners: waitr with the forecast, persistence and ted predictors, waitr iterated to no
improvement (forecast), greedy (the paper's), greedy-reachable, and the oracle. One line per
scenario and planner, then one summary line with the means and the issue's targets.
"""

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

from app.evaluation import evaluate_source
from app.ingest.synth import write_synthetic
from app.planner.evaluate import PlannerSpec

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "hycom"
REAL_SERIES = REAL / "gulf_of_mexico_2020-11-01-10_5h.nc4"
BOX = {"lat_range": (23.0, 28.0), "lon_range": (-90.0, -84.0)}
STEPS = 8
PLANNERS = [
    PlannerSpec("waitr", "waitr", "forecast"),
    PlannerSpec("waitr@persistence", "waitr", "persistence"),
    PlannerSpec("waitr@ted", "waitr", "ted"),
    PlannerSpec("waitr-iterated", "waitr", "forecast", {"iterations": 10}),
    PlannerSpec("greedy", "greedy"),
    PlannerSpec("greedy-reachable", "greedy-reachable"),
    PlannerSpec("oracle", "oracle"),
]
WAITRS = [s.label for s in PLANNERS if s.planner == "waitr"]


def emit(record: dict) -> None:
    """One JSON line on stdout, flushed (the run is long)."""
    print(json.dumps(record), flush=True)


def run(name: str, source: Path, time_limit_s: float, frame_hours: float | None = None) -> dict:
    """Evaluate one scenario and print its lines; returns the report."""
    started = time.perf_counter()
    report = evaluate_source(
        source, planners=PLANNERS, oracle_time_limit_s=time_limit_s, frame_hours=frame_hours
    )
    wall = time.perf_counter() - started
    planners = report["planners"]
    greedy = planners["greedy"]["covered"]
    for label, p in planners.items():
        record = {
            "bench": "quality",
            "scenario": name,
            "planner": label,
            "predictor": p["predictor"],
            "ecr": p["ecr"],
            "ecr_all": p["ecr_all"],
            "covered": p["covered"],
            "total": p["total"],
            "ratio_to_greedy": round(p["covered"] / greedy, 6) if greedy else None,
            "ratio_to_oracle": p["ratio_to_oracle"],
            "hazard_exposure": p["hazard_exposure"],
            "distance_km": p["distance_km"],
            "seconds": p["seconds"],
        }
        if label == "oracle":
            record.update(
                gap=p["gap"],
                status=p["status"],
                frames=report["frames"],
                nodes=report["nodes"],
                waypoints=report["waypoints"],
                scenario_seconds=round(wall, 2),
            )
        emit(record)
    return report


def summary(reports: dict[str, dict], scope: str) -> dict:
    """Means over the scenarios: ECR per planner, WAITR/greedy, WAITR/oracle, the oracle's gap."""
    labels = [s.label for s in PLANNERS]
    mean = {
        lab: statistics.fmean(r["planners"][lab]["ecr"] for r in reports.values()) for lab in labels
    }

    def ratios(label: str, other: str) -> list[float]:
        values = []
        for r in reports.values():
            base = r["planners"][other]["covered"]
            if base:
                values.append(r["planners"][label]["covered"] / base)
        return values

    to_greedy = {lab: ratios(lab, "greedy") for lab in WAITRS}
    to_oracle = {lab: ratios(lab, "oracle") for lab in [*WAITRS, "greedy", "greedy-reachable"]}
    gaps = [r["planners"]["oracle"]["gap"] for r in reports.values()]
    return {
        "bench": "quality",
        "summary": scope,
        "scenarios": len(reports),
        "mean_ecr": {lab: round(v, 6) for lab, v in mean.items()},
        "mean_waitr_over_greedy": {
            lab: round(statistics.fmean(v), 4) for lab, v in to_greedy.items()
        },
        "min_waitr_over_greedy": {lab: round(min(v), 4) for lab, v in to_greedy.items()},
        "mean_over_oracle": {lab: round(statistics.fmean(v), 4) for lab, v in to_oracle.items()},
        "min_over_oracle": {lab: round(min(v), 4) for lab, v in to_oracle.items()},
        "oracle_gap_max": max((g for g in gaps if g is not None), default=None),
        "oracle_optimal": sum(
            r["planners"]["oracle"]["status"] == "optimal" and r["planners"]["oracle"]["gap"] == 0
            for r in reports.values()
        ),
        "targets": {
            # Every predictor here is a non-oracle one; each is reported, none picked.
            "waitr_over_greedy_ge_1.15": {
                lab: {
                    "value": round(statistics.fmean(v), 4),
                    "met": statistics.fmean(v) >= 1.15,
                }
                for lab, v in to_greedy.items()
            },
            "waitr_forecast_over_oracle_ge_0.95": {
                "value": round(statistics.fmean(to_oracle["waitr"]), 4),
                "min": round(min(to_oracle["waitr"]), 4),
                "met": statistics.fmean(to_oracle["waitr"]) >= 0.95,
            },
            "oracle_gap_0_everywhere": all(g == 0 for g in gaps),
        },
    }


def main() -> int:
    """Run every scenario, then print the summaries."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20, help="synthetic scenarios (seeds 1..N)")
    parser.add_argument("--oracle-time-limit", type=float, default=300.0)
    parser.add_argument("--no-real", action="store_true", help="skip the real extract")
    args = parser.parse_args()
    reports: dict[str, dict] = {}
    with tempfile.TemporaryDirectory(prefix="bench-quality-") as tmp:
        for seed in range(1, args.seeds + 1):
            path = write_synthetic(
                Path(tmp) / f"seed{seed}.nc",
                seed=seed,
                frames=STEPS,
                hours_per_frame=24.0,
                **BOX,
            )
            reports[f"synth-{seed}"] = run(f"synth-{seed}", path, args.oracle_time_limit)
    synthetic = dict(reports)
    native = {}
    if not args.no_real:
        reports["real-44@24h"] = run("real-44@24h", REAL_SERIES, args.oracle_time_limit, 24.0)
        native["real-44@5h"] = run("real-44@5h", REAL_SERIES, args.oracle_time_limit)
    if synthetic:
        emit(summary(synthetic, "synthetic"))
    emit(summary(reports, "all"))
    if native:
        emit(summary(native, "real extract at its native 5 h frames"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
