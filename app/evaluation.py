"""`waitr evaluate`: a data set through the service's own graph, the paper's protocol, plots.

The source is ingested into an in-memory store exactly as `waitr ingest` would, the whole region
is cut out as one pathlet over every frame, and app.planner.evaluate runs the protocol on it.
"""

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from app.config import Settings, get_settings
from app.errors import InvalidRequestError, NoDataError
from app.geo import KM_PER_DEG_LAT
from app.kg.pathlets import FrameInfo, fetch_pathlet, to_planner_input, top_waypoints
from app.kg.store import AnyStore
from app.planner.evaluate import (
    Evaluation,
    PlannerSpec,
    Scenario,
    check_number,
    check_specs,
    check_target,
    evaluate_scenario,
)
from app.planner.models import Node

DATASET = "evaluation"
# Every node of the data set lies inside this box, so one pathlet holds the whole region.
WORLD_BOX = (-90.0, -180.0, 90.0, 180.0)
# Plots: at most this many event-field bins per axis (the 0.04 degree grid is averaged down).
MAX_BINS = 120


def _count(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise InvalidRequestError(f"{name} must be an integer >= 1, got {value!r}")
    return value


def _waypoint_nodes(nodes: list[Node], rows: list[dict]) -> list[int]:
    """Node indices of the ranked waypoints (rows from top_waypoints, in rank order)."""
    candidates = [i for i, n in enumerate(nodes) if n.kind == "waypoint"]
    if not candidates:
        return []
    lat = np.array([nodes[i].lat for i in candidates])
    lon = np.array([nodes[i].lon for i in candidates])
    picked = []
    for row in rows:
        j = int(np.argmin(np.hypot(lat - row["lat"], lon - row["lon"])))
        picked.append(candidates[j])
    return picked


def load_scenario(
    source: str | Path,
    *,
    agents: int,
    radius_km: float,
    waypoints: int,
    event_variable: str | None,
    frame_hours: float | None,
    settings: Settings,
):
    """Ingest a source into a new in-memory store; the whole region as a Scenario.

    Returns (scenario, ingest report, frames as the graph lists them).
    """
    from app.ingest.jobs import run_ingest
    from app.ingest.products import ingest_options
    from app.kg.pathlets import list_frames
    from app.kg.store import EmbeddedStore

    store = EmbeddedStore(None, base_iri=settings.base_iri)
    options = ingest_options(
        settings,
        event_variable=event_variable,
        waypoints=waypoints,
        radius_km=radius_km,
        frame_hours=frame_hours,
    )
    report = run_ingest(store, str(source), dataset=DATASET, options=options)
    frames = list_frames(store, DATASET)
    if len(frames) < 2:
        raise NoDataError(
            f"{source} has {len(frames)} time step(s): there is nothing to move through"
        )
    scenario = store_scenario(
        store,
        DATASET,
        frames,
        agents=agents,
        radius_km=radius_km,
        waypoints=waypoints,
        settings=settings,
    )
    return scenario, report, frames


def store_scenario(
    store: AnyStore,
    dataset: str,
    frames: list[FrameInfo],
    *,
    agents: int,
    radius_km: float,
    waypoints: int,
    settings: Settings,
) -> Scenario:
    """The whole region of a data set already in a store, over the given frames, as a Scenario."""
    pathlet = fetch_pathlet(store, dataset, frames, WORLD_BOX, radius_km)
    # Rows, not DiGraphs: the planners' moves are the same, in a fraction of the memory.
    nodes, planner_frames = to_planner_input(pathlet, frames, as_rows=True)
    ranked = _waypoint_nodes(nodes, top_waypoints(store, dataset, waypoints))
    if len(ranked) < agents:
        raise InvalidRequestError(
            f"{agents} agents need as many waypoints to start on; the data set has {len(ranked)}",
            details={"field": "agents", "value": agents},
        )
    return Scenario(
        nodes=nodes,
        frames=planner_frames,
        waypoints=ranked,
        starts=ranked[:agents],
        speed_mps=settings.nominal_speed_mps,
        radius_km=radius_km,
    )


def run_protocol(
    scenario: Scenario,
    specs: Sequence[PlannerSpec],
    *,
    horizon: int,
    gamma: float,
    predictor: str,
    oracle_time_limit_s: float,
    settings: Settings,
    target: str = "waypoints",
    **options,
) -> Evaluation:
    """The paper's protocol on a scenario, with the objective's weights from the settings.

    options go to evaluate_scenario as they are (reach_cache, forecast_error_km).
    """
    return evaluate_scenario(
        scenario,
        specs,
        target=target,
        **options,
        horizon=horizon,
        gamma=gamma,
        predictor=predictor,
        oracle_time_limit_s=oracle_time_limit_s,
        lam=settings.lambda_,
        alpha=settings.alpha,
        beta=settings.beta,
        mu=settings.mu,
        confidence_decay=settings.confidence_decay,
    )


def evaluate_source(
    source: str | Path,
    *,
    planners: Sequence[str | PlannerSpec] = ("waitr", "greedy", "oracle"),
    agents: int = 3,
    horizon: int = 6,
    gamma: float = 0.9,
    radius_km: float = 55.6,
    waypoints: int = 20,
    predictor: str = "forecast",
    oracle_time_limit_s: float = 60.0,
    frame_hours: float | None = None,
    event_variable: str | None = None,
    plot_dir: str | Path | None = None,
    settings: Settings | None = None,
    target: str = "waypoints",
) -> dict:
    """Ingest a source, run the paper's protocol for each planner, and return the JSON report."""
    settings = settings or get_settings()
    # Every cheap check before the ingest, so that bad input fails at once.
    if isinstance(planners, str):
        planners = [p for p in planners.split(",") if p.strip()]
    specs = check_specs(list(planners), predictor)
    check_target(target)
    _count("agents", agents)
    _count("horizon", horizon)
    _count("waypoints", waypoints)
    check_number("gamma", gamma, low=0.0, high=1.0)
    check_number("radius_km", radius_km, low=0.0)
    check_number("oracle_time_limit_s", oracle_time_limit_s, low=0.0)
    if frame_hours is not None:
        check_number("frame_hours", frame_hours, low=0.0)
    scenario, report, frames = load_scenario(
        source,
        agents=agents,
        radius_km=radius_km,
        waypoints=waypoints,
        event_variable=event_variable,
        frame_hours=frame_hours,
        settings=settings,
    )
    evaluation = run_protocol(
        scenario,
        specs,
        horizon=horizon,
        gamma=gamma,
        predictor=predictor,
        oracle_time_limit_s=oracle_time_limit_s,
        settings=settings,
        target=target,
    )
    result = report_dict(evaluation, scenario)
    result.update(
        source=str(source),
        event_variable=report.event_variable,
        frame_hours=round(float(np.median([f.duration_s for f in frames[:-1]])) / 3600.0, 4),
        frame_mode="native" if frame_hours is None else f"resampled to {frame_hours:g} h",
        times=[f.start.strftime("%Y-%m-%dT%H:%MZ") for f in frames],
        oracle_time_limit_s=oracle_time_limit_s,
        ingest_coverage_topk=report.coverage_topk,
    )
    if plot_dir is not None:
        result["plots"] = [str(p) for p in plot_evaluation(evaluation, scenario, Path(plot_dir))]
    return result


def _r(x: float | None, digits: int = 6) -> float | None:
    return None if x is None else round(float(x), digits)


def report_dict(evaluation: Evaluation, scenario: Scenario) -> dict:
    """The JSON-ready report of an evaluation (issue 3's shape, and more)."""
    ev = evaluation
    nodes = scenario.nodes
    planners = {}
    for label, run in ev.runs.items():
        entry = {
            "planner": run.planner,
            "predictor": run.predictor,
            "ecr": _r(run.ecr),
            "ecr_other": _r(run.ecr_other),
            "covered": run.covered,
            "total": run.total,
            "covered_other": run.covered_other,
            "total_other": run.total_other,
            "per_frame": run.per_frame,
            "per_frame_other": run.per_frame_other,
            "hazard_exposure": _r(run.hazard_exposure, 4),
            "distance_km": _r(run.distance_km, 3),
            "seconds": _r(run.seconds, 4),
            "planner_calls": run.planner_calls,
            "ratio_to_oracle": _r(run.ratio_to_oracle),
            "paths": {
                agent: [[round(nodes[i].lat, 4), round(nodes[i].lon, 4)] for i in path]
                for agent, path in zip(ev.agent_ids, run.paths, strict=True)
            },
        }
        if run.stats:
            entry.update(
                gap=run.stats.get("gap"),
                bound=run.stats.get("bound"),
                objective=run.stats.get("objective"),
                status=run.stats.get("status"),
                solver_seconds=_r(run.stats.get("seconds"), 4),
            )
        planners[label] = entry
    total_all = ev.total_all
    return {
        "target": ev.target,
        "other_target": ev.other_target,
        "frames": ev.frames,
        "nodes": len(nodes),
        "waypoints": len(ev.waypoints),
        "horizon": ev.horizon,
        "gamma": ev.gamma,
        "radius_km": ev.radius_km,
        "predictor": ev.predictor,
        "agents": [
            {"id": agent, "lat": nodes[s].lat, "lon": nodes[s].lon, "node": nodes[s].id}
            for agent, s in zip(ev.agent_ids, ev.starts, strict=True)
        ],
        "coverage_topk": {
            k: round(100.0 * n / total_all, 2) if total_all else 0.0
            for k, n in ev.coverage_topk.items()
        },
        "coverage_topk_events": ev.coverage_topk,
        "total": ev.total,
        "total_other": ev.total_other,
        "total_all": total_all,
        "total_per_frame": ev.total_per_frame,
        "total_per_frame_other": ev.total_per_frame_other,
        "planners": planners,
    }


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    """Rows as text columns: the first left-aligned, the others right-aligned."""
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]
    lines = []
    for r in [header, *rows]:
        cells = [
            str(c).ljust(w) if i == 0 else str(c).rjust(w)
            for i, (c, w) in enumerate(zip(r, widths, strict=True))
        ]
        lines.append("  ".join(cells).rstrip())
    return lines


def format_report(result: dict) -> str:
    """The report as the paper's Tables 2 and 3 and a summary of each planner, as text."""
    p = result["planners"]
    labels = list(p)
    lines = [
        f"{result.get('source', 'scenario')}: event variable {result.get('event_variable', '?')}, "
        f"{result['frames']} frames of {result.get('frame_hours', '?')} h "
        f"({result.get('frame_mode', 'native')}), "
        f"{result['nodes']} nodes, "
        f"{result['waypoints']} waypoints, {len(result['agents'])} agents, horizon "
        f"{result['horizon']}, gamma {result['gamma']}, radius {result['radius_km']} km, "
        f"predictor {result['predictor']}, target {result['target']}",
        "",
        "Top-k waypoints cover (Table 2):",
    ]
    ks = list(result["coverage_topk"])
    lines += _table(
        ["", *[f"top {k}" for k in ks]],
        [
            ["events", *[str(result["coverage_topk_events"][k]) for k in ks]],
            [f"% of {result['total_all']}", *[f"{result['coverage_topk'][k]:.2f}%" for k in ks]],
        ],
    )
    names = {
        "waypoints": f"events within {result['radius_km']} km of the top-{result['waypoints']} "
        "waypoints",
        "all": "all events",
    }
    target, other = result["target"], result["other_target"]
    lines += [
        "",
        f"Covered events per frame (Table 3), target set: {names[target]} "
        f"(the headline; {names[other]} below it):",
    ]
    times = result.get("times") or [""] * result["frames"]
    rows = [
        [
            str(k),
            times[k],
            str(result["total_per_frame"][k]),
            *[str(p[x]["per_frame"][k]) for x in labels],
        ]
        for k in range(result["frames"])
    ]
    rows.append(["total", "", str(result["total"]), *[str(p[x]["covered"]) for x in labels]])
    rows.append(["ECR", "", "", *[f"{100 * p[x]['ecr']:.2f}%" for x in labels]])
    rows.append(
        [
            {"waypoints": "near waypoints", "all": "all events"}[other],
            "",
            str(result["total_other"]),
            *[str(p[x]["covered_other"]) for x in labels],
        ]
    )
    rows.append([f"ECR ({other})", "", "", *[f"{100 * p[x]['ecr_other']:.2f}%" for x in labels]])
    lines += _table(["frame", "time", "events", *labels], rows)
    lines += ["", "Planners:"]
    rows = []
    for x in labels:
        e = p[x]
        ratio = "-" if e["ratio_to_oracle"] is None else f"{e['ratio_to_oracle']:.4f}"
        note = ""
        if "status" in e:
            gap = "-" if e.get("gap") is None else f"{e['gap']:.3g}"
            note = f"{e['status']}, gap {gap}"
        rows.append(
            [
                x,
                e["predictor"] or "-",
                f"{e['hazard_exposure']:.2f}",
                f"{e['distance_km']:.1f}",
                f"{e['seconds']:.2f}",
                ratio,
                note,
            ]
        )
    lines += _table(
        [
            "planner",
            "predictor",
            "hazard exposure",
            "distance km",
            "seconds",
            "to optimum",
            "solver",
        ],
        rows,
    )
    return "\n".join(lines)


def plot_evaluation(evaluation: Evaluation, scenario: Scenario, out_dir: Path) -> list[Path]:
    """One PNG per frame (a panel per planner) in the style of the paper's figures, and ecr.png.

    Each panel: the frame's event density as a colour map over land in grey, hazardous nodes
    shaded red, waypoints (lime when events lie within the radius this frame, dark green when
    not), agents as gold stars with dotted observation circles, and their paths so far.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Ellipse

    from app.geo import coverage_matrix, unit_vectors
    from app.land import is_land

    out_dir.mkdir(parents=True, exist_ok=True)
    nodes = scenario.nodes
    lat = np.array([n.lat for n in nodes])
    lon = np.array([n.lon for n in nodes])
    wps = np.array(evaluation.waypoints, dtype=np.int64)
    radius = scenario.radius_km
    events = [np.asarray(f.events, dtype=float).reshape(-1, 2) for f in scenario.frames]
    pad = radius / KM_PER_DEG_LAT
    south, north = lat.min() - pad, lat.max() + pad
    west, east = lon.min() - pad, lon.max() + pad
    cos_mid = max(math.cos(math.radians((south + north) / 2)), 0.05)
    # Bins of a few grid cells, so that the density shows where events crowd.
    step = max(0.12, (north - south) / MAX_BINS, (east - west) / MAX_BINS)
    lat_bins = np.arange(south, north + step, step)
    lon_bins = np.arange(west, east + step, step)
    centres = np.meshgrid((lat_bins[:-1] + lat_bins[1:]) / 2, (lon_bins[:-1] + lon_bins[1:]) / 2)
    land = is_land(centres[0].T, centres[1].T)
    wp_xyz = unit_vectors(np.column_stack((lat[wps], lon[wps]))) if wps.size else None
    runs = list(evaluation.runs.values())
    dlat, dlon = radius / KM_PER_DEG_LAT, radius / (KM_PER_DEG_LAT * cos_mid)
    colours = plt.get_cmap("tab10").colors
    extent = (lon_bins[0], lon_bins[-1], lat_bins[0], lat_bins[-1])
    legend = [
        Line2D([], [], ls="", marker="o", mfc="darkgreen", mec="black", label="waypoint"),
        Line2D([], [], ls="", marker="o", mfc="lime", mec="black", label="active waypoint"),
        Line2D([], [], ls="", marker="*", mfc="gold", mec="black", ms=12, label="agent"),
        Line2D([], [], ls="", marker="s", mfc=(1, 0, 0, 0.35), mec="none", label="hazard"),
    ]

    # One figure for every frame, blitted: the static parts (axes, land, legend) are drawn once
    # and each frame only draws what changes on top, much quicker than drawing anew.
    panel_w = 3.6 * (east - west) * cos_mid / max(north - south, 1e-6)
    fig, axes = plt.subplots(
        1,
        len(runs),
        figsize=(min(6.0, max(2.5, panel_w)) * len(runs) + 0.4, 4.3),
        dpi=80,
        squeeze=False,
    )
    panels = []
    for ax, run in zip(axes[0], runs, strict=True):
        look = {"origin": "lower", "extent": extent, "interpolation": "nearest"}
        ax.imshow(np.where(land, 1.0, np.nan), cmap="Greys", vmin=0, vmax=4, **look)
        blank = np.full(land.shape, np.nan)
        field = ax.imshow(blank, cmap="YlOrRd", vmin=0, vmax=1, animated=True, **look)
        ax.set_aspect(1 / cos_mid)
        hazard = ax.scatter(
            [], [], s=110, marker="s", c="red", alpha=0.3, linewidths=0, animated=True
        )
        waypoints = ax.scatter(
            lon[wps],
            lat[wps],
            s=36,
            c=["darkgreen"] * len(wps),
            edgecolors="black",
            linewidths=0.5,
            zorder=3,
            animated=True,
        )
        agents = []
        for a in range(len(run.paths)):
            colour = colours[a % len(colours)]
            (line,) = ax.plot([], [], "-", color=colour, lw=1.2, zorder=4, animated=True)
            circle = Ellipse(
                (0, 0),
                2 * dlon,
                2 * dlat,
                fill=False,
                ls=":",
                lw=1.2,
                ec=colour,
                zorder=4,
                animated=True,
            )
            ax.add_patch(circle)
            star = ax.scatter(
                [],
                [],
                s=170,
                marker="*",
                c="gold",
                edgecolors=[colour],
                linewidths=1.2,
                zorder=5,
                animated=True,
            )
            agents.append((line, circle, star))
        ax.set_xlim(west, east)
        ax.set_ylim(south, north)
        ax.tick_params(labelsize=7)
        title = ax.set_title(" ", fontsize=9)
        title.set_animated(True)
        panels.append((ax, run, field, hazard, waypoints, agents, title))
    suptitle = fig.suptitle(" ", fontsize=10)
    suptitle.set_animated(True)
    fig.legend(handles=legend, loc="lower center", ncol=4, fontsize=7, frameon=False)
    fig.tight_layout(rect=(0, 0.06, 1, 0.95))
    canvas = fig.canvas
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)

    written = []
    for k, frame in enumerate(scenario.frames):
        ev = events[k]
        density = np.full(land.shape, np.nan)
        active = np.zeros(len(wps), dtype=bool)
        if len(ev):
            counts = np.histogram2d(ev[:, 0], ev[:, 1], [lat_bins, lon_bins])[0]
            density = np.where(counts > 0, counts / counts.max(), np.nan)
            if wp_xyz is not None:
                hits = coverage_matrix(wp_xyz, unit_vectors(ev), radius)
                active = np.asarray(hits.sum(axis=1)).ravel() > 0
        risky = np.flatnonzero(np.asarray(frame.node_hazard) > 0)
        faces = np.where(active[:, None], (0.0, 1.0, 0.0, 1.0), (0.0, 0.39, 0.0, 1.0))
        canvas.restore_region(background)
        for ax, run, field, hazard, waypoints, agents, title in panels:
            field.set_data(density)
            hazard.set_offsets(np.column_stack((lon[risky], lat[risky])))
            waypoints.set_facecolors(faces)
            title.set_text(f"{run.label}: {run.per_frame[k]} / {evaluation.total_per_frame[k]}")
            for artist in (field, hazard, waypoints, title):
                ax.draw_artist(artist)
            for path, (line, circle, star) in zip(run.paths, agents, strict=True):
                line.set_data(lon[path[: k + 1]], lat[path[: k + 1]])
                circle.set_center((lon[path[k]], lat[path[k]]))
                star.set_offsets([[lon[path[k]], lat[path[k]]]])
                for artist in (line, circle, star):
                    ax.draw_artist(artist)
        suptitle.set_text(f"frame {k} ({frame.time}): {len(ev)} events")
        fig.draw_artist(suptitle)
        path = out_dir / f"frame_{k:03d}.png"
        plt.imsave(path, np.asarray(canvas.buffer_rgba()))
        written.append(path)
    plt.close(fig)
    written.append(_plot_summary(evaluation, out_dir, plt))
    return written


def _plot_summary(evaluation: Evaluation, out_dir: Path, plt) -> Path:
    """A bar chart of each planner's ECR over both denominators."""
    runs = list(evaluation.runs.values())
    x = np.arange(len(runs))
    fig, ax = plt.subplots(figsize=(max(4.0, 1.3 * len(runs) + 1.5), 3.6), dpi=90)
    headline = [100 * r.ecr for r in runs]
    other = [100 * r.ecr_other for r in runs]
    names = {"waypoints": f"top-{len(evaluation.waypoints)}", "all": "all events"}
    label = f"{names[evaluation.target]} ({evaluation.total}, target)"
    bars = ax.bar(x - 0.2, headline, 0.4, label=label)
    other_label = f"{names[evaluation.other_target]} ({evaluation.total_other})"
    ax.bar(x + 0.2, other, 0.4, label=other_label)
    for bar, value in zip(bars, headline, strict=True):
        ax.annotate(
            f"{value:.1f}%",
            (bar.get_x() + bar.get_width() / 2, value),
            ha="center",
            va="bottom",
            fontsize=7,
        )
    ax.set_xticks(x, [r.label for r in runs], fontsize=8)
    ax.set_ylabel("event coverage ratio (%)")
    ax.set_title("ECR per planner", fontsize=10)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path = out_dir / "ecr.png"
    fig.savefig(path)
    plt.close(fig)
    return path
