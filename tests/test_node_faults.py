"""A vehicle node's view of its neighbours under faults, on a real (loopback) Zenoh session: a
neighbour not heard for ``[comms] timeout`` leaves the consensus graph, one that restarted without a
position fix is not used, and one heard again comes back; a vehicle without a fix still serves its
mission over MAVLink."""

from __future__ import annotations

import dataclasses
import itertools
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from common import wire
from common.scenario import load_scenario
from common.zenoh_config import ZenohSettings
from tests.endpoint_support import recv
from tests.waiting import wait_for
from vehicle.mavlink.link import MavlinkSettings
from vehicle.process.node import _SENSORS, FLAG_IN_FORMATION, FLAG_NO_FIX, MISSION_SHIFT, VehicleNode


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


def test_a_member_flying_another_mission_makes_a_vehicle_ask_for_it(pair_scenario: Callable[..., Path],
                                                                    free_endpoint: str) -> None:
    """Vehicle 2 took a mission (uploaded to it) while vehicle 1 was not on the network: vehicle 1
    missed its broadcast. Flying, vehicle 1 learns from vehicle 2's NavState that the formation flies
    another mission version, and asks for it (again until it is answered) -- without its loop ever
    waiting for the answer."""
    scenario = load_scenario(pair_scenario())
    s2 = ZenohSettings(listen=(free_endpoint,)).open()
    v2 = VehicleNode(scenario, 2, s2, mavlink=MavlinkSettings(port=0, targets=()))
    new = tuple(dataclasses.replace(it, x=it.x + 1000) for it in v2.ops.commander.mission)
    v2._share_mission(new)
    s1 = ZenohSettings(connect=(free_endpoint,)).open()
    v1 = VehicleNode(scenario, 1, s1, mavlink=MavlinkSettings(port=0, targets=()))
    try:
        where = [(it.x, it.y) for it in new]  # (items hold NaN: compared by position)
        assert v1._mission_version[0] == 0 and [(it.x, it.y) for it in v1.ops.commander.mission] != where
        v1.stats.steps = 5  # flying for a while: not a late joiner
        flags = FLAG_IN_FORMATION | (v2._mission_version[0] & 0xFFFF) << MISSION_SHIFT
        steps = itertools.count(5)

        def adopted() -> bool:
            hear(v1, next(steps), flags)  # asks, at most every 2 s
            v2._drain(0.05)  # vehicle 2's loop answers the query
            v1._drain(0.05)  # vehicle 1's loop takes the reply
            return v1._mission_version[0] == v2._mission_version[0]

        wait_for("vehicle 2's mission adopted by vehicle 1", adopted, 15.0, interval=0.0)
        assert v1._mission_version == (1, -2)
        assert [(it.x, it.y) for it in v1.ops.commander.mission] == where
    finally:
        for node, session in ((v1, s1), (v2, s2)):
            node.close()
            session.close()


def test_a_vehicle_without_a_fix_answers_a_mission_download(pair_scenario: Callable[..., Path]) -> None:
    """A vehicle that joined a run under way and has no position fix yet (INITIALISING) still serves
    its mission over real UDP MAVLink: a ground station may download a mission from a vehicle
    that does not know where it is."""
    session = ZenohSettings(listen=("tcp/127.0.0.1:0",)).open()
    node = VehicleNode(load_scenario(pair_scenario()), 1, session, sim_timeout=600.0,
                       mavlink=MavlinkSettings(port=0, targets=()))
    stop = threading.Event()
    loop = threading.Thread(target=node.run, args=(stop,), daemon=True)
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{node.ops.port}", source_system=255,
                                      source_component=190)
    try:
        loop.start()
        # A bundle of a run under way, without GPS or USBL: the node's Zenoh callback would queue it so.
        empty = {k: wire.empty_samples(wire.Sample[k.upper()])
                 for k in ("imu", "dvl", "depth", "ahrs", "gps", "usbl")}
        bundle = wire.SensorBundle(1, 500, 50.0, **empty)
        node._inbox.put((_SENSORS, wire.key_sensors(1), wire.encode(bundle)))
        wait_for("the node initialising", lambda: node.state is wire.VehicleState.INITIALISING, 10.0)
        items = len(node.ops.commander.mission)
        assert items > 0

        def counted() -> bool:
            conn.mav.mission_request_list_send(1, 1, mavlink.MAV_MISSION_TYPE_MISSION)
            msg = conn.recv_match(type="MISSION_COUNT", blocking=True, timeout=0.5)
            return msg is not None and msg.count == items

        wait_for("MISSION_COUNT from the initialising vehicle", counted, 10.0, interval=0.0)
        conn.mav.mission_request_int_send(1, 1, 0, mavlink.MAV_MISSION_TYPE_MISSION)
        first = recv(conn, "MISSION_ITEM_INT")
        assert first.seq == 0
        assert node.state is wire.VehicleState.INITIALISING and node.stats.steps == 1
    finally:
        stop.set()
        loop.join(timeout=10.0)
        conn.close()
        session.close()
