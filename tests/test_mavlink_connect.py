"""What ground stations ask of a vehicle on connect, over real UDP on loopback: QGroundControl's
connect sequence replayed message by message as its source sends it (``InitialConnectStateMachine``,
``ComponentInformationManager``, ``StandardModes``, ``GimbalController``), AUTOPILOT_VERSION's
capability bits read back against behaviour, message intervals and data streams, MAVLink FTP's
NAK and MAVProxy's parameter fetch, the standard modes and RTL."""

from __future__ import annotations

import struct
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink
from pymavlink.dialects.v20 import development as dev

from tests import endpoint_support
from tests.endpoint_support import SYSID, Vehicle, command, heartbeat_now, recv, until_second_heartbeat
from tests.test_interop import mavproxy
from tests.waiting import wait_for
from vehicle.mavlink.endpoint import CAPABILITIES

vehicle, gcs = endpoint_support.vehicle, endpoint_support.gcs  # the fixtures

ACCEPTED, DENIED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
SET_STANDARD = dev.MAV_CMD_DO_SET_STANDARD_MODE
QGC_SYSID, QGC_COMPID = 255, 190  # QGroundControl's ids
N_MODES = 8


_MARKER = 31337  # a message id no one has


def until_marker(conn: Any) -> list[Any]:
    """Every message the vehicle sends until it answers a marker (GET_MESSAGE_INTERVAL of an id no
    one has, answered by MESSAGE_INTERVAL): the vehicle handles a client's messages in order, so all
    replies to what was sent before are in. The marker's own ACK is left out."""
    conn.mav.command_long_send(SYSID, 1, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 0, _MARKER, 0, 0, 0, 0, 0, 0)
    got: list[Any] = []
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        m = conn.recv_match(blocking=True, timeout=0.5)
        if m is None:
            continue
        if m.get_type() == "MESSAGE_INTERVAL" and m.message_id == _MARKER:
            return got
        if not (m.get_type() == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL):
            got.append(m)
    pytest.fail("the vehicle never answered the marker request")


@pytest.fixture
def qgc(vehicle: Vehicle) -> Iterator[Any]:
    """A client with the development dialect (it decodes AVAILABLE_MODES), QGroundControl's ids."""
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{vehicle.port}", source_system=QGC_SYSID,
                                      source_component=QGC_COMPID, dialect="development")
    conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    try:
        yield conn
    finally:
        conn.close()


def request_message(conn: Any, msgid: int, p2: float = 0.0, component: int = 1) -> None:
    conn.mav.command_long_send(SYSID, component, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, msgid, p2, 0, 0, 0, 0, 0)


def test_qgroundcontrol_connect_sequence_one_ack_each_and_no_warning(vehicle: Vehicle, qgc: Any) -> None:
    """QGroundControl's connect requests, in its order: each command gets exactly one COMMAND_ACK
    with the right result, the messages it asked for follow, and no STATUSTEXT at all (today's
    vehicle sent eight warnings per connect)."""
    recv(qgc, "HEARTBEAT")
    sent: list[tuple[int, float]] = []

    def ask(msgid: int, p2: float = 0.0) -> None:
        request_message(qgc, msgid, p2)
        sent.append((mavlink.MAV_CMD_REQUEST_MESSAGE, msgid))

    ask(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)  # _stateRequestAutopilotVersion
    qgc.mav.command_long_send(SYSID, 1, mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION, 0, 1, 0, 0, 0, 0, 0, 0)
    sent.append((mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION, 0))
    ask(397)  # COMPONENT_METADATA, then on failure COMPONENT_INFORMATION (ComponentInformationManager)
    ask(395)
    for index in range(1, N_MODES + 1):  # StandardModes::requestMode, one index at a time
        ask(dev.MAVLINK_MSG_ID_AVAILABLE_MODES, index)
    for _ in range(6):  # GimbalController
        ask(mavlink.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION)
    ask(mavlink.MAVLINK_MSG_ID_CAMERA_INFORMATION)
    qgc.mav.param_request_list_send(SYSID, 1)
    for mission_type in (0, 1, 2):
        qgc.mav.mission_request_list_send(SYSID, 1, mission_type)
    got = until_marker(qgc)

    assert [m.text for m in got if m.get_type() == "STATUSTEXT"] == []
    acks = [m for m in got if m.get_type() == "COMMAND_ACK"]
    assert len(acks) == len(sent)
    assert all((a.target_system, a.target_component) == (QGC_SYSID, QGC_COMPID) for a in acks)
    results = [a.result for a in acks]
    want = ([ACCEPTED, UNSUPPORTED, DENIED, DENIED] + [ACCEPTED] * N_MODES + [DENIED] * 6 + [DENIED])
    assert results == want
    version = [m for m in got if m.get_type() == "AUTOPILOT_VERSION"]
    assert len(version) == 1 and version[0].capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    modes = [m for m in got if m.get_type() == "AVAILABLE_MODES"]
    assert [m.mode_index for m in modes] == list(range(1, N_MODES + 1))
    assert {m.number_modes for m in modes} == {N_MODES}
    params = [m for m in got if m.get_type() == "PARAM_VALUE"]
    assert len(params) == len(vehicle.endpoint.params)
    counts = sorted((m.mission_type, m.count) for m in got if m.get_type() == "MISSION_COUNT")
    assert counts == [(0, len(vehicle.endpoint.missions.items)), (1, 0), (2, 0)]


def test_a_message_for_another_component_is_not_acted_on(vehicle: Vehicle, qgc: Any) -> None:
    """A camera's REQUEST_MESSAGE (component 100) and an ARM for the gimbal (154) are not ours."""
    request_message(qgc, mavlink.MAVLINK_MSG_ID_CAMERA_INFORMATION, component=mavlink.MAV_COMP_ID_CAMERA)
    vehicle.converged()
    qgc.mav.command_long_send(SYSID, mavlink.MAV_COMP_ID_GIMBAL, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                              1, 0, 0, 0, 0, 0, 0)
    got = until_marker(qgc)
    assert [m for m in got if m.get_type() == "COMMAND_ACK"] == []
    assert not vehicle.endpoint.commander.armed


def test_capability_bits_are_what_the_vehicle_does(vehicle: Vehicle, qgc: Any) -> None:
    """Every bit set is exercised; the bits for what the vehicle does not do (FTP, fence, rally,
    terrain, attitude or local setpoints) are clear, and FTP is answered with a NAK."""
    request_message(qgc, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    caps = recv(qgc, "AUTOPILOT_VERSION").capabilities
    assert caps == CAPABILITIES
    expected = {mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT, mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT,
                mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT, mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2, mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST,
                mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT}
    assert {1 << i for i in range(32) if caps >> i & 1} == expected
    # MAVLINK2: the framing; PARAM_FLOAT: REAL32 values.
    hb = recv(qgc, "HEARTBEAT")
    assert hb.get_msgbuf()[0] == 0xFD
    qgc.mav.param_request_read_send(SYSID, 1, b"FORM_SHAPE", -1)
    assert recv(qgc, "PARAM_VALUE").param_type == mavlink.MAV_PARAM_TYPE_REAL32
    # MISSION_INT and MISSION_FLOAT: items served in either form, each answered in kind.
    qgc.mav.mission_request_int_send(SYSID, 1, 0)
    assert recv(qgc, "MISSION_ITEM_INT").seq == 0
    qgc.mav.mission_request_send(SYSID, 1, 0)
    assert recv(qgc, "MISSION_ITEM").seq == 0
    # COMMAND_INT: answered.
    qgc.mav.command_int_send(SYSID, 1, 0, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 0,
                             mavlink.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0)
    assert recv(qgc, "COMMAND_ACK").result == ACCEPTED
    # SET_POSITION_TARGET_GLOBAL_INT: flown (GUIDED).
    vehicle.converged()
    home = recv(qgc, "HOME_POSITION")
    qgc.mav.set_position_target_global_int_send(0, SYSID, 1, mavlink.MAV_FRAME_GLOBAL_INT, 0, home.latitude,
                                                home.longitude, -5.0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert heartbeat_now(qgc).custom_mode == 4
    # No FTP: a NAK at once. No fence or rally: empty lists.
    assert not caps & mavlink.MAV_PROTOCOL_CAPABILITY_FTP
    open_ro = struct.pack("<HBBBBBBI", 7, 0, 4, 18, 0, 0, 0, 0) + b"@PARAM/param.pck\0\0"
    qgc.mav.file_transfer_protocol_send(0, SYSID, 1, list(open_ro.ljust(251, b"\0")))
    reply = recv(qgc, "FILE_TRANSFER_PROTOCOL")
    seq, _session, opcode, size, req_opcode = struct.unpack_from("<HBBBB", bytes(reply.payload))
    assert (seq, opcode, size, req_opcode, reply.payload[12]) == (8, 129, 1, 4, 10)  # NAK FileNotFound
    assert (reply.target_system, reply.target_component) == (QGC_SYSID, QGC_COMPID)


def test_message_intervals_and_data_streams(vehicle: Vehicle, gcs: Any) -> None:
    """GET_MESSAGE_INTERVAL answers MESSAGE_INTERVAL; REQUEST_DATA_STREAM sets its group's messages
    (MAVProxy's ``set streamrate``); HEARTBEAT cannot be switched off by either."""

    def interval(msgid: int) -> int:
        assert command(gcs, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, msgid).result == ACCEPTED
        return recv(gcs, "MESSAGE_INTERVAL", lambda m: m.message_id == msgid).interval_us

    assert interval(mavlink.MAVLINK_MSG_ID_ATTITUDE) == 100_000
    assert interval(mavlink.MAVLINK_MSG_ID_HEARTBEAT) == 1_000_000
    assert interval(mavlink.MAVLINK_MSG_ID_GPS_RAW_INT) == 1_000_000
    assert interval(mavlink.MAVLINK_MSG_ID_CAMERA_INFORMATION) == 0  # not available
    gcs.mav.request_data_stream_send(SYSID, 1, mavlink.MAV_DATA_STREAM_POSITION, 4, 1)
    assert interval(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT) == 250_000
    assert interval(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED) == 250_000
    assert interval(mavlink.MAVLINK_MSG_ID_ATTITUDE) == 100_000  # another group
    gcs.mav.request_data_stream_send(SYSID, 1, mavlink.MAV_DATA_STREAM_ALL, 0, 0)
    assert interval(mavlink.MAVLINK_MSG_ID_ATTITUDE) == -1
    assert interval(mavlink.MAVLINK_MSG_ID_SYS_STATUS) == -1
    assert interval(mavlink.MAVLINK_MSG_ID_HEARTBEAT) == 1_000_000
    off = command(gcs, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_HEARTBEAT, -1)
    assert off.result == DENIED
    after = until_second_heartbeat(gcs)  # over a second of streams: no ATTITUDE, HEARTBEAT still on
    assert "ATTITUDE" not in after and "SYS_STATUS" not in after, after
    gcs.mav.request_data_stream_send(SYSID, 1, mavlink.MAV_DATA_STREAM_EXTRA1, 5, 1)
    assert interval(mavlink.MAVLINK_MSG_ID_ATTITUDE) == 200_000
    recv(gcs, "ATTITUDE")


def test_mavproxy_parameter_fetch_falls_back_from_ftp_at_once(vehicle: Vehicle, tmp_path: Path) -> None:
    """MAVProxy asks MAVFTP for ``@PARAM/param.pck`` first; the NAK sends it to the parameter
    protocol at once, with no FTP time-out."""
    with mavproxy(vehicle.port, tmp_path) as mp:
        started = time.monotonic()
        line = mp.expect("Received", timeout=30.0)
        took = time.monotonic() - started
        assert f"Received {len(vehicle.endpoint.params)} parameters" in line
        assert "(ftp)" not in line
        assert "FTP: request timed out" not in mp.output()
        assert took < 15.0, took


def test_standard_modes_current_mode_and_set_standard_mode(vehicle: Vehicle, qgc: Any) -> None:
    """AVAILABLE_MODES lists every mode with its standard id; CURRENT_MODE streams and follows every
    change; DO_SET_STANDARD_MODE switches; a standard or PX4-style RTL is the return to launch."""
    request_message(qgc, dev.MAVLINK_MSG_ID_AVAILABLE_MODES, 0)  # all at once
    modes = {}
    while len(modes) < N_MODES:
        m = recv(qgc, "AVAILABLE_MODES")
        modes[m.mode_name] = (m.standard_mode, m.custom_mode)
    assert modes == {"MANUAL": (0, 19), "STABILIZE": (0, 0),
                     "DEPTH_HOLD": (dev.MAV_STANDARD_MODE_ALTITUDE_HOLD, 2),
                     "POSHOLD": (dev.MAV_STANDARD_MODE_POSITION_HOLD, 16),
                     "AUTO": (dev.MAV_STANDARD_MODE_MISSION, 3),
                     "RTL": (dev.MAV_STANDARD_MODE_SAFE_RECOVERY, 6), "GUIDED": (0, 4),
                     "SURFACE": (dev.MAV_STANDARD_MODE_LAND, 9)}
    assert len({custom for _, custom in modes.values()}) == N_MODES  # QGroundControl keys them by custom mode
    beyond = command(qgc, mavlink.MAV_CMD_REQUEST_MESSAGE, dev.MAVLINK_MSG_ID_AVAILABLE_MODES, N_MODES + 1)
    assert beyond.result == DENIED
    request_message(qgc, dev.MAVLINK_MSG_ID_AVAILABLE_MODES_MONITOR)
    assert recv(qgc, "AVAILABLE_MODES_MONITOR").seq == 0
    first = recv(qgc, "CURRENT_MODE", timeout=3.0)  # 0.5 Hz
    assert (first.standard_mode, first.custom_mode) == (0, 19)
    vehicle.converged()
    assert command(qgc, SET_STANDARD, dev.MAV_STANDARD_MODE_POSITION_HOLD).result == ACCEPTED
    changed = recv(qgc, "CURRENT_MODE", timeout=1.0)  # on the change, not 2 s later
    assert (changed.standard_mode, changed.custom_mode) == (dev.MAV_STANDARD_MODE_POSITION_HOLD, 16)
    assert command(qgc, SET_STANDARD, dev.MAV_STANDARD_MODE_ORBIT).result == DENIED
    c = vehicle.endpoint.commander
    # PX4-style AUTO.RTL (MAVSDK's return_to_launch spelling): home, not a go-to.
    ack = command(qgc, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 5)
    assert ack.result == ACCEPTED
    assert c.returning and heartbeat_now(qgc).custom_mode == 6
    target = c.plan().route.waypoints[-1]
    assert target.tolist() == pytest.approx(c.formation_home.tolist())
    rtl = recv(qgc, "CURRENT_MODE", lambda m: m.standard_mode == dev.MAV_STANDARD_MODE_SAFE_RECOVERY)
    assert rtl.custom_mode == 6
    assert command(qgc, SET_STANDARD, dev.MAV_STANDARD_MODE_MISSION).result == ACCEPTED
    assert not c.returning and heartbeat_now(qgc).custom_mode == 3
    assert command(qgc, SET_STANDARD, dev.MAV_STANDARD_MODE_SAFE_RECOVERY).result == ACCEPTED
    assert c.returning


def test_a_common_dialect_client_reads_the_stream_past_the_development_messages(vehicle: Vehicle,
                                                                                  gcs: Any) -> None:
    """The standard-modes messages are unknown to a ``common``/``ardupilotmega`` client: it skips them
    and keeps parsing (HEARTBEAT after CURRENT_MODE and AVAILABLE_MODES)."""
    request_message(gcs, dev.MAVLINK_MSG_ID_AVAILABLE_MODES, 0)
    request_message(gcs, dev.MAVLINK_MSG_ID_CURRENT_MODE)
    assert recv(gcs, "COMMAND_ACK").result == ACCEPTED
    got = until_marker(gcs)
    assert any(m.get_type() == "COMMAND_ACK" for m in got)
    assert heartbeat_now(gcs).custom_mode == 19


def test_mavproxy_set_streamrate_and_signing_setup(vehicle: Vehicle, tmp_path: Path) -> None:
    """MAVProxy's ``set streamrate`` (REQUEST_DATA_STREAM for every group) sets the vehicle's rates;
    its ``signing setup`` on a vehicle without signing is refused and it prints why."""
    schedule = vehicle.endpoint.schedule
    with mavproxy(vehicle.port, tmp_path) as mp:
        mp.expect("Received", timeout=30.0)  # connected, parameters fetched
        mp.send("set streamrate 2")
        wait_for("streamrate 2 Hz", lambda: schedule.interval_us(mavlink.MAVLINK_MSG_ID_ATTITUDE) == 500_000,
                 15.0)
        assert schedule.interval_us(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT) == 500_000
        assert schedule.interval_us(mavlink.MAVLINK_MSG_ID_HEARTBEAT) == 1_000_000
        mp.send("module load signing")
        mp.send("signing setup notsecret")
        mp.expect("signing setup refused: vehicle has no signing key", timeout=15.0)
