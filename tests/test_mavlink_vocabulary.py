"""The MAVLink vocabulary the vehicle and the ground station share (common/mavlink/), pinned exactly.

Every expected value here comes from outside Shoal: numbers written from the MAVLink definitions
(common.xml's MAV_FRAME, MISSION_ITEM_INT's field descriptions), from ArduPilot's ArduSub mode
numbers (pymavlink's generated ``ardupilotmega`` SUB_MODE enum and ``mavutil.mode_mapping_sub``),
from PX4's ``px4_custom_mode.h`` (as ``mavutil.PX4_CUSTOM_*`` and ``mavutil.interpret_px4_mode``),
from hashlib and MAVProxy's own ``passphrase_to_key``, from pymavlink's signing on a real UDP link,
and from the bytes pymavlink packs. A change to common/mavlink/ that moves any of them -- an
off-by-one, a swapped mode number, another rounding, a dropped frame -- fails here. The last tests
pin who may import what (the vocabulary pymavlink only, the ground station no vehicle code, the
operator side not the MAVLink face).
"""

from __future__ import annotations

import ast
import hashlib
import math
import struct
import sys
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega
from pymavlink.dialects.v20 import common as mavlink

import gcs  # noqa: F401  (MAVLink 2 before pymavlink's mavutil connections)
from common.mavlink import modes
from common.mavlink.mission_item import (
    GLOBAL_FRAMES,
    LOCAL_FRAMES,
    MISSION_FRAME,
    TERRAIN_FRAMES,
    MissionItem,
    MissionItemError,
    f32,
    has_location,
    round_half_away,
    xy_from_int,
    xy_scale,
    xy_to_int,
)
from common.mavlink.params import decode_param, decode_param_set, encode_param, is_integer_type, param_id
from common.mavlink.signing import SigningKeyError, key_from_passphrase, key_from_passphrase_file
from gcs.modes import ModeStyle, detect_style, mode_name, mode_request
from vehicle.mavlink import mission_server
from vehicle.operator.modes import FlightMode, base_mode, custom_mode, mode_from_command, mode_from_custom

M = mavlink
WAYPOINT = M.MAV_CMD_NAV_WAYPOINT  # has a location
SPEED = M.MAV_CMD_DO_CHANGE_SPEED  # has none

# ---- frames ------------------------------------------------------------------------------------------

#: MAV_FRAME numbers from common.xml.
SPEC_GLOBAL = {0: "GLOBAL", 3: "GLOBAL_RELATIVE_ALT", 5: "GLOBAL_INT", 6: "GLOBAL_RELATIVE_ALT_INT",
               10: "GLOBAL_TERRAIN_ALT", 11: "GLOBAL_TERRAIN_ALT_INT"}
SPEC_LOCAL = {1: "LOCAL_NED", 4: "LOCAL_ENU", 7: "LOCAL_OFFSET_NED", 8: "BODY_NED", 9: "BODY_OFFSET_NED",
              20: "LOCAL_FRD", 21: "LOCAL_FLU"}


def test_frame_sets_are_the_spec_frames() -> None:
    assert set(SPEC_GLOBAL) == GLOBAL_FRAMES
    assert set(SPEC_LOCAL) == LOCAL_FRAMES
    assert {10, 11} == TERRAIN_FRAMES
    assert MISSION_FRAME == 2
    for number, name in {**SPEC_GLOBAL, **SPEC_LOCAL, 2: "MISSION"}.items():
        assert M.enums["MAV_FRAME"][number].name == f"MAV_FRAME_{name}"
    # The vehicle flies the global frames whose z is above the sea surface, not the terrain ones.
    assert {0, 3, 5, 6} == mission_server.GLOBAL_FRAMES


@pytest.mark.parametrize("frame", sorted(SPEC_GLOBAL))
def test_every_global_frame_carries_degE7_both_ways(frame: int) -> None:
    item = MissionItem.from_degrees(0, frame, WAYPOINT, [0, 0, 0, 0, 47.3977419, -122.0840575, -5.0])
    assert (item.x, item.y) == (473977419, -1220840575)
    assert (item.lat, item.lon) == (47.3977419, -122.0840575)
    assert item.is_global and xy_scale(frame, WAYPOINT) == 1e7
    assert xy_from_int(473977419, frame, WAYPOINT) == 473977419 / 1e7
    # A command without a location in the same frame: parameters 5/6 unscaled, as ArduPilot and MAVProxy.
    do = MissionItem.from_degrees(0, frame, SPEED, [0, 1.5, -1, 0, 3.0, -2.5, 0])
    assert (do.x, do.y, do.lat, do.lon) == (3, -3, 3.0, -3.0) and not do.is_global


@pytest.mark.parametrize("frame", sorted(SPEC_LOCAL))
def test_every_local_frame_carries_metres_times_1e4_both_ways(frame: int) -> None:
    item = MissionItem.from_degrees(0, frame, WAYPOINT, [0, 0, 0, 0, 12.5, -0.00005, -5.0])
    assert (item.x, item.y) == (125000, -1)  # -0.5 x 1e-4 m: halves away from zero
    assert (item.lat, item.lon) == (12.5, -0.0001)
    assert xy_scale(frame, WAYPOINT) == 1e4 and not item.is_global


def test_the_mission_frame_and_unknown_frames_carry_integers() -> None:
    for frame in (MISSION_FRAME, 12, 255):  # BODY_FRD (12) names no coordinates for a mission item
        assert xy_scale(frame, WAYPOINT) is None
        assert MissionItem.from_degrees(0, frame, WAYPOINT, [0, 0, 0, 0, 7.5, -7.5, 0]).x == 8
    assert has_location(WAYPOINT) and has_location(M.MAV_CMD_NAV_LOITER_TIME)
    assert not has_location(SPEED) and not has_location(M.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    assert not has_location(31999)


# ---- int/float conversions -------------------------------------------------------------------------------


@pytest.mark.parametrize("value, expected", [
    (0.5, 1), (-0.5, -1), (1.5, 2), (2.5, 3), (-2.5, -3), (0.49999999999999994, 0),
    (-0.49999999999999994, 0), (0.4999999, 0), (0.5000001, 1), (2147483646.5, 2147483647),
    (-2147483647.5, -2147483648), (1e-300, 0), (-0.0, 0), (7.0, 7),
])
def test_rounding_is_half_away_from_zero_exactly(value: float, expected: int) -> None:
    assert round_half_away(value) == expected
    assert type(round_half_away(value)) is int


@pytest.mark.parametrize("deg, e7", [
    (2.5e-7, 3), (-2.5e-7, -3), (1.5e-7, 2), (-1.5e-7, -2), (4.75e-6, 48), (0.0, 0),
    (90.0, 900_000_000), (-180.0, -1_800_000_000), (47.3977419, 473_977_419),
])
def test_degrees_to_degE7(deg: float, e7: int) -> None:
    assert xy_to_int(deg, M.MAV_FRAME_GLOBAL, WAYPOINT) == e7


def test_int32_range_is_checked_on_the_rounded_value() -> None:
    # Unscaled (no location), so the boundaries are exact.
    assert xy_to_int(2147483647.4, M.MAV_FRAME_MISSION, SPEED) == 2**31 - 1
    assert xy_to_int(-2147483648.4, M.MAV_FRAME_MISSION, SPEED) == -(2**31)
    for bad in (2147483647.5, -2147483648.5, math.nan, math.inf, -math.inf):
        with pytest.raises(MissionItemError) as info:
            xy_to_int(bad, M.MAV_FRAME_MISSION, SPEED)
        assert info.value.result == M.MAV_MISSION_INVALID_PARAM5_X
    with pytest.raises(MissionItemError) as info:
        MissionItem.from_degrees(0, 0, WAYPOINT, [0, 0, 0, 0, 0.0, 214.75, 0])  # 2147500000 > int32
    assert info.value.result == M.MAV_MISSION_INVALID_PARAM6_Y
    assert MissionItem.from_degrees(0, 0, WAYPOINT, [0, 0, 0, 0, 0.0, 214.748, 0]).y == 2147480000


def test_fields_hold_what_mission_item_int_carries() -> None:
    base: dict[str, Any] = {"seq": 0, "frame": 0, "command": WAYPOINT}
    for name, lo, hi in (("seq", 0, 0xFFFF), ("frame", 0, 0xFF), ("command", 0, 0xFFFF), ("current", 0, 0xFF),
                         ("autocontinue", 0, 0xFF), ("mission_type", 0, 0xFF), ("x", -(2**31), 2**31 - 1),
                         ("y", -(2**31), 2**31 - 1)):
        assert getattr(MissionItem(**{**base, name: lo}), name) == lo
        assert getattr(MissionItem(**{**base, name: hi}), name) == hi
        for bad in (lo - 1, hi + 1):
            with pytest.raises(ValueError, match=name):
                MissionItem(**{**base, name: bad})
    # float32: rounded when made, refused beyond its range; NaN and the infinities kept.
    item = MissionItem(**base, param1=0.1, z=-12.3)
    assert item.param1 == struct.unpack("<f", struct.pack("<f", 0.1))[0] == 0.10000000149011612
    assert item.z == struct.unpack("<f", struct.pack("<f", -12.3))[0]
    assert f32(3.4028235e38) == 3.4028234663852886e38  # rounds to FLT_MAX: representable
    for bad in (3.5e38, -1e39):
        with pytest.raises(ValueError, match="float32"):
            f32(bad)
    assert math.isnan(f32(math.nan)) and f32(-math.inf) == -math.inf
    # NaN (leave unchanged) equals NaN: an item equals its download.
    a, b = MissionItem(**base, param4=math.nan), MissionItem(**base, param4=math.nan)
    assert a == b and hash(a) == hash(b) and a != MissionItem(**base, param4=0.0)


def test_messages_round_trip_on_the_wire() -> None:
    send, recv = M.MAVLink(None, 255, 190), M.MAVLink(None)

    def wire(msg: Any) -> Any:
        return recv.decode(bytearray(msg.pack(send)))

    item = MissionItem(4, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, WAYPOINT, 1, 1, 0.0, 2.0, 0.0, math.nan,
                       473977419, -1220840575, -12.5)
    int_msg = wire(item.to_message(1, 1))
    assert int_msg.get_type() == "MISSION_ITEM_INT" and (int_msg.x, int_msg.y) == (473977419, -1220840575)
    assert MissionItem.from_message(int_msg) == item
    float_msg = wire(item.to_float_message(1, 1))
    assert float_msg.get_type() == "MISSION_ITEM"
    assert float_msg.x == struct.unpack("<f", struct.pack("<f", 47.3977419))[0]
    back = MissionItem.from_message(float_msg)
    assert back.x == round_half_away(float_msg.x * 1e7) and abs(back.x - item.x) < 40  # float32's step
    assert back == replace(item, x=back.x, y=back.y)  # every other field as it was
    nan_x = wire(M.MAVLink_mission_item_message(1, 1, 0, 0, WAYPOINT, 0, 1, 0, 0, 0, 0, math.nan, 8.0, -1.0))
    with pytest.raises(MissionItemError) as info:
        MissionItem.from_message(nan_x)
    assert info.value.result == M.MAV_MISSION_INVALID_PARAM5_X
    with pytest.raises(TypeError):
        MissionItem.from_message(wire(M.MAVLink_mission_count_message(1, 1, 3, 0)))


def test_latitude_and_longitude_limits_are_90_and_180_degrees() -> None:
    limits = mission_server.MissionLimits(capacity=4, max_depth=50.0)

    def result(x: int, y: int) -> int:
        return mission_server.validate_item(MissionItem(0, 5, WAYPOINT, 0, 1, 0, 0, 0, 0, x, y, -1.0), limits)

    assert result(900_000_000, -1_800_000_000) == M.MAV_MISSION_ACCEPTED
    assert result(900_000_001, 0) == M.MAV_MISSION_INVALID_PARAM5_X
    assert result(0, 1_800_000_001) == M.MAV_MISSION_INVALID_PARAM6_Y


# ---- modes -------------------------------------------------------------------------------------------

#: ArduSub's numbers as ArduPilot's own dialect generates them (ardupilotmega.xml SUB_MODE).
ARDUSUB_SOURCE = {e.name.removeprefix("SUB_MODE_"): n for n, e in ardupilotmega.enums["SUB_MODE"].items()
                  if e.name != "SUB_MODE_ENUM_END"}
U = mavutil
#: PX4's (main, sub) from px4_custom_mode.h as pymavlink carries them, and the name interpret_px4_mode gives.
PX4_SOURCE = {
    "MANUAL": ((U.PX4_CUSTOM_MAIN_MODE_MANUAL, 0), "MANUAL"),
    "ALTCTL": ((U.PX4_CUSTOM_MAIN_MODE_ALTCTL, 0), "ALTCTL"),
    "POSCTL": ((U.PX4_CUSTOM_MAIN_MODE_POSCTL, 0), "POSCTL"),
    "AUTO.TAKEOFF": ((U.PX4_CUSTOM_MAIN_MODE_AUTO, U.PX4_CUSTOM_SUB_MODE_AUTO_TAKEOFF), "TAKEOFF"),
    "AUTO.LOITER": ((U.PX4_CUSTOM_MAIN_MODE_AUTO, U.PX4_CUSTOM_SUB_MODE_AUTO_LOITER), "LOITER"),
    "AUTO.MISSION": ((U.PX4_CUSTOM_MAIN_MODE_AUTO, U.PX4_CUSTOM_SUB_MODE_AUTO_MISSION), "MISSION"),
    "AUTO.RTL": ((U.PX4_CUSTOM_MAIN_MODE_AUTO, U.PX4_CUSTOM_SUB_MODE_AUTO_RTL), "RTL"),
    "AUTO.LAND": ((U.PX4_CUSTOM_MAIN_MODE_AUTO, U.PX4_CUSTOM_SUB_MODE_AUTO_LAND), "LAND"),
    "AUTO.FOLLOW_TARGET": ((U.PX4_CUSTOM_MAIN_MODE_AUTO, U.PX4_CUSTOM_SUB_MODE_AUTO_FOLLOW_TARGET),
                           "FOLLOWME"),
    "ACRO": ((U.PX4_CUSTOM_MAIN_MODE_ACRO, 0), "ACRO"),
    "OFFBOARD": ((U.PX4_CUSTOM_MAIN_MODE_OFFBOARD, 0), "OFFBOARD"),
    "STABILIZED": ((U.PX4_CUSTOM_MAIN_MODE_STABILIZED, 0), "STABILIZED"),
}


def test_ardusub_numbers_are_ardusubs() -> None:
    assert len(ARDUSUB_SOURCE) == 11
    source = {k.replace("MOTORDETECT", "MOTOR_DETECT"): v for k, v in ARDUSUB_SOURCE.items()}
    assert source == modes.ARDUSUB_MODES
    in_pymavlink = {n: name for name, n in modes.ARDUSUB_MODES.items() if n in U.mode_mapping_sub}
    assert in_pymavlink == U.mode_mapping_sub
    assert {n: name for name, n in modes.ARDUSUB_MODES.items()} == modes.ARDUSUB_BY_NUMBER


def test_px4_numbers_and_custom_mode_are_px4s() -> None:
    for name, ((main, sub), pymavlink_name) in PX4_SOURCE.items():
        assert modes.PX4_MODES[name] == (main, sub)
        custom = modes.custom_mode_of(modes.ModeEncoding.PX4, name)
        assert custom == (main << 16) + (sub << 24)  # the px4_custom_mode union: reserved, main, sub bytes
        assert U.interpret_px4_mode(0, custom) == pymavlink_name
        assert modes.px4_main_sub(custom) == (main, sub)
        assert modes.mode_name_of(modes.ModeEncoding.PX4, custom) == name
    assert modes.PX4_MODES["AUTO.READY"] == (4, 1) and modes.PX4_MODES["AUTO.PRECLAND"] == (4, 9)
    assert modes.custom_mode_of(modes.ModeEncoding.PX4, "AUTO.MISSION") == 0x04040000
    assert modes.mode_name_of(modes.ModeEncoding.PX4, 0x04040001) is None  # the reserved byte is not 0
    with pytest.raises(ValueError):
        modes.px4_custom_mode(256, 0)


def test_the_two_spellings_never_collide() -> None:
    assert not modes.is_px4_custom_mode(0) and not modes.is_px4_custom_mode(0xFFFF)
    assert modes.is_px4_custom_mode(0x10000)
    assert not modes.is_px4_custom_mode(0x10001)
    assert not modes.is_px4_custom_mode(0x100) and not modes.is_px4_custom_mode(0x4048000)  # bits 8-15
    assert all(not modes.is_px4_custom_mode(n) for n in modes.ARDUSUB_MODES.values())
    assert all(modes.is_px4_custom_mode(modes.px4_custom_mode(*ms)) for ms in modes.PX4_MODES.values())


#: A Shoal vehicle's modes: (ArduSub number, PX4 (main, sub)) from the tables above, not from ours.
SHOAL_MODES = {
    FlightMode.MANUAL: (ARDUSUB_SOURCE["MANUAL"], PX4_SOURCE["MANUAL"][0]),
    FlightMode.STABILIZE: (ARDUSUB_SOURCE["STABILIZE"], PX4_SOURCE["STABILIZED"][0]),
    FlightMode.DEPTH_HOLD: (ARDUSUB_SOURCE["ALT_HOLD"], PX4_SOURCE["ALTCTL"][0]),
    FlightMode.POSHOLD: (ARDUSUB_SOURCE["POSHOLD"], PX4_SOURCE["AUTO.LOITER"][0]),
    FlightMode.AUTO: (ARDUSUB_SOURCE["AUTO"], PX4_SOURCE["AUTO.MISSION"][0]),
    FlightMode.GUIDED: (ARDUSUB_SOURCE["GUIDED"], PX4_SOURCE["OFFBOARD"][0]),
    FlightMode.SURFACE: (ARDUSUB_SOURCE["SURFACE"], PX4_SOURCE["AUTO.LAND"][0]),
}


@pytest.mark.parametrize("mode", list(FlightMode))
def test_vehicle_modes_both_ways_in_both_spellings(mode: FlightMode) -> None:
    ardusub, (main, sub) = SHOAL_MODES[mode]
    px4 = main << 16 | sub << 24
    assert custom_mode(mode, modes.ModeEncoding.ARDUSUB) == ardusub
    assert custom_mode(mode, modes.ModeEncoding.PX4) == px4
    assert mode_from_custom(ardusub) is mode and mode_from_custom(px4) is mode
    assert mode_from_command(ardusub, 0, modes.ModeEncoding.ARDUSUB) is mode
    assert mode_from_command(main, sub, modes.ModeEncoding.PX4) is mode
    # What a ground station reads back from the heartbeat, and asks for by name.
    assert mode_name(ModeStyle.ARDUSUB, ardusub) == U.mode_mapping_sub[ardusub]
    assert mode_name(ModeStyle.PX4, px4) in PX4_SOURCE
    assert detect_style(M.MAV_AUTOPILOT_GENERIC, M.MAV_TYPE_SUBMARINE, px4) is ModeStyle.PX4
    assert detect_style(M.MAV_AUTOPILOT_GENERIC, M.MAV_TYPE_SUBMARINE, ardusub) is ModeStyle.ARDUSUB
    name = U.mode_mapping_sub[ardusub]
    assert mode_request(ModeStyle.ARDUSUB, name) == (name, ardusub, 0)


#: MAV_MODE_FLAG bits from common.xml.
CUSTOM, AUTO_FLAG, GUIDED_FLAG, STABILIZE_FLAG, MANUAL_FLAG, ARMED = 1, 4, 8, 16, 64, 128


def test_base_mode_flags() -> None:
    assert modes.base_mode(armed=False) == CUSTOM
    assert modes.base_mode(armed=True, manual_input=True, stabilize=True, guided=True, auto=True) == (
        CUSTOM | ARMED | MANUAL_FLAG | STABILIZE_FLAG | GUIDED_FLAG | AUTO_FLAG)
    assert base_mode(FlightMode.AUTO, True) == 149  # what MAVProxy shows for an armed Shoal vehicle in AUTO
    assert base_mode(FlightMode.MANUAL, False) == CUSTOM | MANUAL_FLAG
    assert base_mode(FlightMode.POSHOLD, True) == CUSTOM | ARMED | STABILIZE_FLAG | GUIDED_FLAG
    assert base_mode(FlightMode.DEPTH_HOLD, False) == CUSTOM | STABILIZE_FLAG | MANUAL_FLAG
    assert modes.is_armed(ARMED) and not modes.is_armed(0xFF ^ ARMED)
    assert modes.custom_mode_enabled(CUSTOM) and not modes.custom_mode_enabled(0xFF ^ CUSTOM)


# ---- signing keys ------------------------------------------------------------------------------------


def test_signing_key_is_sha256_of_the_ascii_passphrase() -> None:
    from MAVProxy.modules.mavproxy_signing import SigningModule  # noqa: PLC0415 -- a dev dependency

    assert key_from_passphrase("abc").hex() == (  # FIPS 180-2's test vector
        "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad")
    for phrase in ("correct-horse", "s3cret", "x" * 200):
        key = key_from_passphrase(phrase)
        assert key == hashlib.sha256(phrase.encode("ascii")).digest() and len(key) == 32
        assert key == SigningModule.passphrase_to_key(None, phrase)  # MAVProxy's signing setup/key
    with pytest.raises(SigningKeyError, match="ASCII"):
        key_from_passphrase("pässword")


def test_signing_key_file(tmp_path: Path) -> None:
    f = tmp_path / "key"
    f.write_bytes(b"  correct-horse\r\n")
    assert key_from_passphrase_file(f) == hashlib.sha256(b"correct-horse").digest()
    for content, why in ((b"two words\n", "whitespace"), (b" \n", "empty"), ("pässword".encode(), "ASCII")):
        f.write_bytes(content)
        with pytest.raises(SigningKeyError, match=why):
            key_from_passphrase_file(f)
    with pytest.raises(SigningKeyError, match="does not exist"):
        key_from_passphrase_file(tmp_path / "missing")


def test_derived_keys_sign_and_verify_with_pymavlink_on_a_real_link(tmp_path: Path) -> None:
    """pymavlink signs with our key on one UDP socket and verifies on another with a key from a
    passphrase file; a sender with another passphrase is refused (proved by a marker behind it)."""
    (tmp_path / "key").write_text("fleet-secret\n")
    rx = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255)
    try:
        port = rx.port.getsockname()[1]
        rx.setup_signing(key_from_passphrase_file(tmp_path / "key"), sign_outgoing=False,
                         allow_unsigned_callback=lambda _mav, _msgid: False)
        good = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1)
        bad = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=2)
        try:
            good.setup_signing(key_from_passphrase("fleet-secret"), sign_outgoing=True)
            bad.setup_signing(key_from_passphrase("fleet-secreT"), sign_outgoing=True)
            bad.mav.heartbeat_send(M.MAV_TYPE_SUBMARINE, M.MAV_AUTOPILOT_GENERIC, 0, 0, 0)
            good.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)  # the marker
            msg = rx.recv_match(type="HEARTBEAT", blocking=True, timeout=5.0)
            assert msg is not None and msg.get_srcSystem() == 1 and msg._signed
        finally:
            good.close()
            bad.close()
    finally:
        rx.close()


# ---- parameter encoding ------------------------------------------------------------------------------

T = M


def _payload_float(value: float, param_type: int) -> bytes:
    """The four bytes of ``param_value`` in a PARAM_VALUE packed by pymavlink (payload offset 0)."""
    buf = M.MAVLink_param_value_message(b"X", value, param_type, 1, 0).pack(M.MAVLink(None, 1, 1))
    return bytes(buf[10:14])  # after MAVLink 2's 10-byte header


@pytest.mark.parametrize("value, ptype, bytewise, raw", [
    (3, T.MAV_PARAM_TYPE_INT32, False, "00004040"),  # (float)3
    (-2, T.MAV_PARAM_TYPE_INT8, False, "000000c0"),
    (3, T.MAV_PARAM_TYPE_INT32, True, "03000000"),
    (-1, T.MAV_PARAM_TYPE_INT32, True, "ffffffff"),
    (-1, T.MAV_PARAM_TYPE_INT8, True, "ff000000"),  # the union's other bytes zero
    (127, T.MAV_PARAM_TYPE_INT8, True, "7f000000"),
    (255, T.MAV_PARAM_TYPE_UINT8, True, "ff000000"),
    (-32768, T.MAV_PARAM_TYPE_INT16, True, "00800000"),
    (65535, T.MAV_PARAM_TYPE_UINT16, True, "ffff0000"),
    (0x7F7FFFFF, T.MAV_PARAM_TYPE_UINT32, True, "ffff7f7f"),
    (1.5, T.MAV_PARAM_TYPE_REAL32, True, "0000c03f"),
    (0.1, T.MAV_PARAM_TYPE_REAL32, False, "cdcccc3d"),
])
def test_parameter_encodings_are_byte_exact(value: float, ptype: int, bytewise: bool, raw: str) -> None:
    wire = encode_param(value, ptype, bytewise)
    assert _payload_float(wire, ptype).hex() == raw
    got = struct.unpack("<f", bytes.fromhex(raw))[0]
    assert decode_param(got, ptype, bytewise) == pytest.approx(value, rel=1e-7)
    # A vehicle taking either encoding reads both the C-cast and the bytewise float as the value, for
    # every integer a small parameter has (a bytewise 0x7F7FFFFF is a normal float: read as C-cast).
    if is_integer_type(ptype) and abs(value) < 2**23:
        assert decode_param_set(got, ptype) == value


def test_parameter_values_outside_their_type_are_refused() -> None:
    for value, ptype in ((128, T.MAV_PARAM_TYPE_INT8), (-129, T.MAV_PARAM_TYPE_INT8),
                         (256, T.MAV_PARAM_TYPE_UINT8), (-1, T.MAV_PARAM_TYPE_UINT8),
                         (65536, T.MAV_PARAM_TYPE_UINT16), (-32769, T.MAV_PARAM_TYPE_INT16),
                         (2**31, T.MAV_PARAM_TYPE_INT32), (-(2**31) - 1, T.MAV_PARAM_TYPE_INT32),
                         (-1, T.MAV_PARAM_TYPE_UINT32), (2**32, T.MAV_PARAM_TYPE_UINT32),
                         (1.5, T.MAV_PARAM_TYPE_INT32), (math.nan, T.MAV_PARAM_TYPE_INT16)):
        for bytewise in (False, True):
            with pytest.raises(ValueError):
                encode_param(value, ptype, bytewise)
    assert encode_param(-128, T.MAV_PARAM_TYPE_INT8, True) == struct.unpack("<f", b"\x80\x00\x00\x00")[0]
    assert encode_param(2**32 - 1, T.MAV_PARAM_TYPE_UINT32, False) == 2.0**32  # C-cast: float32's nearest
    with pytest.raises(ValueError):
        encode_param(1e39, T.MAV_PARAM_TYPE_REAL32, False)
    assert not is_integer_type(T.MAV_PARAM_TYPE_REAL32) and not is_integer_type(T.MAV_PARAM_TYPE_INT64)


def test_a_param_set_is_read_in_either_encoding() -> None:
    subnormal_3 = struct.unpack("<f", b"\x03\x00\x00\x00")[0]
    assert decode_param_set(3.0, T.MAV_PARAM_TYPE_INT32) == 3  # C-cast
    assert decode_param_set(subnormal_3, T.MAV_PARAM_TYPE_INT32) == 3  # bytewise
    assert decode_param_set(struct.unpack("<f", b"\xfe\xff\xff\xff")[0], T.MAV_PARAM_TYPE_INT32) == -2
    assert decode_param_set(0.0, T.MAV_PARAM_TYPE_INT32) == 0
    assert decode_param_set(subnormal_3, T.MAV_PARAM_TYPE_REAL32) == subnormal_3  # a float is a float
    largest_subnormal = struct.unpack("<f", b"\xff\xff\x7f\x00")[0]
    assert decode_param_set(largest_subnormal, T.MAV_PARAM_TYPE_INT32) == 0x7FFFFF  # still bytewise
    smallest_normal = struct.unpack("<f", b"\x00\x00\x80\x00")[0]
    assert decode_param_set(smallest_normal, T.MAV_PARAM_TYPE_INT32) == smallest_normal  # not bytewise


def test_param_id_is_the_name_up_to_the_first_nul() -> None:
    assert param_id(b"APF_KAPPA\x00\x00\x00\x00\x00\x00\x00") == "APF_KAPPA"
    assert param_id("SIXTEEN_CHARS_XY") == "SIXTEEN_CHARS_XY"  # 16 characters: no NUL at all
    assert param_id(b"A B \x00junk") == "A B "  # nothing else dropped
    assert param_id(b"") == ""


# ---- who imports the vocabulary ------------------------------------------------------------------------

ROOT = Path(__file__).resolve().parents[1]


def _imports(package: str) -> dict[str, set[str]]:
    """Every module a package's files import (absolute names, top-level and lazy imports alike)."""
    found: dict[str, set[str]] = {}
    for path in sorted((ROOT / package).rglob("*.py")):
        names: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module)
        found[str(path.relative_to(ROOT))] = names
    return found


def _offending(package: str, allowed: Callable[[str], bool]) -> dict[str, set[str]]:
    return {f: bad for f, names in _imports(package).items() if (bad := {n for n in names if not allowed(n)})}


def test_the_vocabulary_imports_pymavlink_only() -> None:
    def allowed(name: str) -> bool:
        top = name.split(".", maxsplit=1)[0]
        return top in sys.stdlib_module_names or top == "pymavlink" or name.startswith("common.mavlink")
    assert _offending("common/mavlink", allowed) == {}


def test_the_ground_station_imports_no_vehicle_sim_lab_or_fleet() -> None:
    shoal_others = ("vehicle", "sim", "lab", "fleet")
    assert _offending("gcs", lambda n: n.split(".", maxsplit=1)[0] not in shoal_others) == {}


def test_the_operator_side_does_not_import_the_mavlink_face() -> None:
    # The arrow from vehicle/operator/ back up to vehicle/mavlink/ is gone: MissionItem is common's.
    assert _offending("vehicle/operator", lambda n: not n.startswith("vehicle.mavlink")) == {}
