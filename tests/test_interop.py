"""Shoal fleet vehicles against real ground-station software installed from the registry: MAVProxy 1.8
(a subprocess, driven on its stdin as an operator types) and MAVSDK-Python 4.x (its bundled C++
library through ctypes), each checked on what it says and, independently, on what the vehicle then
reports to a pymavlink client (a third ground station on the same vehicle).

Each test starts its own fleet (``shoal-fleet up --scenario paper --vehicles N --speed 4`` with free
MAVLink ports, telemetry only to the clients that speak) in the paper's area (origin 59.9 N,
10.7 E); the vehicles start disarmed in MANUAL with the scenario's mission.

What the clients do with Shoal (the findings the tests pin down):

* MAVProxy runs headless here as ``mavproxy.py --master udpout:127.0.0.1:PORT --source-system 255
  --no-state`` with a pipe for stdin: ``--non-interactive`` and ``--daemon`` make it ignore stdin
  altogether (it only sleeps), and ``--cmd`` runs before the vehicle is detected. ``PYTHONUNBUFFERED``
  lets its output be read as it comes, and ``HOME`` is the test's directory (no startup scripts).
  It reads Shoal's ArduSub-numbered modes (prompt ``MANUAL>``, ``mode AUTO`` = DO_SET_MODE(1, 3)).
* ``wp load`` of an ArduPilot-style QGC WPL 110 file sends the file as written, home at seq 0
  included (frame 0, with ``current`` 1). Shoal, a GENERIC autopilot, keeps it as what the MAVLink
  mission protocol says it is: mission item 0, a NAV_WAYPOINT the formation flies first (here the
  vehicle's launch point). Its x/y are MAVProxy's ``int(deg * 1e7)``. The formation shares the
  mission: the other vehicle serves the same items.
* MAVSDK decodes a GENERIC autopilot's ``custom_mode`` as PX4's: with Shoal's default ArduSub
  numbers (``MAV_MODE_ENC`` 0) ``telemetry.flight_mode()`` is UNKNOWN in every mode (MANUAL 19 and
  AUTO 3 have no PX4 main mode in bits 16-23); with ``MAV_MODE_ENC`` 1 (PX4 numbers) AUTO reads as
  MISSION and POSHOLD as HOLD. Its ``mission_raw.start_mission()`` (DO_SET_MODE(1, 4, 4)) and
  ``action.hold()`` (DO_SET_MODE(1, 4, 3)) work with either encoding: Shoal takes both spellings.
* MAVSDK decodes integer parameters bytewise unless the autopilot is ArduPilot, MAVProxy C-casts
  unless it is PX4: an INT32 PARAM_VALUE cannot read right to both, so Shoal sends every parameter
  as REAL32 (``FS_BATT_ENABLE`` 2 read as 1073741824 through ``get_param_int`` before; regression
  in tests/test_mavlink_endpoint.py). MAVSDK users read and set them with ``*_param_float``.
* MAVProxy announced "fence breach" on connecting (the GEOFENCE health bit was clear; ArduPilot
  sets it for a fence it does not have). Fixed; regression in tests/test_mavlink_endpoint.py.
* MAVSDK flies a one-vehicle fleet here, so that the progress is the vehicle's own: in a formation a
  mission uploaded while the vehicles fly another one starts at the old one's waypoint index (a
  NavState's waypoint carries no mission identity and the law follows the most advanced
  neighbour), skipping its first items -- a vehicle/process/node.py matter, not the clients'.

Every wait is on a condition with a timeout; polling intervals are not waits for an outcome.
"""

from __future__ import annotations

import json
import math
import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import pymap3d
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from tests.waiting import ended, wait_for

WAIT_S = 60.0  # wall s for a fleet to come up on a loaded 2-core machine
STEP_S = 20.0  # wall s for any one exchange or state change
ORIGIN = (59.9, 10.7)  # the paper scenario's [world] origin
OBSERVER = (254, 190)  # the pymavlink client's system and component ids

# Each test waits WAIT_S for the fleet and for arming, and STEP_S for each of some thirty exchanges.
# A fleet of processes: one such test at a time on the two cores (make test: -n 2 --dist loadgroup),
# with the kernels compiled beforehand.
pytestmark = [pytest.mark.slow, pytest.mark.timeout(900), pytest.mark.xdist_group("fleet"),
              pytest.mark.usefixtures("compiled_kernels")]


# ---------------------------------------------------------------------------------------- the fleet


class Fleet:
    """``shoal-fleet up`` as a subprocess; its output in a file, its manifest read from the run dir."""

    def __init__(self, run_dir: Path, vehicles: int) -> None:
        self.run_dir = run_dir
        self.out_path = run_dir.parent / f"{run_dir.name}.out"
        self._out: IO[bytes] = open(self.out_path, "wb")  # noqa: SIM115 -- closed in close()
        cmd = [sys.executable, "-m", "fleet.cli", "up", "--scenario", "paper", "--vehicles", str(vehicles),
               "--speed", "4", "--run-dir", str(run_dir), "--no-plots", "--mavlink-port-base", "0",
               "--no-mavlink-out"]
        self.proc = subprocess.Popen(cmd, stdout=self._out, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL)

    def logs(self) -> str:
        out = self.out_path.read_text(errors="replace")
        return out + "".join(f"\n--- {p.name}\n{p.read_text(errors='replace')[-3000:]}"
                             for p in sorted((self.run_dir / "logs").glob("*.log")))

    def ports(self) -> list[int]:
        """The vehicles' MAVLink ports, in sysid order, once every vehicle runs."""
        path = self.run_dir / "fleet.json"

        def running() -> list[int]:
            try:
                vehicles = json.loads(path.read_text())["vehicles"]
            except (OSError, ValueError, KeyError):
                vehicles = []
            if vehicles and all(v["state"] == "running" and v["mavlink_port"] for v in vehicles):
                return [int(v["mavlink_port"]) for v in sorted(vehicles, key=lambda v: v["sysid"])]
            return []

        return wait_for("running fleet", running, WAIT_S, interval=0.1, abort=ended(self.proc, "shoal-fleet"),
                        logs=self.logs)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=30.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._out.close()


@contextmanager
def fleet(tmp_path: Path, vehicles: int) -> Iterator[Fleet]:
    f = Fleet(tmp_path / "fleet", vehicles)
    try:
        yield f
    finally:
        f.close()


# ------------------------------------------------------------------------- the pymavlink observer


class Observer:
    """A pymavlink ground station on one vehicle: what the vehicle reports, independently."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=OBSERVER[0],
                                               source_component=OBSERVER[1])
        self._beat = 0.0
        self.reached: list[int] = []  # every MISSION_ITEM_REACHED seen, whatever was waited for

    def close(self) -> None:
        self.conn.close()

    def poll(self, kind: str, cond: Callable[[Any], bool] | None = None, timeout: float = STEP_S) -> Any:
        """The next ``kind`` from the vehicle's autopilot that satisfies ``cond``, or None."""
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            now = time.monotonic()
            if now - self._beat >= 1.0:  # a ground station's heartbeat: the vehicle talks to us
                self._beat = now
                self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            msg = self.conn.recv_match(blocking=True, timeout=min(left, 0.5))
            if msg is None or msg.get_srcComponent() != 1:
                continue
            if msg.get_type() == "MISSION_ITEM_REACHED":
                self.reached.append(msg.seq)
            if msg.get_type() == kind and (cond is None or cond(msg)):
                return msg
        return None

    def recv(self, kind: str, cond: Callable[[Any], bool] | None = None, timeout: float = STEP_S) -> Any:
        msg = self.poll(kind, cond, timeout)
        if msg is None:
            pytest.fail(f"no {kind}{'' if cond is None else ' as expected'} within {timeout} s")
        return msg

    def download(self, sysid: int) -> list[tuple[Any, ...]]:
        """The vehicle's mission by the mission protocol, each item as a tuple of its fields."""
        def ask(send: Callable[[], None], kind: str, cond: Callable[[Any], bool]) -> Any:
            for _ in range(5):  # UDP: a lost request or reply is asked again
                send()
                if (reply := self.poll(kind, cond, timeout=1.0)) is not None:
                    return reply
            pytest.fail(f"no {kind} after 5 requests")

        def to_us(m: Any) -> bool:
            return (m.target_system, m.target_component) == OBSERVER and m.mission_type == 0

        count = ask(lambda: self.conn.mav.mission_request_list_send(sysid, 1, 0), "MISSION_COUNT", to_us)
        items = []
        for seq in range(count.count):
            def request(s: int = seq) -> None:
                self.conn.mav.mission_request_int_send(sysid, 1, s, 0)

            def item(m: Any, s: int = seq) -> bool:
                return to_us(m) and bool(m.seq == s)

            it = ask(request, "MISSION_ITEM_INT", item)
            items.append((it.seq, it.frame, it.command, it.current, it.autocontinue, it.param1, it.param2,
                          it.param3, it.param4, it.x, it.y, it.z))
        self.conn.mav.mission_ack_send(sysid, 1, mavlink.MAV_MISSION_ACCEPTED, 0)
        return items


@contextmanager
def observer(port: int) -> Iterator[Observer]:
    o = Observer(port)
    try:
        yield o
    finally:
        o.close()


def geodetic(north: float, east: float) -> tuple[int, int]:
    """degE7 latitude and longitude of a point (north, east) m of the paper's origin."""
    lat, lon, _ = pymap3d.ned2geodetic(north, east, 0.0, *ORIGIN, 0.0)
    return round(float(lat) * 1e7), round(float(lon) * 1e7)


# ------------------------------------------------------------------------------------------ MAVProxy


def _mavproxy() -> str:
    found = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent)) or shutil.which("mavproxy.py")
    if found is None:  # a dev dependency: a run without it has not tested interop, so it fails
        pytest.fail("MAVProxy is not installed (mavproxy.py not found beside the interpreter or on PATH): "
                    "install the dev dependencies, pip install -e '.[dev]'")
    return found


class MavProxy:
    """``mavproxy.py`` in its interactive mode, commands on a stdin pipe, output read line by line."""

    def __init__(self, exe: str, port: int, cwd: Path) -> None:
        env = dict(os.environ, HOME=str(cwd), PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            [sys.executable, exe, "--master", f"udpout:127.0.0.1:{port}", "--source-system", "255",
             "--no-state"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=cwd,
            env=env, bufsize=1)
        self.lines: list[str] = []
        self._seen = 0  # lines before this one were matched already
        self._queue: queue.Queue[str | None] = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._queue.put(line.rstrip("\n"))
        self._queue.put(None)

    def _pump(self, timeout: float) -> bool:
        try:
            line = self._queue.get(timeout=timeout)
        except queue.Empty:
            return True
        if line is None:
            return False
        self.lines.append(line)
        return True

    def output(self) -> str:
        return "\n".join(self.lines)

    def send(self, command: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def expect(self, *texts: str, timeout: float = STEP_S) -> str:
        """The first line from now on that contains one of ``texts`` (the prompt may precede it)."""
        deadline = time.monotonic() + timeout
        while True:
            while self._seen < len(self.lines):
                line = self.lines[self._seen]
                self._seen += 1
                if any(t in line for t in texts):
                    return line
            left = deadline - time.monotonic()
            if left <= 0:
                break
            if not self._pump(min(left, 0.5)):
                pytest.fail(f"MAVProxy exited ({self.proc.wait()}) before printing {texts}:\n{self.output()}")
        pytest.fail(f"MAVProxy printed none of {texts} within {timeout} s:\n{self.output()}")

    def next_lines(self, n: int, timeout: float = STEP_S) -> list[str]:
        deadline = time.monotonic() + timeout
        while len(self.lines) - self._seen < n and time.monotonic() < deadline:
            if not self._pump(max(deadline - time.monotonic(), 0.0)):
                break
        got = self.lines[self._seen:self._seen + n]
        self._seen += len(got)
        if len(got) < n:
            pytest.fail(f"MAVProxy printed {len(got)} of {n} lines:\n{self.output()}")
        return got

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                assert self.proc.stdin is not None
                self.proc.stdin.close()  # end of input: MAVProxy stops
                self.proc.wait(timeout=10.0)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait()
        self._reader.join(timeout=10.0)  # it ends at the end of MAVProxy's output
        while self._pump(0.0) and not self._queue.empty():
            pass
        assert self.proc.stdout is not None
        self.proc.stdout.close()


@contextmanager
def mavproxy(port: int, cwd: Path) -> Iterator[MavProxy]:
    mp = MavProxy(_mavproxy(), port, cwd)
    try:
        yield mp
    finally:
        mp.close()


def wpl_line(seq: int, current: int, frame: int, lat: str, lon: str, alt: float) -> str:
    return "\t".join(map(str, (seq, current, frame, 16, 0, 0, 0, 0, lat, lon, alt, 1)))


def test_mavproxy_loads_lists_sets_mode_and_arms(tmp_path: Path) -> None:
    with fleet(tmp_path, vehicles=2) as fl:
        ports = fl.ports()
        with observer(ports[0]) as obs, observer(ports[1]) as obs2:
            home = obs.recv("HOME_POSITION")
            # vehicle 1 of two starts at (25, 5, 5) m NED
            assert (home.latitude, home.longitude, home.altitude) == (599002244, 107000893, -5000)
            # An ArduPilot-style file: home at seq 0 (absolute frame 0), then waypoints (frame 3) at 3-10 m.
            home_lat, home_lon = f"{home.latitude * 1e-7:.7f}", f"{home.longitude * 1e-7:.7f}"
            points = [("59.9006", "10.7001", -3.0), ("59.9010", "10.7003", -6.0),
                      ("59.9014", "10.7005", -10.0)]
            wpl = tmp_path / "route.waypoints"
            wpl.write_text("QGC WPL 110\n" + "\n".join(
                [wpl_line(0, 1, 0, home_lat, home_lon, home.altitude / 1000.0)]
                + [wpl_line(i + 1, 0, 3, lat, lon, alt) for i, (lat, lon, alt) in enumerate(points)]) + "\n")
            # What MAVProxy sends (MISSION_ITEM_INT, x/y = int(deg * 1e7)) and Shoal then serves:
            rows = [(0, 1, 0, home_lat, home_lon, -5.0)] + [(i + 1, 0, 3, *p) for i, p in enumerate(points)]
            expected = [(seq, frame, 16, current, 1, 0.0, 0.0, 0.0, 0.0, int(float(lat) * 1e7),
                         int(float(lon) * 1e7), alt) for seq, current, frame, lat, lon, alt in rows]

            with mavproxy(ports[0], tmp_path) as mp:
                mp.expect("Detected vehicle 1:1 on link 0")
                mp.expect("Mode MANUAL")  # ArduSub's MANUAL (19): a submarine's modes by number
                mp.send(f"wp load {wpl}")
                assert mp.expect("Loaded ").endswith(f"Loaded 4 waypoints from {wpl}")
                mp.expect("Sent all 4 waypoints")
                assert mp.expect("Got MISSION_ACK").endswith("Got MISSION_ACK: TYPE_MISSION: ACCEPTED")

                mp.send("wp list")
                mp.expect("Requesting 4 waypoints")
                assert mp.next_lines(4) == [  # MAVProxy's format: command frame lat lon alt params flags
                    f"{c} {f} {x * 1.0e-7:.10f} {y * 1.0e-7:.10f} {z:f} p1=0.0 p2=0.0 p3=0.0 p4=0.0 "
                    f"cur={cur} auto=1" for _seq, f, c, cur, _a, _p1, _p2, _p3, _p4, x, y, z in expected]

                # Independently: the vehicle holds exactly these four, and so does the formation.
                assert obs.download(1) == expected
                assert obs.recv("MISSION_CURRENT").total == 4
                wait_for("the mission on vehicle 2", lambda: obs2.download(2) == expected, STEP_S,
                         interval=1.0)  # the next look, a heartbeat later

                mp.send("mode AUTO")
                assert mp.expect("Got COMMAND_ACK: DO_SET_MODE").endswith("DO_SET_MODE: ACCEPTED")
                mp.expect("Mode AUTO")
                hb = obs.recv("HEARTBEAT", lambda m: m.custom_mode == 3)
                assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED

                # Arming waits for the estimator; an operator tries again.
                def arm() -> bool:
                    mp.send("arm throttle")
                    if mp.expect("Got COMMAND_ACK: COMPONENT_ARM_DISARM").endswith("ACCEPTED"):
                        return True
                    obs.recv("HEARTBEAT")  # again at the next heartbeat
                    return False

                wait_for("COMPONENT_ARM_DISARM: ACCEPTED", arm, WAIT_S, interval=0.0, logs=mp.output)
                mp.expect("ARMED")
                hb = obs.recv("HEARTBEAT", lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                assert (hb.type, hb.autopilot, hb.base_mode, hb.custom_mode, hb.system_status) == (
                    mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_GENERIC,
                    mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
                    | mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
                    3, mavlink.MAV_STATE_ACTIVE)
                assert obs.recv("MISSION_CURRENT").total == 4
                mp.send("status HEARTBEAT")
                status = mp.expect("HEARTBEAT {")
                assert "custom_mode : 3" in status and "base_mode : 149" in status
            out = mp.output()
            assert "fence breach" not in out  # MAVProxy said so before GEOFENCE read healthy
            # While it talked to the vehicle; at its exit MAVProxy's own teardown (it unloads its modules
            # while its main_loop thread still runs) sometimes ends in a traceback of its own.
            assert "Traceback" not in out.split("\nUnloading module", 1)[0], out


# -------------------------------------------------------------------------------------------- MAVSDK


def _mavsdk() -> Any:
    # Imported here, not at the top: without MAVSDK the MAVProxy test still runs (and this one fails:
    # MAVSDK is a dev dependency, and a run that skipped it has not tested interop).
    try:
        import mavsdk  # noqa: PLC0415
    except ImportError as exc:  # not installed, or its bundled C++ library does not load here
        pytest.fail(f"MAVSDK-Python cannot be imported ({exc}): install the dev dependencies, "
                    "pip install -e '.[dev]'")
    return mavsdk


def fields(item: Any) -> tuple[Any, ...]:
    """A mission item (MAVSDK's, any object with MISSION_ITEM_INT's fields) as a tuple, NaN as 'nan'."""
    values = [getattr(item, f) for f in ("seq", "frame", "command", "current", "autocontinue", "param1",
                                         "param2", "param3", "param4", "x", "y", "z")]
    return tuple("nan" if isinstance(v, float) and math.isnan(v) else v for v in values)


def test_mavsdk_connects_uploads_arms_and_flies_the_mission(tmp_path: Path) -> None:
    """MAVSDK-Python against a one-vehicle fleet: identity, telemetry, integer parameters, a raw mission
    round trip, arming, ``start_mission`` and the progress the vehicle reports as it flies, then the
    flight mode MAVSDK sees in each of Shoal's two ``custom_mode`` spellings: with the default
    ``MAV_MODE_ENC`` 0 (ArduSub numbers) ``telemetry.flight_mode()`` is UNKNOWN in MANUAL and in AUTO;
    with ``MAV_MODE_ENC`` 1 (PX4 numbers, set through MAVSDK's ``set_param_float``) AUTO reads as
    MISSION and ``action.hold()``'s POSHOLD as HOLD. One vehicle: its formation is itself, so the
    progress is its own (the module docstring says why)."""
    mavsdk = _mavsdk()
    from mavsdk import Autopilot, ComponentType, Configuration, Mavsdk, Vehicle  # noqa: PLC0415
    from mavsdk.plugins.action import Action, ActionError, ActionResult  # noqa: PLC0415
    from mavsdk.plugins.mission_raw import MissionItem, MissionRaw  # noqa: PLC0415
    from mavsdk.plugins.param import Param  # noqa: PLC0415
    from mavsdk.plugins.telemetry import FlightMode, Telemetry  # noqa: PLC0415

    logs: list[str] = []

    def log(level: Any, text: str, _file: str | None, _line: int) -> bool:
        logs.append(f"{level.name}: {text}")
        return True  # kept off the test's output; shown when an assertion needs it

    mavsdk.log_subscribe(log)
    with fleet(tmp_path, vehicles=1) as fl:
        (port,) = fl.ports()
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            sdk.add_any_connection(f"udpout://127.0.0.1:{port}")
            system = sdk.first_autopilot(STEP_S)
            assert system is not None, logs
            assert (system.get_system_id(), system.autopilot_type(), system.vehicle_type()) == (
                1, Autopilot.GENERIC, Vehicle.SUBMARINE)
            tel, missions = Telemetry(system), MissionRaw(system)
            action, params = Action(system), Param(system)
            with observer(port) as obs:
                # Telemetry: where the paper puts a one-vehicle fleet, (25, 70) m from the origin.
                def fix() -> Any:
                    p = tel.position()
                    return None if math.isnan(p.latitude_deg) else p
                pos = wait_for("position", fix, STEP_S)
                lat0, lon0 = geodetic(25.0, 70.0)
                assert abs(pos.latitude_deg * 1e7 - lat0) < 100 and abs(pos.longitude_deg * 1e7 - lon0) < 200
                assert pos.relative_altitude_m <= 0.05  # at or below the surface (a disarmed AUV rises)
                assert tel.armed() is False
                assert obs.recv("HEARTBEAT").custom_mode == 19  # MANUAL in ArduSub numbers ...
                assert tel.flight_mode() == FlightMode.UNKNOWN  # ... which MAVSDK cannot name
                # Integer parameters read right (REAL32 on the wire; bytewise INT32 read 1073741824).
                assert params.get_param_float("FS_BATT_ENABLE") == 3.0

                # A raw mission ahead of the vehicle at 3-8 m, exactly one item current.
                route = [(45.0, 70.0, 3.0), (70.0, 72.0, 5.0), (100.0, 75.0, 8.0)]
                items = [MissionItem(seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                     mavlink.MAV_CMD_NAV_WAYPOINT, int(seq == 0), 1, 0.0, 0.0, 0.0, math.nan,
                                     *geodetic(n, e), -d, 0)
                         for seq, (n, e, d) in enumerate(route)]
                missions.upload_mission(items)
                assert [fields(i) for i in missions.download_mission()] == [fields(i) for i in items]
                assert [fields(_Item(*i)) for i in obs.download(1)] == [fields(i) for i in items]
                wait_for("mission progress 0 of 3", lambda: (missions.mission_progress().current,
                                                             missions.mission_progress().total) == (0, 3),
                         STEP_S)

                # Arming needs the estimator converged: try until it is.
                def arm() -> bool:
                    try:
                        action.arm()
                    except ActionError as exc:
                        if exc.result != ActionResult.COMMAND_DENIED:
                            raise
                        obs.recv("HEARTBEAT")  # again at the next heartbeat
                        return False
                    return True

                wait_for("arming accepted", arm, WAIT_S, interval=0.0)
                wait_for("armed telemetry", tel.armed, STEP_S)

                missions.start_mission()  # DO_SET_MODE(1, 4 AUTO, 4 MISSION): PX4 spelling, taken
                hb = obs.recv("HEARTBEAT", lambda m: m.custom_mode == 3)  # AUTO, reported in ArduSub numbers
                assert hb.base_mode == (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                                        | mavlink.MAV_MODE_FLAG_AUTO_ENABLED
                                        | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
                                        | mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                obs.recv("HEARTBEAT")  # one more: MAVSDK has heard the AUTO one too
                assert tel.flight_mode() == FlightMode.UNKNOWN

                # It flies the mission: items 0 and 1 reached, MISSION_CURRENT and MAVSDK's progress at 2.
                obs.recv("MISSION_ITEM_REACHED", lambda m: m.seq == 1, timeout=WAIT_S)
                assert obs.reached == [0, 1]
                assert obs.recv("MISSION_CURRENT", lambda m: m.seq == 2).total == 3
                wait_for("mission progress 2 of 3", lambda: (missions.mission_progress().current,
                                                             missions.mission_progress().total) == (2, 3),
                         STEP_S)
                assert tel.position().relative_altitude_m < -2.0  # below the surface, at the mission's depth

                # PX4 numbers in the heartbeat: MAVSDK names the modes.
                params.set_param_float("MAV_MODE_ENC", 1.0)
                obs.recv("HEARTBEAT", lambda m: m.custom_mode == 4 << 16 | 4 << 24)  # AUTO.MISSION
                wait_for("flight mode MISSION", lambda: tel.flight_mode() == FlightMode.MISSION, STEP_S)
                action.hold()  # DO_SET_MODE(1, 4, 3): POSHOLD
                obs.recv("HEARTBEAT", lambda m: m.custom_mode == 4 << 16 | 3 << 24)
                wait_for("flight mode HOLD", lambda: tel.flight_mode() == FlightMode.HOLD, STEP_S)
                action.disarm()
                wait_for("disarmed telemetry", lambda: tel.armed() is False, STEP_S)
                hb = obs.recv("HEARTBEAT", lambda m: not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                assert hb.system_status == mavlink.MAV_STATE_STANDBY
        finally:
            sdk.destroy()


class _Item:
    """A downloaded pymavlink item tuple with MISSION_ITEM_INT's field names (for :func:`fields`)."""

    def __init__(self, seq: int, frame: int, command: int, current: int, autocontinue: int, param1: float,
                 param2: float, param3: float, param4: float, x: int, y: int, z: float) -> None:
        self.seq, self.frame, self.command, self.current, self.autocontinue = seq, frame, command, current, \
            autocontinue
        self.param1, self.param2, self.param3, self.param4 = param1, param2, param3, param4
        self.x, self.y, self.z = x, y, z
