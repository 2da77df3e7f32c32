"""The ground station's file formats, mode tables and parameter encodings, without a vehicle."""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

import gcs  # noqa: F401  (MAVLink 2 before pymavlink)
from common.mavlink.mission_item import MissionItem
from common.mavlink.params import decode_param, encode_param
from common.mavlink.signing import SigningKeyError, key_from_passphrase_file
from gcs.connection import check_endpoint
from gcs.errors import EndpointError
from gcs.fleet_file import FleetFileError, read_fleet
from gcs.mission_files import (
    MissionFileError,
    MissionPlan,
    format_csv,
    format_plan,
    format_wpl,
    parse_csv,
    parse_plan,
    parse_wpl,
    read_mission,
    renumber,
    waypoint,
    write_mission,
)
from gcs.modes import ModeError, ModeStyle, detect_style, mode_name, mode_request
from gcs.param_files import ParamFileError, read_params, write_params
from gcs.statustext import StatusTextAssembler

CSV = "lat,lon,depth,speed\n47.3977419,8.5455938,5,1.5\n47.3987419,8.5465938,6.5,1.5\n47.3997,8.547,3,1.2\n"
#: As MAVProxy writes it for ArduSub: home at seq 0 (current 1), the waypoints after.
WPL = ("QGC WPL 110\n"
       "0\t1\t0\t16\t0\t0\t0\t0\t47.39774190\t8.54559380\t0.000000\t1\n"
       "1\t0\t3\t16\t2\t0\t0\t0\t47.39874190\t8.54659380\t-5.000000\t1\n"
       "2\t0\t3\t177\t1\t2\t0\t0\t0\t0\t0\t1\n"
       "3\t0\t3\t20\t0\t0\t0\t0\t0\t0\t0\t1\n")


def plan_doc(items: list[dict[str, object]]) -> str:
    return json.dumps({"fileType": "Plan", "version": 1, "mission": {
        "items": items, "plannedHomePosition": [47.3977419, 8.5455938, 0], "firmwareType": 12, "version": 2}})


def test_items_are_rounded_as_the_wire_carries_them_and_nan_equals_nan() -> None:
    a = waypoint(0, 47.1, 8.2, 5.3)
    assert a.z == struct.unpack("<f", struct.pack("<f", -5.3))[0] and (a.x, a.y) == (471000000, 82000000)
    assert math.isnan(a.param4) and a == waypoint(0, 47.1, 8.2, 5.3)
    assert a != waypoint(0, 47.1, 8.2, 5.4)


def test_csv_reads_waypoints_and_speed_changes_and_round_trips() -> None:
    plan = parse_csv(CSV)
    assert [(it.command, it.frame) for it in plan.items] == [(178, 2), (16, 5), (16, 5), (178, 2), (16, 5)]
    assert plan.items[0].param2 == 1.5 and plan.items[1].z == -5.0
    assert format_csv(plan) == ("lat,lon,depth,speed\n47.3977419,8.5455938,5,1.5\n"
                                "47.3987419,8.5465938,6.5,1.5\n47.3997000,8.5470000,3,1.2\n")
    assert parse_csv(format_csv(plan)).items == plan.items


def test_every_format_carries_the_same_items() -> None:
    plan = parse_csv(CSV)
    assert parse_wpl(format_wpl(plan)).items == plan.items
    assert parse_plan(format_plan(plan)).items == plan.items


def test_wpl_line_zero_is_home_unless_kept() -> None:
    plan = parse_wpl(WPL)
    assert plan.home is not None and plan.home.x == 473977419
    assert [it.command for it in plan.items] == [16, 177, 20]
    assert plan.items[1].param1 == 0  # DO_JUMP to file seq 1 is item 0 once home is off
    # ArduPilot gets the file back as written (home at 0, the jump to seq 1); others get the items.
    ardupilot = plan.for_vehicle(3)
    assert [it.seq for it in ardupilot] == [0, 1, 2, 3] and ardupilot[2].param1 == 1
    assert ardupilot[0].x == 473977419
    assert [it.command for it in plan.for_vehicle(0)] == [16, 177, 20]
    assert parse_wpl(WPL, keep_seq0=True).items[0].x == 473977419
    assert parse_wpl(format_wpl(plan)).items == plan.items
    # From an ArduPilot vehicle, its seq 0 is the home again.
    back = MissionPlan.from_vehicle(ardupilot, 3)
    assert renumber(back.items) == plan.for_vehicle(0) and back.home is not None


def test_plan_do_jump_names_a_do_jump_id() -> None:
    items = [{"type": "SimpleItem", "command": 16, "frame": 3, "autoContinue": True, "doJumpId": 1,
              "params": [0, 0, 0, None, 47.1, 8.2, -5]},
             {"type": "SimpleItem", "command": 177, "frame": 2, "autoContinue": True, "doJumpId": 2,
              "params": [1, 3, 0, 0, 0, 0, 0]}]
    plan = parse_plan(plan_doc(items))
    assert plan.items[1].param1 == 0 and math.isnan(plan.items[0].param4)
    doc = json.loads(format_plan(plan))
    assert doc["mission"]["items"][1]["params"][0] == 1 and doc["mission"]["items"][0]["params"][3] is None
    assert doc["mission"]["plannedHomePosition"] == [47.3977419, 8.5455938, 0]


@pytest.mark.parametrize("text, where", [
    ("lat,lon,depth\n47,8,5\n47,8\n", "line 3: expected lat,lon,depth[,speed], got 2 fields"),
    ("47,8,5\n91,8,5\n", "line 2: latitude 91.0 outside [-90, 90]"),
    ("47,8,-1\n", "line 1: depth -1.0 must be >= 0 m"),
    ("47,8,x\n", "line 1: could not convert string to float: 'x'"),
    ("47,8,5,0\n", "line 1: speed 0.0 must be > 0 m/s"),
])
def test_a_broken_csv_names_its_line(tmp_path: Path, text: str, where: str) -> None:
    path = tmp_path / "m.csv"
    path.write_text(text)
    with pytest.raises(MissionFileError, match=None) as e:
        read_mission(path)
    assert str(e.value).startswith(f"{path}: {where}")


def test_csv_header_names_the_columns_in_any_order(tmp_path: Path) -> None:
    plan = parse_csv(CSV)
    reordered = ("depth,speed,lon,latitude\n5,1.5,8.5455938,47.3977419\n6.5,1.5,8.5465938,47.3987419\n"
                 "3,1.2,8.547,47.3997\n")
    assert parse_csv(reordered).items == plan.items
    assert parse_csv("lon,lat,depth\n8.5,47.3,5\n").items == [waypoint(0, 47.3, 8.5, 5)]
    path = tmp_path / "m.csv"
    for text, message in (
            ("x,y,z\n1,2,3\n", "line 1: unknown column 'x' in the header: expected lat,lon,depth[,speed] "
                                "(in any order)"),
            ("lat,lon,speed\n1,2,3\n", "line 1: the header has no depth column"),
            ("lat,lon,lat,depth\n", "line 1: column 'lat' twice in the header"),
            ("lon,lat,depth\n8,47,5,1\n", "line 2: expected lon,lat,depth, got 4 fields")):
        path.write_text(text)
        with pytest.raises(MissionFileError) as e:
            read_mission(path)
        assert str(e.value).startswith(f"{path}: {message}")


def test_missions_are_written_only_as_plan_waypoints_or_csv(tmp_path: Path) -> None:
    plan = parse_csv(CSV)
    for name in ("m.txt", "m.json", "m"):
        with pytest.raises(MissionFileError, match=r"cannot write a mission as .*: use \.plan, \.waypoints"):
            write_mission(tmp_path / name, plan)
    assert write_mission(tmp_path / "m.waypoints", plan) == "wpl"
    assert read_mission(tmp_path / "m.waypoints").items == plan.items


def test_an_empty_file_has_no_items(tmp_path: Path) -> None:
    for name in ("m.plan", "m.waypoints", "m.csv"):
        (tmp_path / name).write_text(" \n")
        assert read_mission(tmp_path / name).items == []


def test_a_broken_wpl_or_plan_names_its_line_or_field() -> None:
    with pytest.raises(MissionFileError, match=r"line 3: expected 12 tab-separated columns"):
        parse_wpl("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t1\t2\t0\t1\n1\t0\t3\t16\t0\n")
    with pytest.raises(MissionFileError, match=r"line 3: seq 5, expected 1"):
        parse_wpl("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t1\t2\t0\t1\n5\t0\t3\t16\t0\t0\t0\t0\t1\t2\t0\t1\n")
    with pytest.raises(MissionFileError, match=r"line 1: expected the header 'QGC WPL 110'"):
        parse_wpl("QGC WPL 120\n")
    bad = [{"type": "SimpleItem", "command": 16, "frame": 3, "autoContinue": True, "params": [0, 0, 0]}]
    with pytest.raises(MissionFileError, match=r"mission\.items\[0\]\.params: expected a list of 7"):
        parse_plan(plan_doc(bad))
    bad = [{"type": "ComplexItem", "complexItemType": "survey"}]
    with pytest.raises(MissionFileError, match=r"mission\.items\[0\]: a ComplexItem \(survey\)"):
        parse_plan(plan_doc(bad))
    bad = [{"type": "SimpleItem", "command": "16", "frame": 3, "autoContinue": True, "params": [0] * 7}]
    with pytest.raises(MissionFileError, match=r'items\[0\]\.command: expected an integer, got "16"'):
        parse_plan(plan_doc(bad))
    # Numbers MISSION_ITEM_INT cannot carry (the upload used to end in a struct.error traceback).
    for key, value in (("command", 99999), ("command", -1), ("frame", 256)):
        item = {"type": "SimpleItem", "command": 16, "frame": 3, "autoContinue": True, "params": [0] * 7,
                key: value}
        with pytest.raises(MissionFileError, match=rf"items\[0\]\.{key}: expected 0\.\.\d+, got {value}"):
            parse_plan(plan_doc([item]))
    with pytest.raises(MissionFileError, match=r"line 3: command 70000 does not fit MISSION_ITEM_INT"):
        parse_wpl("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t1\t2\t0\t1\n"
                  "1\t0\t3\t70000\t0\t0\t0\t0\t1\t2\t0\t1\n")
    with pytest.raises(MissionFileError, match=r"line 2: not JSON"):
        parse_plan('{\n "fileType": }')
    with pytest.raises(MissionFileError, match=r'fileType: expected "Plan"'):
        parse_plan('{"fileType": "GeoFence"}')


def test_a_mission_with_other_commands_has_no_csv_form() -> None:
    plan = parse_wpl(WPL)
    with pytest.raises(MissionFileError, match=r"item 0 \(MAV_CMD_NAV_WAYPOINT, frame 3, params 2 0 0 0\)"):
        format_csv(plan)


def test_unknown_extension_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "m.kml"
    path.write_text("<kml/>")
    with pytest.raises(MissionFileError, match=r"unknown mission format '\.kml'"):
        read_mission(path)


def test_param_files_in_mavproxy_format(tmp_path: Path) -> None:
    path = tmp_path / "p.parm"
    assert write_params(path, {"ZED": 0.1, "ALPHA": 3.0, "INTP": 2.0}, {"INTP"}) == 3
    assert path.read_text() == "ALPHA            3\nINTP             2\nZED              0.1\n"
    # What MAVProxy writes (%f, comments, commas) reads back.
    path.write_text("# saved by MAVProxy\nALPHA            3.000000\nINTP,2  # an int\n\nZED 0x10\n")
    assert read_params(path) == {"ALPHA": 3.0, "INTP": 2.0, "ZED": 16.0}
    path.write_text("ALPHA 3\nBETA\n")
    with pytest.raises(ParamFileError, match=r"line 2: expected 'NAME VALUE', got 'BETA'"):
        read_params(path)
    path.write_text("ALPHA three\n")
    with pytest.raises(ParamFileError, match=r"line 1: ALPHA: 'three' is not a number"):
        read_params(path)


def test_mode_style_detection_and_names() -> None:
    assert detect_style(12, 12, 0) is ModeStyle.PX4
    assert detect_style(3, 12, 19) is ModeStyle.ARDUSUB
    assert detect_style(3, 2, 3) is ModeStyle.ARDUPILOT
    assert detect_style(0, 12, 19) is ModeStyle.ARDUSUB  # Shoal's default
    assert detect_style(0, 12, 4 << 16 | 4 << 24) is ModeStyle.PX4  # Shoal with MAV_MODE_ENC 1, MAVSDK
    assert mode_name(ModeStyle.PX4, 4 << 16 | 3 << 24) == "AUTO.LOITER"
    assert mode_name(ModeStyle.ARDUSUB, 2) == "ALT_HOLD"
    assert mode_name(ModeStyle.ARDUSUB, 0, base_mode=0) == "-"
    assert mode_request(ModeStyle.ARDUSUB, "auto") == ("AUTO", 3, 0)
    assert mode_request(ModeStyle.ARDUSUB, "depth-hold") == ("ALT_HOLD", 2, 0)
    assert mode_request(ModeStyle.PX4, "auto") == ("AUTO.MISSION", 4, 4)
    assert mode_request(ModeStyle.PX4, "hold") == ("AUTO.LOITER", 4, 3)
    assert mode_request(ModeStyle.PX4, "alt_hold") == ("ALTCTL", 2, 0)
    assert mode_request(ModeStyle.PX4, "4:6") == ("4:6", 4, 6)
    assert mode_request(ModeStyle.ARDUPILOT, "loiter", 2) == ("LOITER", 5, 0)
    with pytest.raises(ModeError, match=r"no mode 'rtl' in ardusub style \(ArduSub has no RTL mode"):
        mode_request(ModeStyle.ARDUSUB, "rtl")
    # ArduSub's own modes are offered to ArduSub (autopilot ArduPilot) only, not to a GENERIC vehicle.
    assert mode_request(ModeStyle.ARDUSUB, "surftrak", autopilot=3) == ("SURFTRAK", 21, 0)
    assert mode_request(ModeStyle.ARDUSUB, "1") == ("1", 1, 0)
    for name in ("acro", "circle", "motor_detect", "surftrak"):
        with pytest.raises(ModeError, match=r"modes: STABILIZE, ALT_HOLD, AUTO, GUIDED, SURFACE, POSHOLD, "
                                            r"MANUAL$"):
            mode_request(ModeStyle.ARDUSUB, name)


def test_integer_parameters_in_both_encodings() -> None:
    assert encode_param(5, 6, bytewise=False) == 5.0
    wire = encode_param(5, 6, bytewise=True)
    assert struct.pack("<f", wire) == struct.pack("<i", 5)
    assert decode_param(wire, 6, bytewise=True) == 5.0
    assert decode_param(-1.0, 6, bytewise=False) == -1.0
    assert decode_param(encode_param(-7, 4, True), 4, True) == -7.0  # INT16
    assert decode_param(0.1, 9, bytewise=True) == pytest.approx(0.1)


def test_signing_key_file_rule(tmp_path: Path) -> None:
    path = tmp_path / "key"
    path.write_text("  s3cret\n")
    assert key_from_passphrase_file(path).hex().startswith("1ec1")  # SHA-256("s3cret")
    path.write_text("two words\n")
    with pytest.raises(SigningKeyError, match="contains whitespace"):
        key_from_passphrase_file(path)
    with pytest.raises(SigningKeyError, match="does not exist"):
        key_from_passphrase_file(tmp_path / "none")


def test_fleet_manifest_gives_endpoints(tmp_path: Path) -> None:
    (tmp_path / "fleet.json").write_text(json.dumps({"vehicles": [
        {"sysid": 1, "mavlink_port": 15001, "state": "running"}, {"sysid": 2, "mavlink_port": None}]}))
    fleet = read_fleet(tmp_path)
    assert [(v.sysid, v.endpoint, v.port_known) for v in fleet] == [
        (1, "udpout:127.0.0.1:15001", True), (2, "udpout:127.0.0.1:14562", False)]
    (tmp_path / "fleet.json").write_text('{"vehicles": [{"sysid": 0}]}')
    with pytest.raises(FleetFileError, match=r"vehicles\[0\]\.sysid: expected an integer in 1\.\.255"):
        read_fleet(tmp_path)
    with pytest.raises(FleetFileError, match="no such file"):
        read_fleet(tmp_path / "elsewhere")


def test_endpoints_are_checked() -> None:
    assert check_endpoint("udpin:0.0.0.0:14550") == "udpin:0.0.0.0:14550"
    for bad in ("127.0.0.1:14550", "udpout:host", "serial:/dev/ttyUSB0:57600", "tcp:host:99999"):
        with pytest.raises(EndpointError, match="is not a MAVLink endpoint"):
            check_endpoint(bad)


def test_item_from_degrees_refuses_what_int32_cannot_hold() -> None:
    with pytest.raises(ValueError, match="does not fit"):
        MissionItem.from_degrees(0, 5, 16, [0, 0, 0, 0, 300.0, 0, 0])


def test_chunked_statustexts_are_joined_in_chunk_order() -> None:
    def chunk(text: str, ident: int, seq: int, sysid: int = 4) -> mavlink.MAVLink_message:
        """A STATUSTEXT as a ground station receives it from ``sysid``: packed, then parsed."""
        msg = mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_INFO, text.encode(), ident, seq)
        return mavlink.MAVLink(None).decode(bytearray(msg.pack(mavlink.MAVLink(None, srcSystem=sysid))))

    texts = StatusTextAssembler(max_pending=2)
    assert texts.add(chunk("one message", 0, 0)) == "one message"
    long = "".join(chr(65 + i % 26) for i in range(120))
    parts = [long[:50], long[50:100], long[100:]]
    assert texts.add(chunk(parts[2], 7, 2)) is None  # out of order: the end first
    assert texts.add(chunk(parts[0], 7, 0)) is None
    assert texts.add(chunk(parts[1], 7, 1)) == long
    exact = "z" * 100  # a multiple of 50: an empty chunk ends it
    got = [texts.add(chunk(c, 9, k)) for k, c in enumerate([exact[:50], exact[50:], ""])]
    assert got == [None, None, exact]
    # The same id from another vehicle is another text; a text whose end was lost is given up.
    assert texts.add(chunk("a" * 50, 4, 0, sysid=5)) is None
    assert texts.add(chunk("b" * 50, 4, 0)) is None
    assert texts.add(chunk("c" * 50, 5, 0)) is None  # three pending: the oldest (sysid 5's) dropped
    assert texts.add(chunk("end", 4, 1)) == "b" * 50 + "end"
    assert texts.add(chunk("end", 4, 1, sysid=5)) is None  # its first chunk is gone


def older_form_item(command: int, frame: int, coordinate: list[float], params4: list[float | None],
                    jump_id: int) -> dict[str, object]:
    """A SimpleItem in the older form QGroundControl still reads (its MissionManager unit-test plans,
    such as SectionTest.plan, are written so): four params and a coordinate."""
    return {"autoContinue": True, "command": command, "coordinate": coordinate, "doJumpId": jump_id,
            "frame": frame, "params": params4, "type": "SimpleItem"}


def test_plan_reads_the_older_simpleitem_form_with_coordinate() -> None:
    older = [older_form_item(16, 3, [47.63369112, -122.08925023, -20], [0, 0, 0, None], 1),
             older_form_item(16, 3, [47.63345253, -122.08725467, -20], [2, 0, 0, None], 2)]
    newer = [{"autoContinue": True, "command": 16, "doJumpId": 1, "frame": 3, "type": "SimpleItem",
              "params": [0, 0, 0, None, 47.63369112, -122.08925023, -20]},
             {"autoContinue": True, "command": 16, "doJumpId": 2, "frame": 3, "type": "SimpleItem",
              "params": [2, 0, 0, None, 47.63345253, -122.08725467, -20]}]
    assert parse_plan(plan_doc(older)).items == parse_plan(plan_doc(newer)).items
    bad = [older_form_item(16, 3, [47.6, -122.0, -20], [0, 0, 0, 0, 0, 0, 0], 1)]  # type: ignore[list-item]
    with pytest.raises(MissionFileError, match=r"items\[0\]\.params: expected a list of 4 numbers with"):
        parse_plan(plan_doc(bad))
    bad = [older_form_item(16, 3, [47.6, -122.0], [0, 0, 0, 0], 1)]
    with pytest.raises(MissionFileError, match=r"items\[0\]\.coordinate: expected \[lat, lon, alt\]"):
        parse_plan(plan_doc(bad))


def test_a_drone_plan_is_refused_naming_the_item_and_why() -> None:
    """A plan as QGroundControl writes it for a multicopter (SectionTest.plan's items: a take-off, a
    mount control, positions 20 m up): the first thing an AUV cannot fly is named."""
    takeoff = older_form_item(22, 3, [47.63311996, -122.090763, 20], [0, 0, 0, None], 1)
    waypoint_up = older_form_item(16, 3, [47.63369112, -122.08925023, 20], [0, 0, 0, None], 2)
    mount = older_form_item(205, 2, [0, 0, 2], [0, 0, 0, 0], 3)
    with pytest.raises(MissionFileError, match=r"items\[0\]: NAV_TAKEOFF \(22\) cannot be flown"):
        parse_plan(plan_doc([takeoff, waypoint_up, mount]))
    with pytest.raises(MissionFileError, match=r"items\[0\]: NAV_WAYPOINT at altitude 20 m is above the sea"):
        parse_plan(plan_doc([waypoint_up, mount]))
    down = older_form_item(16, 3, [47.63369112, -122.08925023, -20], [0, 0, 0, None], 1)
    with pytest.raises(MissionFileError, match=r"items\[1\]: DO_MOUNT_CONTROL \(205\) cannot be flown"):
        parse_plan(plan_doc([down, mount]))


def test_wpl_written_by_pymavlinks_mavwp_as_mavproxy_saves_it(tmp_path: Path) -> None:
    """A QGC WPL 110 file written by pymavlink's own writer (``mavwp.MAVWPLoader.save``, what
    MAVProxy's ``wp save`` calls), ArduPilot's home row at seq 0 at the ground's altitude."""
    from pymavlink import mavwp  # noqa: PLC0415 -- the writer under test, not ours

    loader = mavwp.MAVWPLoader()
    rel = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
    rows = [(0, mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT, 47.3977419, 8.5455938, 488.0),  # home
            (1, rel, mavlink.MAV_CMD_NAV_WAYPOINT, 47.3987419, 8.5465938, -5.0),
            (2, rel, mavlink.MAV_CMD_DO_CHANGE_SPEED, 0.0, 0.0, 0.0),
            (3, rel, mavlink.MAV_CMD_NAV_WAYPOINT, 47.3997, 8.547, -3.0)]
    for seq, frame, command, lat, lon, alt in rows:
        p2 = 1.2 if command == mavlink.MAV_CMD_DO_CHANGE_SPEED else 0.0
        loader.add(mavlink.MAVLink_mission_item_message(1, 1, seq, frame, command, int(seq == 0), 1, 0, p2,
                                                        0, 0, lat, lon, alt))
    path = tmp_path / "mavproxy.waypoints"
    loader.save(str(path))
    plan = read_mission(path)
    assert plan.home is not None and plan.home.z == 488.0  # on land: not a mission item, not checked
    assert [(it.seq, it.command) for it in plan.items] == [(0, 16), (1, 178), (2, 16)]
    assert abs(plan.items[0].x - 473987419) <= 1 and plan.items[0].z == -5.0  # degE7, to its rounding
    assert plan.items[1].param2 == pytest.approx(1.2)
    up = mavwp.MAVWPLoader()
    for seq, alt in ((0, 488.0), (1, 30.0)):
        up.add(mavlink.MAVLink_mission_item_message(1, 1, seq, 3, 16, 0, 1, 0, 0, 0, 0, 47.4, 8.5, alt))
    up.save(str(path))
    with pytest.raises(MissionFileError, match=r"line 3 \(seq 1\): NAV_WAYPOINT at altitude 30 m is above"):
        read_mission(path)
