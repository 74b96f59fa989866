"""Shared test configuration: markers and a clean CAN environment."""

from __future__ import annotations

import os

import pytest


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if os.environ.get("VTAC_HARDWARE") == "1":
        return
    skip = pytest.mark.skip(reason="needs real hardware (set VTAC_HARDWARE=1)")
    for item in items:
        if "hardware" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(autouse=True)
def _no_can_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    # python-can fills unspecified bus settings from CAN_* variables and ~/can.conf: tests pass every key.
    for key in list(os.environ):
        if key.startswith("CAN_"):
            monkeypatch.delenv(key)
