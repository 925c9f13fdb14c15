"""Shared pytest hooks: tests marked ``vcan`` skip, with the reason, where vcan is absent."""

import pytest


def pytest_runtest_setup(item: pytest.Item) -> None:
    if item.get_closest_marker("vcan") is not None:
        from tools.vcan_vm import vcan_skip_reason

        reason = vcan_skip_reason()
        if reason:
            pytest.skip(reason)
