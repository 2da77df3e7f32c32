"""The vehicle's MAVLink endpoint against a pymavlink ground station over real UDP on loopback:
exact exchanges for identity, parameters, commands, message rates, addressing and signing.

The endpoint is driven as the vehicle loop drives it (a thread draining the link's queue, calling
``handle`` and ``poll``); the vehicle's state is set through ``update`` as a control tick would."""

from __future__ import annotations

import queue
import struct
import threading
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pymap3d
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from common.scenario import load_scenario
from tests.endpoint_support import recv, serve
from vehicle.battery import Battery
from vehicle.commander import Commander
from vehicle.mavlink_endpoint import CAPABILITIES, MavlinkEndpoint, Telemetry
from vehicle.mavlink_link import MavlinkLink, key_from_passphrase
from vehicle.params import ParamTable, vehicle_params

SYSID = 3


@dataclass
class Vehicle:
    endpoint: MavlinkEndpoint
    port: int
    stop: threading.Event
    thread: threading.Thread

    def converged(self) -> None:
        sc = self.endpoint.scenario
        eta = np.array([*sc.vehicles[SYSID - 1].start, 0.0, 0.3])
        self.endpoint.update(Telemetry(t=12.3, eta=eta, position_std=0.4, has_fix=True,
                                       sensors_seen={"imu": 12.3, "depth": 12.3}))


@pytest.fixture
def vehicle(request: pytest.FixtureRequest) -> Iterator[Vehicle]:
    key = getattr(request, "param", None)
    sc = load_scenario("paper")
    inbox: queue.Queue[tuple[str, tuple[str, int], bytes]] = queue.Queue()
    link = MavlinkLink(SYSID, "127.0.0.1", 0, targets=(), inbox=inbox, signing_key=key)
    params = ParamTable(vehicle_params(sc))
    ep = MavlinkEndpoint(link, sc, Commander(sc, SYSID, params), params, Battery(1000.0, 15.0),
                         signing_required=key is not None)
    stop = threading.Event()
    thread = threading.Thread(target=serve, args=(ep, inbox, stop), daemon=True)
    thread.start()
    try:
        yield Vehicle(ep, link.address[1], stop, thread)
    finally:
        stop.set()
        thread.join()
        link.close()


@pytest.fixture
def gcs(vehicle: Vehicle) -> Iterator[mavutil.mavudp]:
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{vehicle.port}", source_system=255,
                                      source_component=190)
    conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    try:
        yield conn
    finally:
        conn.close()


def command(conn: mavutil.mavudp, cmd: int, *p: float, target: int = SYSID) -> mavlink.MAVLink_message:
    params = list(p) + [0.0] * (7 - len(p))
    conn.mav.command_long_send(target, 1, cmd, 0, *params)
    return recv(conn, "COMMAND_ACK", lambda m: m.command == cmd)


def test_heartbeat_identity(vehicle: Vehicle, gcs: mavutil.mavudp) -> None:
    hb = recv(gcs, "HEARTBEAT")
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (SYSID, 1)
    assert hb.type == mavlink.MAV_TYPE_SUBMARINE and hb.autopilot == mavlink.MAV_AUTOPILOT_GENERIC
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mavlink.MAV_STATE_STANDBY and hb.custom_mode == 19  # MANUAL
    assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2 framing


def test_parameter_list_set_and_refusal(vehicle: Vehicle, gcs: mavutil.mavudp) -> None:
    gcs.mav.param_request_list_send(SYSID, 1)
    n = len(vehicle.endpoint.params)
    got = {}
    while len(got) < n:
        pv = recv(gcs, "PARAM_VALUE")
        assert pv.param_count == n
        got[pv.param_index] = pv.param_id
    assert sorted(got) == list(range(n)) and "APF_KAPPA" in got.values()
    gcs.mav.param_set_send(SYSID, 1, b"CTL_SPEED", 1.2, mavlink.MAV_PARAM_TYPE_REAL32)
    pv = recv(gcs, "PARAM_VALUE", lambda m: m.param_id == "CTL_SPEED")
    assert pv.param_value == pytest.approx(1.2)
    gcs.mav.param_set_send(SYSID, 1, b"CTL_SPEED", 99.0, mavlink.MAV_PARAM_TYPE_REAL32)
    pv = recv(gcs, "PARAM_VALUE", lambda m: m.param_id == "CTL_SPEED")
    assert pv.param_value == pytest.approx(1.2)  # refused: the old value, and why
    assert "CTL_SPEED must be" in recv(gcs, "STATUSTEXT").text
    gcs.mav.param_request_read_send(SYSID, 1, b"FS_GCS_ENABLE", -1)
    pv = recv(gcs, "PARAM_VALUE", lambda m: m.param_id == "FS_GCS_ENABLE")
    assert pv.param_type == mavlink.MAV_PARAM_TYPE_REAL32 and pv.param_value == 0.0  # see below


def test_integer_parameters_read_the_same_in_either_encoding(vehicle: Vehicle, gcs: mavutil.mavudp) -> None:
    """Regression (tests/test_interop.py): an INT32 PARAM_VALUE of 2 C-cast read as 1073741824 by
    MAVSDK, which decodes bytewise for any autopilot but ArduPilot, while MAVProxy C-casts for any
    but PX4. On the wire every parameter is REAL32, and a PARAM_SET is taken in either encoding."""
    gcs.mav.param_request_read_send(SYSID, 1, b"FS_BATT_ENABLE", -1)
    pv = recv(gcs, "PARAM_VALUE", lambda m: m.param_id == "FS_BATT_ENABLE")
    assert (pv.param_type, pv.param_value) == (mavlink.MAV_PARAM_TYPE_REAL32, 2.0)
    bytewise_3 = struct.unpack("<f", struct.pack("<i", 3))[0]  # a subnormal float
    for value, ptype, want in [(bytewise_3, mavlink.MAV_PARAM_TYPE_INT32, 3.0),  # PX4-style
                               (1.0, mavlink.MAV_PARAM_TYPE_INT32, 1.0),  # C-cast
                               (0.0, mavlink.MAV_PARAM_TYPE_REAL32, 0.0)]:
        gcs.mav.param_set_send(SYSID, 1, b"FS_BATT_ENABLE", value, ptype)
        pv = recv(gcs, "PARAM_VALUE", lambda m: m.param_id == "FS_BATT_ENABLE")
        assert (pv.param_type, pv.param_value) == (mavlink.MAV_PARAM_TYPE_REAL32, want)
        assert vehicle.endpoint.params.get("FS_BATT_ENABLE") == want
    gcs.mav.param_set_send(SYSID, 1, b"FS_BATT_ENABLE", 1.5, mavlink.MAV_PARAM_TYPE_REAL32)
    assert recv(gcs, "PARAM_VALUE", lambda m: m.param_id == "FS_BATT_ENABLE").param_value == 0.0
    assert "FS_BATT_ENABLE must be an integer" in recv(gcs, "STATUSTEXT").text


def test_no_fence_reads_as_no_breach(vehicle: Vehicle, gcs: mavutil.mavudp) -> None:
    """Regression (tests/test_interop.py): with the GEOFENCE health bit clear MAVProxy announced
    "fence breach" on connecting. As ArduPilot does for a fence it does not have: healthy, neither
    present nor enabled."""
    st = recv(gcs, "SYS_STATUS")
    fence = mavlink.MAV_SYS_STATUS_GEOFENCE
    assert st.onboard_control_sensors_health & fence
    assert not st.onboard_control_sensors_present & fence and not st.onboard_control_sensors_enabled & fence


def test_arming_is_refused_until_the_estimate_converges(vehicle: Vehicle, gcs: mavutil.mavudp) -> None:
    ack = command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == mavlink.MAV_RESULT_DENIED
    assert (ack.target_system, ack.target_component) == (255, 190)
    assert "no position estimate" in recv(gcs, "STATUSTEXT").text
    vehicle.converged()
    assert command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    hb = recv(gcs, "HEARTBEAT", lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb.system_status == mavlink.MAV_STATE_ACTIVE


@pytest.mark.parametrize("p2, p3, custom", [(3, 0, 3), (4, 4, 3), (16, 0, 16), (4, 3, 16)])
def test_set_mode_in_either_spelling(vehicle: Vehicle, gcs: mavutil.mavudp, p2: int, p3: int,
                                     custom: int) -> None:
    vehicle.converged()
    ack = command(gcs, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, p2, p3)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    recv(gcs, "HEARTBEAT", lambda m: m.custom_mode == custom)


def test_requests_intervals_and_unknown_commands(vehicle: Vehicle, gcs: mavutil.mavudp) -> None:
    ack = command(gcs, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    version = recv(gcs, "AUTOPILOT_VERSION")
    assert version.capabilities == CAPABILITIES
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert command(gcs, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION).result == 0
    recv(gcs, "HOME_POSITION")
    assert command(gcs, mavlink.MAV_CMD_REQUEST_MESSAGE, 9999).result == mavlink.MAV_RESULT_DENIED
    assert command(gcs, mavlink.MAV_CMD_NAV_TAKEOFF).result == mavlink.MAV_RESULT_UNSUPPORTED
    # ATTITUDE off, then back to its default
    ack = command(gcs, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, -1)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    # A heartbeat sent after the ACK marks where the stream must have stopped.
    recv(gcs, "HEARTBEAT")
    assert gcs.recv_match(type="ATTITUDE", blocking=True, timeout=1.0) is None
    command(gcs, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 0)
    recv(gcs, "ATTITUDE")


def test_global_position_is_the_exact_geodetic_conversion(vehicle: Vehicle, gcs: mavutil.mavudp) -> None:
    """GLOBAL_POSITION_INT within one unit (1e-7 deg) of pymap3d's exact conversion, near the origin
    and 2.5 km from it, in small steps and in jumps (the endpoint expands about an anchor)."""
    w = vehicle.endpoint.scenario.world
    points = [(0.0, 0.0), (3.0, -2.0), (30.0, 25.0), (49.0, -1.0), (2000.0, -1500.0), (2040.0, -1470.0),
              (2070.0, -1420.0), (-700.0, 900.0)]
    for k, (north, east) in enumerate(points):
        t = 100.0 + k
        vehicle.endpoint.update(Telemetry(t=t, eta=np.array([north, east, 5.0, 0.0, 0.3]), position_std=0.4,
                                          has_fix=True, sensors_seen={"imu": t, "depth": t}))
        msg = recv(gcs, "GLOBAL_POSITION_INT", lambda m, t=t: m.time_boot_ms == round(t * 1000))
        lat, lon, _ = pymap3d.ned2geodetic(north, east, 0.0, w.origin_lat, w.origin_lon, 0.0)
        assert abs(msg.lat - float(lat) * 1e7) <= 1.0, (north, east)
        assert abs(msg.lon - float(lon) * 1e7) <= 1.0, (north, east)
        assert msg.relative_alt == -5000


def test_messages_for_another_system_are_ignored(vehicle: Vehicle, gcs: mavutil.mavudp) -> None:
    gcs.mav.command_long_send(SYSID + 1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=1.0) is None
    # broadcast (0) is for everyone
    ack = command(gcs, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION, target=0)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED


KEY = key_from_passphrase("a shared secret")


@pytest.mark.parametrize("vehicle", [KEY], indirect=True)
def test_with_signing_unsigned_writes_are_refused(vehicle: Vehicle, gcs: mavutil.mavudp) -> None:
    vehicle.converged()
    hb = recv(gcs, "HEARTBEAT")
    assert hb.get_msgbuf()[2] & mavlink.MAVLINK_IFLAG_SIGNED  # telemetry goes out signed
    assert command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_DENIED
    gcs.mav.param_set_send(SYSID, 1, b"CTL_SPEED", 1.2, mavlink.MAV_PARAM_TYPE_REAL32)
    assert recv(gcs, "PARAM_VALUE", lambda m: m.param_id == "CTL_SPEED").param_value == pytest.approx(1.5)
    gcs.mav.mission_clear_all_send(SYSID, 1)
    assert recv(gcs, "MISSION_ACK").type == mavlink.MAV_MISSION_DENIED
    assert vehicle.endpoint.commander.mission  # the mission is still there
    # Signed with the key, the same command goes through.
    gcs.setup_signing(KEY, sign_outgoing=True)
    assert command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
