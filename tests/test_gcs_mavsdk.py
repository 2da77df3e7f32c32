"""``shoal-gcs`` against someone else's vehicle: one built from MAVSDK's server plugins (MAVSDK-Python 4.x,
its bundled C++ library through ctypes), over real UDP on loopback.

MAVSDK's autopilot side speaks PX4's dialect of MAVLink: HEARTBEAT type/autopilot GENERIC with
PX4-style ``custom_mode``, integer parameters bytewise, missions through MISSION_ITEM_INT with
exactly one current item; it does not answer MISSION_START or DO_REPOSITION at all.

MAVSDK is a dev dependency: without it this module fails at import (an error, never a skip)."""

from __future__ import annotations

import json
import socket
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import mavsdk  # a dev dependency: missing, this module fails to import (never a skip)
import pytest
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action_server import ActionServer, AllowableFlightModes, FlightMode
from mavsdk.plugins.mission_raw_server import MissionRawServer
from mavsdk.plugins.param_server import ParamServer
from mavsdk.plugins.telemetry_server import (
    Heading,
    Position,
    TelemetryServer,
    VelocityNed,
)

from gcs.cli import main
from gcs.mission_files import read_mission, renumber

SYSID = 7
PLAN = json.dumps({"fileType": "Plan", "version": 1, "mission": {
    "version": 2, "firmwareType": 12, "plannedHomePosition": [47.3977419, 8.5455938, 0], "items": [
        {"type": "SimpleItem", "command": 16, "frame": 3, "autoContinue": True, "doJumpId": i + 1,
         "params": [0, 2, 0, None, 47.3977419 + 1e-4 * i, 8.5455938, -3 - i]} for i in range(5)]}})


class MavsdkVehicle:
    """An autopilot made of MAVSDK's server plugins on ``udpin://127.0.0.1:port``."""

    def __init__(self) -> None:
        mavsdk.log_subscribe(lambda *_a: True)  # keep the C++ library's log off the test output
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        cfg = Configuration.create_with_component_type(ComponentType.AUTOPILOT)
        cfg.system_id = SYSID
        self.mavsdk = Mavsdk(cfg)
        self.mavsdk.add_any_connection(f"udpin://127.0.0.1:{self.port}")
        sc = self.mavsdk.server_component()
        self.missions, self.params = MissionRawServer(sc), ParamServer(sc)
        self.action, self.telemetry = ActionServer(sc), TelemetryServer(sc)
        self.params.provide_param_float("CRUISE_SPEED", 1.5)
        self.params.provide_param_int("FS_ACTION", 2)
        self.action.set_armable(True, True)
        self.action.set_disarmable(True, True)
        self.action.set_allowable_flight_modes(AllowableFlightModes(True, True, True))
        self.action.set_flight_mode(FlightMode.HOLD)
        self.incoming: list[Any] = []
        self.mission_delivered = threading.Event()  # MAVSDK calls back after its final MISSION_ACK
        self.missions.subscribe_incoming_mission(self._on_mission)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._publish, daemon=True)
        self._thread.start()

    def _on_mission(self, _result: Any, plan: Any, _unused: Any) -> None:
        self.incoming.append(plan)
        self.mission_delivered.set()

    @property
    def endpoint(self) -> str:
        return f"udpout:127.0.0.1:{self.port}"

    def _publish(self) -> None:
        while not self._stop.wait(0.2):
            self.telemetry.publish_position(Position(47.3977419, 8.5455938, -6.0, -6.0),
                                            VelocityNed(0.3, 0.4, 0.0), Heading(45.0))

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.mavsdk.destroy()


@pytest.fixture
def vehicle() -> Iterator[MavsdkVehicle]:
    v = MavsdkVehicle()
    try:
        yield v
    finally:
        v.close()


def run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def test_status_of_a_mavsdk_vehicle(capsys: pytest.CaptureFixture[str], vehicle: MavsdkVehicle) -> None:
    code, out, err = run(capsys, "--connect", vehicle.endpoint, "status", "--json")
    assert (code, err) == (0, "")
    (r,) = json.loads(out)
    assert (r["sysid"], r["type"], r["autopilot"], r["mode_style"], r["mode"], r["armed"]) == (
        SYSID, "GENERIC", "GENERIC", "px4", "AUTO.LOITER", False)
    position = (r["lat"], r["lon"], r["depth"], r["speed"], r["heading"])
    assert position == (47.3977419, 8.5455938, 6.0, 0.5, 45.0)


def test_mission_round_trip_with_mavsdk(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                        vehicle: MavsdkVehicle) -> None:
    src, dst = tmp_path / "in.plan", tmp_path / "out.plan"
    src.write_text(PLAN)
    code, out, err = run(capsys, "--connect", vehicle.endpoint, "mission", "upload", str(src))
    assert (code, err) == (0, "") and out.startswith("vehicle 7: uploaded 5 items")
    # The server plugin hands the mission to its subscriber on its own thread, after the ACK that
    # ended our upload: seen once, the CI run read the list before it had.
    assert vehicle.mission_delivered.wait(10.0), "MAVSDK's server never delivered the uploaded mission"
    (plan,) = vehicle.incoming
    got = [(it.seq, it.current, it.x, it.z) for it in plan.mission_items]
    assert got == [(i, int(i == 0), 473977419 + 1000 * i, -3.0 - i) for i in range(5)]
    code, out, err = run(capsys, "--connect", vehicle.endpoint, "mission", "download", "--out", str(dst))
    assert (code, err) == (0, "")
    assert renumber(read_mission(dst).items) == renumber(read_mission(src).items)
    cleared = run(capsys, "--connect", vehicle.endpoint, "mission", "clear")
    assert cleared == (0, "vehicle 7: mission cleared\n", "")


def test_arm_modes_and_mission_start_in_px4_numbers(capsys: pytest.CaptureFixture[str],
                                                    vehicle: MavsdkVehicle) -> None:
    ep = ["--connect", vehicle.endpoint, "--ack-timeout", "0.3", "--retries", "1"]
    assert run(capsys, *ep, "arm") == (0, "vehicle 7: armed\n", "")
    refused = "shoal-gcs: error: vehicle 7 refused MAV_CMD_DO_SET_MODE: MAV_RESULT_TEMPORARILY_REJECTED\n"
    assert run(capsys, *ep, "mode", "posctl") == (1, "", refused)
    # MAVSDK does not answer MISSION_START: a PX4-style vehicle is put in AUTO.MISSION instead.
    assert run(capsys, *ep, "mission", "start") == (0, "vehicle 7: mission started\n", "")
    code, out, _ = run(capsys, *ep, "status", "--json")
    assert [(r["mode"], r["armed"]) for r in json.loads(out)] == [("AUTO.MISSION", True)]
    code, _, err = run(capsys, *ep, "goto", "47.4", "8.55", "5")
    assert (code, err) == (1, "shoal-gcs: error: vehicle 7 unreachable: no COMMAND_ACK for "
                              "MAV_CMD_DO_REPOSITION after 2 tries, 0.3 s each\n")


def test_parameters_bytewise_with_mavsdk(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                         vehicle: MavsdkVehicle) -> None:
    ep = ["--connect", vehicle.endpoint]
    code, out, _ = run(capsys, *ep, "param", "list", "--json")
    assert code == 0 and json.loads(out) == {"CRUISE_SPEED": 1.5, "FS_ACTION": 2.0}
    assert run(capsys, *ep, "param", "set", "FS_ACTION", "3") == (0, "vehicle 7: FS_ACTION = 3\n", "")
    assert vehicle.params.retrieve_param_int("FS_ACTION") == 3  # bytewise on the wire, 3 at the vehicle
    assert run(capsys, *ep, "param", "set", "CRUISE_SPEED", "0.75")[0] == 0
    saved = tmp_path / "mavsdk.parm"
    assert run(capsys, *ep, "param", "save", str(saved))[0] == 0
    assert saved.read_text() == "CRUISE_SPEED     0.75\nFS_ACTION        3\n"
