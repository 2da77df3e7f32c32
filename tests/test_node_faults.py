"""A vehicle node's view of its neighbours under faults, on a real (loopback) Zenoh session: a
neighbour not heard for ``[comms] timeout`` leaves the consensus graph, one that restarted without a
position fix is not used, and one heard again comes back."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from common import wire
from common.scenario import load_scenario
from common.zenoh_config import ZenohSettings
from vehicle.mavlink_link import MavlinkSettings
from vehicle.node import _SENSORS, FLAG_NO_FIX, VehicleNode


@pytest.fixture
def node(pair_scenario: Callable[..., Path]) -> Iterator[VehicleNode]:
    session = ZenohSettings(listen=("tcp/127.0.0.1:0",)).open()
    n = VehicleNode(load_scenario(pair_scenario()), 1, session, mavlink=MavlinkSettings(port=0, targets=()))
    try:
        yield n
    finally:
        n.close()
        session.close()


def hear(node: VehicleNode, step: int, flags: int = 0) -> None:
    """Vehicle 2's NavState of ``step`` reaches vehicle 1, relayed with the bundle of ``step + 1`` (as
    its Zenoh callback would enqueue it)."""
    msg = wire.NavState(2, step, step * 0.1, (5.0, 10.0, 5.0), (1.0, 0.0, 0.0), (0.0, 5.0, 0.0), flags)
    own = wire.NavState(1, step, step * 0.1, (0.0, 0.0, 5.0), (1.0, 0.0, 0.0), (0.0, -5.0, 0.0))
    empty = {k: wire.empty_samples(wire.Sample[k.upper()])
             for k in ("imu", "dvl", "depth", "ahrs", "gps", "usbl")}
    bundle = wire.SensorBundle(1, step + 1, (step + 1) * 0.1, neighbours=(own, msg), **empty)
    node._handle((_SENSORS, wire.key_sensors(1), wire.encode(bundle)))


def test_silent_neighbour_leaves_the_graph_after_the_comms_timeout(node: VehicleNode) -> None:
    timeout_steps = round(node.scenario.comms.timeout * node.scenario.sim.control_rate)
    for step in range(10):
        hear(node, step)
    node._last_step = 9
    assert node._fleet_view(10).known[1]  # the message of step 9 itself
    # Then vehicle 2 goes silent: its last word stands in for up to the timeout, no longer.
    assert node._fleet_view(10 + timeout_steps).known[1]
    assert not node._fleet_view(11 + timeout_steps).known[1]
    view = node._fleet_view(10 + timeout_steps)
    assert tuple(view.position[1]) == (5.0, 10.0, 5.0)
    # Heard again, it is back at once.
    hear(node, 40)
    assert node._fleet_view(41).known[1]


def test_neighbour_without_a_fix_is_not_used(node: VehicleNode) -> None:
    hear(node, 5)
    assert node._fleet_view(6).known[1]
    # It restarted and says it has no position yet: what it said before no longer holds either.
    hear(node, 6, FLAG_NO_FIX)
    assert not node._fleet_view(7).known[1]
    hear(node, 7)
    assert node._fleet_view(8).known[1]
