"""A minimal MAVLink vehicle built from pymavlink alone, for the ground-station tests (no Shoal code).

:class:`FakeVehicle` listens on a real UDP socket on 127.0.0.1 (``udpin``; it answers whoever
talks to it), sends HEARTBEAT at 1 Hz and a few telemetry streams at 5 Hz, and implements the
vehicle side of the command, mission and parameter protocols plainly, so the tests can assert the
exchanges it saw (:attr:`FakeVehicle.log`) and make it refuse, drop or stay silent on purpose.
This module has no tests of its own.
"""

from __future__ import annotations

import math
import os
import struct
import threading
import time
from dataclasses import dataclass, field
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from tests.waiting import wait_for

M = mavlink
U = mavutil
# The mode numbers come from pymavlink (its ArduSub table and PX4's px4_custom_mode.h constants), not
# from Shoal's common.mavlink: the ground station is tested against numbers that are not its own.
#: ArduSub's modes this vehicle flies (those of a Shoal vehicle: no ACRO, no CIRCLE).
ARDUSUB = {n: name for n, name in U.mode_mapping_sub.items() if name not in ("ACRO", "CIRCLE")}
#: PX4's modes this vehicle takes, by the ArduSub-style name it keeps its state in.
PX4 = {(U.PX4_CUSTOM_MAIN_MODE_MANUAL, 0): "MANUAL", (U.PX4_CUSTOM_MAIN_MODE_ALTCTL, 0): "ALT_HOLD",
       (U.PX4_CUSTOM_MAIN_MODE_AUTO, U.PX4_CUSTOM_SUB_MODE_AUTO_LOITER): "POSHOLD",
       (U.PX4_CUSTOM_MAIN_MODE_AUTO, U.PX4_CUSTOM_SUB_MODE_AUTO_MISSION): "AUTO",
       (U.PX4_CUSTOM_MAIN_MODE_OFFBOARD, 0): "GUIDED", (U.PX4_CUSTOM_MAIN_MODE_STABILIZED, 0): "STABILIZE",
       (U.PX4_CUSTOM_MAIN_MODE_AUTO, U.PX4_CUSTOM_SUB_MODE_AUTO_LAND): "SURFACE",
       (U.PX4_CUSTOM_MAIN_MODE_AUTO, U.PX4_CUSTOM_SUB_MODE_AUTO_RTL): "RTL"}
_PX4_MAIN_ONLY = {main for main, sub in PX4 if sub == 0}
PX4_NUMBER = {v: k for k, v in PX4.items()}
ARDUSUB_NUMBER = {v: k for k, v in ARDUSUB.items()}
#: Message types recorded in the log (telemetry and heartbeats are left out).
PROTOCOL = {"MISSION_COUNT", "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ITEM_INT", "MISSION_ITEM",
            "MISSION_ACK", "MISSION_REQUEST_LIST", "MISSION_CLEAR_ALL", "COMMAND_LONG", "COMMAND_INT",
            "COMMAND_ACK", "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET", "PARAM_VALUE",
            "STATUSTEXT"}


@dataclass
class Param:
    value: float
    kind: int = M.MAV_PARAM_TYPE_REAL32
    lo: float = -1e9
    hi: float = 1e9


def default_params() -> dict[str, Param]:
    return {"CRUISE_SPEED": Param(1.5, lo=0.1, hi=3.0), "DEPTH_MAX": Param(100.0, lo=0.0, hi=300.0),
            "FS_ENABLE": Param(1, M.MAV_PARAM_TYPE_INT32, 0, 3), "GAIN_P": Param(0.25),
            "SYSID_THIS": Param(1, M.MAV_PARAM_TYPE_INT32, 1, 255)}


@dataclass
class FakeVehicle:
    """See the module docstring. Options are fields; change them before or while it runs."""

    sysid: int = 1
    autopilot: int = M.MAV_AUTOPILOT_GENERIC
    vehicle_type: int = M.MAV_TYPE_SUBMARINE
    px4_modes: bool = False  # report custom_mode PX4-style
    bytewise: bool = False  # integer parameters packed bytewise (PX4) instead of C-cast
    capacity: int = 500
    frames: frozenset[int] = frozenset({0, 3, 5, 6, 2})
    signing_key: bytes | None = None  # sign telemetry; refuse unsigned commands and mission writes
    arm_refusal: str | None = None  # arming refused (DENIED) with this STATUSTEXT
    silent: frozenset[str] = frozenset()  # message types it never answers
    drop_once: set[tuple[str, int]] = field(default_factory=set)  # (type, seq) ignored the first time
    float_requests: bool = False  # request items with the float MISSION_REQUEST
    lat: float = 47.3977419
    lon: float = 8.5455938
    depth: float = 4.0
    params: dict[str, Param] = field(default_factory=default_params)
    connect_to: str | None = None  # HOST:PORT: send to a listening ground station instead of listening

    def __post_init__(self) -> None:
        if self.connect_to is None:
            self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=self.sysid,
                                                   source_component=1)
        else:  # sends to a listening ground station first
            self.conn = mavutil.mavlink_connection(f"udpout:{self.connect_to}", source_system=self.sysid,
                                                   source_component=1)
        self.port = self.conn.port.getsockname()[1]
        if self.signing_key is not None:
            self.conn.setup_signing(self.signing_key, sign_outgoing=True,
                                    allow_unsigned_callback=lambda _m, _i: True)
        self.log: list[tuple[str, Any]] = []  # ("rx" | "tx", message)
        self.heartbeat_requests: list[Any] = []
        self.mission: list[Any] = []
        self.mode = "MANUAL"
        self.armed = False
        self.target: tuple[float, float, float] | None = None
        self.current = 0
        self._upload: dict[str, Any] | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    @property
    def endpoint(self) -> str:
        return f"udpout:127.0.0.1:{self.port}"

    def __enter__(self) -> FakeVehicle:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self.conn.close()

    def exchange(self, *kinds: str) -> list[tuple[str, str]]:
        """The logged (direction, type) pairs of the given types (all protocol types if none)."""
        with self._lock:
            return [(d, m.get_type()) for d, m in self.log if not kinds or m.get_type() in kinds]

    def messages(self, direction: str, kind: str) -> list[Any]:
        with self._lock:
            return [m for d, m in self.log if d == direction and m.get_type() == kind]

    def wait_logged(self, direction: str, kind: str, count: int = 1, timeout: float = 10.0) -> None:
        """Wait until ``count`` messages of ``kind`` went ``direction``: one that gets no answer (a
        final MISSION_ACK) may still be on its way when the ground station has returned."""
        wait_for(f"{count} {kind} {direction}", lambda: len(self.messages(direction, kind)) >= count, timeout,
                 interval=0.01)

    # ---- the loop -----------------------------------------------------------------------------------

    def _run(self) -> None:
        due_hb = due_tm = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            talking = not self.conn.udp_server or self.conn.clients
            if now >= due_hb and talking:
                self._heartbeat()
                due_hb = now + 1.0
            if now >= due_tm and talking:
                self._telemetry()
                due_tm = now + 0.2
            self._poll_upload(now)
            msg = self.conn.recv_match(blocking=True, timeout=0.02)
            while msg is not None:
                self._handle(msg)
                msg = self.conn.recv_match(blocking=False)

    def _send(self, msg: Any, record: bool = True) -> None:
        if record and msg.get_type() in PROTOCOL:
            with self._lock:
                self.log.append(("tx", msg))
        self.conn.mav.send(msg)

    def _custom_mode(self) -> int:
        if self.px4_modes:
            main, sub = PX4_NUMBER.get(self.mode, (1, 0))
            return main << 16 | sub << 24
        return ARDUSUB_NUMBER.get(self.mode, 19)

    def _heartbeat(self) -> None:
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        status = M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY
        self._send(M.MAVLink_heartbeat_message(self.vehicle_type, self.autopilot, base, self._custom_mode(),
                                               status, 3))

    def _telemetry(self) -> None:
        t = int(time.monotonic() * 1000) & 0xFFFFFFFF
        alt = round(-self.depth * 1000)
        self._send(M.MAVLink_global_position_int_message(t, round(self.lat * 1e7), round(self.lon * 1e7), alt,
                                                         alt, 30, 40, 0, 9000))
        self._send(M.MAVLink_sys_status_message(0, 0, 0, 0, 15800, 100, 87, 0, 0, 0, 0, 0, 0))
        total = len(self.mission) if self.mission else 0xFFFF
        self._send(M.MAVLink_mission_current_message(self.current, total, 0, 0))
        self._send(M.MAVLink_distance_sensor_message(t, 10, 5000, 1234, 0, 0, 0, 255))

    # ---- handlers -----------------------------------------------------------------------------------

    def _handle(self, msg: Any) -> None:
        kind = msg.get_type()
        if (kind == "COMMAND_LONG" and msg.command == M.MAV_CMD_REQUEST_MESSAGE
                and msg.param1 == M.MAVLINK_MSG_ID_HEARTBEAT):
            # The ground station's discovery request: counted, answered, left out of the log.
            self.heartbeat_requests.append(msg)
            self._heartbeat()
            return
        if kind in PROTOCOL:
            with self._lock:
                self.log.append(("rx", msg))
        target = getattr(msg, "target_system", None)
        if target not in (None, 0, self.sysid) or kind in self.silent:
            return
        key = (kind, getattr(msg, "seq", -1))
        if key in self.drop_once:
            self.drop_once.discard(key)
            return
        handler = getattr(self, f"_on_{kind.lower()}", None)
        if handler is not None:
            handler(msg)

    def _unsigned_write(self, msg: Any) -> bool:
        return self.signing_key is not None and not getattr(msg, "_signed", False)

    def _text(self, text: str, severity: int = M.MAV_SEVERITY_WARNING) -> None:
        self._send(M.MAVLink_statustext_message(severity, text.encode()))

    def _ack(self, msg: Any, result: int) -> None:
        self._send(M.MAVLink_command_ack_message(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                 msg.get_srcComponent()))

    def _on_command_long(self, msg: Any) -> None:
        p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        self._command(msg, p)

    def _on_command_int(self, msg: Any) -> None:
        p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7, msg.z]
        self._command(msg, p)

    def _command(self, msg: Any, p: list[float]) -> None:
        c = msg.command
        if self._unsigned_write(msg):
            self._ack(msg, M.MAV_RESULT_DENIED)
            self._text(f"command {c} refused: unsigned")
            return
        if c == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1 and self.arm_refusal:
                self._ack(msg, M.MAV_RESULT_DENIED)
                self._text(self.arm_refusal)
                return
            self.armed = p[0] == 1
            self._ack(msg, M.MAV_RESULT_ACCEPTED)
        elif c == M.MAV_CMD_DO_SET_MODE:
            main, sub = int(p[1]), int(p[2])
            mode = PX4.get((main, sub)) if sub or main in _PX4_MAIN_ONLY else ARDUSUB.get(main)
            if mode is None:
                self._ack(msg, M.MAV_RESULT_DENIED)
                self._text(f"no such mode {main}/{sub}")
                return
            self.mode = mode
            self._ack(msg, M.MAV_RESULT_ACCEPTED)
        elif c == M.MAV_CMD_MISSION_START:
            if not self.mission:
                self._ack(msg, M.MAV_RESULT_DENIED)
                self._text("mission start: no mission")
                return
            self.mode = "AUTO"
            self._ack(msg, M.MAV_RESULT_ACCEPTED)
        elif c == M.MAV_CMD_DO_REPOSITION and msg.get_type() == "COMMAND_INT":
            self.target = (p[4], p[5], p[6])
            self.mode = "GUIDED"
            self._ack(msg, M.MAV_RESULT_ACCEPTED)
        elif c == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self.mode = "GUIDED"
            self._ack(msg, M.MAV_RESULT_ACCEPTED)
        elif c == M.MAV_CMD_REQUEST_MESSAGE and int(p[0]) == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self._ack(msg, M.MAV_RESULT_ACCEPTED)
            caps = M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | (
                M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE if self.bytewise
                else M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
            self._send(M.MAVLink_autopilot_version_message(caps, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
                                                           0))
        elif c == M.MAV_CMD_REQUEST_MESSAGE and int(p[0]) == M.MAVLINK_MSG_ID_HOME_POSITION:
            self._ack(msg, M.MAV_RESULT_ACCEPTED)
            lat, lon = round(self.lat * 1e7), round(self.lon * 1e7)
            self._send(M.MAVLink_home_position_message(lat, lon, 0, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0))
        else:
            self._ack(msg, M.MAV_RESULT_UNSUPPORTED)

    # parameters

    def _wire(self, p: Param) -> float:
        if p.kind == M.MAV_PARAM_TYPE_REAL32 or not self.bytewise:
            return float(p.value)
        return float(struct.unpack("<f", struct.pack("<i", int(p.value)))[0])

    def _value(self, name: str, index: int) -> None:
        p = self.params[name]
        n = len(self.params)
        self._send(M.MAVLink_param_value_message(name.encode(), self._wire(p), p.kind, n, index))

    def _on_param_request_list(self, msg: Any) -> None:
        for i, name in enumerate(self.params):
            if ("PARAM_VALUE", i) in self.drop_once:  # lost on the way out
                self.drop_once.discard(("PARAM_VALUE", i))
                continue
            self._value(name, i)

    def _on_param_request_read(self, msg: Any) -> None:
        names = list(self.params)
        name = str(msg.param_id).split("\x00")[0]
        if msg.param_index >= 0:
            if msg.param_index < len(names):
                self._value(names[msg.param_index], msg.param_index)
            return
        if name in self.params:
            self._value(name, names.index(name))
        else:
            self._text(f"no parameter {name}")

    def _on_param_set(self, msg: Any) -> None:
        name = str(msg.param_id).split("\x00")[0]
        if name not in self.params:
            self._text(f"no parameter {name}")
            return
        p = self.params[name]
        value = float(msg.param_value)
        if p.kind != M.MAV_PARAM_TYPE_REAL32 and self.bytewise:
            value = float(struct.unpack("<i", struct.pack("<f", value))[0])
        if self._unsigned_write(msg):
            self._text(f"{name} not set: unsigned")
        elif not p.lo <= value <= p.hi:
            self._text(f"{name} must be in [{p.lo:g}, {p.hi:g}]")
        else:
            p.value = value
        self._value(name, list(self.params).index(name))

    # missions

    def _to(self, msg: Any) -> tuple[int, int]:
        return msg.get_srcSystem(), msg.get_srcComponent()

    def _mack(self, to: tuple[int, int], result: int) -> None:
        self._send(M.MAVLink_mission_ack_message(to[0], to[1], result, 0))

    def _request(self) -> None:
        up = self._upload
        assert up is not None
        cls = (M.MAVLink_mission_request_message if self.float_requests
               else M.MAVLink_mission_request_int_message)
        self._send(cls(up["to"][0], up["to"][1], len(up["items"]), 0))
        up["at"] = time.monotonic()

    def _poll_upload(self, now: float) -> None:
        up = self._upload
        if up is None or now - up["at"] < 0.25:
            return
        up["tries"] += 1
        if up["tries"] > 5:
            self._upload = None
            self._mack(up["to"], M.MAV_MISSION_OPERATION_CANCELLED)
            return
        self._request()

    def _on_mission_count(self, msg: Any) -> None:
        if self._unsigned_write(msg):
            self._mack(self._to(msg), M.MAV_MISSION_DENIED)
            return
        if msg.count > self.capacity:
            self._mack(self._to(msg), M.MAV_MISSION_NO_SPACE)
            self._text(f"mission of {msg.count} items: room for {self.capacity}")
            return
        if msg.count == 0:
            self.mission = []
            self._mack(self._to(msg), M.MAV_MISSION_ACCEPTED)
            return
        self._upload = {"to": self._to(msg), "count": msg.count, "items": [], "tries": 0, "at": 0.0}
        self._request()

    def _on_mission_item_int(self, msg: Any) -> None:
        up = self._upload
        if up is None:
            self._mack(self._to(msg), M.MAV_MISSION_ERROR)
            return
        if msg.seq != len(up["items"]):
            self._request()
            return
        if msg.frame not in self.frames:
            self._upload = None
            self._mack(up["to"], M.MAV_MISSION_UNSUPPORTED_FRAME)
            return
        up["items"].append(msg)
        up["tries"] = 0
        if len(up["items"]) < up["count"]:
            self._request()
            return
        self._upload = None
        self.mission = up["items"]
        self.current = next((m.seq for m in self.mission if m.current), 0)
        self._mack(up["to"], M.MAV_MISSION_ACCEPTED)

    def _on_mission_item(self, msg: Any) -> None:
        scale = 1e7 if msg.frame in (0, 3, 5, 6) else 1.0
        as_int = M.MAVLink_mission_item_int_message(
            msg.target_system, msg.target_component, msg.seq, msg.frame, msg.command, msg.current,
            msg.autocontinue, msg.param1, msg.param2, msg.param3, msg.param4, round(msg.x * scale),
            round(msg.y * scale), msg.z, msg.mission_type)
        as_int._header = msg._header
        self._on_mission_item_int(as_int)

    def _on_mission_request_list(self, msg: Any) -> None:
        to = self._to(msg)
        self._send(M.MAVLink_mission_count_message(to[0], to[1], len(self.mission), 0))

    def _on_mission_request_int(self, msg: Any) -> None:
        to = self._to(msg)
        if not 0 <= msg.seq < len(self.mission):
            self._mack(to, M.MAV_MISSION_INVALID_SEQUENCE)
            return
        m = self.mission[msg.seq]
        self._send(M.MAVLink_mission_item_int_message(
            to[0], to[1], m.seq, m.frame, m.command, int(m.seq == self.current), m.autocontinue, m.param1,
            m.param2, m.param3, m.param4, m.x, m.y, m.z, 0))

    def _on_mission_clear_all(self, msg: Any) -> None:
        if self._unsigned_write(msg):
            self._mack(self._to(msg), M.MAV_MISSION_DENIED)
            return
        self.mission = []
        self._mack(self._to(msg), M.MAV_MISSION_ACCEPTED)


def is_nan(v: float) -> bool:
    return isinstance(v, float) and math.isnan(v)
