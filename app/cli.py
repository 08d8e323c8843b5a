"""The `waitr` command: serve, synth, ingest, plan, evaluate, sparql, keys, db."""

import argparse
import gc
import json
import sys
from pathlib import Path

from pydantic import ValidationError

from app.config import Settings, get_settings
from app.errors import InvalidRequestError, WaitrError


def _store(settings: Settings, *, tbox: bool = True):
    """The configured store, with the ontology in its tbox graph unless told otherwise."""
    from app.ingest.state import link_committed_frames
    from app.kg.ontology import ensure_tbox
    from app.kg.open_store import open_configured_store

    store = open_configured_store(settings)
    link_committed_frames(store)
    if tbox:
        ensure_tbox(store)
    return store


def cmd_synth(args, settings: Settings) -> int:
    """Write a synthetic HYCOM file (GOMu0.04, GOMl0.04 or GLBy0.08 layout)."""
    from app.ingest.synth import write_synthetic

    path = write_synthetic(
        Path(args.out),
        seed=args.seed,
        frames=args.frames,
        hours_per_frame=args.hours_per_frame,
        region=args.region,
        flavour=args.flavour,
        # write_synthetic refuses a box that is reversed or holds fewer than 2 grid points.
        lat_range=tuple(args.lat) if args.lat else None,
        lon_range=tuple(args.lon) if args.lon else None,
        **({"start": args.start} if args.start else {}),
    )
    print(path)
    return 0


class _ProgressBar:
    """A one-line bar on a terminal, redrawn in place: [######------]  50% graph."""

    width = 30

    def __init__(self, stream) -> None:
        self.stream = stream
        self.drawn = False

    def __call__(self, fraction: float, stage: str) -> None:
        """Draw the bar at fraction (0..1) with the name of the stage now running."""
        filled = round(self.width * min(max(fraction, 0.0), 1.0))
        bar = "#" * filled + "-" * (self.width - filled)
        # Back to the line's start and erase it: a shorter stage name must not leave a tail.
        self.stream.write(f"\r\x1b[K[{bar}] {fraction:4.0%} {stage}")
        self.stream.flush()
        self.drawn = True

    def close(self, *, keep: bool) -> None:
        """End the bar's line (keep), or erase it so that an error line stands alone."""
        if self.drawn:
            self.stream.write("\n" if keep else "\r\x1b[K")
            self.stream.flush()


def cmd_ingest(args, settings: Settings) -> int:
    """Ingest a HYCOM source into the store (with a progress bar when stderr is a terminal)."""
    from app.errors import failure_reason
    from app.ingest.jobs import run_ingest
    from app.ingest.products import ingest_options
    from app.ingest.recorded import RecordedRun
    from app.ingest.request import default_dataset_name
    from app.kg.ontology import ensure_tbox

    # The ontology goes in only after a successful ingest: bad input changes nothing.
    store = _store(settings, tbox=False)
    if args.waypoints is not None and args.waypoints < 1:
        raise InvalidRequestError(f"--waypoints must be at least 1, got {args.waypoints}")
    options = ingest_options(
        settings,
        event_variable=args.event_variable,
        waypoints=args.waypoints,
        frame_hours=args.frame_hours,
    )
    source_options = {"max_load_bytes": settings.max_load_bytes} | {
        name: value
        for name, value in (
            ("lat_range", tuple(args.lat) if args.lat else None),
            ("lon_range", tuple(args.lon) if args.lon else None),
            ("start", args.start),
            ("end", args.end),
        )
        if value is not None
    }
    if args.max_download_mb is not None:
        if not args.max_download_mb > 0:
            raise InvalidRequestError(f"--max-download-mb must be > 0, got {args.max_download_mb}")
        source_options["max_download_bytes"] = int(args.max_download_mb * 1024**2)
    # Only for people watching: scripts and tests read stderr, which stays empty on success.
    bar = _ProgressBar(sys.stderr) if sys.stderr.isatty() else None
    record = RecordedRun(
        settings, str(args.source), args.dataset or default_dataset_name(str(args.source))
    )

    def progress(fraction: float, stage: str) -> None:
        record.progress(fraction, stage)
        if bar is not None:
            bar(fraction, stage)

    try:
        report = run_ingest(
            store,
            args.source,
            dataset=args.dataset,
            options=options,
            progress=progress,
            replace=args.replace,
            source_options=source_options,
        )
    except BaseException as exc:
        if bar is not None:
            bar.close(keep=False)
        record.failed(
            "interrupted: stopped by the user"
            if isinstance(exc, KeyboardInterrupt)
            else failure_reason(exc)
        )
        raise
    if bar is not None:
        bar.close(keep=True)
    record.succeeded(report.dataset, {**report.counts, "run_id": report.run_id})
    ensure_tbox(store)
    store.close()
    if args.json:
        print(json.dumps(report.as_dict()))
        return 0
    c = report.counts
    print(
        f"ingested {report.source} as data set {report.dataset} "
        f"(event variable {report.event_variable}): {c['frames']} frames, {c['events']} events, "
        f"{c['hazards']} hazards, {c['waypoints']} waypoints, {c['quads']} quads"
    )
    for finding in report.findings:
        print(f"note: {finding}")
    if report.mode == "continued":
        print(
            f"continued data set {report.dataset}: {len(report.appended)} frames appended, "
            f"{len(report.replaced)} replaced, {c['unchanged_frames']} unchanged; its waypoints "
            "are the first ingest's"
        )
        return 0
    print("top-k waypoints cover (% of all events):")
    for k, pct in report.coverage_topk.items():
        print(f"  top-{k:>2}: {pct:6.2f}%")
    return 0


def cmd_plan(args, settings: Settings) -> int:
    """Plan for agents from the command line and print the plan."""
    from app.db import make_engine, session_factory, upgrade
    from app.planning.models import PlanRequest
    from app.planning.service import PlanningService

    if args.agents_file:
        agents = json.loads(Path(args.agents_file).read_text())
    else:
        agents = None
    upgrade(settings.database_url)
    engine = make_engine(settings.database_url)
    service = PlanningService(
        store=_store(settings), sessions=session_factory(engine), settings=settings
    )
    if agents is None:
        agents = service.default_agents(args.agents, dataset=args.dataset)
        if not agents:
            raise InvalidRequestError("the data set has no waypoints to place agents on")
    request = PlanRequest.model_validate(
        {
            "agents": agents,
            "planner": args.planner,
            "dataset": args.dataset,
            "horizon": args.horizon,
            "target": args.target,
            "reserve": not args.no_reserve,
        }
    )
    plan = service.create_plan(request)
    if args.json:
        print(plan.model_dump_json())
        return 0
    start = plan.start.strftime("%Y-%m-%dT%H:%MZ")
    print(f"plan {plan.id} ({plan.planner}, data set {plan.dataset}, from {start})")
    for agent in plan.agents:
        path = " -> ".join(f"({s.lat:.2f},{s.lon:.2f})" for s in agent.steps)
        print(f"  {agent.agent_id}: expects {agent.expected_events:.1f} events: {path}")
    return 0


def cmd_evaluate(args, settings: Settings) -> int:
    """Run the paper's evaluation protocol on a data set and print its tables (or JSON)."""
    from app.evaluation import evaluate_source, format_report

    frame_hours = _frame_hours(args.frame_hours)
    planners = [p.strip() for p in args.planners.split(",") if p.strip()]
    result = evaluate_source(
        args.source,
        planners=planners,
        agents=args.agents,
        horizon=args.horizon,
        gamma=args.gamma,
        radius_km=args.radius_km,
        waypoints=args.waypoints,
        predictor=args.predictor,
        oracle_time_limit_s=args.oracle_time_limit,
        frame_hours=frame_hours,
        event_variable=args.event_variable,
        plot_dir=args.plot,
        settings=settings,
        target=args.target,
    )
    if args.json:
        print(json.dumps(result))
        return 0
    print(format_report(result))
    if args.plot:
        print(f"\nwrote {len(result['plots'])} PNG files to {args.plot}")
    return 0


def _frame_hours(text: str) -> float | None:
    """--frame-hours as evaluate_source takes it: None for native, else the number."""
    if text == "native":
        return None
    try:
        # evaluate_source refuses numbers that are not > 0 (nan and inf too).
        return float(text)
    except ValueError:
        raise InvalidRequestError(
            f"frame_hours must be a number > 0 or 'native', got {text!r}"
        ) from None


def cmd_sparql(args, settings: Settings) -> int:
    """Run a SPARQL query against the store and print the results."""
    from app.kg.results import serialize
    from app.kg.store import EmbeddedStore

    url = settings.store_url
    if url.startswith("oxigraph:"):
        # Read-only, so the query also runs while the service has the store open.
        path = url.removeprefix("oxigraph:")
        store = EmbeddedStore(path, base_iri=settings.base_iri, read_only=True)
    else:
        store = _store(settings)
    query = Path(args.query[1:]).read_text() if args.query.startswith("@") else args.query
    body, _media = serialize(store.query(query), args.format)
    text = body.decode()
    sys.stdout.write(text if text.endswith("\n") else text + "\n")
    return 0


def cmd_db(args, settings: Settings) -> int:
    """Database maintenance: upgrade to the newest schema."""
    from app.db import upgrade

    upgrade(settings.database_url)
    print(f"database at head: {settings.database_url}")
    return 0


def cmd_keys(args, settings: Settings) -> int:
    """API keys: create one (printed once), list them, revoke one."""
    from app import auth
    from app.db import make_engine, session_factory, upgrade

    upgrade(settings.database_url)
    engine = make_engine(settings.database_url)
    try:
        with session_factory(engine)() as session:
            if args.action == "create":
                if args.role is None:
                    raise InvalidRequestError(
                        "give the new key's role: --role analyst|planner|admin"
                    )
                row, key = auth.create_key(session=session, role=args.role, name=args.name)
                if args.json:
                    print(json.dumps({**_key_dict(row), "key": key}))
                else:
                    print(key)
                    print(
                        f"key {row.id} ({row.name}, {row.role}): store it now, it is not shown "
                        "again",
                        file=sys.stderr,
                    )
            elif args.action == "list":
                rows = auth.list_keys(session=session)
                if args.json:
                    print(json.dumps([_key_dict(r) for r in rows]))
                for r in rows if not args.json else []:
                    state = f"revoked {r.revoked_at:%Y-%m-%d %H:%M}" if r.revoked_at else "active"
                    print(f"{r.id}  {r.role:<8} {state:<24} {r.name}")
            else:
                if not args.key:
                    raise InvalidRequestError("name the key to revoke: its id or its name")
                row = auth.revoke_key(session=session, key=args.key)
                print(json.dumps(_key_dict(row)) if args.json else f"revoked {row.id} ({row.name})")
    finally:
        engine.dispose()
    return 0


def _key_dict(row) -> dict:
    """A key's row for --json: never the key, which is not stored."""
    return {
        "id": row.id,
        "name": row.name,
        "role": row.role,
        "created_at": row.created_at.isoformat(),
        "revoked_at": row.revoked_at.isoformat() if row.revoked_at else None,
    }


def cmd_serve(args, settings: Settings) -> int:
    """Run the HTTP service (optionally with demo data)."""
    import uvicorn

    from app.auth import any_active_key
    from app.db import make_engine, session_factory, upgrade
    from app.logs import configure_logging
    from app.main import create_app

    updates = {k: v for k, v in (("host", args.host), ("port", args.port)) if v is not None}
    settings = settings.model_copy(update={**updates, "demo": args.demo or settings.demo})
    try:
        upgrade(settings.database_url)
        engine = make_engine(settings.database_url)
        with session_factory(engine)() as session:
            keys = any_active_key(session=session)
        engine.dispose()
    except Exception as exc:  # noqa: BLE001 - a bad URL, a missing driver, no server
        return _unavailable("the database", settings.database_url, exc)
    try:
        # Opened and let go before the service opens it: a bad store fails here, in one
        # line, not in a traceback from inside the server's start.
        _probe_store(settings)
    except Exception as exc:  # noqa: BLE001 - a bad URL, a locked folder, no server
        return _unavailable("the store", settings.store_url, exc)
    finally:
        gc.collect()  # an embedded store's folder lock goes with its last reference
    if not keys and not _loopback(settings.host) and not args.insecure:
        raise InvalidRequestError(
            f"refusing to listen on {settings.host}: no API key exists, so anyone who reaches "
            "it could change everything; make one with 'waitr keys create --role admin', or "
            "pass --insecure to listen there open anyway"
        )
    configure_logging(settings.log_level, settings.log_format)
    uvicorn.run(
        create_app(settings),
        host=settings.host,
        port=settings.port,
        log_level=settings.log_level.lower(),
        # Our RequestLog writes the one line per request, with its id and role.
        access_log=False,
        log_config=None,
    )
    return 0


def _probe_store(settings: Settings) -> None:
    """Open the configured store and ask it one question."""
    from app.kg.open_store import open_configured_store

    store = open_configured_store(settings)
    try:
        store.query("ASK {}")
    finally:
        store.close()


def _unavailable(what: str, url: str, exc: Exception) -> int:
    """One line on stderr naming the dependency (its password masked) and why; exit status 3."""
    from app.main import shown_url

    reason = getattr(exc, "message", None) or str(getattr(exc, "orig", None) or exc)
    reason = reason.strip().splitlines()[0] if reason.strip() else type(exc).__name__
    print(f"waitr serve: cannot use {what} at {shown_url(url)}: {reason}", file=sys.stderr)
    return 3


def _loopback(host: str) -> bool:
    """True for addresses only this machine can reach."""
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = argparse.ArgumentParser(prog="waitr", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("serve", help="run the HTTP API")
    p.add_argument("--demo", action="store_true", help="ingest a synthetic Gulf scenario if empty")
    p.add_argument("--host")
    p.add_argument("--port", type=int)
    p.add_argument(
        "--insecure", action="store_true", help="listen on a non-loopback address without auth"
    )
    p.set_defaults(func=cmd_serve)

    p = sub.add_parser("synth", help="write a synthetic HYCOM netCDF file")
    p.add_argument("out")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--frames", type=int, default=8, help="number of time steps")
    p.add_argument("--hours-per-frame", type=float, default=24.0)
    p.add_argument("--region", default="gulf", choices=["gulf"])
    p.add_argument("--start", help="time of the first step, ISO 8601 (UTC)")
    p.add_argument(
        "--flavour",
        default="GOMu0.04",
        choices=["GOMu0.04", "GOMl0.04", "GLBy0.08"],
        help="the HYCOM product whose file layout to write",
    )
    p.add_argument("--lat", nargs=2, type=float, metavar=("MIN", "MAX"), help="a box of the region")
    p.add_argument("--lon", nargs=2, type=float, metavar=("MIN", "MAX"), help="a box of the region")
    p.set_defaults(func=cmd_synth)

    p = sub.add_parser("ingest", help="ingest HYCOM netCDF into the knowledge graph")
    p.add_argument("source")
    p.add_argument("--dataset", help="data-set name (default: from the file name)")
    p.add_argument("--event-variable", help="water_temp, salinity, surf_el or current_speed")
    p.add_argument("--waypoints", type=int, help="number of PR/WPR waypoints (default 20)")
    p.add_argument(
        "--frame-hours", type=float, help="resample to frames this many hours apart (e.g. 24)"
    )
    p.add_argument(
        "--replace",
        action="store_true",
        help="ingest the data set afresh (by default a source continues a data set it extends)",
    )
    p.add_argument("--lat", nargs=2, type=float, metavar=("MIN", "MAX"), help="read a subset")
    p.add_argument("--lon", nargs=2, type=float, metavar=("MIN", "MAX"), help="read a subset")
    p.add_argument("--start", help="first time step to read, ISO 8601 (UTC)")
    p.add_argument("--end", help="last time step to read, ISO 8601 (UTC)")
    p.add_argument(
        "--max-download-mb", type=float, help="cap on an http(s) download (default 2048)"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_ingest)

    p = sub.add_parser("plan", help="plan routes for agents over the ingested data")
    p.add_argument("--agents", type=int, default=3, help="agents placed on the top waypoints")
    p.add_argument("--agents-file", help="JSON list of agents as POST /v1/plans takes them")
    p.add_argument("--planner", default="waitr", choices=["waitr", "greedy", "greedy-reachable"])
    p.add_argument("--dataset")
    p.add_argument("--horizon", type=int)
    p.add_argument("--no-reserve", action="store_true", help="plan without holding reservations")
    p.add_argument(
        "--target",
        default="waypoints",
        choices=["waypoints", "all"],
        help="events worth observing: near the top-K waypoints (default) or all",
    )
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_plan)

    p = sub.add_parser("evaluate", help="compare planners on a data set (the paper's protocol)")
    p.add_argument("source", help="HYCOM netCDF file, ingested into a store in memory")
    p.add_argument(
        "--planners", default="waitr,greedy,oracle", help="comma-separated; name@predictor"
    )
    p.add_argument("--agents", type=int, default=3, help="agents, started on the top waypoints")
    p.add_argument("--horizon", type=int, default=6)
    p.add_argument("--gamma", type=float, default=0.9)
    p.add_argument("--radius-km", type=float, default=55.6, help="observation radius")
    p.add_argument("--waypoints", type=int, default=20, help="number of PR/WPR waypoints (top-K)")
    p.add_argument(
        "--predictor", default="forecast", help="forecast, persistence, ted, blend, station, oracle"
    )
    p.add_argument("--oracle-time-limit", type=float, default=60.0, help="seconds for the MILP")
    p.add_argument(
        "--frame-hours",
        default="24",
        metavar="HOURS",
        help="resample the steps to frames this many hours apart (default 24), or 'native'",
    )
    p.add_argument(
        "--target",
        default="waypoints",
        choices=["waypoints", "all"],
        help="events worth observing: near the top-K waypoints (default) or all",
    )
    p.add_argument("--event-variable", help="water_temp, salinity, surf_el or current_speed")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="DIR", help="write one PNG per frame and ecr.png to DIR")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("sparql", help="run a SPARQL query (text, or @file)")
    p.add_argument("query")
    p.add_argument("--format", default="json", choices=["json", "csv", "tsv", "xml", "turtle"])
    p.set_defaults(func=cmd_sparql)

    p = sub.add_parser("keys", help="API keys: create, list, revoke")
    p.add_argument("action", choices=["create", "list", "revoke"])
    p.add_argument("key", nargs="?", help="revoke: the key's id or name")
    p.add_argument("--role", choices=["analyst", "planner", "admin"], help="create: the role")
    p.add_argument("--name", help="create: a name to know the key by (default: role-xxxxxx)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_keys)

    p = sub.add_parser("db", help="database maintenance")
    p.add_argument("action", choices=["upgrade"])
    p.set_defaults(func=cmd_db)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point: one clear line on stderr and exit status 2 for bad input."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args, get_settings())
    except WaitrError as exc:
        return _fail(args.command, exc.message)
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in e['loc']) or 'input'}: {e['msg']}" for e in exc.errors()
        )
        return _fail(args.command, f"invalid input: {problems}")
    except json.JSONDecodeError as exc:
        return _fail(args.command, f"not valid JSON: {exc}")
    except OSError as exc:
        return _fail(args.command, f"{exc.strerror or exc}: {exc.filename or ''}".rstrip(": "))
    except KeyboardInterrupt:
        return 130


def _fail(command: str, message: str) -> int:
    """One line on stderr, exit status 2."""
    print(f"waitr {command}: {' '.join(message.split())}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
