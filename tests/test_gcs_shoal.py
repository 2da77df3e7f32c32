"""``shoal-gcs`` against Shoal's own vehicle side: a :class:`vehicle.mavlink.endpoint.MavlinkEndpoint` on a
real UDP socket driven by a thread, as ``tests/test_mavlink_endpoint.py`` drives it (this test module imports
both sides; ``gcs/`` itself never imports ``vehicle/``)."""

from __future__ import annotations

import json
import queue
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

import gcs  # noqa: F401
from common.mavlink.signing import key_from_passphrase
from common.scenario import load_scenario
from gcs.cli import main
from gcs.mission_files import read_mission, renumber
from vehicle.mavlink.endpoint import MavlinkEndpoint, Telemetry
from vehicle.mavlink.link import MavlinkLink
from vehicle.operator.battery import Battery
from vehicle.operator.commander import Commander
from vehicle.operator.params import ParamTable, vehicle_params

SYSID = 2
PASSPHRASE = "shoal-fleet-key"


@dataclass
class ShoalVehicle:
    endpoint: MavlinkEndpoint
    port: int

    @property
    def connect(self) -> list[str]:
        return ["--connect", f"udpout:127.0.0.1:{self.port}"]

    def converged(self) -> None:
        sc = self.endpoint.scenario
        eta = np.array([*sc.vehicles[SYSID - 1].start, 0.0, 0.3])
        self.endpoint.update(Telemetry(t=12.3, eta=eta, position_std=0.4, has_fix=True,
                                       sensors_seen={"imu": 12.3, "depth": 12.3}))


def _serve(ep: MavlinkEndpoint, inbox: queue.Queue[tuple[str, tuple[str, int], bytes]],
           stop: threading.Event) -> None:
    while not stop.is_set():
        wait = ep.poll(time.monotonic())
        try:
            _tag, address, data = inbox.get(timeout=min(wait, 0.05))
        except queue.Empty:
            continue
        for msg in ep.link.parse(address, data):
            ep.handle(msg, address, time.monotonic())


@pytest.fixture
def shoal(request: pytest.FixtureRequest) -> Iterator[ShoalVehicle]:
    key = getattr(request, "param", None)
    sc = load_scenario("paper")
    inbox: queue.Queue[tuple[str, tuple[str, int], bytes]] = queue.Queue()
    link = MavlinkLink(SYSID, "127.0.0.1", 0, targets=(), inbox=inbox, signing_key=key)
    params = ParamTable(vehicle_params(sc))
    ep = MavlinkEndpoint(link, sc, Commander(sc, SYSID, params), params, Battery(1000.0, 15.0),
                         signing_required=key is not None)
    stop = threading.Event()
    thread = threading.Thread(target=_serve, args=(ep, inbox, stop), daemon=True)
    thread.start()
    try:
        yield ShoalVehicle(ep, link.address[1])
    finally:
        stop.set()
        thread.join()
        link.close()


def run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def test_status_and_mode_encodings(capsys: pytest.CaptureFixture[str], shoal: ShoalVehicle) -> None:
    shoal.converged()
    code, out, err = run(capsys, *shoal.connect, "status", "--json")
    assert (code, err) == (0, "")
    (r,) = json.loads(out)
    assert (r["sysid"], r["type"], r["autopilot"], r["mode"], r["mode_style"], r["system_status"]) == (
        SYSID, "SUBMARINE", "GENERIC", "MANUAL", "ardusub", "STANDBY")
    assert r["lat"] == pytest.approx(59.9, abs=0.01) and r["depth"] == pytest.approx(5.0)
    assert r["mission_count"] is not None and r["battery"] == 100
    assert run(capsys, *shoal.connect, "mode", "hold") == (0, "vehicle 2: accepted; heartbeat shows mode "
                                                              "POSHOLD\n", "")
    # Shoal's vehicles switch to PX4 numbers with MAV_MODE_ENC 1; the CLI follows the heartbeat.
    assert run(capsys, *shoal.connect, "param", "set", "MAV_MODE_ENC", "1")[0] == 0
    code, out, _ = run(capsys, *shoal.connect, "status", "--json")
    assert [(x["mode"], x["mode_style"]) for x in json.loads(out)] == [("AUTO.LOITER", "px4")]
    assert run(capsys, *shoal.connect, "mode", "depth_hold") == (
        0, "vehicle 2: accepted; heartbeat shows mode ALTCTL\n", "")
    code, out, _ = run(capsys, *shoal.connect, "status", "--json")
    assert json.loads(out)[0]["mode"] == "ALTCTL"
    # PX4's POSCTL (3, 0), read in the PX4 numbering the vehicle now reports, is its position hold,
    # which it reports as AUTO.LOITER: accepted, and the CLI says the heartbeat shows another mode.
    assert run(capsys, *shoal.connect, "mode", "posctl") == (
        1, "", "shoal-gcs: error: vehicle 2 accepted mode POSCTL, but its HEARTBEAT shows AUTO.LOITER\n")


@pytest.mark.parametrize("ext", ["csv", "plan", "waypoints"])
def test_mission_round_trip_with_shoal(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                       shoal: ShoalVehicle, ext: str) -> None:
    src = tmp_path / "in.csv"
    src.write_text("lat,lon,depth,speed\n59.9005,10.7,5,1.5\n59.901,10.701,8.5,1.2\n59.9015,10.7005,5,\n")
    if ext != "csv":  # the same mission written in the other format first
        assert run(capsys, *shoal.connect, "mission", "upload", str(src))[0] == 0
        src = tmp_path / f"in.{ext}"
        assert run(capsys, *shoal.connect, "mission", "download", "--out", str(src))[0] == 0
        assert run(capsys, *shoal.connect, "mission", "clear")[0] == 0
        assert shoal.endpoint.missions.items == ()
    code, out, err = run(capsys, *shoal.connect, "mission", "upload", str(src))
    assert (code, err) == (0, "") and out.startswith("vehicle 2: uploaded 5 items")
    assert [it.command for it in shoal.endpoint.missions.items] == [178, 16, 178, 16, 16]
    dst = tmp_path / f"out.{ext}"
    assert run(capsys, *shoal.connect, "mission", "download", "--out", str(dst))[0] == 0
    assert renumber(read_mission(dst).items) == renumber(read_mission(src).items)


def test_shoal_refusals_by_name(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                shoal: ShoalVehicle) -> None:
    code, _, err = run(capsys, *shoal.connect, "arm")
    assert code == 1 and err.startswith("shoal-gcs: error: vehicle 2 refused MAV_CMD_COMPONENT_ARM_DISARM: "
                                        "MAV_RESULT_DENIED (") and "no position estimate" in err
    deep = tmp_path / "deep.csv"
    deep.write_text("59.9005,10.7,5\n59.901,10.701,500\n")  # below the 60 m seafloor
    code, _, err = run(capsys, *shoal.connect, "mission", "upload", str(deep))
    assert (code, err) == (1, "shoal-gcs: error: vehicle 2 refused the mission upload: "
                              "MAV_MISSION_INVALID_PARAM7\n")
    code, _, err = run(capsys, *shoal.connect, "param", "set", "CTL_SPEED", "99")
    assert code == 1 and err.startswith("shoal-gcs: error: vehicle 2 kept CTL_SPEED = 1.5, refusing 99 "
                                        "(CTL_SPEED")
    # A reason longer than one STATUSTEXT (50 characters) comes in chunks: shown whole, not its first 50.
    code, _, err = run(capsys, *shoal.connect, "param", "set", "MAV_MODE_ENC", "1e10")
    assert code == 1 and err.endswith("(MAV_MODE_ENC must be an integer in [0, 1], got 1e+10)\n"), err
    shoal.converged()
    assert run(capsys, *shoal.connect, "arm") == (0, "vehicle 2: armed\n", "")
    assert run(capsys, *shoal.connect, "goto", "59.901", "10.701", "7") == (
        0, "vehicle 2: going to 59.9010000, 10.7010000 at 7 m\n", "")


def test_param_save_load_round_trip_with_shoal(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                               shoal: ShoalVehicle) -> None:
    saved = tmp_path / "shoal.parm"
    code, out, _ = run(capsys, *shoal.connect, "param", "save", str(saved))
    n = len(shoal.endpoint.params)
    assert (code, out) == (0, f"vehicle 2: saved {n} parameters to {saved}\n")
    lines = saved.read_text().splitlines()
    assert "FS_GCS_ENABLE    0" in lines and any(line.startswith("APF_KAPPA ") for line in lines)
    saved.write_text(saved.read_text().replace("FS_GCS_ENABLE    0", "FS_GCS_ENABLE    2"))
    code, out, _ = run(capsys, *shoal.connect, "param", "load", str(saved))
    assert (code, out) == (0, f"vehicle 2: loaded {n} parameters from {saved} (changed 1)\n")
    assert shoal.endpoint.params.get("FS_GCS_ENABLE") == 2


@pytest.mark.parametrize("shoal", [key_from_passphrase(PASSPHRASE)], indirect=True)
def test_signed_fleet_needs_the_key(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                    shoal: ShoalVehicle) -> None:
    shoal.converged()
    code, _, err = run(capsys, *shoal.connect, "arm")
    assert code == 1 and "MAV_RESULT_DENIED" in err and "unsigned" in err
    key = tmp_path / "key"
    key.write_text(PASSPHRASE + "\n")
    assert run(capsys, *shoal.connect, "--signing-key-file", str(key), "arm") == (0, "vehicle 2: armed\n", "")
    # With another key the vehicle ignores us, so we hear nothing: the error says what that may mean.
    wrong = tmp_path / "wrong"
    wrong.write_text("not-" + PASSPHRASE + "\n")
    code, _, err = run(capsys, *shoal.connect, "--signing-key-file", str(wrong), "--timeout", "1", "disarm")
    assert code == 1 and "a vehicle whose key differs ignores this ground station" in err, err
