"""SPARQL updates with a deadline on the embedded store: rehearsed where they can be stopped.

Oxigraph's Python API cannot stop an update once it runs, and an update with patterns can run
for hours. So an update with a WHERE first runs in a process of its own on a writable copy of
the store (a RocksDB checkpoint: hard links, cheap), which is killed at the deadline; only an
update that ended there in time then runs on the store itself. The caller holds the store's
write lock throughout, so no other write comes between: the second run does the work the first
did, on the same data. A stopped update has changed nothing, and the lock is free at once.

The worker half (run as `python -m app.kg.rehearsal COPY KIND PARENT`, the update on stdin)
imports only pyoxigraph and the standard library, so it starts fast.
"""

import os
import shutil
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import pyoxigraph as ox

SYNTAX_EXIT = 2  # the worker's exit status for an update that does not parse
ROOT = Path(__file__).resolve().parents[2]


def rehearse(store, update: str | list[bytes], timeout_s: float) -> None:
    """Run update on a copy of store, stopped at timeout_s (QueryTimeoutError, nothing changed).

    QueryError if it fails there as it would on the store; the caller holds the write lock.
    """
    # Imported here: the worker half must not load the service's modules.
    from app.errors import QueryError, QueryTimeoutError, StoreError

    deadline = time.monotonic() + timeout_s
    copy = _copy_path(store)
    stopped = QueryTimeoutError(
        f"the update ran past its {timeout_s:g} s deadline and was stopped; nothing was changed"
    )
    try:
        kind = store.snapshot(copy)
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise stopped
        command = [sys.executable, "-m", "app.kg.rehearsal", str(copy), kind, str(os.getpid())]
        text = update.encode() if isinstance(update, str) else b"".join(update)
        try:
            # On timeout, subprocess kills the worker (SIGKILL) and reaps it before raising.
            done = subprocess.run(
                command, input=text, capture_output=True, timeout=remaining, cwd=ROOT
            )
        except subprocess.TimeoutExpired:
            raise stopped from None
        message = done.stderr.decode(errors="replace").strip()
        if done.returncode == SYNTAX_EXIT:
            raise QueryError(f"SPARQL update syntax error: {message}")
        if done.returncode != 0:
            raise StoreError(f"the update failed on a copy of the store: {message[-500:]}")
    finally:
        if copy.is_dir():
            shutil.rmtree(copy, ignore_errors=True)
        else:
            copy.unlink(missing_ok=True)


def _copy_path(store) -> Path:
    """Where a copy goes: beside the store (a checkpoint's hard links need its file system)."""
    if store.path:
        store_path = Path(store.path)
        return store_path.parent / f".{store_path.name}.rehearsal-{uuid.uuid4().hex[:12]}"
    return Path(tempfile.gettempdir()) / f"waitr-rehearsal-{uuid.uuid4().hex[:12]}.nq"


def _open_copy(path: str, kind: str) -> ox.Store:
    """The copy, writable: a checkpoint opened as a store, or a dump loaded into memory."""
    if kind == "rocksdb":
        return ox.Store(path)
    store = ox.Store()
    store.load(path=path, format=ox.RdfFormat.N_QUADS)
    return store


def main(path: str, kind: str, parent: int) -> int:
    """Run the update read from stdin on the copy; the exit status says how it went."""
    from app.kg.analyst_worker import die_with_parent

    die_with_parent(parent)
    update = sys.stdin.buffer.read().decode()
    try:
        _open_copy(path, kind).update(update)
    except SyntaxError as exc:
        print(exc, file=sys.stderr)
        return SYNTAX_EXIT
    except (OSError, ValueError, RuntimeError) as exc:
        print(exc, file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2], int(sys.argv[3])))
