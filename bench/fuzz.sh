#!/usr/bin/env bash
# The long fuzz run: schemathesis against a live `waitr serve`, as each role and with no key.
#
#   bench/fuzz.sh [--max-examples 500] [--seed 1] [--workdir DIR] [--database URL]
#
# Starts the service on a fresh synthetic data set with one API key per role (the same
# set-up as tests/api/test_fuzz.py, from tests/fuzz_support.py) and prints one JSON line per
# caller (requests, failed checks by name, statuses, seconds) and a "total" line. Exits 1 if
# any check failed; schemathesis' own report of the failures goes to stderr.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON="${PYTHON:-.venv/bin/python}"
if [[ " $* " != *" --max-examples "* ]]; then
    set -- --max-examples 500 "$@"
fi
exec "$PYTHON" -m tests.fuzz_support "$@"
