"""Graphs loaded ahead of a commit: committed whole, undone on failure, recovered after a kill."""

import subprocess
import sys

import pytest

from app.errors import QueryError, StoreError
from app.ingest.jobs import run_ingest
from app.ingest.state import link_committed_frames
from app.kg import queries
from app.kg.namespace import WAITR
from app.kg.staging import BulkStaging, Staging
from app.kg.store import EmbeddedStore
from tests.conftest import REPO
from tests.sources import noisy_continuation

G1 = "https://w3id.org/waitr/graph/test/one"
G2 = "https://w3id.org/waitr/graph/test/two"
G3 = "https://w3id.org/waitr/graph/test/three"


def _line(s: int, value: int) -> str:
    return f'<http://example.org/s{s}> <http://example.org/p> "{value}" .'


def _content(store: EmbeddedStore) -> set[str]:
    return {str(q) for q in store._store}


def _journals(store: EmbeddedStore) -> list[str]:
    return [g for g in store.graphs() if "/graph/journal/" in g]


@pytest.fixture
def disk_store(tmp_path):
    return EmbeddedStore(str(tmp_path / "kg"))


def test_both_embedded_stores_load_ahead(disk_store):
    with disk_store.staging("run") as staging:
        assert isinstance(staging, BulkStaging)
    with EmbeddedStore(None).staging("run") as staging:
        assert isinstance(staging, BulkStaging)


def test_a_journal_left_by_a_failed_rollback_is_undone_by_the_next_run(disk_store, monkeypatch):
    disk_store.replace_graphs({G3: [_line(3, 3)]})
    before = _content(disk_store)

    def broken(*args, **kwargs):
        raise StoreError("disk full")

    with pytest.raises(RuntimeError, match="the run failed"):
        with disk_store.staging("r1") as staging:
            staging.add(G1, [_line(1, 1)])
            staging.wait()
            monkeypatch.setattr("app.kg.staging.recover_journals", broken)
            raise RuntimeError("the run failed")  # its own error, not the rollback's, is seen
    monkeypatch.undo()
    assert _journals(disk_store) and G1 in disk_store.graphs()
    # The next run reuses G1's name and commits it: the old journal must not outlive that.
    with disk_store.staging("r2") as staging:
        assert not _journals(disk_store) and G1 not in disk_store.graphs()
        staging.commit({G1: [_line(9, 9)]})
    in_g1 = {q for q in _content(disk_store) if q.endswith(f"<{G1}>")}
    assert in_g1 == {f'<http://example.org/s9> <http://example.org/p> "9" <{G1}>'}
    assert not _journals(disk_store)
    assert {q for q in before if "versionInfo" not in q} <= _content(disk_store)


def test_a_createsgraph_triple_outside_a_journal_graph_drops_nothing(tmp_path):
    path = str(tmp_path / "kg")
    store = EmbeddedStore(path)
    store.replace_graphs(
        {G1: [f"<http://example.org/r> <{WAITR.createsGraph}> <{G2}> ."], G2: [_line(2, 2)]}
    )
    store.close()
    del store
    store = EmbeddedStore(path)
    assert store.recovered == [] and {G1, G2} <= set(store.graphs())


def test_a_commit_writes_loaded_and_committed_graphs_and_drops_the_journal(disk_store):
    disk_store.replace_graphs({G3: [_line(3, 3)]})
    version = disk_store.version()
    with disk_store.staging("r1") as staging:
        staging.add(G1, [_line(1, 1), _line(2, 2)])
        staging.add(G2, [_line(2, 2)])
        staging.wait()
        # Loaded and named in the journal, but not committed yet.
        assert {G1, G2} <= set(disk_store.graphs())
        assert len(_journals(disk_store)) == 1
        staging.commit({G3: [_line(4, 4)]})
    assert set(disk_store.graphs()) == {G1, G2, G3, disk_store.meta_graph}
    assert len(disk_store) == 5  # 2 + 1 + the rewritten G3 + the version
    assert disk_store.version() > version


def test_a_failure_before_the_commit_drops_what_was_loaded(disk_store):
    disk_store.replace_graphs({G3: [_line(3, 3)]})
    before = _content(disk_store)
    with pytest.raises(RuntimeError), disk_store.staging("r1") as staging:
        staging.add(G1, [_line(1, 1)])
        staging.add(G2, [_line(2, 2)])
        raise RuntimeError("the run failed")
    assert _content(disk_store) == before


def test_a_failed_commit_drops_what_was_loaded(disk_store):
    disk_store.replace_graphs({G3: [_line(3, 3)]})
    before = _content(disk_store)
    with pytest.raises(QueryError), disk_store.staging("r1") as staging:
        staging.add(G1, [_line(1, 1)])
        staging.commit({G3: ["<not a line"]})
    assert _content(disk_store) == before


def test_a_bad_line_in_a_loaded_graph_fails_the_run_and_leaves_nothing(disk_store):
    disk_store.replace_graphs({G3: [_line(3, 3)]})
    before = _content(disk_store)
    with pytest.raises(StoreError, match="loading graph"), disk_store.staging("r1") as staging:
        staging.add(G1, [_line(1, 1)])
        staging.add(G2, ['<http://example.org/s> <http://example.org/p> "open'])
        staging.commit({})
    assert _content(disk_store) == before


KILLED_MID_RUN = r"""
import os, signal, sys
sys.path.insert(0, {repo!r})
from app.kg.store import EmbeddedStore
store = EmbeddedStore(sys.argv[1])
staging = store.staging("killed")
staging.add({g1!r}, [{l1!r}])
staging.add({g2!r}, [{l2!r}])
staging.wait()
os.kill(os.getpid(), signal.SIGKILL)
"""


@pytest.mark.process
def test_a_run_killed_before_its_commit_is_undone_when_the_store_next_opens(tmp_path):
    path = str(tmp_path / "kg")
    store = EmbeddedStore(path)
    store.replace_graphs({G3: [_line(3, 3)]})
    before = _content(store)
    store.close()
    del store
    code = KILLED_MID_RUN.format(repo=str(REPO), g1=G1, g2=G2, l1=_line(1, 1), l2=_line(2, 2))
    done = subprocess.run([sys.executable, "-c", code, path], check=False)
    assert done.returncode == -9
    # What the killed run left: its graphs and its journal (a read-only open changes nothing).
    left = EmbeddedStore(path, read_only=True)
    assert {G1, G2} <= set(left.graphs()) and _journals(left)
    del left
    store = EmbeddedStore(path)
    assert store.recovered == [store.base_iri + "graph/journal/killed"]
    assert _content(store) == before
    # The next open has nothing to undo.
    store.close()
    del store
    assert EmbeddedStore(path).recovered == []


def test_frames_loaded_ahead_stay_out_of_the_listings_until_the_commit(
    tmp_path, small_synth, monkeypatch
):
    store = EmbeddedStore(str(tmp_path / "kg"))
    seen = {}
    commit = BulkStaging.commit

    def look_then_commit(self, graphs, **kwargs):
        self.wait()
        # Every frame graph is loaded by now; the commit has not run.
        seen["graphs"] = [g for g in store.graphs() if "/graph/frame/small/" in g]
        seen["datasets"] = store.select(queries.DATASETS)
        seen["frames"] = store.select(queries.frames(store.base_iri + "id/dataset/small"))
        return commit(self, graphs, **kwargs)

    monkeypatch.setattr(BulkStaging, "commit", look_then_commit)
    report = run_ingest(store, small_synth, dataset="small")
    assert len(seen["graphs"]) == report.counts["frames"] == 6
    assert seen["datasets"] == [] and seen["frames"] == []
    listed = store.select(queries.DATASETS)
    assert [int(r["frames"]) for r in listed] == [6]
    assert not _journals(store)


def test_the_state_lists_every_committed_frame(tmp_path, small_synth):
    store = EmbeddedStore(str(tmp_path / "kg"))
    run_ingest(store, small_synth, dataset="small")
    rows = store.select(
        f"SELECT ?f WHERE {{ GRAPH <{store.base_iri}graph/state/small> "
        f"{{ ?d <{WAITR.hasFrame}> ?f }} }}"
    )
    # The frames as their own graphs describe them, found without the links.
    described = store.select(
        f"SELECT ?f WHERE {{ GRAPH ?g {{ ?f a <{WAITR.TimeFrame}> }} "
        f'FILTER(STRSTARTS(STR(?g), "{store.base_iri}graph/frame/small/")) }}'
    )
    assert sorted(str(r["f"]) for r in rows) == sorted(str(r["f"]) for r in described)
    assert len(rows) == 6


def test_gathering_writes_nothing_until_the_commit():
    store = EmbeddedStore(None)
    staging = Staging(store)
    staging.add(G1, [_line(1, 1)])
    assert store.graphs() == []
    staging.commit({G2: [_line(2, 2)]})
    assert set(store.graphs()) == {G1, G2, store.meta_graph}


def test_a_data_set_from_before_the_frame_links_gets_them(tmp_path, small_synth):
    store = EmbeddedStore(str(tmp_path / "kg"))
    run_ingest(store, small_synth, dataset="small")
    # What an earlier version wrote: a state without waitr:hasFrame.
    store.update(f"DELETE WHERE {{ GRAPH ?g {{ ?d <{WAITR.hasFrame}> ?f }} }}")
    assert store.select(queries.DATASETS) == []
    assert link_committed_frames(store) == 1
    assert [int(r["frames"]) for r in store.select(queries.DATASETS)] == [6]
    assert link_committed_frames(store) == 0


def test_a_data_set_whose_frame_graphs_named_themselves_gets_its_links(tmp_path, small_synth):
    store = EmbeddedStore(str(tmp_path / "kg"))
    run_ingest(store, small_synth, dataset="small")
    frames = store.select(queries.frames(f"{store.base_iri}id/dataset/small"))
    # What an earlier version wrote: each frame graph links its frame to itself, the state
    # does not.
    store.update(f"DELETE WHERE {{ GRAPH ?g {{ ?f <{WAITR.frameGraph}> ?fg }} }}")
    store.update(
        f"INSERT {{ GRAPH ?g {{ ?f <{WAITR.frameGraph}> ?g }} }} "
        f"WHERE {{ GRAPH ?g {{ ?f a <{WAITR.TimeFrame}> }} }}"
    )
    assert store.select(queries.DATASETS) == []
    assert link_committed_frames(store) == 1
    assert store.select(queries.frames(f"{store.base_iri}id/dataset/small")) == frames
    links = store.select(f"SELECT ?g WHERE {{ GRAPH ?g {{ ?f <{WAITR.frameGraph}> ?fg }} }}")
    assert {r["g"] for r in links} == {f"{store.base_iri}graph/state/small"}
    assert len(links) == 6
    assert link_committed_frames(store) == 0


def test_graphs_a_commit_retired_are_dropped_when_the_store_opens(tmp_path):
    path = str(tmp_path / "kg")
    store = EmbeddedStore(path)
    store.replace_graphs({G1: [_line(1, 1)], G2: [_line(2, 2)]})
    # What a run killed after its commit leaves: the journal naming the graphs it retired.
    journal = f"{store.base_iri}graph/journal/killed"
    run = f"{store.base_iri}id/ingest/killed"
    store.replace_graphs({journal: [f"<{run}> <{WAITR.retiresGraph}> <{G1}> ."]})
    del store
    reopened = EmbeddedStore(path)
    assert reopened.recovered == [journal]
    assert G1 not in reopened.graphs() and G2 in reopened.graphs()
    assert _journals(reopened) == []


@pytest.mark.slow
def test_a_continuation_loads_rewritten_frames_ahead_and_switches_them_at_commit(
    tmp_path, small_synth
):
    store = EmbeddedStore(str(tmp_path / "kg"))
    run_ingest(store, small_synth, dataset="small")
    dataset = f"{store.base_iri}id/dataset/small"
    before = {r["frame"]: r["graph"] for r in store.select(queries.frames(dataset))}
    source = noisy_continuation(small_synth, tmp_path / "continued.nc")
    report = run_ingest(store, str(source), dataset="small")
    after = {r["frame"]: r["graph"] for r in store.select(queries.frames(dataset))}
    assert report.replaced and len(after) == len(before) + 1
    for frame, graph in before.items():
        stamp = frame.rsplit("/", 1)[1]
        if stamp in report.replaced:
            # Under a name of the run, the graph of the frame before it gone.
            assert after[frame].startswith(graph + "/") and graph not in store.graphs()
        else:
            assert after[frame] == graph
    # A second rewrite of the same frames moves them back to their first names.
    again = noisy_continuation(source, tmp_path / "again.nc", first_changed=3)
    report = run_ingest(store, str(again), dataset="small")
    latest = {r["frame"]: r["graph"] for r in store.select(queries.frames(dataset))}
    for frame in latest:
        stamp = frame.rsplit("/", 1)[1]
        if stamp in report.replaced and stamp in before:
            assert latest[frame] == before[frame]
    frame_graphs = {g for g in store.graphs() if "/graph/frame/" in g}
    assert frame_graphs == set(latest.values())
    assert _journals(store) == []
