"""The UAV process is built without I/O and started by an explicit call (issue 17)."""

from __future__ import annotations

import pytest
from fedmarl.coordinator.build import build_agent
from fedmarl.coordinator.plan import plan_from_config

from fedmarl.bus import MemoryHub
from fedmarl.config import load_config
from tests.coordinator.conftest import TINY
from tests.fedmarl.test_mailbox import _CountingBus


def test_building_a_uav_touches_no_network_and_open_starts_its_io(tmp_path):
    plan = plan_from_config(load_config(None, TINY), tmp_path / "run", "debug")
    bus = _CountingBus(MemoryHub())
    agent = build_agent(plan, "defender_0", bus)
    assert bus.calls == []
    with pytest.raises(RuntimeError, match="defender_0.*not open"):
        agent.step()
    assert agent.open() is agent
    agent.open()
    assert sorted(bus.calls) == ["subscribe", "token", "watch"]
    assert agent.step() is False  # nothing to do before the coordinator's start
