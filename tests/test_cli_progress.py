"""`waitr ingest` draws a progress bar on a terminal's stderr, and nothing when not a terminal."""

import json
import os
import re

import pytest

from tests.conftest import REAL_SMALL, read_terminal, run_waitr, waitr_on_a_terminal

pytestmark = pytest.mark.process

BAR = re.compile(r"\[([#-]{30})\] +(\d+)% (\w+)")


def run_on_a_terminal(*args, env: dict[str, str]) -> tuple[int, str, str]:
    """Run `waitr ARGS` with stderr on a pseudo-terminal: (exit status, stdout, terminal)."""
    process, leader = waitr_on_a_terminal(*args, env=env)
    seen = read_terminal(leader)
    os.close(leader)
    stdout = process.stdout.read().decode()
    process.stdout.close()
    return process.wait(timeout=60), stdout, seen.decode()


def test_ingest_draws_a_bar_on_a_terminal(tmp_path, hycom_dir):
    env = {"WAITR_STORE_URL": f"oxigraph:{tmp_path / 'kg'}"}
    status, stdout, terminal = run_on_a_terminal("ingest", REAL_SMALL, "--json", env=env)
    assert status == 0, terminal
    # stdout is still the one JSON object a script reads.
    assert json.loads(stdout)["counts"]["frames"] == 1
    bars = BAR.findall(terminal)
    stages = [stage for _, _, stage in bars]
    assert stages[0] == "open" and stages[-1] == "done"
    assert {"compute", "graph", "write"} <= set(stages)
    percents = [int(p) for _, p, _ in bars]
    assert percents == sorted(percents) and percents[-1] == 100
    # Each bar is drawn over the last one, and the finished bar ends its line.
    assert terminal.count("\r") >= len(bars) and terminal.endswith("100% done\r\n")
    for filled, percent, _ in bars:
        assert filled.count("#") == round(30 * int(percent) / 100)


def test_a_failure_on_a_terminal_erases_the_bar_before_the_error(tmp_path):
    notes = tmp_path / "notes.nc"
    notes.write_text("these are not ocean currents\n")
    env = {"WAITR_STORE_URL": f"oxigraph:{tmp_path / 'kg'}"}
    status, stdout, terminal = run_on_a_terminal("ingest", notes, env=env)
    assert status == 2 and stdout == ""
    assert BAR.search(terminal)  # the bar was drawn before the file was found wanting
    # The error is a line of its own: the bar is erased, not left in front of it.
    last = terminal.rsplit("\x1b[K", 1)[-1]
    assert last.startswith("waitr ingest: ") and "notes.nc" in last


def test_ingest_writes_nothing_to_stderr_without_a_terminal(tmp_path, hycom_dir):
    env = {"WAITR_STORE_URL": f"oxigraph:{tmp_path / 'kg'}"}
    done = run_waitr("ingest", REAL_SMALL, env=env)
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""
    assert "as data set gulf_of_mexico_2020-11-17_fixed_cur_small" in done.stdout
    assert "%" not in done.stdout.splitlines()[0] and "\r" not in done.stdout
