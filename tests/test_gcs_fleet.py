"""``shoal-gcs`` in process against a real running fleet: ``shoal-fleet up --scenario paper --speed 5`` as a
subprocess (simulator and four vehicle processes on Zenoh, each vehicle's MAVLink endpoint on a free UDP
port listed in ``fleet.json``), driven from the CLI: status, a mission uploaded to one vehicle and adopted
by the formation, armed, started and flown."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

import gcs  # noqa: F401
from gcs.cli import main
from gcs.connection import GroundStation
from gcs.fleet_file import read_fleet
from gcs.mission_files import read_mission, renumber
from gcs.vehicle_info import VehicleInfo
from tests.waiting import ended, wait_for

START_S = 120.0  # first run on a fresh checkout compiles the kernels

# A fleet of processes: one such test at a time on the two cores (make test: -n 2 --dist loadgroup),
# with the kernels compiled beforehand.
pytestmark = [pytest.mark.xdist_group("fleet"), pytest.mark.usefixtures("compiled_kernels")]
ROUTE = "lat,lon,depth,speed\n59.9015,10.7012,5,1.5\n59.9027,10.7012,5,1.5\n"


def run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def _manifest_ready(run_dir: Path) -> bool:
    try:
        doc: dict[str, Any] = json.loads((run_dir / "fleet.json").read_text())
    except (OSError, ValueError):
        return False
    return all(v.get("mavlink_port") and v.get("vehicle_state") == "active" for v in doc["vehicles"])


@pytest.fixture
def fleet(tmp_path: Path) -> Iterator[Path]:
    run_dir = tmp_path / "live"
    out = open(tmp_path / "fleet.out", "wb")  # noqa: SIM115 -- closed below
    proc = subprocess.Popen([sys.executable, "-m", "fleet.cli", "up", "--scenario", "paper", "--speed", "5",
                             "--run-dir", str(run_dir), "--mavlink-port-base", "0", "--no-mavlink-out",
                             "--no-plots"], stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    try:
        wait_for("the fleet up", lambda: _manifest_ready(run_dir), START_S, interval=0.1,
                 abort=ended(proc, "shoal-fleet"), logs=lambda: (tmp_path / "fleet.out").read_text()[-3000:])
        yield run_dir
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        out.close()


@pytest.mark.slow
@pytest.mark.timeout(420)  # its waits: START_S, the CLI's and the ground station's (about 100 s), the stop
def test_a_mission_flown_with_shoal_gcs(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                        fleet: Path) -> None:
    fl = ["--fleet", str(fleet)]
    code, out, err = run(capsys, *fl, "status", "--json")
    assert (code, err) == (0, "")
    rows = json.loads(out)
    assert [(r["sysid"], r["type"], r["mode"], r["armed"]) for r in rows] == [
        (i, "SUBMARINE", "MANUAL", False) for i in (1, 2, 3, 4)]
    assert all(abs(r["lat"] - 59.9) < 0.01 for r in rows)

    route = tmp_path / "route.csv"
    route.write_text(ROUTE)
    code, out, err = run(capsys, *fl, "mission", "upload", str(route), "--sysid", "1")
    assert (code, err) == (0, "") and out.startswith("vehicle 1: uploaded 3 items")
    # The formation adopts the mission uploaded to vehicle 1: vehicle 4 reports it as its own.
    endpoints = [v.endpoint for v in read_fleet(fleet)]
    with GroundStation(endpoints) as g:
        g.wait_for_vehicles([1, 2, 3, 4], timeout=10)
        assert g.wait_for(lambda vs: vs[4].mission_count == 3, timeout=20)
    back = tmp_path / "back.csv"
    assert run(capsys, *fl, "mission", "download", "--sysid", "4", "--out", str(back))[0] == 0
    assert renumber(read_mission(back).items) == renumber(read_mission(route).items)

    code, out, _ = run(capsys, *fl, "arm", "--all")
    assert (code, out) == (0, "".join(f"vehicle {i}: armed\n" for i in (1, 2, 3, 4)))
    assert run(capsys, *fl, "mission", "start", "--sysid", "1") == (0, "vehicle 1: mission started\n", "")

    def flying(vs: dict[int, VehicleInfo]) -> bool:
        return all(v.mode == "AUTO" and v.armed and (v.speed or 0) > 0.3 and (v.depth or 0) > 1.0
                   for v in vs.values())

    with GroundStation(endpoints) as g:
        g.wait_for_vehicles([1, 2, 3, 4], timeout=10)
        assert g.wait_for(flying, timeout=30), g.vehicles()
    code, out, _ = run(capsys, *fl, "watch", "--duration", "1")
    assert code == 0 and "4 vehicles, spread" in out and "AUTO" in out
