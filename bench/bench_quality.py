"""Planning quality (JSON lines): `python bench/bench_quality.py [--seeds 7 8 9] > q.jsonl`.

`python bench/bench_quality.py --markdown q.jsonl` prints a run's tables, as the README has them.

The paper's protocol (app.planner.evaluate on the graph app.evaluation builds, so exactly the
graph the service plans on): 3 agents starting on the top-3 WPR waypoints, horizon 6, gamma
0.9, radius 55.6 km, 20 waypoints, receding horizon for WAITR and the greedies, the MILP
optimum over the whole episode. Every scenario is run for both target sets (ALGORITHMS.md):
"waypoints" (the events near the top-20 waypoints, the default) and "all".

Scenarios, none of them used to choose the planner's defaults:
- synthetic data sets (app.ingest.synth, seeds 7, 8, 9 by default), 8 daily steps, over four
  regions: the full Gulf (`waitr synth`'s default region), the eastern box the paper-scale
  bench has always used (lat 23..28, lon -90..-84), the western Gulf (lat 24..29, lon
  -97..-91) and the Florida shelf (lat 24..30, lon -87..-81);
- the real 44-step extract in ../shared/data/hycom/ (5-hourly, 2 x 2 degrees, event variable
  current_speed) at the protocol's 24 h frames and at its native 5 h frames.

Planners: "waitr" is the planner as POST /v1/plans and `waitr evaluate` run it (the forecast
predictor, the default options). Beside it, what each of its parts buys: "waitr-1pass" (one
sequential pass, no greedy candidates: the planner before the re-planning rounds and the
guard), "waitr-noguard" (the rounds, no guard); the predictors that see no future frame
("waitr@persistence", "waitr@ted", "waitr@blend", "waitr@station"); "waitr-h12" (horizon 12:
looking past the default horizon where the episode is longer). Then "greedy" (the paper's),
"greedy-reachable" and "oracle", and "hold": agents that never leave their starts (the top-3
WPR waypoints, which PR chose from every frame of the episode), to show what standing still
alone is worth. For the target "waypoints" also WAITR under an imperfect forecast
("waitr~err<E>": the forecast predictor's error model with E km at one frame of lead, see
app.planner.predictors.forecast).

One line per scenario, target and planner, then summary lines: per region and frame length,
and over everything, with the issue's targets.
"""

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

from app.config import get_settings
from app.evaluation import load_scenario, run_protocol
from app.ingest.synth import write_synthetic
from app.planner.evaluate import TARGETS, PlannerSpec, score_paths

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "hycom"
REAL_SERIES = REAL / "gulf_of_mexico_2020-11-01-10_5h.nc4"
REGIONS = {
    "gulf": (None, None),
    "east": ((23.0, 28.0), (-90.0, -84.0)),
    "west": ((24.0, 29.0), (-97.0, -91.0)),
    "florida": ((24.0, 30.0), (-87.0, -81.0)),
}
STEPS = 8
PLANNERS = [
    PlannerSpec("waitr", "waitr"),
    PlannerSpec("waitr-1pass", "waitr", None, {"iterations": 1, "guard": False}),
    PlannerSpec("waitr-noguard", "waitr", None, {"guard": False}),
    PlannerSpec("waitr@persistence", "waitr", "persistence"),
    PlannerSpec("waitr@ted", "waitr", "ted"),
    PlannerSpec("waitr@blend", "waitr", "blend"),
    PlannerSpec("waitr@station", "waitr", "station"),
    PlannerSpec("greedy", "greedy"),
    PlannerSpec("greedy-reachable", "greedy-reachable"),
    PlannerSpec("oracle", "oracle"),
]
NO_FUTURE = ["waitr@persistence", "waitr@ted", "waitr@blend", "waitr@station"]
ERRORS_KM = (10.0, 25.0, 50.0, 100.0)
HORIZON = 6
LONG_HORIZON = 12


def emit(record: dict) -> None:
    """One JSON line on stdout, flushed (the run is long)."""
    print(json.dumps(record), flush=True)


def _ratio(a: float, b: float) -> float | None:
    return round(a / b, 6) if b else None


def run(name: str, group: str, source: Path, args, frame_hours: float | None) -> list[dict]:
    """Evaluate one scenario for both targets; print and return its records."""
    settings = get_settings()
    started = time.perf_counter()
    scenario, _, _ = load_scenario(
        source,
        agents=3,
        radius_km=55.6,
        waypoints=20,
        event_variable=None,
        frame_hours=frame_hours,
        settings=settings,
    )
    cache: dict = {}
    # run_protocol: the objective's weights as `waitr evaluate` and the service take them.
    common = {
        "reach_cache": cache,
        "oracle_time_limit_s": args.oracle_time_limit,
        "gamma": settings.gamma,
        "predictor": "forecast",
        "settings": settings,
    }
    records = []
    for target in TARGETS:
        ev = run_protocol(scenario, PLANNERS, target=target, horizon=HORIZON, **common)
        runs = {label: r for label, r in ev.runs.items()}
        long = run_protocol(
            scenario,
            [PlannerSpec("waitr-h12", "waitr")],
            target=target,
            horizon=LONG_HORIZON,
            **common,
        )
        runs.update(long.runs)
        if target == "waypoints":
            for error in ERRORS_KM:
                spec = PlannerSpec(f"waitr~err{error:g}", "waitr")
                noisy = run_protocol(
                    scenario,
                    [spec],
                    target=target,
                    horizon=HORIZON,
                    forecast_error_km=error,
                    **common,
                )
                runs.update(noisy.runs)
        oracle, greedy = runs["oracle"], runs["greedy"]
        # Agents that never leave their starts: what inertia alone gets.
        stay = [[int(s)] * len(scenario.frames) for s in scenario.starts]
        held = score_paths(scenario, stay, target=target, label="hold").covered
        emit_hold = {
            "bench": "quality",
            "scenario": name,
            "group": group,
            "target": target,
            "planner": "hold",
            "covered": held,
            "ratio_to_greedy": _ratio(held, greedy.covered),
            "ratio_to_oracle": _ratio(held, oracle.covered),
        }
        emit(emit_hold)
        records.append(emit_hold)
        for label, r in runs.items():
            record = {
                "bench": "quality",
                "scenario": name,
                "group": group,
                "target": target,
                "planner": label,
                "predictor": r.predictor,
                "ecr": round(r.ecr, 6),
                "ecr_other": round(r.ecr_other, 6),
                "covered": r.covered,
                "total": r.total,
                "ratio_to_greedy": _ratio(r.covered, greedy.covered),
                "ratio_to_greedy_reachable": _ratio(r.covered, runs["greedy-reachable"].covered),
                "ratio_to_oracle": _ratio(r.covered, oracle.covered),
                "hazard_exposure": round(r.hazard_exposure, 4),
                "distance_km": round(r.distance_km, 3),
                "seconds": round(r.seconds, 4),
            }
            if label == "oracle":
                record.update(
                    gap=r.stats.get("gap"),
                    bound=r.stats.get("bound"),
                    status=r.stats.get("status"),
                    frames=ev.frames,
                    nodes=len(scenario.nodes),
                    scenario_seconds=round(time.perf_counter() - started, 2),
                )
            emit(record)
            records.append(record)
    return records


def _by(records: list[dict], scenario: str, target: str) -> dict[str, dict]:
    return {r["planner"]: r for r in records if (r["scenario"], r["target"]) == (scenario, target)}


def summary(records: list[dict], scope: str) -> dict:
    """Means and minima over the scenarios of a scope, per target, with the issue's targets."""
    out: dict = {"bench": "quality", "summary": scope}
    keys = sorted({(r["scenario"], r["target"]) for r in records})
    out["scenarios"] = len({s for s, _ in keys})
    for target in TARGETS:
        cases = [_by(records, s, t) for s, t in keys if t == target]
        if not cases:
            continue
        labels = [lab for lab in cases[0] if all(lab in c for c in cases)]

        def stat(label: str, key: str, cases=cases) -> list[float]:
            return [c[label][key] for c in cases if c[label][key] is not None]

        to_oracle = {lab: stat(lab, "ratio_to_oracle") for lab in labels}
        to_greedy = {lab: stat(lab, "ratio_to_greedy") for lab in labels}
        headroom = []
        for c in cases:
            opt, g, w = (c[x]["covered"] for x in ("oracle", "greedy", "waitr"))
            if g and opt >= 1.10 * g:
                headroom.append(round((w - g) / (opt - g), 4))
        waitr_vs = [
            (c["waitr"]["covered"] >= c["greedy"]["covered"])
            and (c["waitr"]["covered"] >= c["greedy-reachable"]["covered"])
            for c in cases
        ]
        no_future = {
            lab: round(statistics.fmean(to_greedy[lab]), 4) for lab in NO_FUTURE if to_greedy[lab]
        }
        gaps = [c["oracle"]["gap"] for c in cases]
        out[target] = {
            "mean_over_oracle": {
                lab: round(statistics.fmean(v), 4) for lab, v in to_oracle.items() if v
            },
            "min_over_oracle": {lab: round(min(v), 4) for lab, v in to_oracle.items() if v},
            "mean_over_greedy": {
                lab: round(statistics.fmean(v), 4) for lab, v in to_greedy.items() if v
            },
            "min_over_greedy": {lab: round(min(v), 4) for lab, v in to_greedy.items() if v},
            "headroom_captured": headroom,
            "oracle_gaps": gaps,
            "oracle_seconds": [c["oracle"]["seconds"] for c in cases],
            "targets": {
                "waitr_ge_both_greedies_everywhere": all(waitr_vs),
                "waitr_over_oracle_mean_ge_0.98": statistics.fmean(to_oracle["waitr"]) >= 0.98,
                "waitr_over_oracle_min_ge_0.95": min(to_oracle["waitr"]) >= 0.95,
                "headroom_ge_0.75_where_optimum_ge_1.10x_greedy": all(h >= 0.75 for h in headroom),
                "a_no_future_predictor_ge_greedy_on_mean": any(
                    v >= 1.0 for v in no_future.values()
                ),
                "oracle_gap_0": all(g == 0 for g in gaps),
            },
        }
    return out


def markdown(records: list[dict]) -> str:
    """The README's tables of a run: per scenario and target, then the forecast error."""
    rows = [r for r in records if "planner" in r]
    keys = list(dict.fromkeys((r["scenario"], r["target"]) for r in rows))
    lines = [
        "| scenario | target | nodes | optimum (s) | WAITR | 1 pass | greedy | greedy-reach. "
        "| WAITR / greedy | persistence / greedy | ted / greedy | blend / greedy "
        "| station / greedy | hold / greedy |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for scenario, target in keys:
        c = _by(rows, scenario, target)
        o = c["oracle"]
        proof = (
            "" if o["status"] == "optimal" and o["gap"] == 0 else f", {o['status']} gap {o['gap']}"
        )
        cells = [
            scenario,
            target,
            str(o["nodes"]),
            f"{o['covered']} ({o['seconds']:.0f}{proof})",
            *(f"{c[x]['ratio_to_oracle']:.3f}" for x in ("waitr", "waitr-1pass", "greedy")),
            f"{c['greedy-reachable']['ratio_to_oracle']:.3f}",
            *(f"{c[x]['ratio_to_greedy']:.3f}" for x in ("waitr", *NO_FUTURE, "hold")),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "| group | " + " | ".join(f"{e:g} km" for e in (0.0, *ERRORS_KM)) + " |",
        "|---|" + "---|" * (len(ERRORS_KM) + 1),
    ]
    groups = dict.fromkeys(r["group"] for r in rows)
    for group in groups:
        cases = [
            _by(rows, s, "waypoints")
            for s in dict.fromkeys(r["scenario"] for r in rows)
            if rows and any(r["group"] == group and r["scenario"] == s for r in rows)
        ]
        labels = ["waitr", *(f"waitr~err{e:g}" for e in ERRORS_KM)]
        means = [statistics.fmean(c[lab]["ratio_to_greedy"] for c in cases) for lab in labels]
        lines.append(f"| {group} | " + " | ".join(f"{m:.3f}" for m in means) + " |")
    return "\n".join(lines)


def main() -> int:
    """Run every scenario, then print the summaries."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--markdown", metavar="JSONL", help="print a run's tables and stop")
    parser.add_argument("--seeds", type=int, nargs="*", default=[7, 8, 9])
    parser.add_argument("--regions", nargs="*", default=list(REGIONS), choices=list(REGIONS))
    parser.add_argument("--oracle-time-limit", type=float, default=300.0)
    parser.add_argument("--no-real", action="store_true", help="skip the real extract")
    args = parser.parse_args()
    if args.markdown:
        print(markdown([json.loads(line) for line in Path(args.markdown).read_text().splitlines()]))
        return 0
    records: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="bench-quality-") as tmp:
        for region in args.regions:
            lat, lon = REGIONS[region]
            for seed in args.seeds:
                path = write_synthetic(
                    Path(tmp) / f"{region}-{seed}.nc",
                    seed=seed,
                    frames=STEPS,
                    hours_per_frame=24.0,
                    lat_range=lat,
                    lon_range=lon,
                )
                records += run(f"{region}-{seed}", f"{region}@24h", path, args, None)
    if not args.no_real:
        records += run("real-44@24h", "real@24h", REAL_SERIES, args, 24.0)
        records += run("real-44@5h", "real@5h", REAL_SERIES, args, None)
    for group in dict.fromkeys(r["group"] for r in records):
        emit(summary([r for r in records if r["group"] == group], group))
    emit(summary(records, "all"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
