"""Shared pytest hooks: tests marked ``vcan`` skip, with the reason, where vcan is absent."""

import pytest


def pytest_runtest_setup(item: pytest.Item) -> None:
    if item.get_closest_marker("vcan") is not None:
        from tools.vcan_vm import vcan_skip_reason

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
