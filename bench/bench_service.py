"""What one replica costs: `python bench/bench_service.py [--peer REV] [--plans N]`.

For this tree and a peer (a commit of this repository, checked out in a temporary worktree and
run from there with the same interpreter and libraries), one JSON line each of:
- import_app_main_s: `import app.main` in a fresh interpreter (the median of three);
- ready_s: `waitr serve` on a store that already holds the demo, from start to /readyz;
- rss_idle_mb: the main process's RSS once ready (with rss_idle_anon_mb and rss_idle_file_mb,
  its anonymous and file-backed parts), and sparql_workers_rss_mb, the SPARQL worker
  processes' (its children), apart;
- first_plan_s and first_comparison_s: the first POST /v1/plans (3 agents, horizon 6) and the
  first GET /v1/comparison after start;
- rss_after_first_plan_mb, rss_after_comparison_mb, rss_after_optimum_mb and
  rss_after_plans_mb: the main process after the first plan, after the first comparison, once
  that comparison's optimum (solved in the background, optimum_s) is there, and after N more
  plans, each released again;
- commit_to_new_version_plan_s: while an ingest job (the demo's file again) runs and a client
  keeps planning, how long from the job's commit until a plan is made on the new graph
  version (and success_to_..., from the job's success), with the plans made between on the
  old version, the slowest plan while the job ran and the new version's preparation time;
  rss_after_ingest_mb, the main process once that preparation has ended.
The demo is ingested once for each tree by its own service (the formats may differ), then the
service is started again on it: a replica normally starts on a store that is already there.
A last line gives our figures' ratios to the peer's.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from bench.demo_server import top_agents  # noqa: E402
from tests.harness import WaitrServe  # noqa: E402

IMPORT = "import time; t = time.perf_counter(); import app.main; print(time.perf_counter() - t)"


def rss_mb(pid: int, field: str = "VmRSS") -> float:
    """A process's resident set (or its RssAnon or RssFile part), MB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(f"{field}:"):
            return int(line.split()[1]) / 1024
    return 0.0


def children(pid: int) -> list[int]:
    """The processes whose parent is pid."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


def import_seconds(tree: Path) -> float:
    """The median of three fresh `import app.main` in tree."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    times = [
        float(
            subprocess.run(
                [sys.executable, "-c", IMPORT], cwd=tree, env=env, capture_output=True, text=True
            ).stdout
        )
        for _ in range(3)
    ]
    return statistics.median(times)


def measure(tree: Path, root: Path, plans: int) -> dict:
    """The figures of one tree (see the module docstring)."""
    env = {
        **os.environ,
        "PYTHONPATH": str(tree),
        "WAITR_STORE_URL": f"oxigraph:{root / 'kg'}",
        "WAITR_DATABASE_URL": f"sqlite:///{root / 'waitr.db'}",
        "WAITR_DEMO_DIR": str(root / "demo"),
        "WAITR_INGEST_UPLOAD_DIR": str(root / "uploads"),
        "WAITR_ACCESS_LOG": "false",
        "WAITR_ORACLE_TIME_LIMIT_S": "5",
    }
    log = root / "server.log"
    serve = WaitrServe(env, log, args=("--demo",), cwd=tree, ready_path="/readyz", timeout_s=900)
    with serve:
        pass  # the demo ingested into the store
    figures = {"import_app_main_s": round(import_seconds(tree), 3)}
    began = time.perf_counter()
    with serve as server:
        figures["ready_s"] = round(time.perf_counter() - began, 2)
        pid = server.process.pid
        time.sleep(2)  # idle: whatever start-up work runs in the background has settled
        figures["rss_idle_mb"] = round(rss_mb(pid), 1)
        # Anonymous memory is what the replica holds; file pages (libraries, the store's
        # mapped files) the kernel can drop and share.
        figures["rss_idle_anon_mb"] = round(rss_mb(pid, "RssAnon"), 1)
        figures["rss_idle_file_mb"] = round(rss_mb(pid, "RssFile"), 1)
        figures["sparql_workers_rss_mb"] = [round(rss_mb(c), 1) for c in children(pid)]
        agents = top_agents(server.url)
        with httpx.Client(base_url=server.url, timeout=300) as http:
            began = time.perf_counter()
            first = http.post("/v1/plans", json={"agents": agents, "horizon": 6})
            figures["first_plan_s"] = round(time.perf_counter() - began, 3)
            assert first.status_code == 201, first.text
            http.delete(f"/v1/plans/{first.json()['id']}")
            figures["rss_after_first_plan_mb"] = round(rss_mb(pid), 1)
            began = time.perf_counter()
            compared = http.get("/v1/comparison", params={"agents": 3, "horizon": 6})
            figures["first_comparison_s"] = round(time.perf_counter() - began, 3)
            assert compared.status_code == 200, compared.text
            figures["rss_after_comparison_mb"] = round(rss_mb(pid), 1)
            # The optimum is solved in the background: ask until it is there.
            began = time.perf_counter()
            while compared.json()["optimum"].get("status") == "pending":
                time.sleep(0.5)
                compared = http.get("/v1/comparison", params={"agents": 3, "horizon": 6})
            figures["optimum_s"] = round(time.perf_counter() - began, 2)
            time.sleep(1)  # the solver thread trims the heap once it has stored the result
            figures["rss_after_optimum_mb"] = round(rss_mb(pid), 1)
            for _ in range(plans):
                r = http.post("/v1/plans", json={"agents": agents, "horizon": 6})
                assert r.status_code == 201, r.text
                http.delete(f"/v1/plans/{r.json()['id']}")
        figures["rss_after_plans_mb"] = round(rss_mb(pid), 1)
        figures["plans_after_start"] = plans
        figures.update(after_an_ingest(server.url, root / "demo" / "gulf-demo.nc", agents))
        time.sleep(2)  # the new version's preparation has ended: what it holds now
        figures["rss_after_ingest_mb"] = round(rss_mb(pid), 1)
    return figures


def after_an_ingest(url: str, source: Path, agents: list[dict]) -> dict:
    """Ingest the demo's file again (a new graph version) while a client keeps planning (and
    releasing each plan): from the commit (the first /readyz naming a newer graph version) to
    the first plan made on the new version, the plans made between on the old one, the
    slowest plan while the job ran, and the new version's preparation time."""
    plans: list[tuple[float, str, float]] = []  # (answered at, its kg_version, its seconds)
    done = threading.Event()

    def keep_planning() -> None:
        with httpx.Client(base_url=url, timeout=300) as client:
            while not done.is_set():
                began = time.perf_counter()
                r = client.post("/v1/plans", json={"agents": agents, "horizon": 6})
                answered = time.perf_counter()
                assert r.status_code == 201, r.text
                client.delete(f"/v1/plans/{r.json()['id']}")
                plans.append((answered, str(r.json()["kg_version"]), answered - began))

    with httpx.Client(base_url=url, timeout=300) as http:
        old = http.get("/readyz").json()["kg_version"]
        planner = threading.Thread(target=keep_planning)
        planner.start()
        job = http.post(
            "/v1/ingest", json={"source": str(source), "dataset": "gulf-demo", "replace": True}
        )
        assert job.status_code == 202, job.text
        committed = None
        while True:
            state = http.get(f"/v1/ingest/{job.json()['id']}").json()
            if committed is None and http.get("/readyz").json()["kg_version"] != old:
                committed = time.perf_counter()
            if state["status"] in ("succeeded", "failed"):
                break
            time.sleep(0.05)
        assert state["status"] == "succeeded", state
        succeeded = time.perf_counter()
        new = http.get("/readyz").json()["kg_version"]
        while planner.is_alive() and not any(version == new for _, version, _ in plans):
            time.sleep(0.05)
        done.set()
        planner.join()
        assert any(version == new for _, version, _ in plans), "the planning client failed"
        if committed is None:
            committed = succeeded  # the commit was not seen before the job's end
        # With WAITR_WARM_INPUTS=false the warm-up never starts: nothing to wait for.
        while (inputs := http.get("/readyz").json()["planner_inputs"])["state"] != "starting":
            if str(inputs["kg_version"]) == new:
                break
            time.sleep(0.1)
    first_new = min(at for at, version, _ in plans if version == new)
    return {
        "commit_to_new_version_plan_s": round(first_new - committed, 2),
        "success_to_new_version_plan_s": round(max(0.0, first_new - succeeded), 2),
        "plans_on_the_old_version_after_commit": sum(
            committed < at < first_new and version == old for at, version, _ in plans
        ),
        "plans_during_ingest": sum(at <= succeeded for at, _, _ in plans),
        "slowest_plan_during_ingest_s": round(max(s for at, _, s in plans if at <= succeeded), 3),
        "prepare_s": inputs["seconds"],
    }


def main() -> None:
    """Measure this tree and the peer in one run; print JSON lines."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--peer", default="HEAD", help="the commit to compare with")
    parser.add_argument("--plans", type=int, default=100)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-service-") as tmp:
        tmp = Path(tmp)
        peer_tree = tmp / "peer-tree"
        subprocess.run(
            ["git", "worktree", "add", "--detach", str(peer_tree), args.peer],
            cwd=REPO,
            check=True,
            capture_output=True,
        )
        try:
            rows = {}
            for name, tree in (("peer", peer_tree), ("ours", REPO)):
                (tmp / name).mkdir()
                rows[name] = measure(tree, tmp / name, args.plans)
                print(json.dumps({"tree": name, "peer_rev": args.peer, **rows[name]}), flush=True)
        finally:
            subprocess.run(
                ["git", "worktree", "remove", "--force", str(peer_tree)], cwd=REPO, check=False
            )
    ours, peer = rows["ours"], rows["peer"]
    ratios = {
        k: round(ours[k] / peer[k], 3)
        for k in ours
        if isinstance(ours[k], float) and isinstance(peer.get(k), float) and peer[k]
    }
    print(json.dumps({"ratio_ours_to_peer": ratios}), flush=True)


if __name__ == "__main__":
    main()
