"""The formation's mission through MAVLink, on a real fleet (``shoal-fleet up``, four vehicle
processes): a mission uploaded to one vehicle is served by every member, a member SIGKILLed and
started again asks its neighbours for it, and every member reports its own progress as it flies."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from common.mavlink.mission_item import MissionItem
from fleet.launcher import free_port
from gcs.connection import GroundStation
from tests.waiting import ended, wait_for

START_S = 120.0

# A fleet of processes: one such test at a time on the two cores (make test: -n 2 --dist loadgroup),
# with the kernels compiled beforehand.
pytestmark = [pytest.mark.xdist_group("fleet"), pytest.mark.usefixtures("compiled_kernels")]


def _manifest(run_dir: Path) -> dict[str, Any] | None:
    try:
        doc: dict[str, Any] = json.loads((run_dir / "fleet.json").read_text())
    except (OSError, ValueError):
        return None
    return doc


@pytest.fixture
def fleet(tmp_path: Path) -> Iterator[tuple[Path, subprocess.Popen[bytes]]]:
    run_dir = tmp_path / "live"
    out = open(tmp_path / "fleet.out", "wb")  # noqa: SIM115 -- closed below
    # A fixed base (not 0, any free port): a restarted vehicle must come back on the same port.
    base = free_port("127.0.0.1") - 1
    proc = subprocess.Popen([sys.executable, "-m", "fleet.cli", "up", "--scenario", "paper", "--speed", "4",
                             "--run-dir", str(run_dir), "--mavlink-port-base", str(base), "--no-mavlink-out",
                             "--no-plots", "--restart"], stdout=out, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL)

    def active() -> bool:
        m = _manifest(run_dir)
        return m is not None and all(v["mavlink_port"] and v["vehicle_state"] == "active"
                                     for v in m["vehicles"])

    try:
        wait_for("fleet up and estimating", active, START_S, interval=0.1, abort=ended(proc, "shoal-fleet"))
        yield run_dir, proc
        proc.send_signal(signal.SIGTERM)  # a service manager's stop (Ctrl-C, SIGINT: tests/test_gcs_fleet.py)
        assert proc.wait(timeout=60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        out.close()


def _route() -> list[MissionItem]:
    """Three waypoints 150-250 m north of the paper fleet's starts, and a speed change."""
    wp = mavlink.MAV_CMD_NAV_WAYPOINT
    g = mavlink.MAV_FRAME_GLOBAL_INT
    return [MissionItem(0, g, wp, 1, 1, 0.0, 8.0, 0.0, 0.0, 599003000, 107012000, -5.0),
            MissionItem(1, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_DO_CHANGE_SPEED, 0, 1, 0.0, 1.2, -1.0,
                        0.0),
            MissionItem(2, g, wp, 0, 1, 0.0, 8.0, 0.0, 0.0, 599018000, 107012000, -6.0),
            MissionItem(3, g, wp, 0, 1, 0.0, 8.0, 0.0, 0.0, 599022000, 107012000, -5.0)]


def _ports(run_dir: Path) -> dict[int, int]:
    m = _manifest(run_dir)
    assert m is not None
    return {v["sysid"]: v["mavlink_port"] for v in m["vehicles"]}


@pytest.mark.slow
@pytest.mark.timeout(600)  # its waits: START_S, 30 + 20 + 30 + 60 + 30 + 20 + 10 + 150 s, the stop (60 s)
def test_a_mission_uploaded_to_one_vehicle_is_the_formations(
        fleet: tuple[Path, subprocess.Popen[bytes]]) -> None:
    run_dir, _ = fleet
    ports = _ports(run_dir)
    route = _route()
    with GroundStation([f"udpout:127.0.0.1:{ports[i]}" for i in sorted(ports)]) as gcs:
        gcs.wait_for_vehicles(sorted(ports), timeout=30.0)
        gcs.vehicle(1).upload_mission(route)

        def everyone_has_it() -> bool:
            return all(gcs.vehicle(i).download_mission() == route for i in sorted(ports))

        wait_for("mission on every vehicle", everyone_has_it, 20.0, interval=0.1)

        # Vehicle 3 dies and is started again (--restart): it asks its neighbours for the mission.
        victim = next(v for v in (_manifest(run_dir) or {})["vehicles"] if v["sysid"] == 3)
        os.kill(victim["pid"], signal.SIGKILL)
        wait_for("restart", lambda: (_manifest(run_dir) or {})["vehicles"][2]["state"] == "restarted", 30.0,
                 interval=0.1)
        wait_for("the restarted vehicle estimating",
                 lambda: (_manifest(run_dir) or {})["vehicles"][2]["vehicle_state"] == "active", 60.0,
                 interval=0.1)
        gcs.wait_for(lambda vs: 3 in vs and time.monotonic() - vs[3].last_heard < 1.0, 30.0)
        # It asks when it joins, and again while a neighbour flies another mission than its own.
        wait_for("the restarted vehicle's mission", lambda: gcs.vehicle(3).download_mission() == route, 20.0,
                 interval=0.1)

        # Fly it: every member reports its own progress along the same items.
        for i in sorted(ports):
            gcs.vehicle(i).arm()
        gcs.vehicle(1).mission_start()
        assert gcs.wait_for(lambda vs: all(vs[i].armed and vs[i].mode == "AUTO" for i in ports), 10.0)
        assert gcs.wait_for(lambda vs: all((vs[i].mission_seq or 0) >= 2 for i in ports), 150.0), \
            {i: v.mission_seq for i, v in gcs.vehicles().items()}
        assert all(v.mission_count == len(route) for v in gcs.vehicles().values())
