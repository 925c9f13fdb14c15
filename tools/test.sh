#!/usr/bin/env bash
# Run the whole test suite: lint, the wall-clock host tests, then the SocketCAN tests inside
# the vcan VM (or directly where this machine's kernel has vcan) beside the CPU-bound host
# tests. Exit status is non-zero on any failure.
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
  if [ "$rc" -eq 0 ] || { [ "$rc" -eq 5 ] && [[ " $* " == *" -m pytest "* ]]; }; then
    summary+=("ok     $name (exit $rc)")
  else
    summary+=("FAILED $name (exit $rc)")
    status=1
  fi
}
run ruff-check python3 -m ruff check .
run ruff-format python3 -m ruff format --check .
# The wall-clock tests first, one at a time, on a machine with nothing else of ours running
# (tests/conftest.py: REALTIME); the plant's compiled kernels are cached before them (25 s on a
# fresh clone), so that no node process of theirs compiles at its start.
run numba-cache python3 -c "from tools.hil import nodes, run
run.warm_up_plant(nodes.load_hil_scenario(run.DEFAULT_SCENARIO, 0.01))"
run host-realtime python3 -m pytest -q -rfE -m "realtime and not vcan" --durations=10 "$@"
# Then the SocketCAN tests (in the VM, or directly where vcan exists) beside the CPU-bound tests.
# The VM's tests choose their time scale from what the guest measures; the CPU-bound tests run
# at the lowest priority, so the VM's threads take the CPU when they need it and these take the
# rest: the two together take about the time of the CPU-bound tests alone. With the kernel's
# autogroups (sched_autogroup_enabled) a nice value counts only within a session, and the VM
# runs in a session of its own: so the CPU-bound tests get a session of their own too, whose
# autogroup is set to nice 19 (/proc/self/autogroup, sched(7)).
# The VM's output is printed when it ends, after the CPU-bound tests' own.
vm_pid=
if [ -f tools/commands/vm.py ]; then
  ( python3 -m tools.commands.vm test >"$logdir/vcan.log" 2>&1; echo $? >"$logdir/vcan.rc" ) &
  vm_pid=$!
fi
# The CPU-bound tests on every core (one file a worker: a module's fixtures are made once).
# lowest CMD...: CMD in a session of its own at autogroup nice 19 and nice 19. A Ctrl-C or a
# SIGTERM of this script is passed on to it as SIGTERM (a job started in the background of a
# script ignores SIGINT).
lowest() {
  if ! command -v setsid >/dev/null; then
    nice -n 19 "$@"
    return
  fi
  setsid bash -c 'echo 19 >/proc/self/autogroup 2>/dev/null; exec nice -n 19 "$@"' lowest "$@" &
  local pid=$! rc
  trap 'kill -TERM -- "-$pid" 2>/dev/null' INT TERM
  wait "$pid"
  rc=$?
  while kill -0 "$pid" 2>/dev/null; do
    wait "$pid"
    rc=$?
  done
  trap - INT TERM
  return $rc
}
run host-cpu lowest python3 -m pytest -q -rfE -n auto --dist loadfile \
  -m "not vcan and not realtime" --durations=25 "$@"
if [ -n "$vm_pid" ]; then
  wait "$vm_pid"
  echo "==================== vcan (SocketCAN tests) ===================="
  cat "$logdir/vcan.log"
  rc=$(cat "$logdir/vcan.rc" 2>/dev/null || echo 1)
  if [ "$rc" -eq 0 ]; then
    summary+=("ok     vcan (exit $rc)")
  else
    summary+=("FAILED vcan (exit $rc)")
    status=1
  fi
fi
echo "==================== ehpv test summary ===================="
for name in ruff-check ruff-format numba-cache host-realtime host-cpu vcan; do
  [ -f "$logdir/$name.log" ] || continue
  # pytest's short summary (-rfE) and final count; ruff's findings count
  grep -E '^(FAILED|ERROR) |^(=+ )?[0-9]+ (passed|failed|error).* in [0-9.]+s|^Found [0-9]+ error|would be reformatted|ehpv-vm: (FAILED|skipped)' \
    "$logdir/$name.log" | sed "s/^/[$name] /" | cut -c1-400
done
printf '%s\n' "${summary[@]}"
rm -rf "$logdir"
exit $status
