"""Shared pytest hooks: tests marked ``vcan`` skip, with the reason, where vcan is absent; the
modules that run on the wall clock are marked ``realtime``.

``realtime`` tests hold a deadline, measure lateness or wait on timers (the HIL, the preflight,
the executor, the timing floor, J1939's T1 to T4 against a peer, live logging and replay):
``tools/test.sh`` runs them one at a time after the rest, which it runs in parallel. They hold
with other jobs beside them (each judges against the machine's floor measured in the same run),
but not with the suite's own CPU-bound tests competing for both cores at once.
"""

from pathlib import Path

import pytest

#: The test modules that run on the wall clock (module names, without ``.py``).
REALTIME = frozenset(
    {
        "test_bus_options",
        "test_bus_pycan",
        "test_can_log_roundtrip",
        "test_dbc_wire",
        "test_hil_concurrent",
        "test_hil_nodes",
        "test_hil_stalls",
        "test_j1939_firmware",
        "test_j1939_interop",
        "test_monitor_decode",
        "test_outputs_policy",
        "test_preflight",
        "test_realtime_executor",
        "test_rt_floor",
        "test_work_by_stage",
    }
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if Path(str(item.fspath)).stem in REALTIME:
            item.add_marker(pytest.mark.realtime)


def pytest_runtest_setup(item: pytest.Item) -> None:
    if item.get_closest_marker("vcan") is not None:
        from tools.hil.vcan_vm import vcan_skip_reason

        reason = vcan_skip_reason()
        if reason:
            pytest.skip(reason)


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    """Inside the vcan VM a failure is printed as it happens: a VM run cut off by its timeout
    never reaches pytest's summary, and the reason of an early failure must not be lost."""
    import os

    if report.failed and os.environ.get("EHPV_IN_VM"):
        head = f"--- {report.nodeid} {report.when} FAILED ---"
        print(f"\n{head}\n{report.longreprtext}\n", flush=True)
