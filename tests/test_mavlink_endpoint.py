"""The vehicle's MAVLink endpoint against a pymavlink ground station over real UDP on loopback:
exact exchanges for identity, parameters, commands, message rates, addressing and signing.

The endpoint is driven as the vehicle loop drives it (a thread draining the link's queue, calling
``handle`` and ``poll``); the vehicle's state is set through ``update`` as a control tick would."""

from __future__ import annotations

import math
import struct
import time

import numpy as np
import pymap3d
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from common.mavlink.signing import key_from_passphrase
from tests import endpoint_support
from tests.endpoint_support import SYSID, Vehicle, command, heartbeat_now, recv, until_second_heartbeat
from vehicle.mavlink.endpoint import CAPABILITIES, Telemetry

vehicle, gcs = endpoint_support.vehicle, endpoint_support.gcs  # the fixtures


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
    assert (pv.param_type, pv.param_value) == (mavlink.MAV_PARAM_TYPE_REAL32, 3.0)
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
    assert heartbeat_now(gcs).custom_mode == custom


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
    # Everything after the ACK up to the second 1 Hz HEARTBEAT (a second or more of the vehicle's
    # streams, ten ATTITUDE periods) holds no ATTITUDE.
    after = until_second_heartbeat(gcs)
    assert "ATTITUDE" not in after, after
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
    # broadcast (0) is for everyone; its ACK is the first (the endpoint answers in order)
    gcs.mav.command_long_send(0, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, mavlink.MAVLINK_MSG_ID_HOME_POSITION,
                              0, 0, 0, 0, 0, 0)
    ack = recv(gcs, "COMMAND_ACK")
    assert (ack.command, ack.result) == (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_RESULT_ACCEPTED)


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


NAN, INF = math.nan, math.inf
ACCEPTED, DENIED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED
HOME_LAT, HOME_LON = 59.9005, 10.7005  # near the paper scenario's origin
#: Every command the endpoint takes, and an unknown one: valid parameters, and the positions
#: (0-based) it reads. A non-finite value in a position it reads is DENIED, anywhere else ignored.
COMMANDS: list[tuple[int, tuple[float, ...], set[int]]] = [
    (mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, (), set()),
    (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1,), {0}),
    (mavlink.MAV_CMD_DO_SET_MODE, (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 16, 0), {0, 1, 2}),
    (mavlink.MAV_CMD_DO_CHANGE_SPEED, (1, 1.2, -1), {1}),
    (mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, (0,), {0}),
    (mavlink.MAV_CMD_MISSION_START, (0, 0), {0}),
    (mavlink.MAV_CMD_DO_REPOSITION, (-1, 0, 0, NAN, HOME_LAT, HOME_LON, -5), {4, 5, 6}),
    (mavlink.MAV_CMD_REQUEST_MESSAGE, (mavlink.MAVLINK_MSG_ID_HOME_POSITION,), {0}),
    (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (mavlink.MAVLINK_MSG_ID_ATTITUDE, 100_000), {0, 1}),
    (mavlink.MAV_CMD_GET_HOME_POSITION, (), set()),
    (mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, (1,), set()),
    (31000, (), set()),
]


def command_int(conn: mavutil.mavudp, cmd: int, *p: float,
                frame: int = mavlink.MAV_FRAME_GLOBAL_INT) -> mavlink.MAVLink_message:
    q = list(p) + [0.0] * (7 - len(p))
    conn.mav.command_int_send(SYSID, 1, frame, cmd, 0, 0, *q[:4], round(q[4] * 1e7), round(q[5] * 1e7), q[6])
    return recv(conn, "COMMAND_ACK", lambda m: m.command == cmd)


def test_non_finite_parameters_are_answered_never_raised(vehicle: Vehicle, gcs: mavutil.mavudp) -> None:
    """Regression: ``int(NaN)`` of a parameter raised ValueError and killed the vehicle's loop. A NaN
    or infinity in every parameter position of every command, as COMMAND_LONG and (params 1-4 and 7:
    x and y are integers) COMMAND_INT: each is answered, DENIED where the command reads the value,
    except DO_REPOSITION's altitude, where NaN means "keep the depth"."""
    vehicle.converged()
    for cmd, valid, reads in COMMANDS:
        base = list(valid) + [0.0] * (7 - len(valid))
        for i in range(7):
            for bad in (NAN, INF, -INF):
                p = base.copy()
                p[i] = bad
                if cmd == 31000:
                    want = mavlink.MAV_RESULT_UNSUPPORTED
                elif cmd == mavlink.MAV_CMD_DO_REPOSITION and i == 6 and math.isnan(bad):
                    want = ACCEPTED
                else:
                    want = DENIED if i in reads else ACCEPTED
                assert command(gcs, cmd, *p).result == want, (cmd, p)
                if i not in (4, 5):
                    assert command_int(gcs, cmd, *p).result == want, (cmd, p)
    # Still answering.
    gcs.mav.param_request_read_send(SYSID, 1, b"CTL_SPEED", -1)
    assert recv(gcs, "PARAM_VALUE", lambda m: m.param_id == "CTL_SPEED").param_value == pytest.approx(1.2)
    recv(gcs, "HEARTBEAT")
    assert vehicle.thread.is_alive()


def set_encoding(gcs: mavutil.mavudp, encoding: int) -> None:
    gcs.mav.param_set_send(SYSID, 1, b"MAV_MODE_ENC", encoding, mavlink.MAV_PARAM_TYPE_REAL32)
    assert recv(gcs, "PARAM_VALUE", lambda m: m.param_id == "MAV_MODE_ENC").param_value == encoding


PX4_LOITER, PX4_MISSION = 4 << 16 | 3 << 24, 4 << 16 | 4 << 24


@pytest.mark.parametrize("encoding, p2, p3, custom", [
    (0, 1, 0, None),  # ArduSub ACRO (flew MANUAL)
    (0, 7, 0, None),  # ArduSub CIRCLE (flew STABILIZE)
    (0, 6, 0, 6),  # RTL (ArduCopter's number, free in ArduSub): the return to launch
    (0, 5, 0, None), (0, 4, 1, None), (0, 3.5, 0, None),
    (0, 19, 0, 19), (0, 4, 4, 3), (0, 4, 3, 16),  # the PX4 sub-modes in either encoding
    (1, 3, 0, PX4_LOITER),  # POSCTL: POSHOLD (flew AUTO)
    (1, 5, 0, None), (1, 4, 0, None), (1, 16, 0, None), (1, 19, 0, None),
    (1, 1, 0, 1 << 16), (1, 7, 0, 7 << 16), (1, 6, 0, 6 << 16), (1, 4, 4, PX4_MISSION),
])
def test_do_set_mode_takes_only_the_modes_the_vehicle_has(vehicle: Vehicle, gcs: mavutil.mavudp,
                                                          encoding: int, p2: float, p3: float,
                                                          custom: int | None) -> None:
    """DO_SET_MODE's ``param2`` without a sub-mode is read in the vehicle's own encoding
    (``MAV_MODE_ENC``): the numbers the two spellings share mean different modes."""
    vehicle.converged()
    set_encoding(gcs, encoding)
    before = heartbeat_now(gcs).custom_mode
    ack = command(gcs, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, p2, p3)
    if custom is None:
        assert ack.result == DENIED
        assert recv(gcs, "STATUSTEXT").text == f"no such mode: {p2:g}/{p3:g}"
        assert heartbeat_now(gcs).custom_mode == before
    else:
        assert ack.result == ACCEPTED
        assert heartbeat_now(gcs).custom_mode == custom


def test_set_mode_message_in_either_spelling_or_refused(vehicle: Vehicle, gcs: mavutil.mavudp) -> None:
    """SET_MODE has no ACK: a mode the vehicle has is taken, any other leaves the mode and says why."""
    vehicle.converged()
    custom_enabled = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    gcs.mav.set_mode_send(SYSID, custom_enabled, 16)  # ArduSub POSHOLD
    assert heartbeat_now(gcs).custom_mode == 16
    gcs.mav.set_mode_send(SYSID, custom_enabled, PX4_MISSION)  # PX4 AUTO.MISSION
    assert heartbeat_now(gcs).custom_mode == 3
    for base, custom in [(custom_enabled, 7), (custom_enabled, 5 << 16), (0, 16)]:
        gcs.mav.set_mode_send(SYSID, base, custom)
        assert recv(gcs, "STATUSTEXT").text.startswith("set mode refused: ")
        assert heartbeat_now(gcs).custom_mode == 3


def test_message_intervals_are_clamped_to_the_fastest_rate(vehicle: Vehicle, gcs: mavutil.mavudp) -> None:
    """Regression: an interval of 1 us was taken as it stood and streamed ATTITUDE some 3000 times a
    second. Shorter than 20000 us (50 Hz, the SR_* maximum) is accepted and flown at 50 Hz."""
    ack = command(gcs, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 1)
    assert ack.result == ACCEPTED
    arrivals = []
    for _ in range(26):
        recv(gcs, "ATTITUDE")
        arrivals.append(time.monotonic())
    # 20 periods after the first few (sent before the ACK, or queued): 0.4 s at 50 Hz, 2 s at the default.
    assert 0.3 < arrivals[-1] - arrivals[5] < 1.0


def reassembled(gcs: mavutil.mavudp, n: int) -> list[tuple[int, str]]:
    """The next ``n`` STATUSTEXTs, chunks joined, as (id, text) in the order they completed."""
    texts, partial = [], {}
    while len(texts) < n:
        msg = recv(gcs, "STATUSTEXT")
        if msg.id == 0:
            texts.append((0, msg.text))
            continue
        chunks = partial.setdefault(msg.id, [])
        assert msg.chunk_seq == len(chunks)
        chunks.append(msg.text)
        if len(msg.text) < 50:
            texts.append((msg.id, "".join(partial.pop(msg.id))))
    return texts


def position_target(gcs: mavutil.mavudp, frame: int, mask: int, lat: float, lon: float, alt: float) -> None:
    gcs.mav.set_position_target_global_int_send(0, SYSID, 1, frame, mask, round(lat * 1e7), round(lon * 1e7),
                                                alt, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


_G, _R, _T = (mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
              mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)
_XYZ = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
        | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE)


@pytest.mark.parametrize("frame, mask, lat, lon, alt, refusal", [
    (_G, 0, HOME_LAT, HOME_LON, -5.0, None),
    (_R, 0, HOME_LAT, HOME_LON, -5.0, None),
    (mavlink.MAV_FRAME_GLOBAL, 0, HOME_LAT, HOME_LON, -5.0, None),
    (_G, mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE, HOME_LAT, HOME_LON, NAN, None),  # keeps its depth
    (_G, _XYZ, 0.0, 0.0, 0.0, "position target: velocity and acceleration setpoints are not supported"),
    (_G, mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE, HOME_LAT, HOME_LON, -5.0,
     "position target: velocity and acceleration setpoints are not supported"),
    (_G, 0, 0.0, 0.0, NAN, "position target: altitude missing"),
    (_G, 0, HOME_LAT, HOME_LON, INF, "position target: altitude missing"),
    (_G, 0, 91.0, HOME_LON, -5.0, "reposition: latitude/longitude missing or out of range"),
    (_T, 0, HOME_LAT, HOME_LON, -5.0, "position target: frame 11 not supported"),
    (mavlink.MAV_FRAME_LOCAL_NED, 0, HOME_LAT, HOME_LON, -5.0, "position target: frame 1 not supported"),
])
def test_position_target_honours_type_mask_and_frame(vehicle: Vehicle, gcs: mavutil.mavudp, frame: int,
                                                     mask: int, lat: float, lon: float, alt: float,
                                                     refusal: str | None) -> None:
    """Regression: SET_POSITION_TARGET_GLOBAL_INT ignored type_mask and frame, and a velocity-only
    setpoint (lat = lon = 0) sent the formation to 0 N 0 E."""
    vehicle.converged()
    position_target(gcs, frame, mask, lat, lon, alt)
    if refusal is None:
        assert recv(gcs, "STATUSTEXT").text.startswith("going to N ")
        assert heartbeat_now(gcs).custom_mode == 4  # GUIDED
    else:
        assert [text for _, text in reassembled(gcs, 1)] == [refusal]
        assert heartbeat_now(gcs).custom_mode == 19  # still MANUAL


def test_long_statustext_is_sent_in_chunks(vehicle: Vehicle, gcs: mavutil.mavudp) -> None:
    """Regression: a text was cut at 50 characters. Longer ones go as chunks (MAVLink 2: one nonzero
    id, chunk_seq from 0, the last chunk shorter than 50 -- empty after a multiple of 50)."""
    recv(gcs, "HEARTBEAT")  # the vehicle knows this client
    texts = ["short", "x" * 50, "".join(chr(65 + i % 26) for i in range(51)), "y" * 100, "z" * 137]
    for text in texts:
        vehicle.endpoint.statustext(mavlink.MAV_SEVERITY_INFO, text)
    got = reassembled(gcs, len(texts))
    assert [t for _, t in got] == texts
    ids = [i for i, _ in got]
    assert ids[:2] == [0, 0] and 0 not in ids[2:] and len(set(ids[2:])) == 3
