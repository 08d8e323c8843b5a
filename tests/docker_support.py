"""A Docker engine and a local base image for tests/test_docker.py, with no image registry.

The engine: the one DOCKER_HOST (or the default socket) names if it answers, else a dockerd of
our own with its data under a temporary folder, stopped and removed afterwards. Its storage
driver is overlay2 where this machine can mount an overlay (a container then starts without
copying the image), else vfs, which works on any file system. The base image: a minimal
Debian (python3, python3-venv) made by debootstrap and imported with `docker import`; its
tarball is kept under var/docker-base/ for the day, so later runs that day skip debootstrap.
"""

import datetime
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
BASE_CACHE = REPO / "var" / "docker-base"
DEBIAN_SUITE = "bookworm"
DEBIAN_MIRROR = os.environ.get("WAITR_TEST_DEBIAN_MIRROR", "http://deb.debian.org/debian")


class EngineUnavailable(Exception):
    """No Docker engine answers and none could be started here."""


def docker_binary() -> str | None:
    """The docker client to use: Debian's docker.io one first, as it builds with the daemon's
    own BuildKit (a newer client needs the buildx plugin for that)."""
    chosen = os.environ.get("WAITR_TEST_DOCKER_CLI")
    if chosen:
        return chosen
    if Path("/usr/bin/docker").exists():
        return "/usr/bin/docker"
    return shutil.which("docker")


@dataclass
class Engine:
    """A Docker engine the tests may use, and how to reach it."""

    cli: str
    env: dict[str, str]
    started: subprocess.Popen | None = None
    folder: Path | None = None

    def run(self, *args, check: bool = True, timeout: float = 600, **kwargs):
        """Run `docker ARGS` against this engine; stdout and stderr captured as text."""
        result = subprocess.run(
            [self.cli, *map(str, args)],
            env=self.env,
            capture_output=True,
            text=True,
            timeout=timeout,
            **kwargs,
        )
        if check and result.returncode != 0:
            raise AssertionError(
                f"docker {' '.join(map(str, args))} failed ({result.returncode}):\n"
                f"{result.stdout[-3000:]}\n{result.stderr[-3000:]}"
            )
        return result

    def answers(self) -> bool:
        """True if the engine answers `docker version`."""
        try:
            return self.run("version", check=False, timeout=20).returncode == 0
        except subprocess.TimeoutExpired:
            return False

    def stop(self) -> None:
        """Stop the dockerd this module started (if it did) and remove its data."""
        if self.started is None:
            return
        self.started.send_signal(signal.SIGTERM)
        try:
            self.started.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.started.kill()
            self.started.wait(timeout=30)
        if self.folder is not None:
            # dockerd leaves its data root and the host's netns bind-mounted under its folders.
            for point in sorted(mounts_under(self.folder), key=len, reverse=True):
                subprocess.run(["umount", "--lazy", point], check=False, capture_output=True)
            shutil.rmtree(self.folder, ignore_errors=True)


def mounts_under(folder: Path) -> list[str]:
    """Mount points at or below folder."""
    prefix = str(folder)
    points = [line.split()[1] for line in Path("/proc/mounts").read_text().splitlines()]
    return [p for p in points if p == prefix or p.startswith(prefix + "/")]


def overlay_mounts(folder: Path) -> bool:
    """Whether an overlay file system mounts under folder (which is removed after)."""
    parts = {name: folder / name for name in ("lower", "upper", "work", "merged")}
    for path in parts.values():
        path.mkdir(parents=True)
    options = "lowerdir={lower},upperdir={upper},workdir={work}".format(**parts)
    mounted = subprocess.run(
        ["mount", "-t", "overlay", "overlay", "-o", options, str(parts["merged"])],
        capture_output=True,
    )
    if mounted.returncode == 0:
        subprocess.run(["umount", str(parts["merged"])], check=False, capture_output=True)
    shutil.rmtree(folder, ignore_errors=True)
    return mounted.returncode == 0


def start_engine() -> Engine:
    """The engine that answers, or a dockerd started here; EngineUnavailable says why not."""
    cli = docker_binary()
    if cli is None:
        raise EngineUnavailable("no docker client (apt-get install docker.io)")
    env = {**os.environ, "DOCKER_BUILDKIT": "1"}
    engine = Engine(cli=cli, env=env)
    if engine.answers():
        return engine
    dockerd = shutil.which("dockerd", path=f"{os.environ.get('PATH', '')}:/usr/sbin:/sbin")
    if dockerd is None:
        raise EngineUnavailable("no engine answers and there is no dockerd to start")
    if os.geteuid() != 0:
        raise EngineUnavailable("no engine answers, and starting dockerd needs root")
    failures = []
    probe = Path(tempfile.mkdtemp(prefix="waitr-overlay-probe-"))
    drivers = ["overlay2", "vfs"] if overlay_mounts(probe) else ["vfs"]
    for driver in drivers:
        try:
            return start_dockerd(dockerd, cli, env, driver)
        except EngineUnavailable as exc:
            failures.append(f"{driver}: {exc}")
    raise EngineUnavailable("; ".join(failures))


def start_dockerd(dockerd: str, cli: str, env: dict[str, str], driver: str) -> Engine:
    """A dockerd on the storage driver given, its data under a new temporary folder."""
    folder = Path(tempfile.mkdtemp(prefix="waitr-dockerd-"))
    socket = folder / "docker.sock"
    log = (folder / "dockerd.log").open("wb")
    # Without iptables and a bridge, the daemon changes nothing in the host's network: builds
    # and containers use the host's network instead.
    process = subprocess.Popen(
        [
            dockerd,
            f"--storage-driver={driver}",
            f"--data-root={folder / 'root'}",
            f"--exec-root={folder / 'exec'}",
            f"--pidfile={folder / 'docker.pid'}",
            f"--host=unix://{socket}",
            "--iptables=false",
            "--ip-masq=false",
            "--bridge=none",
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    engine = Engine(
        cli=cli,
        env={**env, "DOCKER_HOST": f"unix://{socket}"},
        started=process,
        folder=folder,
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if process.poll() is not None:
            break
        if socket.exists() and engine.answers():
            return engine
        time.sleep(0.5)
    tail = (folder / "dockerd.log").read_text(errors="replace")[-1500:]
    engine.stop()
    raise EngineUnavailable(f"dockerd did not start: {tail}")


def base_tarball() -> Path:
    """Today's debootstrapped Debian (python3, python3-venv) as a tarball, made if missing."""
    today = datetime.date.today().strftime("%Y%m%d")
    tarball = BASE_CACHE / f"debian-{DEBIAN_SUITE}-python3-{today}.tar"
    if tarball.exists():
        return tarball
    debootstrap = shutil.which("debootstrap", path=f"{os.environ.get('PATH', '')}:/usr/sbin:/sbin")
    if debootstrap is None:
        raise EngineUnavailable("no debootstrap for the base image (apt-get install debootstrap)")
    BASE_CACHE.mkdir(parents=True, exist_ok=True)
    root = Path(tempfile.mkdtemp(prefix="waitr-base-"))
    # It becomes the image's "/": mkdtemp's 0700 would lock every other user out of it.
    root.chmod(0o755)
    try:
        subprocess.run(
            [
                debootstrap,
                "--variant=minbase",
                "--include=python3,python3-venv",
                DEBIAN_SUITE,
                str(root),
                DEBIAN_MIRROR,
            ],
            check=True,
            capture_output=True,
            timeout=900,
        )
        # The package cache and lists are no part of an image.
        for leftover in ("var/cache/apt/archives", "var/lib/apt/lists"):
            for path in (root / leftover).glob("*"):
                if path.is_file():
                    path.unlink()
        partial = tarball.with_suffix(".part")
        subprocess.run(["tar", "-C", str(root), "-cf", str(partial), "."], check=True)
        partial.rename(tarball)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    for old in BASE_CACHE.glob(f"debian-{DEBIAN_SUITE}-python3-*.tar"):
        if old != tarball:
            old.unlink()
    return tarball


def import_base(engine: Engine, tag: str) -> None:
    """`docker import` today's base tarball as TAG."""
    with base_tarball().open("rb") as stream:
        engine.run("import", "-", tag, stdin=stream, timeout=300)


def pip_ca_bundle() -> Path | None:
    """The CA bundle this machine's pip trusts (PIP_CERT or `pip config`), if it names one."""
    named = os.environ.get("PIP_CERT")
    if not named:
        listing = subprocess.run(
            [sys.executable, "-m", "pip", "config", "list"],
            capture_output=True,
            text=True,
            timeout=60,
        ).stdout
        for line in listing.splitlines():
            key, _, value = line.partition("=")
            if key.endswith(".cert"):
                named = value.strip().strip("'\"")
    if named and Path(named).is_file():
        return Path(named)
    return None
