"""``shoal-gcs`` in process against minimal pymavlink vehicles (``test_gcs_support``) over real UDP on
loopback: the exchanges each command makes, round trips in every file format, and every error path
(unreachable vehicle, refusal with its name, broken file with its line, bad argument)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from test_gcs_support import FakeVehicle

import gcs  # noqa: F401
from common.mavlink.signing import key_from_passphrase
from gcs.cli import main
from gcs.connection import GroundStation
from gcs.errors import NoReply
from gcs.mission_files import read_mission, renumber, waypoint
from tests.waiting import ended, wait_for

M_CSV = "lat,lon,depth,speed\n47.3977419,8.5455938,5,1.5\n47.3987419,8.5465938,6.5,1.5\n47.3997,8.547,3,1.2\n"
M_WPL = ("QGC WPL 110\n"
         "0\t1\t0\t16\t0\t0\t0\t0\t47.39774190\t8.54559380\t0.000000\t1\n"
         "1\t0\t3\t16\t2\t0\t0\t0\t47.39874190\t8.54659380\t-5.000000\t1\n"
         "2\t0\t3\t19\t10\t0\t0\t0\t47.39884190\t8.54669380\t-5.000000\t1\n"
         "3\t0\t3\t20\t0\t0\t0\t0\t0\t0\t0\t1\n")
M_PLAN = json.dumps({"fileType": "Plan", "version": 1, "groundStation": "QGroundControl", "mission": {
    "version": 2, "firmwareType": 12, "vehicleType": 12, "cruiseSpeed": 1.5, "hoverSpeed": 1,
    "plannedHomePosition": [47.3977419, 8.5455938, 0], "items": [
        {"type": "SimpleItem", "command": 16, "frame": 3, "autoContinue": True, "doJumpId": 1,
         "params": [0, 0, 0, None, 47.3987419, 8.5465938, -4]},
        {"type": "SimpleItem", "command": 178, "frame": 2, "autoContinue": True, "doJumpId": 2,
         "params": [0, 1.2, -1, 0, 0, 0, 0]},
        {"type": "SimpleItem", "command": 16, "frame": 3, "autoContinue": True, "doJumpId": 3,
         "params": [5, 2, 0, None, 47.3997419, 8.5475938, -8.25]}]}})
FILES = {"csv": M_CSV, "waypoints": M_WPL, "plan": M_PLAN}


@pytest.fixture
def vehicle() -> Iterator[FakeVehicle]:
    with FakeVehicle(sysid=3) as v:
        yield v


@pytest.fixture
def px4() -> Iterator[FakeVehicle]:
    with FakeVehicle(sysid=4, px4_modes=True, bytewise=True) as v:
        yield v


def run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_status_json_one_row_per_vehicle(capsys: pytest.CaptureFixture[str], vehicle: FakeVehicle,
                                         px4: FakeVehicle) -> None:
    code, out, err = run(capsys, "--connect", vehicle.endpoint, "--connect", px4.endpoint, "status", "--json")
    assert (code, err) == (0, "")
    rows = json.loads(out)
    assert [r["sysid"] for r in rows] == [3, 4]
    r = rows[0]
    assert {k: r[k] for k in ("type", "autopilot", "mode", "mode_style", "armed", "lat", "lon", "depth",
                              "speed", "heading", "battery", "mission_seq", "mission_count",
                              "system_status", "failsafe")} == {
        "type": "SUBMARINE", "autopilot": "GENERIC", "mode": "MANUAL", "mode_style": "ardusub",
        "armed": False, "lat": 47.3977419, "lon": 8.5455938, "depth": 4.0, "speed": 0.5, "heading": 90.0,
        "battery": 87, "mission_seq": None, "mission_count": 0, "system_status": "STANDBY",
        "failsafe": False}
    assert 0 <= r["link_age"] < 1.0
    assert (rows[1]["mode"], rows[1]["mode_style"]) == ("MANUAL", "px4")
    # Discovery: after its first heartbeat the station asked every system (0) for a HEARTBEAT.
    assert [(m.target_system, m.command, m.param1) for m in vehicle.heartbeat_requests] == [(0, 512, 0)]
    code, out, _ = run(capsys, "--connect", vehicle.endpoint, "status")
    assert code == 0 and "SUBMARINE" in out and "MANUAL" in out and "STANDBY" in out


@pytest.mark.parametrize("ext", ["csv", "waypoints", "plan"])
def test_mission_round_trip_in_every_format(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                            vehicle: FakeVehicle, ext: str) -> None:
    src = tmp_path / f"in.{ext}"
    src.write_text(FILES[ext])
    code, out, err = run(capsys, "--connect", vehicle.endpoint, "mission", "upload", str(src))
    sent = read_mission(src).items
    assert (code, err) == (0, "") and out.startswith(f"vehicle 3: uploaded {len(sent)} items")
    n = len(sent)
    upload = [("rx", "MISSION_COUNT")]
    for _ in range(n):
        upload += [("tx", "MISSION_REQUEST_INT"), ("rx", "MISSION_ITEM_INT")]
    assert vehicle.exchange() == [*upload, ("tx", "MISSION_ACK")]
    assert vehicle.messages("rx", "MISSION_COUNT")[0].count == n
    assert [m.current for m in vehicle.messages("rx", "MISSION_ITEM_INT")] == [1] + [0] * (n - 1)

    dst = tmp_path / f"out.{ext}"
    code, out, err = run(capsys, "--connect", vehicle.endpoint, "mission", "download", "--out", str(dst))
    assert (code, err) == (0, "") and out.startswith(f"vehicle 3: downloaded {n} items")
    assert renumber(read_mission(dst).items) == renumber(sent)
    download = [("rx", "MISSION_REQUEST_LIST"), ("tx", "MISSION_COUNT")]
    for _ in range(n):
        download += [("rx", "MISSION_REQUEST_INT"), ("tx", "MISSION_ITEM_INT")]
    kinds = ("MISSION_COUNT", "MISSION_REQUEST_INT", "MISSION_ITEM_INT", "MISSION_ACK",
             "MISSION_REQUEST_LIST")
    vehicle.wait_logged("rx", "MISSION_ACK")  # the ground station's last word: not answered
    assert vehicle.exchange(*kinds)[len(upload) + 1:] == [*download, ("rx", "MISSION_ACK")]
    if ext != "csv":  # the home position for the file, asked for as the vehicle had not sent it yet
        assert [m.param1 for m in vehicle.messages("rx", "COMMAND_LONG")] == [242]
    if ext == "csv":
        assert dst.read_text() == ("lat,lon,depth,speed\n47.3977419,8.5455938,5,1.5\n"
                                   "47.3987419,8.5465938,6.5,1.5\n47.3997000,8.5470000,3,1.2\n")


def test_download_to_stdout_json_and_clear(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                           vehicle: FakeVehicle) -> None:
    (tmp_path / "m.csv").write_text(M_CSV)
    assert run(capsys, "--connect", vehicle.endpoint, "mission", "upload", str(tmp_path / "m.csv"))[0] == 0
    code, out, _ = run(capsys, "--connect", vehicle.endpoint, "mission", "download")
    doc = json.loads(out)
    assert code == 0 and doc["count"] == 5 and doc["items"][1]["x"] == 473977419
    assert doc["items"][1]["z"] == -5.0 and doc["items"][1]["param4"] is None
    code, out, _ = run(capsys, "--connect", vehicle.endpoint, "mission", "clear")
    assert (code, out) == (0, "vehicle 3: mission cleared\n") and vehicle.mission == []
    assert vehicle.exchange()[-2:] == [("rx", "MISSION_CLEAR_ALL"), ("tx", "MISSION_ACK")]


def test_lost_messages_are_resent(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                  vehicle: FakeVehicle) -> None:
    (tmp_path / "m.csv").write_text(M_CSV)
    vehicle.drop_once = {("MISSION_ITEM_INT", 1), ("MISSION_COUNT", -1)}
    code, _out, err = run(capsys, "--connect", vehicle.endpoint, "mission", "upload", str(tmp_path / "m.csv"))
    assert (code, err) == (0, "")
    assert vehicle.exchange("MISSION_COUNT") == [("rx", "MISSION_COUNT")] * 2  # resent after 1.5 s
    seqs = [m.seq for m in vehicle.messages("rx", "MISSION_ITEM_INT")]
    assert seqs[:2] == [0, 1] and seqs.count(1) >= 2 and len(vehicle.mission) == 5
    vehicle.drop_once = {("COMMAND_LONG", -1)}
    code, out, _ = run(capsys, "--connect", vehicle.endpoint, "--ack-timeout", "0.3", "arm")
    assert (code, out) == (0, "vehicle 3: armed\n")
    assert [m.confirmation for m in vehicle.messages("rx", "COMMAND_LONG")] == [0, 1]


def test_refusals_carry_their_names(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                    vehicle: FakeVehicle) -> None:
    ep = vehicle.endpoint
    vehicle.arm_refusal = "arming: no position estimate"
    code, out, err = run(capsys, "--connect", ep, "arm")
    assert (code, out) == (1, "")
    assert err == ("shoal-gcs: error: vehicle 3 refused MAV_CMD_COMPONENT_ARM_DISARM: MAV_RESULT_DENIED "
                   "(arming: no position estimate)\n")
    code, _, err = run(capsys, "--connect", ep, "mission", "start")
    assert code == 1 and err == ("shoal-gcs: error: vehicle 3 refused MAV_CMD_MISSION_START: "
                                 "MAV_RESULT_DENIED (mission start: no mission)\n")
    (tmp_path / "m.csv").write_text(M_CSV)
    vehicle.capacity = 2
    code, _, err = run(capsys, "--connect", ep, "mission", "upload", str(tmp_path / "m.csv"))
    assert code == 1 and err == ("shoal-gcs: error: vehicle 3 refused the mission upload: "
                                 "MAV_MISSION_NO_SPACE (mission of 5 items: room for 2)\n")
    vehicle.capacity, vehicle.frames = 100, frozenset({2, 6})
    code, _, err = run(capsys, "--connect", ep, "mission", "upload", str(tmp_path / "m.csv"))
    assert code == 1 and err == ("shoal-gcs: error: vehicle 3 refused the mission upload: "
                                 "MAV_MISSION_UNSUPPORTED_FRAME\n")
    code, _, err = run(capsys, "--connect", ep, "param", "set", "CRUISE_SPEED", "9")
    assert code == 1 and err == ("shoal-gcs: error: vehicle 3 kept CRUISE_SPEED = 1.5, refusing 9 "
                                 "(CRUISE_SPEED must be in [0.1, 3])\n")
    code, _, err = run(capsys, "--connect", ep, "--ack-timeout", "0.3", "--retries", "1", "param", "get",
                       "NOPE")
    assert code == 1 and err == "shoal-gcs: error: vehicle 3 has no parameter NOPE\n"  # said once


def test_modes_in_the_vehicles_own_numbers(capsys: pytest.CaptureFixture[str], vehicle: FakeVehicle,
                                           px4: FakeVehicle) -> None:
    both = ["--connect", vehicle.endpoint, "--connect", px4.endpoint]
    code, out, _ = run(capsys, *both, "mode", "auto", "--all")
    assert (code, out) == (0, "vehicle 3: accepted; heartbeat shows mode AUTO\n"
                              "vehicle 4: accepted; heartbeat shows mode AUTO.MISSION\n")
    ardusub, px4_cmd = vehicle.messages("rx", "COMMAND_LONG")[-1], px4.messages("rx", "COMMAND_LONG")[-1]
    assert (ardusub.command, ardusub.param1, ardusub.param2, ardusub.param3) == (176, 1, 3, 0)
    assert (px4_cmd.command, px4_cmd.param1, px4_cmd.param2, px4_cmd.param3) == (176, 1, 4, 4)
    assert (vehicle.mode, px4.mode) == ("AUTO", "AUTO")
    code, out, _ = run(capsys, *both, "status", "--json")
    assert [r["mode"] for r in json.loads(out)] == ["AUTO", "AUTO.MISSION"]
    code, _, err = run(capsys, *both, "mode", "rtl", "--sysid", "3")
    assert code == 2 and err.startswith("shoal-gcs: error: no mode 'rtl' in ardusub style")
    code, _, err = run(capsys, *both, "--mode-style", "px4", "mode", "hold", "--sysid", "3")
    assert vehicle.messages("rx", "COMMAND_LONG")[-1].param3 == 3  # forced PX4 numbers
    # ... which it takes, but it reports ArduSub numbers, which PX4's reading cannot call AUTO.LOITER.
    assert (code, err) == (1, "shoal-gcs: error: vehicle 3 accepted mode AUTO.LOITER, but its HEARTBEAT "
                              "shows 0:0\n")


class StuckVehicle(FakeVehicle):
    """Acknowledges DO_SET_MODE as accepted but its heartbeat stays in MANUAL."""

    def _custom_mode(self) -> int:
        return 19


def test_mode_reports_what_the_heartbeat_shows(capsys: pytest.CaptureFixture[str]) -> None:
    with StuckVehicle(sysid=3) as v:
        code, out, err = run(capsys, "--connect", v.endpoint, "mode", "poshold")
        assert (code, out) == (1, "")
        assert err == "shoal-gcs: error: vehicle 3 accepted mode POSHOLD, but its HEARTBEAT shows MANUAL\n"
        code, out, err = run(capsys, "--connect", v.endpoint, "mode", "5")  # a number it has no mode for
        assert (code, out) == (1, "")
        assert err == ("shoal-gcs: error: vehicle 3 refused MAV_CMD_DO_SET_MODE: MAV_RESULT_DENIED "
                       "(no such mode 5/0)\n")


def test_modes_offered_are_the_vehicles_own(capsys: pytest.CaptureFixture[str], vehicle: FakeVehicle) -> None:
    code, out, err = run(capsys, "--connect", vehicle.endpoint, "mode", "acro")
    assert (code, out) == (2, "")
    assert err == ("shoal-gcs: error: no mode 'acro' in ardusub style (ArduSub's own: give its number, 1, "
                   "to send it anyway); modes: STABILIZE, ALT_HOLD, AUTO, GUIDED, SURFACE, POSHOLD, MANUAL\n")


def fleet_dir(tmp_path: Path, ports: dict[int, int]) -> str:
    (tmp_path / "fleet.json").write_text(json.dumps({"vehicles": [
        {"sysid": s, "mavlink_port": p} for s, p in ports.items()]}))
    return str(tmp_path)


@pytest.mark.parametrize("command, done", [
    (["arm"], "armed"),
    (["disarm"], "disarmed"),
    (["rtl"], "returning to launch"),
    (["goto", "47.4", "8.55", "5"], "going to 47.4000000, 8.5500000 at 5 m"),
    (["mode", "hold"], "accepted; heartbeat shows mode "),
    (["mission", "upload", "{csv}"], "uploaded 5 items"),
    (["mission", "clear"], "mission cleared"),
    (["param", "set", "GAIN_P", "0.5"], "GAIN_P = 0.5"),
    (["param", "load", "{parm}"], "loaded 1 parameters"),
])
def test_all_acts_on_every_vehicle_heard(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                         vehicle: FakeVehicle, px4: FakeVehicle, command: list[str],
                                         done: str) -> None:
    (tmp_path / "m.csv").write_text(M_CSV)
    (tmp_path / "p.parm").write_text("GAIN_P 0.5\n")
    args = [a.format(csv=tmp_path / "m.csv", parm=tmp_path / "p.parm") for a in command]
    gone, also_gone = free_udp_port(), free_udp_port()
    fleet = fleet_dir(tmp_path, {3: vehicle.port, 4: px4.port, 7: gone, 9: also_gone})
    code, out, err = run(capsys, "--fleet", fleet, "--timeout", "0.5", *args, "--all")
    assert code == 1
    assert [line.split(": ", 1)[0] for line in out.splitlines()] == ["vehicle 3", "vehicle 4"]
    assert all(line.split(": ", 1)[1].startswith(done) for line in out.splitlines())
    assert err == ("shoal-gcs: error: vehicle 7 unreachable: no heartbeat within 0.5 s\n"
                   "shoal-gcs: error: vehicle 9 unreachable: no heartbeat within 0.5 s\n")


def test_a_sysid_not_in_the_fleet_is_a_bad_argument(capsys: pytest.CaptureFixture[str],
                                                    tmp_path: Path) -> None:
    fleet = fleet_dir(tmp_path, {3: free_udp_port(), 7: free_udp_port()})
    t0 = time.monotonic()
    code, out, err = run(capsys, "--fleet", fleet, "--timeout", "3", "status", "--sysid", "9")
    assert time.monotonic() - t0 < 3  # said at once, not after waiting for heartbeats
    assert (code, out) == (2, "")
    assert err == f"shoal-gcs: error: --sysid 9: the fleet of {fleet} has vehicles 3, 7\n"


@pytest.mark.parametrize("name, text", [
    ("m.csv", ""), ("m.csv", "lat,lon,depth,speed\n"), ("m.csv", "# nothing yet\n"),
    ("m.waypoints", "QGC WPL 110\n"), ("m.waypoints", M_WPL.split("\n", 2)[0] + "\n" + M_WPL.split("\n")[1]),
    ("m.plan", json.dumps({"fileType": "Plan", "mission": {"items": []}})), ("m.plan", "\n"),
])
def test_uploading_no_items_is_a_bad_argument(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                              name: str, text: str) -> None:
    path = tmp_path / name
    path.write_text(text)
    code, out, err = run(capsys, "--connect", "udpout:127.0.0.1:1", "mission", "upload", str(path), "--all")
    assert (code, out) == (2, "")
    assert err == f"shoal-gcs: error: no mission items in {path}; 'mission clear' clears the mission\n"


def test_goto_arm_disarm_rtl_exchanges(capsys: pytest.CaptureFixture[str], vehicle: FakeVehicle) -> None:
    ep = vehicle.endpoint
    code, out, _ = run(capsys, "--connect", ep, "goto", "47.4", "-8.55", "12.5")
    assert (code, out) == (0, "vehicle 3: going to 47.4000000, -8.5500000 at 12.5 m\n")
    cmd = vehicle.messages("rx", "COMMAND_INT")[-1]
    assert (cmd.command, cmd.frame, cmd.x, cmd.y, cmd.z, cmd.param1, cmd.param2) == (
        192, 5, 474000000, -85500000, -12.5, -1, 1)
    assert vehicle.mode == "GUIDED"
    for action, text in (("arm", "armed"), ("disarm", "disarmed"), ("rtl", "returning to launch")):
        assert run(capsys, "--connect", ep, action) == (0, f"vehicle 3: {text}\n", "")
    longs = vehicle.messages("rx", "COMMAND_LONG")
    assert [(m.command, m.param1) for m in longs] == [(400, 1), (400, 0), (20, 0)]
    assert all((m.get_srcSystem(), m.get_srcComponent(), m.target_component) == (255, 190, 1) for m in longs)
    assert run(capsys, "--connect", ep, "--source-system", "250", "arm")[0] == 0
    assert vehicle.messages("rx", "COMMAND_LONG")[-1].get_srcSystem() == 250


def test_parameters_list_get_set_save_load(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                           px4: FakeVehicle) -> None:
    ep = px4.endpoint
    code, out, _ = run(capsys, "--connect", ep, "param", "list", "--json")
    assert code == 0 and json.loads(out) == {"CRUISE_SPEED": 1.5, "DEPTH_MAX": 100.0, "FS_ENABLE": 1.0,
                                             "GAIN_P": 0.25, "SYSID_THIS": 1.0}
    code, out, _ = run(capsys, "--connect", ep, "param", "set", "FS_ENABLE", "3")
    assert (code, out) == (0, "vehicle 4: FS_ENABLE = 3\n") and px4.params["FS_ENABLE"].value == 3  # bytewise
    code, out, _ = run(capsys, "--connect", ep, "param", "get", "FS_ENABLE")
    assert (code, out) == (0, "FS_ENABLE        3\n")
    saved = tmp_path / "p.parm"
    assert run(capsys, "--connect", ep, "param", "save", str(saved))[0] == 0
    assert saved.read_text() == ("CRUISE_SPEED     1.5\nDEPTH_MAX        100\nFS_ENABLE        3\n"
                                 "GAIN_P           0.25\nSYSID_THIS       1\n")
    text = saved.read_text().replace("GAIN_P           0.25", "GAIN_P 0.5  # tuned").replace(
        "FS_ENABLE        3", "FS_ENABLE 2.000000") + "NOT_THERE 1\n"
    saved.write_text(text)
    before = len(px4.messages("rx", "PARAM_SET"))
    code, out, err = run(capsys, "--connect", ep, "param", "load", str(saved))
    assert (code, out) == (0, f"vehicle 4: loaded 5 parameters from {saved} (changed 2, 1 unknown)\n")
    assert err == "shoal-gcs: warning: vehicle 4 has no parameter NOT_THERE (skipped)\n"
    assert [m.param_id for m in px4.messages("rx", "PARAM_SET")[before:]] == ["FS_ENABLE", "GAIN_P"]
    assert (px4.params["FS_ENABLE"].value, px4.params["GAIN_P"].value) == (2, 0.5)


def test_parameter_list_asks_again_for_lost_values(capsys: pytest.CaptureFixture[str],
                                                   vehicle: FakeVehicle) -> None:
    vehicle.drop_once = {("PARAM_VALUE", 2)}
    code, out, _ = run(capsys, "--connect", vehicle.endpoint, "--ack-timeout", "0.3", "param", "list",
                       "--json")
    assert code == 0 and len(json.loads(out)) == 5
    reads = vehicle.messages("rx", "PARAM_REQUEST_READ")
    assert [(m.param_id, m.param_index) for m in reads] == [("", 2)]


def test_unreachable_vehicles_one_line_and_exit_1(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                                  vehicle: FakeVehicle) -> None:
    port = free_udp_port()
    code, out, err = run(capsys, "--connect", f"udpout:127.0.0.1:{port}", "--timeout", "0.5", "arm")
    assert (code, out) == (1, "")
    assert err == f"shoal-gcs: error: no vehicle: no heartbeat on udpout:127.0.0.1:{port} within 0.5 s\n"
    code, _, err = run(capsys, "--connect", vehicle.endpoint, "--timeout", "0.5", "arm", "--sysid", "9")
    assert (code, err) == (1, "shoal-gcs: error: vehicle 9 unreachable: no heartbeat within 0.5 s\n")
    # A fleet with one vehicle gone: the others are shown, the missing one is the error.
    (tmp_path / "fleet.json").write_text(json.dumps({"vehicles": [
        {"sysid": 3, "mavlink_port": vehicle.port}, {"sysid": 7, "mavlink_port": port}]}))
    code, out, err = run(capsys, "--fleet", str(tmp_path), "--timeout", "0.5", "status", "--json")
    assert code == 1 and [r["sysid"] for r in json.loads(out)] == [3]
    assert err == "shoal-gcs: error: vehicle 7 unreachable: no heartbeat within 0.5 s\n"
    vehicle.silent = frozenset({"COMMAND_LONG"})
    code, _, err = run(capsys, "--connect", vehicle.endpoint, "--ack-timeout", "0.2", "--retries", "1", "arm")
    assert code == 1 and err == ("shoal-gcs: error: vehicle 3 unreachable: no COMMAND_ACK for "
                                 "MAV_CMD_COMPONENT_ARM_DISARM after 2 tries, 0.2 s each\n")


def test_silent_mission_partner_times_out_per_the_spec(vehicle: FakeVehicle) -> None:
    vehicle.silent = frozenset({"MISSION_COUNT"})
    with GroundStation([vehicle.endpoint]) as g:
        g.wait_for_vehicles([3], timeout=5)
        h = g.vehicle(3)
        h.mission.timeout, h.mission.retries = 0.1, 2
        with pytest.raises(NoReply, match="no MISSION_REQUEST for the mission upload after 3 tries"):
            h.upload_mission([waypoint(0, 47, 8, 5)])
    assert vehicle.exchange("MISSION_COUNT") == [("rx", "MISSION_COUNT")] * 3


@pytest.mark.parametrize("args, message", [
    (["--connect", "localhost:14550", "status"], "'localhost:14550' is not a MAVLink endpoint"),
    (["status"], "give --connect ENDPOINT or --fleet DIR"),
    (["--connect", "udpout:127.0.0.1:1", "arm", "--sysid", "0"], "argument --sysid: '0' is not a system id"),
    (["--connect", "udpout:127.0.0.1:1", "goto", "95", "8", "5"], "latitude 95 outside [-90, 90]"),
    (["--connect", "udpout:127.0.0.1:1", "goto", "45", "8"], "the following arguments are required: DEPTH"),
    (["--connect", "udpout:127.0.0.1:1", "fly"], "argument COMMAND: invalid choice: 'fly'"),
    (["--connect", "udpout:127.0.0.1:1", "mission", "download", "--out", "m.kml"],
     "m.kml: cannot write a mission as '.kml': use .plan, .waypoints or .csv"),
    (["--fleet", "/nonexistent", "status"], "/nonexistent/fleet.json: no such file"),
    (["--connect", "udpout:127.0.0.1:1", "mission", "download", "--out", "d.txt"],
     "d.txt: cannot write a mission as '.txt': use .plan, .waypoints or .csv"),
    (["--connect", "udpout:127.0.0.1:1", "param", "set", "ABCDEFGHIJKLMNOPQ", "1"],
     "argument NAME: 'ABCDEFGHIJKLMNOPQ' is not a parameter name (1 to 16 ASCII characters"),
    (["--connect", "udpout:127.0.0.1:1", "--retries", "-1", "arm"],
     "argument --retries: '-1' is not a count"),
    (["--connect", "udpout:127.0.0.1:1", "--source-system", "0", "arm"],
     "argument --source-system: '0' is not a system id (1..255)"),
    (["--fleet", "/nonexistent", "--connect", "udpout:127.0.0.1:1", "status"],
     "argument --connect: not allowed with argument --fleet"),
])
def test_bad_arguments_one_line_and_exit_2(capsys: pytest.CaptureFixture[str], args: list[str],
                                           message: str) -> None:
    code, out, err = run(capsys, *args)
    assert (code, out) == (2, "")
    assert err.startswith(f"shoal-gcs: error: {message}") and err.count("\n") == 1


def test_a_stopped_fleet_is_named_not_waited_for(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    (tmp_path / "fleet.json").write_text(json.dumps({"vehicles": [
        {"sysid": 1, "mavlink_port": 15001, "state": "stopped"}, {"sysid": 2, "mavlink_port": 15002,
                                                                  "state": "dead"}]}))
    code, out, err = run(capsys, "--fleet", str(tmp_path), "status")
    assert (code, out) == (2, "")
    assert err == (f"shoal-gcs: error: --fleet {tmp_path}: that fleet is no longer running (its "
                   "fleet.json lists no live vehicle)\n")


def test_broken_files_name_their_line_exit_2(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    bad = tmp_path / "m.waypoints"
    bad.write_text(M_WPL.replace("2\t0\t3\t19\t10", "2\t0\t3\tnineteen\t10"))
    code, _, err = run(capsys, "--connect", "udpout:127.0.0.1:1", "mission", "upload", str(bad))
    assert (code, err) == (2, f"shoal-gcs: error: {bad}: line 4: seq, current, frame and command must be "
                              "integers\n")
    parm = tmp_path / "p.parm"
    parm.write_text("A 1\nB 2 3\n")
    code, _, err = run(capsys, "--connect", "udpout:127.0.0.1:1", "param", "load", str(parm))
    assert (code, err) == (2, f"shoal-gcs: error: {parm}: line 2: expected 'NAME VALUE', got 'B 2 3'\n")
    key = tmp_path / "key"
    key.write_text("")
    code, _, err = run(capsys, "--connect", "udpout:127.0.0.1:1", "--signing-key-file", str(key), "status")
    assert (code, err) == (2, f"shoal-gcs: error: signing passphrase file {key} is empty\n")


def test_signing(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    key_file = tmp_path / "passphrase"
    key_file.write_text("fleet-secret\n")
    with FakeVehicle(sysid=5, signing_key=key_from_passphrase("fleet-secret")) as v:
        code, _, err = run(capsys, "--connect", v.endpoint, "arm")
        assert (code, err) == (1, "shoal-gcs: error: vehicle 5 refused MAV_CMD_COMPONENT_ARM_DISARM: "
                                  "MAV_RESULT_DENIED (command 400 refused: unsigned)\n")
        code, out, _ = run(capsys, "--connect", v.endpoint, "--signing-key-file", str(key_file), "arm")
        assert (code, out) == (0, "vehicle 5: armed\n")
        assert v.messages("rx", "COMMAND_LONG")[-1]._signed
        # Its heartbeats, signed with another key than ours, say so rather than "unreachable".
        wrong = tmp_path / "wrong"
        wrong.write_text("not-the-fleet-secret\n")
        mismatch = ("shoal-gcs: error: vehicle 5: heartbeats arrive but their signatures do not match "
                    "the key\n")
        for target in ([], ["--sysid", "5"]):
            code, out, err = run(capsys, "--connect", v.endpoint, "--signing-key-file", str(wrong),
                                 "--timeout", "0.5", "status", *target)
            assert (code, out, err) == (1, "", mismatch)
        with FakeVehicle(sysid=6) as other:
            fleet = fleet_dir(tmp_path, {5: v.port, 6: other.port})
            code, out, err = run(capsys, "--fleet", fleet, "--signing-key-file", str(wrong), "--timeout",
                                 "0.5", "disarm", "--all")
            assert (code, out, err) == (1, "vehicle 6: disarmed\n", mismatch)


def test_listening_endpoint_finds_vehicles_that_call_in(capsys: pytest.CaptureFixture[str]) -> None:
    port = free_udp_port()
    with FakeVehicle(sysid=6, connect_to=f"127.0.0.1:{port}"), \
            FakeVehicle(sysid=8, connect_to=f"127.0.0.1:{port}"):
        code, out, _ = run(capsys, "--connect", f"udpin:127.0.0.1:{port}", "status", "--json")
    assert code == 0 and [r["sysid"] for r in json.loads(out)] == [6, 8]


def test_mission_start_after_upload(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                    vehicle: FakeVehicle) -> None:
    (tmp_path / "m.csv").write_text(M_CSV)
    assert run(capsys, "--connect", vehicle.endpoint, "mission", "upload", str(tmp_path / "m.csv"))[0] == 0
    assert run(capsys, "--connect", vehicle.endpoint, "mission", "start") == (
        0, "vehicle 3: mission started\n", "")
    start = vehicle.messages("rx", "COMMAND_LONG")[-1]
    assert (start.command, start.param1, start.param2) == (300, 0, 0) and vehicle.mode == "AUTO"


def test_watch_shows_spread_and_obstacle_returns(capsys: pytest.CaptureFixture[str], vehicle: FakeVehicle,
                                                 px4: FakeVehicle) -> None:
    px4.lat += 0.001  # 111 m north
    code, out, _ = run(capsys, "--connect", vehicle.endpoint, "--connect", px4.endpoint, "watch",
                       "--duration", "0.6")
    assert code == 0
    assert "2 vehicles, spread 111.2 m" in out and "obstacle" in out and "12.3 m" in out


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_watch_exits_cleanly_on_ctrl_c_or_sigterm(tmp_path: Path, vehicle: FakeVehicle, sig: int) -> None:
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    proc = subprocess.Popen([sys.executable, "-m", "gcs.cli", "--connect", vehicle.endpoint, "watch"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, text=True)
    try:
        # The CLI is up once its GCS heartbeat made it a client of the vehicle.
        wait_for("the CLI as a client of the vehicle", lambda: vehicle.conn.clients, 20.0,
                 abort=ended(proc, "shoal-gcs watch"))
        proc.send_signal(sig)
        _out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "Traceback" not in err
