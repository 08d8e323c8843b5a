"""Who runs an ingest job: this process as a job's worker, and whether a recorded worker has died.

Read from /proc, so that a job whose process died can be failed at once instead of after its
heartbeat goes stale. Imports nothing of app.
"""

import os
import socket
from pathlib import Path


def this_worker() -> str | None:
    """This process as the worker of its jobs: host, boot, pid namespace, pid and start time.

    None where /proc cannot tell (not Linux). The start time tells this process from a later
    one given the same pid (a restarted container's pid 1 is pid 1 again); the boot and the
    pid namespace say where a pid names the same process.
    """
    try:
        boot = Path("/proc/sys/kernel/random/boot_id").read_text().strip()
        namespace = os.readlink("/proc/self/ns/pid")
        _, started = _process_stat(os.getpid())
    except (OSError, ValueError, IndexError):
        return None
    return " ".join([socket.gethostname(), boot, namespace, str(os.getpid()), started])


def worker_is_dead(worker: str) -> bool:
    """Whether a job's worker is a process that has ended, as far as this process can tell.

    Only a worker of this host, boot and pid namespace can be looked up; any other counts as
    alive, and its jobs are left to their heartbeat.
    """
    me = this_worker()
    parts = worker.split(" ")
    if me is None or len(parts) != 5 or parts[:3] != me.split(" ")[:3]:
        return False
    pid, started = parts[3], parts[4]
    if not pid.isdigit() or int(pid) <= 0:
        return False
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return True
    except OSError:
        pass  # PermissionError: it exists, as another user's process
    try:
        state, now_started = _process_stat(int(pid))
    except (OSError, ValueError, IndexError):
        return False  # hidden from this user (hidepid): cannot tell
    # A zombie is dead, only not reaped yet; another start time is another process.
    return state in ("Z", "X") or now_started != started


def _process_stat(pid: int) -> tuple[str, str]:
    """A process's state and start time (clock ticks since boot), from /proc/PID/stat."""
    text = Path(f"/proc/{pid}/stat").read_text()
    # The command name, in parentheses, may hold spaces and parentheses itself.
    fields = text.rsplit(")", 1)[1].split()
    return fields[0], fields[19]
