#!/usr/bin/env bash
# Run the whole test suite: lint, host tests, then the SocketCAN tests inside the vcan VM
# (or directly where this machine's kernel has vcan). Exit status is non-zero on any failure.
# The last lines printed are a summary of every phase (its status and any failed test), so
# the tail of a long log still says what failed.
set -uo pipefail
cd "$(dirname "$0")/.."
status=0
logdir=$(mktemp -d "${TMPDIR:-/tmp}/ehpv-test.XXXXXX")
summary=()
# run NAME CMD...: tee the output to the phase's log, remember its outcome.
# pytest exits 5 when a phase selects no test (a path given that holds none of that phase's).
run() {
  local name=$1 rc
  shift
  "$@" 2>&1 | tee "$logdir/$name.log"
  rc=${PIPESTATUS[0]}
  if [ "$rc" -eq 0 ] || { [ "$rc" -eq 5 ] && [ "$1" = python3 ] && [ "$3" = pytest ]; }; then
    summary+=("ok     $name (exit $rc)")
  else
    summary+=("FAILED $name (exit $rc)")
    status=1
  fi
}
run ruff-check python3 -m ruff check .
run ruff-format python3 -m ruff format --check .
# The CPU-bound tests on every core (one file a worker: a module's fixtures are made once),
# then the wall-clock ones one at a time (tests/conftest.py: REALTIME).
run host-cpu python3 -m pytest -q -rfE -n auto --dist loadfile -m "not vcan and not realtime" \
  --durations=25 "$@"
run host-realtime python3 -m pytest -q -rfE -m "realtime and not vcan" --durations=10 "$@"
if [ -f tools/commands/vm.py ]; then
  run vcan python3 -m tools.commands.vm test
fi
echo "==================== ehpv test summary ===================="
for name in ruff-check ruff-format host-cpu host-realtime vcan; do
  [ -f "$logdir/$name.log" ] || continue
  # pytest's short summary (-rfE) and final count; ruff's findings count
  grep -E '^(FAILED|ERROR) |^(=+ )?[0-9]+ (passed|failed|error).* in [0-9.]+s|^Found [0-9]+ error|would be reformatted|ehpv-vm: (FAILED|skipped)' \
    "$logdir/$name.log" | sed "s/^/[$name] /" | cut -c1-400
done
printf '%s\n' "${summary[@]}"
rm -rf "$logdir"
exit $status
