"""SPARQL update deadlines on the demo: `python bench/bench_update_deadline.py`.

`waitr serve --demo` (the embedded store and SQLite) answers, in one run:
- the issue's heavy update (a three-way product of the ontology) sent with timeout=3, several
  times: when the 503 comes, and the latency of plans made meanwhile against plans made before
  (the peer);
- updates with patterns that end in time, which are rehearsed on a copy of the store before
  they run on it: each against INSERT DATA of the same triples, which is not rehearsed (the
  peer), for a few sizes;
- Graph Store PUTs around the size above which a document is rehearsed.
One JSON line per measurement.
"""

import argparse
import json
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parent))

from demo_server import demo_server, top_agents  # noqa: E402

HEAVY = (
    "INSERT { GRAPH <urn:tmp> { ?a <urn:p> ?c } } WHERE { "
    "GRAPH <https://w3id.org/waitr/graph/tbox> { ?a ?b ?c . ?d ?e ?f . ?g ?h ?i } "
    'FILTER(STR(?a) = CONCAT(STR(?g), STR(?d), "x")) }'
)
PREFIX = "PREFIX waitr: <https://w3id.org/waitr/ont#> "


def plan_ms(http: httpx.Client, url: str, agents: list[dict]) -> float:
    """One plan made and released: the plan's latency in ms."""
    started = time.perf_counter()
    made = http.post(url + "/v1/plans", json={"agents": agents, "horizon": 6})
    seconds = time.perf_counter() - started
    assert made.status_code == 201, made.text
    http.delete(f"{url}/v1/plans/{made.json()['id']}")
    return seconds * 1000


def timed_update(http: httpx.Client, url: str, text: str, timeout: str | None = None):
    """(status, seconds) of one update."""
    data = {"update": text} | ({"timeout": timeout} if timeout else {})
    started = time.perf_counter()
    answer = http.post(url + "/sparql", data=data)
    return answer.status_code, time.perf_counter() - started


def heavy_rounds(http, url, agents, rounds: int) -> None:
    before = [plan_ms(http, url, agents) for _ in range(10)]
    for n in range(rounds):
        result: dict = {}

        def heavy(into: dict) -> None:
            with httpx.Client(timeout=120) as other:
                into["answer"] = timed_update(other, url, HEAVY, "3")

        thread = threading.Thread(target=heavy, args=(result,))
        thread.start()
        meanwhile = []
        while thread.is_alive():
            meanwhile.append(plan_ms(http, url, agents))
        thread.join()
        status, seconds = result["answer"]
        started = time.perf_counter()
        status_after, _ = timed_update(
            http, url, "INSERT DATA { GRAPH <urn:n> { <urn:a> <urn:b> 1 } }"
        )
        next_write_ms = (time.perf_counter() - started) * 1000
        # The write moved the graph version: the next plan builds its context afresh.
        cold_ms = plan_ms(http, url, agents)
        print(
            json.dumps(
                {
                    "bench": "update_deadline",
                    "case": "heavy update, timeout=3",
                    "round": n,
                    "status": status,
                    "answered_s": round(seconds, 3),
                    "next_write_status": status_after,
                    "next_write_ms": round(next_write_ms, 1),
                    "cold_plan_ms_after_write": round(cold_ms, 1),
                    "plans_meanwhile": len(meanwhile),
                    "plan_p50_ms_meanwhile": round(statistics.median(meanwhile), 1),
                    "plan_max_ms_meanwhile": round(max(meanwhile), 1),
                    "plan_p50_ms_before": round(statistics.median(before), 1),
                    "ratio_to_peer": round(
                        statistics.median(meanwhile) / statistics.median(before), 2
                    ),
                }
            )
        )


def pattern_rounds(http, url, limits: list[int]) -> None:
    for limit in limits:
        where = (
            f"INSERT {{ GRAPH <urn:w{limit}> {{ ?s <urn:seen> ?o }} }} WHERE {{ "
            "{ SELECT ?s ?o WHERE { GRAPH ?g { ?s waitr:eventDensity ?o } } "
            f"LIMIT {limit} }} }}"
        )
        status, rehearsed = timed_update(http, url, PREFIX + where, "30")
        assert status == 204, status
        rows = http.get(
            url + "/sparql",
            params={"query": f"SELECT ?s ?o WHERE {{ GRAPH <urn:w{limit}> {{ ?s ?p ?o }} }}"},
            headers={"accept": "text/tab-separated-values"},
        ).text.splitlines()[1:]
        triples = " ".join(
            f"{line.split(chr(9))[0]} <urn:seen> {line.split(chr(9))[1]} ." for line in rows
        )
        status, direct = timed_update(
            http, url, f"INSERT DATA {{ GRAPH <urn:d{limit}> {{ {triples} }} }}"
        )
        assert status == 204, status
        print(
            json.dumps(
                {
                    "bench": "update_deadline",
                    "case": "update with patterns, rehearsed",
                    "triples": len(rows),
                    "rehearsed_ms": round(rehearsed * 1000, 1),
                    "insert_data_ms": round(direct * 1000, 1),
                    "ratio_to_peer": round(rehearsed / direct, 2),
                }
            )
        )


def graph_store_rounds(http, url, sizes: list[int]) -> None:
    for size in sizes:
        body = "".join(f'<urn:s{i}> <urn:p> "{i}" .\n' for i in range(size))
        started = time.perf_counter()
        answer = http.put(
            url + "/graph-store",
            params={"graph": f"urn:put{size}"},
            content=body.encode(),
            headers={"content-type": "application/n-triples"},
        )
        print(
            json.dumps(
                {
                    "bench": "update_deadline",
                    "case": "graph store PUT",
                    "triples": size,
                    "status": answer.status_code,
                    "ms": round((time.perf_counter() - started) * 1000, 1),
                }
            )
        )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="waitr-update-deadline-") as tmp:
        with demo_server(Path(tmp)) as url, httpx.Client(timeout=300) as http:
            agents = top_agents(url)
            heavy_rounds(http, url, agents, args.rounds)
            # INSERT DATA of more would pass the endpoint's text limit (100,000 characters).
            pattern_rounds(http, url, [10, 100, 500])
            graph_store_rounds(http, url, [10_000, 20_000, 21_000, 100_000])


if __name__ == "__main__":
    main()
