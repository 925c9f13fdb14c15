#!/usr/bin/env bash
# Run the whole test suite: lint, host tests, then the SocketCAN tests inside the vcan VM
# (or directly where this machine's kernel has vcan). Exit status is non-zero on any failure.
set -uo pipefail
cd "$(dirname "$0")/.."
status=0
# pytest exits 5 when a phase selects no test (a path given that holds none of that phase's)
phase() { python3 -m pytest "$@"; local rc=$?; [ "$rc" -eq 0 ] || [ "$rc" -eq 5 ]; }
python3 -m ruff check . || status=1
python3 -m ruff format --check . || status=1
# The CPU-bound tests on every core (one file a worker: a module's fixtures are made once),
# then the wall-clock ones one at a time (tests/conftest.py: REALTIME).
phase -q -n auto --dist loadfile -m "not vcan and not realtime" --durations=25 "$@" || status=1
phase -q -m "realtime and not vcan" --durations=10 "$@" || status=1
if [ -f tools/vcan_vm.py ]; then
  python3 -m tools.vcan_vm test || status=1
fi
exit $status
