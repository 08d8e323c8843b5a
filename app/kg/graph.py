"""Plans and agents as N-Triples, and what every writer of the graph shares: the IRIs of
nodes and frames, and vocabulary terms in N-Triples form (DESIGN.md IRIs). The ingest's own
graphs are written by app.ingest.rdf."""

from datetime import datetime
from importlib import metadata
from urllib.parse import quote

from app.kg.namespace import BASE_IRI, PROV, WAITR, iri
from app.kg.terms import RDF_TYPE, date_time, double, integer, safe_iri, string, u
from app.kg.terms import stamp as frame_stamp

RDFS_LABEL = "<http://www.w3.org/2000/01/rdf-schema#label>"
try:
    SOFTWARE_VERSION = metadata.version("waitr-kg")
except metadata.PackageNotFoundError:  # a source tree that pip never installed
    SOFTWARE_VERSION = "unknown"


def nt_term(term) -> str:
    """A vocabulary term in N-Triples form."""
    return f"<{term}>"


A = RDF_TYPE
W = {name: nt_term(getattr(WAITR, name)) for name in WAITR.__annotations__}


def frame_iri(dataset: str, stamp: str, base: str = BASE_IRI) -> str:
    """The IRI of a time frame."""
    return iri("frame", dataset, stamp, base=base)


def agent_iri(agent_id: str, base: str = BASE_IRI) -> str:
    """The IRI of an AUV; its id is percent-encoded, so any id gives a valid IRI."""
    return iri("agent", quote(agent_id, safe=""), base=base)


def plan_lines(plan: dict, base: str = BASE_IRI) -> list[str]:
    """A plan (as the API returns it), its steps and reservations, for its plan graph."""
    p = u(iri("plan", plan["id"], base=base))
    dataset = plan["dataset"]
    lines = [
        f"{p} {A} {W['Plan']} .",
        f"{p} {A} {nt_term(PROV.Entity)} .",
        f"{p} {W['planner']} {string(plan['planner'])} .",
        f"{p} {W['kgVersion']} {string(plan['kg_version'])} .",
        f"{p} {nt_term(PROV.generatedAtTime)} {date_time(_parse(plan['created_at']))} .",
        f"{p} {W['dataset']} {u(iri('dataset', dataset, base=base))} .",
        f"{p} {W['score']} {double(sum(a['score'] for a in plan['agents']))} .",
    ]
    for agent in plan["agents"]:
        agent_node = safe_iri(agent_iri(agent["agent_id"], base))
        lines += agent_lines(
            agent["agent_id"], agent["speed_mps"], agent["observation_radius_km"], base
        )
        for k, step in enumerate(agent["steps"]):
            st = u(
                f"{iri('plan', plan['id'], base=base)}/step/{quote(agent['agent_id'], safe='')}/{k}"
            )
            frame = frame_iri(dataset, frame_stamp(_parse(step["time"])), base)
            lines += [
                f"{p} {W['hasStep']} {st} .",
                f"{st} {A} {W['PlanStep']} .",
                f"{st} {W['forAgent']} {agent_node} .",
                f"{st} {W['stepIndex']} {integer(k)} .",
                f"{st} {W['inFrame']} {u(frame)} .",
                f"{st} {W['atNode']} {safe_iri(step['waypoint'])} .",
                f"{st} {W['expectedEvents']} {double(step['expected_events'])} .",
                f"{st} {W['hazardExposure']} {double(step['hazard_exposure'])} .",
            ]
    for r in plan["reservations"]:
        res = u(iri("reservation", r["id"], base=base))
        lines += [
            f"{res} {A} {W['Reservation']} .",
            f"{res} {W['forPlan']} {p} .",
            f"{res} {W['reservedBy']} {safe_iri(agent_iri(r['agent_id'], base))} .",
            f"{res} {W['holdsNode']} {safe_iri(r['waypoint'])} .",
            f"{res} {W['intervalStart']} {date_time(_parse(r['start']))} .",
            f"{res} {W['intervalEnd']} {date_time(_parse(r['end']))} .",
            f"{res} {W['status']} {string(r['status'])} .",
        ]
    return lines


def agent_lines(agent_id: str, speed_mps: float, radius_km: float, base: str = BASE_IRI):
    """An AUV for the static graph."""
    a = safe_iri(agent_iri(agent_id, base))
    return [
        f"{a} {A} {W['AUV']} .",
        f"{a} {RDFS_LABEL} {string(agent_id)} .",
        f"{a} {W['speedMps']} {double(speed_mps)} .",
        f"{a} {W['observationRadiusKm']} {double(radius_km)} .",
    ]


def _parse(value: str | datetime) -> datetime:
    """An ISO 8601 time (Z allowed) as an aware datetime."""
    if isinstance(value, datetime):
        return value
    return datetime.fromisoformat(value.replace("Z", "+00:00"))
