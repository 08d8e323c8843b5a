"""Schemathesis against a live `waitr serve`: shared by tests/api/test_fuzz.py and bench/fuzz.sh.

    python -m tests.fuzz_support [--max-examples N] [--seed S] [--workdir DIR] [--database URL]

The service runs as a child process on a copy of a store holding a small synthetic data set,
with one API key per role; schemathesis (its command line, as a child process too) fuzzes every
operation of /openapi.json once per caller: each role, and no key at all. Each run's NDJSON
report gives the requests sent and the checks that failed. Run as a script it prints one JSON
line per caller and a "total" line.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from tests.harness import WaitrServe

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
ROLES = ("analyst", "planner", "admin")
# Every caller the fuzzer plays: each role, then a stranger with no key (401s).
CALLERS: tuple[str | None, ...] = (*ROLES, None)

# The eastern Gulf box of tests/conftest.py: the Loop Current, a few thousand nodes.
SYNTH_BOX = {"lat_range": (23.0, 28.0), "lon_range": (-90.0, -84.0)}

# Checks left out of `--checks all`, and why each is unsound for this API.
EXCLUDED_CHECKS = {
    # "A request the schema allows must get a 2xx": many refusals depend on the data, not
    # on the request's shape, and no schema can say them: a position on land or outside the
    # data set (422), a frame or horizon the data set does not have (422), a horizon or
    # fleet over the configured WAITR_MAX_* (422), a Graph Store request naming neither or
    # both of ?graph and ?default (400: OpenAPI cannot say "exactly one of two parameters"),
    # a SPARQL text that does not parse (400). Every such refusal is still checked: its
    # status must be documented and its body must be the schema's error body.
    "positive_data_acceptance": "refusals that depend on the data, not the request's shape",
    # "A deleted resource must then be 404": DELETE /v1/plans/{id} and DELETE
    # /v1/reservations/{id} release holds, and the plan or hold stays readable with status
    # "released" (README: GET shows holds as they stand now, released ones too), so that a
    # mission's history is kept. Idempotent deletes (204 again) are what the API promises.
    "use_after_free": "a released plan or hold stays readable, as released",
}

# Where a generated ingest `source` could lead: a proxy on a closed loopback port, so that
# an http(s) or OPeNDAP source fails at once instead of reaching the network.
NO_NETWORK = "http://127.0.0.1:9"


@dataclass
class FuzzRun:
    """What one schemathesis run against the service found."""

    caller: str  # a role, or "anonymous"
    requests: int = 0
    failures: Counter = field(default_factory=Counter)  # check name -> failed test cases
    statuses: Counter = field(default_factory=Counter)  # HTTP status -> responses
    seconds: float = 0.0
    exit_code: int = 0
    output: str = ""  # schemathesis' own report, for assertion messages

    def line(self) -> dict:
        """The run as one JSON line of bench/fuzz.sh."""
        return {
            "kind": "fuzz",
            "caller": self.caller,
            "requests": self.requests,
            "failures": dict(self.failures),
            "statuses": {str(k): v for k, v in sorted(self.statuses.items())},
            "seconds": round(self.seconds, 2),
            "exit_code": self.exit_code,
        }


def synthetic_store(folder: Path) -> Path:
    """An on-disk store with the synthetic data set 'small' ingested by `waitr ingest`."""
    from app.ingest.synth import write_synthetic

    folder.mkdir(parents=True, exist_ok=True)
    source = write_synthetic(
        folder / "small.nc", seed=3, frames=6, hours_per_frame=24.0, **SYNTH_BOX
    )
    store = folder / "kg"
    env = {
        **os.environ,
        "WAITR_STORE_URL": f"oxigraph:{store}",
        "WAITR_DATABASE_URL": f"sqlite:///{folder / 'ingest.db'}",
    }
    done = subprocess.run(
        [str(BIN / "waitr"), "ingest", str(source), "--dataset", "small"],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        raise RuntimeError(f"waitr ingest failed:\n{done.stderr[-3000:]}")
    return store


def create_keys(database_url: str) -> dict[str, str]:
    """One API key per role in a migrated database: role -> key."""
    from app.auth import create_key
    from app.db import make_engine, session_factory, upgrade

    upgrade(database_url)
    engine = make_engine(database_url)
    try:
        with session_factory(engine)() as session:
            return {
                role: create_key(session=session, role=role, name=f"fuzz-{role}")[1]
                for role in ROLES
            }
    finally:
        engine.dispose()


def server_env(store_url: str, database_url: str, folder: Path) -> dict[str, str]:
    """The service's environment: none of the caller's WAITR_* settings, cheap plans."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("WAITR_")}
    proxies = {name: NO_NETWORK for name in ("HTTP_PROXY", "HTTPS_PROXY", "ALL_PROXY")}
    return {
        **env,
        **proxies,
        **{name.lower(): value for name, value in proxies.items()},
        "NO_PROXY": "",
        "no_proxy": "",
        "WAITR_STORE_URL": store_url,
        "WAITR_DATABASE_URL": database_url,
        "WAITR_INGEST_UPLOAD_DIR": str(folder / "uploads"),
        "WAITR_DEMO_DIR": str(folder / "demo"),
        # Fuzzed plans stay cheap: few agents, short horizons, a short MILP.
        # Generated sources are only ever paths: the service refuses URLs (and the proxy
        # above catches anything that slips past).
        "WAITR_INGEST_ALLOW_URLS": "false",
        "WAITR_MAX_AGENTS": "5",
        "WAITR_MAX_HORIZON": "6",
        "WAITR_ORACLE_TIME_LIMIT_S": "2",
        "WAITR_ACCESS_LOG": "false",
        "WAITR_LOG_LEVEL": "WARNING",
    }


@contextmanager
def serving(store: Path, database_url: str, folder: Path) -> Iterator[str]:
    """`waitr serve` on a copy of store: its base URL while it runs, its log in folder."""
    folder.mkdir(parents=True, exist_ok=True)
    copy = folder / "kg"
    shutil.copytree(store, copy)
    # The service's working folder is empty, so that a generated relative path or glob
    # given as an ingest source finds nothing to read.
    workdir = folder / "cwd"
    workdir.mkdir()
    env = server_env(f"oxigraph:{copy}", database_url, folder)
    log = folder / "server.log"
    with WaitrServe(env, log, cwd=workdir, ready_path="/readyz", timeout_s=120) as server:
        yield server.url


def fuzz(
    url: str,
    key: str | None,
    *,
    caller: str,
    max_examples: int,
    seed: int,
    report_dir: Path,
    max_time_s: float | None = None,
) -> FuzzRun:
    """One schemathesis run over every operation of the service's schema, as one caller."""
    report_dir.mkdir(parents=True, exist_ok=True)
    report = report_dir / f"{caller}.ndjson"
    args = [
        str(BIN / "schemathesis"),
        "run",
        f"{url}/openapi.json",
        "--checks",
        "all",
        "--exclude-checks",
        ",".join(EXCLUDED_CHECKS),
        "--seed",
        str(seed),
        "--max-examples",
        str(max_examples),
        # One worker: the server has the other core; and a fixed order of requests.
        "--workers",
        "1",
        # No examples remembered between runs (.hypothesis): the seed alone decides.
        "--generation-database",
        "none",
        "--request-timeout",
        "120",
        "--report",
        "ndjson",
        "--report-ndjson-path",
        str(report),
        "--no-color",
    ]
    if key is not None:
        args += ["--header", f"Authorization: Bearer {key}"]
    if max_time_s is not None:
        args += ["--max-time", str(max_time_s)]
    started = time.perf_counter()
    done = subprocess.run(
        args, cwd=report_dir, capture_output=True, text=True, stdin=subprocess.DEVNULL
    )
    run = FuzzRun(
        caller=caller,
        seconds=time.perf_counter() - started,
        exit_code=done.returncode,
        output=done.stdout + done.stderr,
    )
    if report.exists():
        _count(report, run)
    return run


def _count(report: Path, run: FuzzRun) -> None:
    """Add up the requests, statuses and failed checks of an NDJSON report."""
    for line in report.read_text().splitlines():
        event = json.loads(line)
        finished = event.get("ScenarioFinished")
        if finished is None:
            continue
        recorder = finished["recorder"]
        for interaction in recorder.get("interactions", {}).values():
            run.requests += 1
            response = interaction.get("response")
            run.statuses[response["status_code"] if response else "no response"] += 1
        for checks in recorder.get("checks", {}).values():
            for check in checks:
                if check["status"] == "failure":
                    run.failures[check["name"]] += 1


def fuzz_service(
    store: Path,
    database_url: str,
    folder: Path,
    *,
    max_examples: int,
    seed: int,
    callers: tuple[str | None, ...] = CALLERS,
) -> list[FuzzRun]:
    """Start the service with a key per role and fuzz it once per caller, in turn."""
    keys = create_keys(database_url)
    runs = []
    with serving(store, database_url, folder / "server") as url:
        for role in callers:
            name = role or "anonymous"
            key = keys[role] if role else None
            run = fuzz(
                url,
                key,
                caller=name,
                max_examples=max_examples,
                seed=seed,
                report_dir=folder / "reports",
            )
            runs.append(run)
    return runs


def server_log(folder: Path) -> str:
    """The log of the service fuzz_service(folder=folder) started."""
    return (folder / "server" / "server.log").read_text(errors="replace")


def main(argv: list[str] | None = None) -> int:
    """bench/fuzz.sh: a long run, as JSON lines; exit 1 if any check failed."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-examples", type=int, default=500, help="per operation and phase")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--workdir", type=Path, help="keep the store, logs and reports here")
    parser.add_argument(
        "--database", help="database URL (default: a SQLite file in the work folder)"
    )
    args = parser.parse_args(argv)
    folder = args.workdir or Path(tempfile.mkdtemp(prefix="waitr-fuzz-"))
    folder.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    store = synthetic_store(folder / "data")
    database = args.database or f"sqlite:///{folder / 'waitr.db'}"
    print(json.dumps({"kind": "setup", "seconds": round(time.perf_counter() - started, 2)}))
    runs = fuzz_service(
        store, database, folder / "run", max_examples=args.max_examples, seed=args.seed
    )
    failures: Counter = Counter()
    for run in runs:
        print(json.dumps(run.line()), flush=True)
        failures.update(run.failures)
        if run.failures or run.exit_code != 0:
            print(run.output[-20000:], file=sys.stderr)
    # An exception no handler expected, even one the client never saw (a background job's).
    tracebacks = server_log(folder / "run").count("Traceback")
    total = {
        "kind": "total",
        "requests": sum(r.requests for r in runs),
        "failures": dict(failures),
        "server_tracebacks": tracebacks,
        "seconds": round(time.perf_counter() - started, 2),
        "max_examples": args.max_examples,
        "seed": args.seed,
        "workdir": str(folder),
    }
    print(json.dumps(total), flush=True)
    return 1 if failures or tracebacks or any(r.exit_code != 0 for r in runs) else 0


if __name__ == "__main__":
    sys.exit(main())
