"""A vehicle's MAVLink endpoint under abuse and faults: ten thousand random and mutated frames leave
it heartbeating, answering and with its mission; a lost ground station trips the failsafe the
parameter chooses, reported in a STATUSTEXT and in the heartbeat's system status."""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from common.scenario import load_scenario
from tests.endpoint_support import recv, serve
from tests.waiting import wait_for
from vehicle.mavlink.endpoint import MavlinkEndpoint, Telemetry
from vehicle.mavlink.link import MavlinkLink
from vehicle.operator.battery import Battery
from vehicle.operator.commander import Commander
from vehicle.operator.params import ParamTable, vehicle_params

SYSID = 2


@dataclass
class Vehicle:
    endpoint: MavlinkEndpoint
    port: int


@pytest.fixture
def vehicle() -> Iterator[Vehicle]:
    sc = load_scenario("paper")
    inbox: queue.Queue[tuple[str, tuple[str, int], bytes]] = queue.Queue()
    link = MavlinkLink(SYSID, "127.0.0.1", 0, targets=(), inbox=inbox)
    params = ParamTable(vehicle_params(sc))
    ep = MavlinkEndpoint(link, sc, Commander(sc, SYSID, params), params, Battery(1000.0, 15.0))
    eta = np.array([*sc.vehicles[SYSID - 1].start, 0.0, 0.0])
    ep.update(Telemetry(t=1.0, eta=eta, position_std=0.5, has_fix=True))
    stop = threading.Event()
    thread = threading.Thread(target=serve, args=(ep, inbox, stop), kwargs={"failsafes": True}, daemon=True)
    thread.start()
    try:
        yield Vehicle(ep, link.address[1])
    finally:
        stop.set()
        thread.join()
        link.close()


@pytest.fixture
def connect() -> Iterator[Callable[[int], mavutil.mavudp]]:
    """Ground-station connections, closed after the test whatever happens."""
    opened: list[mavutil.mavudp] = []

    def open_(port: int) -> mavutil.mavudp:
        opened.append(mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255,
                                                 source_component=190))
        return opened[-1]

    yield open_
    for conn in opened:
        conn.close()


def test_ten_thousand_bad_frames_leave_the_vehicle_answering_with_its_mission(
        vehicle: Vehicle, connect: Callable[[int], mavutil.mavudp]) -> None:
    gcs = connect(vehicle.port)
    gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    recv(gcs, "HEARTBEAT")
    mission = vehicle.endpoint.commander.mission
    rng = np.random.default_rng(7)
    encoder = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    valid = [encoder.command_long_encode(SYSID, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0,
                                         0).pack(encoder),
             encoder.mission_clear_all_encode(SYSID, 1).pack(encoder),
             encoder.param_set_encode(SYSID, 1, b"CTL_SPEED", 9.0, 9).pack(encoder),
             encoder.mission_count_encode(SYSID, 1, 3, 0).pack(encoder)]
    for i in range(10_000):
        if i % 2:
            frame = bytearray(valid[i % len(valid)])
            for _ in range(int(rng.integers(1, 4))):  # flip bytes: CRC and fields no longer match
                frame[int(rng.integers(0, len(frame)))] ^= int(rng.integers(1, 256))
            if rng.random() < 0.3:
                frame = frame[: int(rng.integers(1, len(frame)))]
        else:
            frame = bytearray(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes())
            if rng.random() < 0.5:
                frame[0] = 0xFD  # looks like a MAVLink 2 frame
        gcs.write(bytes(frame))
    # Still there: an answer to a request, a heartbeat, the same mission. The parser of our address
    # may still be inside a garbage frame's declared length and swallow a few frames: a ground
    # station repeats an unanswered command, and so does this one.
    def ask() -> Any:
        gcs.mav.command_long_send(SYSID, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                  mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
        return gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)

    ack = wait_for("a COMMAND_ACK to REQUEST_MESSAGE after the garbage", ask, 30.0, interval=0.0)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    recv(gcs, "HEARTBEAT")
    assert vehicle.endpoint.commander.mission == mission
    assert vehicle.endpoint.params.get("CTL_SPEED") == 1.5
    assert vehicle.endpoint.link.stats.bad_frames > 1000


@pytest.mark.parametrize("action, mode_number", [(1, None), (3, 2), (4, 9)])  # ArduSub's FS_GCS_ENABLE
def test_ground_station_loss_failsafe(vehicle: Vehicle, connect: Callable[[int], mavutil.mavudp], action: int,
                                      mode_number: int | None) -> None:
    ep = vehicle.endpoint
    assert ep.params.set("FS_GCS_ENABLE", action) is None
    assert ep.params.set("FS_GCS_TIMEOUT", 1.0) is None
    gcs = connect(vehicle.port)
    gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    gcs.mav.command_long_send(SYSID, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 3, 0, 0, 0, 0, 0)
    recv(gcs, "COMMAND_ACK", lambda m: m.command == mavlink.MAV_CMD_DO_SET_MODE)
    gcs.mav.command_long_send(SYSID, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert recv(gcs, "COMMAND_ACK").result == mavlink.MAV_RESULT_ACCEPTED
    # No more heartbeats from us: the failsafe, in words and in the heartbeat.
    text = recv(gcs, "STATUSTEXT", lambda m: "failsafe" in m.text).text
    assert text.startswith("failsafe: ground-station link lost")
    hb = recv(gcs, "HEARTBEAT", lambda m: m.system_status == mavlink.MAV_STATE_CRITICAL)
    assert hb.custom_mode == (3 if mode_number is None else mode_number)  # warn keeps AUTO
    # Arming is refused while it lasts; a heartbeat clears it (the mode stays).
    gcs.mav.command_long_send(SYSID, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
    recv(gcs, "COMMAND_ACK")
    gcs.mav.command_long_send(SYSID, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert recv(gcs, "COMMAND_ACK").result == mavlink.MAV_RESULT_DENIED
    gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    recv(gcs, "STATUSTEXT", lambda m: "link back" in m.text)
    recv(gcs, "HEARTBEAT", lambda m: m.system_status == mavlink.MAV_STATE_STANDBY)
