#!/usr/bin/env bash
# Run the whole test suite: lint, host tests, then the SocketCAN tests inside the vcan VM
# (or directly where this machine's kernel has vcan). Exit status is non-zero on any failure.
set -uo pipefail
cd "$(dirname "$0")/.."
status=0
python3 -m ruff check . || status=1
python3 -m ruff format --check . || status=1
python3 -m pytest -q -m "not vcan" --durations=25 "$@" || status=1
if [ -f tools/vcan_vm.py ]; then
  python3 -m tools.vcan_vm test || status=1
fi
exit $status
