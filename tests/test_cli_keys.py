"""`waitr keys create|list|revoke`, and `waitr serve` refusing a public address without keys."""

import json
import uuid
from pathlib import Path

import httpx
import pytest

from tests.conftest import cli_env, run_waitr
from tests.harness import WaitrServe, free_port

pytestmark = pytest.mark.process


def env_for(tmp_path) -> dict[str, str]:
    return {
        "WAITR_DATABASE_URL": f"sqlite:///{tmp_path / 'waitr.db'}",
        "WAITR_STORE_URL": f"oxigraph:{tmp_path / 'kg'}",
    }


def test_create_prints_the_key_once_and_list_never_shows_it(tmp_path):
    env = env_for(tmp_path)
    made = run_waitr("keys", "create", "--role", "planner", "--name", "ops", env=env)
    assert made.returncode == 0, made.stderr
    key = made.stdout.strip()
    assert key.startswith("waitr_") and len(key) > 40 and "\n" not in key
    assert "not shown again" in made.stderr
    listed = run_waitr("keys", "list", env=env)
    assert listed.returncode == 0 and "ops" in listed.stdout and "planner" in listed.stdout
    assert key not in listed.stdout
    rows = json.loads(run_waitr("keys", "list", "--json", env=env).stdout)
    assert [(r["name"], r["role"], r["revoked_at"]) for r in rows] == [("ops", "planner", None)]
    assert "key" not in rows[0]
    made = json.loads(run_waitr("keys", "create", "--role", "admin", "--json", env=env).stdout)
    assert made["role"] == "admin" and made["key"].startswith("waitr_")
    assert made["name"].startswith("admin-")


@pytest.mark.slow
def test_revoke_by_name_or_id_and_clear_errors(tmp_path):
    env = env_for(tmp_path)
    run_waitr("keys", "create", "--role", "analyst", "--name", "reader", env=env)
    done = run_waitr("keys", "revoke", "reader", env=env)
    assert done.returncode == 0 and done.stdout.startswith("revoked ")
    rows = json.loads(run_waitr("keys", "list", "--json", env=env).stdout)
    assert rows[0]["revoked_at"] is not None
    # Again, by id: nothing changes, and it says so without failing.
    again = run_waitr("keys", "revoke", rows[0]["id"], "--json", env=env)
    assert again.returncode == 0 and json.loads(again.stdout)["revoked_at"] == rows[0]["revoked_at"]
    for args, words in (
        (("keys", "revoke", "nobody"), "no API key"),
        (("keys", "revoke"), "name the key"),
        (("keys", "create"), "--role"),
        (("keys", "create", "--role", "root"), "invalid choice"),
    ):
        bad = run_waitr(*args, env=env)
        # One line saying what is wrong (argparse puts its usage lines before it).
        assert bad.returncode == 2 and words in bad.stderr.splitlines()[-1], (args, bad.stderr)
    run_waitr("keys", "create", "--role", "analyst", "--name", "twin", env=env)
    run_waitr("keys", "create", "--role", "analyst", "--name", "twin", env=env)
    twice = run_waitr("keys", "revoke", "twin", env=env)
    assert twice.returncode == 2 and "by its id" in twice.stderr


@pytest.mark.slow
def test_serve_refuses_a_public_address_without_keys(tmp_path):
    env = env_for(tmp_path)
    refused = run_waitr("serve", "--host", "0.0.0.0", "--port", str(free_port()), env=env)
    assert refused.returncode == 2
    assert "no API key exists" in refused.stderr and "--insecure" in refused.stderr
    assert len(refused.stderr.strip().splitlines()) == 1


def serve_public(folder: Path, env: dict[str, str], *extra: str) -> tuple[int, str]:
    """Serve on 0.0.0.0, GET /v1/reservations once, stop: (status, the server's output)."""
    log = folder / f"serve-{uuid.uuid4().hex[:8]}.log"
    with WaitrServe(cli_env(env), log, args=("--host", "0.0.0.0", *extra)) as server:
        status = httpx.get(server.url + "/v1/reservations", timeout=30).status_code
    return status, log.read_text()


@pytest.mark.slow
def test_serve_listens_publicly_with_a_key_and_warns_when_open(tmp_path):
    env = env_for(tmp_path)
    run_waitr("keys", "create", "--role", "analyst", "--name", "only", env=env)
    status, err = serve_public(tmp_path, env)
    assert status == 401 and "no API keys" not in err
    run_waitr("keys", "revoke", "only", env=env)
    status, err = serve_public(tmp_path, env, "--insecure")
    assert status == 200
    warnings = [json.loads(line) for line in err.splitlines() if "no API keys" in line]
    assert [w["level"] for w in warnings] == ["WARNING"], err
