"""Fixtures of the CAN tests: buses on a private in-process channel per test (``exoctrl-sim``, the simulation
default; ``virtual`` is covered by test_simbus, test_watchdog and test_closed_loop_mujoco), shut down afterwards."""

from __future__ import annotations

import itertools
from dataclasses import replace

import pytest

from exoctrl.can.config import CanConfig
from exoctrl.can.transport import open_bus

_channel = itertools.count()


@pytest.fixture
def buses():
    """``make(config=None, n=2) -> (config on a fresh exoctrl-sim channel, [bus, ...])``."""
    opened = []

    def make(config: CanConfig | None = None, n: int = 2):
        config = config or CanConfig()
        cfg = replace(
            config, bus={**config.bus, "interface": "exoctrl-sim", "channel": f"exoctrl-test-{next(_channel)}"}
        )
        made = [open_bus(cfg.bus) for _ in range(n)]
        opened.extend(made)
        return cfg, made

    yield make
    for bus in opened:
        bus.shutdown()
