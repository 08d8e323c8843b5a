"""From HYCOM arrays to everything the graph holds: events, hazards, waypoints, network."""

from dataclasses import dataclass

import numpy as np

from app.config import Settings
from app.geo import EARTH_RADIUS_KM
from app.ingest.clustering import Clustering, WaypointPick, select_waypoints
from app.ingest.events import EventSet, Hazard, compute_events, find_hazards, hazard_severity
from app.ingest.fields import HycomData, default_event_variable, event_steps
from app.ingest.network import (
    NetworkNodes,
    Segments,
    build_nodes,
    node_densities,
    segment_conditions,
    segment_lines,
    significant_changes,
)


@dataclass(frozen=True)
class IngestOptions:
    """The choices of ALGORITHMS.md that an ingest makes (defaults from Settings)."""

    event_variable: str | None = None  # None: water_temp if present, else current_speed
    frame_hours: float | None = None  # None: every time step of the source is a frame
    event_percentile: float = 95.0
    event_threshold: float | None = None
    hazard_speed_mps: float = 0.5
    radius_km: float = 55.6
    waypoints: int = 20
    bridge_spacing_deg: float = 0.25
    nominal_speed_mps: float = 1.0
    alpha: float = 1.0
    beta: float = 1.0
    mu: float = 10.0


@dataclass
class Continuation:
    """What a new source needs from the data set it continues (DatasetState, by step)."""

    theta: float
    ted_delta: float | None  # None: the data set had no rise of density to set it from
    picks: list[WaypointPick]  # the data set's waypoints, kept as they are
    previous_values: np.ndarray | None  # X before the source's first step; None: that step is
    # already in the data set and serves only as the base of the differences
    prior_density: np.ndarray  # (n_waypoints,) density at the step before the first written one


@dataclass
class IngestProducts:
    """Arrays and features of one data set, ready to be turned into quads."""

    dataset: str
    data: HycomData
    options: IngestOptions
    event_variable: str
    durations_s: np.ndarray  # (S,): time from each step to the next (the last repeats)
    events: EventSet
    hazards: list[list[Hazard]]  # per step
    clustering: Clustering
    nodes: NetworkNodes
    node_density: np.ndarray  # (S, n_nodes)
    node_hazard: np.ndarray  # (S, n_nodes)
    segments: Segments
    density_change: np.ndarray  # (S-2, n_waypoints): row j is step j+1 -> j+2
    significant: np.ndarray  # (S-2, n_waypoints) bool; continued: (written steps, n_waypoints)
    ted_delta: float
    first_written: int = 0  # steps before it are only the base of a continuation

    @property
    def n_steps(self) -> int:
        """Number of time steps (frames of the graph)."""
        return int(self.data.times.size)


def build_products(
    data: HycomData,
    *,
    dataset: str,
    options: IngestOptions,
    continued: Continuation | None = None,
    durations_s: np.ndarray | None = None,
) -> IngestProducts:
    """Compute events, hazards, PR/WPR waypoints and the movement network of a data set.

    continued: the source continues an ingested data set, whose threshold, waypoints and TED
    delta are kept, so its new frames mean what the earlier ones mean.
    """
    variable = options.event_variable or default_event_variable(data)
    events = compute_events(
        event_steps(data, variable),
        data.ocean,
        percentile=options.event_percentile,
        theta=continued.theta if continued else options.event_threshold,
        previous=continued.previous_values if continued else None,
    )
    # Step by step, so that memory holds a step of currents, never the series.
    u, v = data.fields["water_u"], data.fields["water_v"]
    hazards, severity_sum = [], None
    for s in range(len(u)):
        speed = np.hypot(u[s], v[s])
        severity = _severity(speed, data.ocean, options.hazard_speed_mps)
        # Summed in the field's precision, in step order: the mean over the stacked steps.
        severity_sum = severity if severity_sum is None else severity_sum + severity
        hazards.append(
            find_hazards(speed, data.ocean, data.lat, data.lon, options.hazard_speed_mps)
        )
    clustering = (
        continued_clustering(continued)
        if continued
        else select_waypoints(
            events,
            data.ocean,
            data.lat,
            data.lon,
            k=options.waypoints,
            radius_km=options.radius_km,
            mean_severity=severity_sum / len(u),
            alpha=options.alpha,
            beta=options.beta,
        )
    )
    nodes = build_nodes(
        clustering.waypoints,
        data.ocean,
        data.lat,
        data.lon,
        spacing_deg=options.bridge_spacing_deg,
    )
    # 1.5 lattice spacings: the 8 lattice neighbours, never the next ring.
    spacing_km = options.bridge_spacing_deg * np.pi * EARTH_RADIUS_KM / 180.0
    lines = segment_lines(nodes, data.ocean, data.lat, data.lon, max_km=1.5 * spacing_km)
    along = np.empty((len(u), lines.a.size))
    exposure = np.empty((len(u), lines.a.size))
    node_hazard = []
    for s in range(len(u)):
        u_s, v_s = u[s], v[s]
        severity = _severity(np.hypot(u_s, v_s), data.ocean, options.hazard_speed_mps)
        along[s], exposure[s] = segment_conditions(
            lines, np.nan_to_num(u_s), np.nan_to_num(v_s), severity
        )
        node_hazard.append(severity[nodes.rows, nodes.cols])
    segments = Segments(lines.a, lines.b, lines.distance_km, along, exposure)
    density = node_densities(nodes, events, data.lat, data.lon, options.radius_km)
    n_waypoints = len(clustering.waypoints)
    first_written = 0
    if continued is None:
        # Step 0 has no events by construction (nothing came before it), so TED starts at step 1.
        change, significant, delta = significant_changes(density[1:, :n_waypoints])
    else:
        first_written = 0 if continued.previous_values is not None else 1
        rows = np.vstack([continued.prior_density[None], density[first_written:, :n_waypoints]])
        change, significant, delta = significant_changes(rows, delta=continued.ted_delta)
    return IngestProducts(
        dataset=dataset,
        data=data,
        options=options,
        event_variable=variable,
        durations_s=step_durations(data.times) if durations_s is None else durations_s,
        events=events,
        hazards=hazards,
        clustering=clustering,
        nodes=nodes,
        node_density=density,
        node_hazard=np.array(node_hazard),
        segments=segments,
        density_change=change,
        significant=significant,
        ted_delta=delta,
        first_written=first_written,
    )


def _severity(speed: np.ndarray, ocean: np.ndarray, threshold_mps: float) -> np.ndarray:
    """Hazard severity of one step's current speed, 0 off the ocean."""
    severity = hazard_severity(speed, threshold_mps)
    severity[~ocean] = 0.0
    return severity


def continued_clustering(continued: Continuation) -> Clustering:
    """The kept waypoints of a continued data set (their coverage is the first ingest's)."""
    return Clustering(waypoints=continued.picks, total_events=0, coverage_topk={})


def step_durations(times: np.ndarray) -> np.ndarray:
    """Seconds from each step to the next; the last step keeps the previous gap (0 if alone)."""
    if times.size < 2:
        return np.zeros(times.size)
    gaps = np.diff(times).astype("timedelta64[s]").astype(float)
    return np.append(gaps, gaps[-1])


def ingest_options(settings: Settings, **overrides) -> IngestOptions:
    """IngestOptions from the settings, with explicit overrides."""
    values = {
        "event_percentile": settings.event_percentile,
        "hazard_speed_mps": settings.hazard_speed_mps,
        "radius_km": settings.observation_radius_km,
        "waypoints": settings.waypoints,
        "bridge_spacing_deg": settings.bridge_spacing_deg,
        "nominal_speed_mps": settings.nominal_speed_mps,
        "alpha": settings.alpha,
        "beta": settings.beta,
        "mu": settings.mu,
    }
    values.update({k: v for k, v in overrides.items() if v is not None})
    return IngestOptions(**values)
