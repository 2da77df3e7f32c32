"""The MAVLink face of one vehicle: what it reports and what it takes from a ground station.

A thin edge: it maps received messages to the vehicle's :class:`~vehicle.operator.commander.Commander`,
:class:`~vehicle.operator.params.ParamTable` and :class:`~vehicle.mavlink.mission_server.MissionServer`,
and turns the vehicle's own state (:class:`Telemetry`: the estimator's, never the truth) into
telemetry. The transport is :class:`~vehicle.mavlink.link.MavlinkLink`; the vehicle's loop calls
:meth:`handle` for every received message, :meth:`update` once per control tick and :meth:`poll` whenever it
wakes (message rates run on the wall clock; time fields carry sim time).

Identity: system id = vehicle id, component 1, MAV_TYPE_SUBMARINE, MAV_AUTOPILOT_GENERIC (the
honest choice: claiming ArduPilot or PX4 makes clients expect their parameters and modes).

Streams and their default rates (Hz; SET_MESSAGE_INTERVAL changes one, 0 = default, -1 = off;
the ``SR_*`` parameters change a group). An interval shorter than 20000 us is accepted and flown at
50 Hz, the fastest an ``SR_*`` parameter allows (an interval of 1 us streamed some 3000 messages a
second, most of a core); a NaN or infinite one is DENIED:

==================================================== ===== ==============
HEARTBEAT                                             1     fixed
GLOBAL_POSITION_INT, LOCAL_POSITION_NED               10    SR_POSITION
ATTITUDE                                              10    SR_ATTITUDE
VFR_HUD, NAV_CONTROLLER_OUTPUT, SCALED_PRESSURE,      2     SR_EXTRA
DISTANCE_SENSOR
SYS_STATUS, BATTERY_STATUS, MISSION_CURRENT,          1     SR_STATUS
EXTENDED_SYS_STATE
HOME_POSITION                                         0.2   (and on request)
==================================================== ===== ==============

SYS_STATUS sensor bits: IMU as 3D_GYRO and 3D_ACCEL, AHRS as AHRS, the depth sensor as
ABSOLUTE_PRESSURE, GPS as GPS, the DVL as OPTICAL_FLOW (the nearest common bit: a velocity over
ground sensor), the sonar as PROXIMITY; present and enabled always, healthy when that sensor's
samples arrived in the last second (GPS: while at the surface). GEOFENCE is healthy (there is no
fence to breach) but neither present nor enabled.

Parameters travel as MAV_PARAM_TYPE_REAL32 on the wire, the integer ones too (their values are
small whole numbers, exact in a float; the table still refuses a fraction): the encoding of an
integer type in PARAM_VALUE's float is read differently by each client for a GENERIC autopilot --
MAVProxy C-casts (bytewise only for PX4), MAVSDK reads bytewise (C-cast only for ArduPilot) -- and
a REAL32 value reads the same to both. A PARAM_SET of an integer type is taken in either encoding
(a NaN or subnormal float is an integer packed bytewise: :mod:`common.mavlink.params`).

Command parameters are wire floats: one the command reads must be a finite number (whole where
it is a number of something) or the command is DENIED; NaN is taken only where MAVLink gives it a
meaning (DO_REPOSITION: yaw and altitude unchanged); parameters a command does not read are ignored,
NaN or not. Unknown commands are UNSUPPORTED.

DO_SET_MODE and SET_MODE take only the modes this vehicle has (:mod:`vehicle.operator.modes`); SET_MODE has no
ACK, so a refused one is answered with a STATUSTEXT. SET_POSITION_TARGET_GLOBAL_INT is a position
setpoint, flown as DO_REPOSITION: ``type_mask`` must leave latitude and longitude in (velocity and
acceleration setpoints are refused), with Z ignored the depth is kept; the frame must be
MAV_FRAME_GLOBAL(_INT) or GLOBAL_RELATIVE_ALT(_INT), whose altitude is read as minus the depth (the
surface is both sea level and home's altitude datum, as in GLOBAL_POSITION_INT). COMMAND_INT's frame
is held to the same. Every refusal of a setpoint is a STATUSTEXT (the message has no ACK).

STATUSTEXT longer than 50 bytes goes out in chunks (MAVLink 2): one nonzero ``id`` per text,
``chunk_seq`` from 0, the last chunk shorter than 50 bytes (empty after a multiple of 50).

With signing required (``--signing-key-file``), unsigned commands, parameter writes and mission
writes are refused: COMMAND_ACK DENIED, PARAM_VALUE with the old value, MISSION_ACK DENIED (an
unsigned SET_MODE: a STATUSTEXT; an unsigned SET_POSITION_TARGET_GLOBAL_INT is ignored).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pymap3d
from pymavlink.dialects.v20 import common as mavlink

from common.mavlink.modes import ModeEncoding
from common.mavlink.params import decode_param_set, param_id
from common.scenario import Scenario
from vehicle.mavlink.link import Address, MavlinkLink, addressed_to_us, is_signed
from vehicle.mavlink.mission_server import BROADCAST, MissionItem, MissionLimits, MissionServer
from vehicle.operator.battery import Battery
from vehicle.operator.commander import RATED_DEPTH_M, SUPPORTED_COMMANDS, Commander, NavSnapshot, Severity
from vehicle.operator.modes import base_mode, custom_mode, mode_from_command, mode_from_custom
from vehicle.operator.params import INT32, ParamTable

FIRMWARE_VERSION = 0x00010000  # 0.1.0, as AUTOPILOT_VERSION's flight_sw_version major.minor.patch.type
MISSION_CAPACITY = 256  # items: a vehicle's NavState carries its route waypoint in 8 bits
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)
_GRAVITY = 9.81  # m/s^2
_RHO = 1026.0  # kg/m^3, sea water
_SURFACE_PRESSURE_HPA = 1013.25
_WATER_TEMPERATURE_CDEG = 1000  # 10 degC
_SENSOR_FRESH_S = 1.0  # s: a sensor whose samples are older than this is unhealthy

_S = mavlink
_SENSOR_BITS = {
    "imu": _S.MAV_SYS_STATUS_SENSOR_3D_GYRO | _S.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
    "ahrs": _S.MAV_SYS_STATUS_AHRS,
    "depth": _S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE,
    "gps": _S.MAV_SYS_STATUS_SENSOR_GPS,
    "dvl": _S.MAV_SYS_STATUS_SENSOR_OPTICAL_FLOW,
    "sonar": _S.MAV_SYS_STATUS_SENSOR_PROXIMITY,
}
_BATTERY_BIT = _S.MAV_SYS_STATUS_SENSOR_BATTERY
#: Parameter group of each stream (None: a fixed rate) and its default rate, Hz.
_STREAMS: dict[int, tuple[str | None, float]] = {
    _S.MAVLINK_MSG_ID_HEARTBEAT: (None, 1.0),
    _S.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: ("SR_POSITION", 10.0),
    _S.MAVLINK_MSG_ID_LOCAL_POSITION_NED: ("SR_POSITION", 10.0),
    _S.MAVLINK_MSG_ID_ATTITUDE: ("SR_ATTITUDE", 10.0),
    _S.MAVLINK_MSG_ID_VFR_HUD: ("SR_EXTRA", 2.0),
    _S.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT: ("SR_EXTRA", 2.0),
    _S.MAVLINK_MSG_ID_SCALED_PRESSURE: ("SR_EXTRA", 2.0),
    _S.MAVLINK_MSG_ID_DISTANCE_SENSOR: ("SR_EXTRA", 2.0),
    _S.MAVLINK_MSG_ID_SYS_STATUS: ("SR_STATUS", 1.0),
    _S.MAVLINK_MSG_ID_BATTERY_STATUS: ("SR_STATUS", 1.0),
    _S.MAVLINK_MSG_ID_MISSION_CURRENT: ("SR_STATUS", 1.0),
    _S.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: ("SR_STATUS", 1.0),
    _S.MAVLINK_MSG_ID_HOME_POSITION: (None, 0.2),
}
#: Messages REQUEST_MESSAGE may ask for: the streams plus these.
_ON_REQUEST = {_S.MAVLINK_MSG_ID_AUTOPILOT_VERSION}
_FASTEST_INTERVAL_US = 20_000  # 50 Hz, the SR_* parameters' maximum
#: Frames whose altitude is minus the depth (see the module docstring).
_GLOBAL_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT,
                            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
_POSITION_IGNORED = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE)
_MISSION_WRITES = (mavlink.MAVLink_mission_count_message, mavlink.MAVLink_mission_item_int_message,
                   mavlink.MAVLink_mission_item_message, mavlink.MAVLink_mission_clear_all_message,
                   mavlink.MAVLink_mission_set_current_message)


@dataclass
class Telemetry:
    """The vehicle's state for telemetry, set once per control tick (estimates, never truth)."""

    t: float = 0.0  # s sim time
    eta: Any = field(default_factory=lambda: np.zeros(5))  # (5,) [n, e, d, theta, psi]
    nu: Any = field(default_factory=lambda: np.zeros(5))  # (5,) [u, v, w, q, r]
    velocity_ned: Any = field(default_factory=lambda: np.zeros(3))  # (3,) m/s
    position_std: float = math.inf  # m
    has_fix: bool = False
    tau: Any = field(default_factory=lambda: np.zeros(5))  # (5,) commanded
    nearest_return: float | None = None  # m, nearest sonar return of the last scan
    target: Any = None  # (3,) NED m, the slot the autopilot steers for, or None
    waypoint: int = 0  # route waypoint of the autopilot
    sensors_seen: dict[str, float] = field(default_factory=dict)  # sensor -> sim time of its last sample
    sim_lost: bool = False


class MavlinkEndpoint:
    """MAVLink for one vehicle (see the module docstring).

    Parameters
    ----------
    link : MavlinkLink
    scenario : Scenario
    commander : Commander
    params : ParamTable
    battery : Battery
    signing_required : bool
        Refuse unsigned commands, parameter writes and mission writes.
    on_mission : callable, optional
        ``on_mission(items)`` after a mission upload (or clear) is accepted from a ground station:
        the vehicle shares it with the formation.
    on_formation_command : callable, optional
        ``on_formation_command(command, params)`` for a command the whole formation obeys
        (MISSION_START, DO_REPOSITION, NAV_RETURN_TO_LAUNCH), after it was accepted here.
    """

    def __init__(self, link: MavlinkLink, scenario: Scenario, commander: Commander, params: ParamTable,
                 battery: Battery, *, signing_required: bool = False,
                 on_mission: Callable[[tuple[MissionItem, ...]], None] | None = None,
                 on_formation_command: Callable[[int, tuple[float, ...]], None] | None = None) -> None:
        self.link = link
        self.mav = link.mav
        self.sysid = link.sysid
        self.scenario = scenario
        self.commander = commander
        self.params = params
        self.battery = battery
        self.signing_required = signing_required
        self.on_mission = on_mission
        self.on_formation_command = on_formation_command
        self.telemetry = Telemetry()
        w = scenario.world
        self._origin = (w.origin_lat, w.origin_lon)
        self._geodetic = _AnchoredGeodetic(w.origin_lat, w.origin_lon)
        limits = MissionLimits(capacity=MISSION_CAPACITY, max_depth=min(w.seafloor_depth, RATED_DEPTH_M),
                               commands=SUPPORTED_COMMANDS)
        self.missions = MissionServer(limits, self._send_to, sysid=self.sysid, on_mission=self._uploaded,
                                      on_current=self._current_set)
        self.missions.load(list(commander.mission))
        self._interval: dict[int, float] = {}  # msgid -> s, SET_MESSAGE_INTERVAL overrides
        self._due: dict[int, float] = dict.fromkeys(_STREAMS, 0.0)
        self._next_due = 0.0  # the earliest of _due: no stream to look at before then
        self._builders: dict[int, Callable[[], Any]] = {
            _S.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            _S.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position,
            _S.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position,
            _S.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            _S.MAVLINK_MSG_ID_VFR_HUD: self._vfr_hud,
            _S.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT: self._nav_controller,
            _S.MAVLINK_MSG_ID_SCALED_PRESSURE: self._pressure,
            _S.MAVLINK_MSG_ID_DISTANCE_SENSOR: self._distance,
            _S.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            _S.MAVLINK_MSG_ID_BATTERY_STATUS: self._battery_status,
            _S.MAVLINK_MSG_ID_MISSION_CURRENT: self.missions.current_message,
            _S.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_state,
            _S.MAVLINK_MSG_ID_HOME_POSITION: self._home,
            _S.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._version,
        }
        self._handlers: dict[str, Callable[[Any, Address, float], None]] = {
            "HEARTBEAT": self._on_heartbeat,
            "COMMAND_LONG": self._on_command,
            "COMMAND_INT": self._on_command,
            "PARAM_REQUEST_LIST": self._on_param_list,
            "PARAM_REQUEST_READ": self._on_param_read,
            "PARAM_SET": self._on_param_set,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_position_target,
            "SET_MODE": self._on_set_mode,
        }
        self._text_id = 0  # the id of the last chunked STATUSTEXT

    # ---- the loop's calls --------------------------------------------------------------------------

    def handle(self, msg: Any, address: Address, now: float) -> None:
        """Act on one received message (wall time ``now``)."""
        if not addressed_to_us(msg, self.sysid):
            return
        handler = self._handlers.get(msg.get_type())
        if handler is not None:
            handler(msg, address, now)
        elif isinstance(msg, _MISSION_WRITES) and self.signing_required and not is_signed(msg):
            self._refuse_mission_write(msg, address)
        else:
            self.missions.handle(msg, address, now)

    def update(self, telemetry: Telemetry) -> None:
        """The vehicle's state of this control tick."""
        self.telemetry = telemetry

    def nav_snapshot(self) -> NavSnapshot | None:
        t = self.telemetry
        if not t.has_fix:
            return None
        return NavSnapshot(t.t, np.asarray(t.eta[:3]), np.asarray(t.velocity_ned), t.position_std, True)

    def poll(self, now: float) -> float:
        """Send what is due at wall time ``now`` (streams, STATUSTEXT, mission re-requests); returns
        the s until the next stream is due."""
        self.missions.poll(now)
        for severity, text in self.commander.messages:
            self.statustext(severity, text)
        self.commander.messages.clear()
        if now < self._next_due:
            return self._next_due - now
        nearest = math.inf
        for msgid, due_at in self._due.items():
            period = self._period(msgid)
            if period is None:
                continue
            if now >= due_at:
                self.link.send(self._builders[msgid]())
                # On schedule; after a stall, from now (no burst of the messages missed).
                self._due[msgid] = now + period if now - due_at > period else due_at + period
            nearest = min(nearest, self._due[msgid] - now)
        # A rate changed meanwhile (SET_MESSAGE_INTERVAL, an SR_* parameter) takes effect at the next
        # look, at most a position period (0.1 s at the default rates) later.
        self._next_due = now + nearest
        return max(nearest, 0.0)

    def statustext(self, severity: int, text: str) -> None:
        """Send ``text``: in one STATUSTEXT (id 0) up to 50 bytes, else in chunks (module docstring)."""
        data = text.encode()
        if len(data) <= _TEXT_CHUNK:
            self.link.send(self.mav.statustext_encode(severity, data))
            return
        # chunk_seq is 8 bits: at most 256 chunks, the last one shorter than a full chunk.
        data = data[:256 * _TEXT_CHUNK - 1]
        self._text_id = self._text_id % 0xFFFF + 1  # 1..65535: 0 marks an unchunked text
        for seq, start in enumerate(range(0, len(data) + 1, _TEXT_CHUNK)):
            self.link.send(self.mav.statustext_encode(severity, data[start:start + _TEXT_CHUNK],
                                                      self._text_id, seq))

    # ---- rates -------------------------------------------------------------------------------------

    def _period(self, msgid: int) -> float | None:
        """s between two messages ``msgid`` (None: off)."""
        if msgid in self._interval:
            return self._interval[msgid]
        group, rate = _STREAMS[msgid]
        if group is not None:
            rate = self.params.get(group)
        return 1.0 / rate if rate > 0 else None

    def _set_interval(self, msgid: int | None, interval_us: float) -> int:
        if msgid not in _STREAMS or not math.isfinite(interval_us):
            return mavlink.MAV_RESULT_DENIED
        if interval_us == 0:
            self._interval.pop(msgid, None)
        elif interval_us < 0:
            self._interval[msgid] = math.inf
            self._due[msgid] = math.inf
            return mavlink.MAV_RESULT_ACCEPTED
        else:
            self._interval[msgid] = max(interval_us, _FASTEST_INTERVAL_US) * 1e-6
        self._due[msgid] = self._next_due = 0.0
        return mavlink.MAV_RESULT_ACCEPTED

    # ---- receiving ---------------------------------------------------------------------------------

    def _send_to(self, msg: Any, client: Any) -> None:
        self.link.send(msg, None if client is BROADCAST else client)

    def _on_heartbeat(self, msg: Any, address: Address, now: float) -> None:
        if msg.type == mavlink.MAV_TYPE_GCS:
            self.commander.gcs_heartbeat(now)

    def _uploaded(self, items: tuple[MissionItem, ...]) -> None:
        if self.on_mission is not None:
            self.on_mission(items)

    def _current_set(self, seq: int) -> None:
        self.commander.set_current(seq)

    def _refuse_mission_write(self, msg: Any, address: Address) -> None:
        ack = self.mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                          mavlink.MAV_MISSION_DENIED, getattr(msg, "mission_type", 0))
        self.link.send(ack, address)
        self.statustext(Severity.WARNING, "mission write refused: unsigned")

    def _ack(self, msg: Any, address: Address, result: int) -> None:
        self.link.send(self.mav.command_ack_encode(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                   msg.get_srcComponent()), address)

    def _on_command(self, msg: Any, address: Address, now: float) -> None:
        if self.signing_required and not is_signed(msg):
            self._ack(msg, address, mavlink.MAV_RESULT_DENIED)
            self.statustext(Severity.WARNING, f"command {msg.command} refused: unsigned")
            return
        if msg.get_type() == "COMMAND_INT":
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7, msg.z)
        else:
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        reason: str | None
        if (msg.get_type() == "COMMAND_INT" and msg.command == mavlink.MAV_CMD_DO_REPOSITION
                and msg.frame not in _GLOBAL_FRAMES):
            result, reason = mavlink.MAV_RESULT_DENIED, f"reposition: frame {msg.frame} not supported"
        else:
            result, reason = self._command(msg.command, p)
        self._ack(msg, address, result)
        if reason:
            self.statustext(Severity.WARNING if result != mavlink.MAV_RESULT_ACCEPTED else Severity.INFO,
                            reason)
        # Requests are answered with the message after the ACK.
        requested = {mavlink.MAV_CMD_GET_HOME_POSITION: _S.MAVLINK_MSG_ID_HOME_POSITION,
                     mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _S.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                     mavlink.MAV_CMD_REQUEST_MESSAGE: _whole(p[0])}.get(msg.command)
        if requested is not None and result == mavlink.MAV_RESULT_ACCEPTED:
            self.link.send(self._builders[requested](), address)

    def _command(self, command: int, p: tuple[float, ...]) -> tuple[int, str | None]:
        """The MAV_RESULT of ``command`` with params ``p`` (1..7; 5 and 6 in degrees) and what to say."""
        c = self.commander
        nav = self.nav_snapshot()
        accepted, denied = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] not in (0.0, 1.0):
                return mavlink.MAV_RESULT_DENIED, f"arm: param1 must be 0 or 1, got {p[0]}"
            why = c.arm(p[0] == 1.0, nav)
            return (denied, why) if why else (accepted, None)
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            flags = _whole(p[0])
            custom = flags is not None and flags & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            encoding = ModeEncoding(int(self.params.get("MAV_MODE_ENC")))
            mode = mode_from_command(p[1], p[2], encoding) if custom else None
            if mode is None:
                return denied, f"no such mode: {p[1]:g}/{p[2]:g}"
            why = c.set_mode(mode, nav)
            return (denied, why) if why else (accepted, None)
        if command == mavlink.MAV_CMD_MISSION_START and _whole(p[0]) is None:
            return denied, f"mission start: no item {p[0]:g}"
        if command in (mavlink.MAV_CMD_MISSION_START, mavlink.MAV_CMD_DO_REPOSITION,
                       mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH):
            why = self.formation_command(command, p)
            if why is None and self.on_formation_command is not None:
                self.on_formation_command(command, p)
            return (denied, why) if why else (accepted, None)
        if command == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            if p[1] == -1.0:  # "no change"
                return accepted, None
            if not math.isfinite(p[1]):
                return denied, f"change speed: speed {p[1]:g}"
            why = self.params.set("CTL_SPEED", p[1])
            return (denied, why) if why else (accepted, None)
        if command == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            seq = _whole(p[0])
            if seq is None or not self.missions.set_current(seq):
                return denied, f"no mission item {p[0]:g}"
            c.set_current(seq)
            return accepted, None
        if command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            msgid = _whole(p[0])
            ok = msgid in _STREAMS or msgid in _ON_REQUEST
            return (accepted, None) if ok else (denied, f"message {p[0]:g} not available")
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(_whole(p[0]), p[1]), None
        if command in (mavlink.MAV_CMD_GET_HOME_POSITION, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            return accepted, None
        return mavlink.MAV_RESULT_UNSUPPORTED, None

    def formation_command(self, command: int, p: tuple[float, ...]) -> str | None:
        """Carry out a formation command (from a ground station or from a formation member);
        None if done, else why not."""
        c = self.commander
        nav = self.nav_snapshot()
        if command == mavlink.MAV_CMD_MISSION_START:
            first = _whole(p[0])  # checked where the command was taken: a whole number
            return c.start_mission(first if first else None, nav)
        if command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return c.return_to_launch(nav)
        lat, lon, alt = p[4], p[5], p[6]
        if not (math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90 and -180 <= lon <= 180):
            return "reposition: latitude/longitude missing or out of range"
        # NaN: keep the depth (MAVLink's "unchanged"); an infinity is refused just below.
        depth = float(self.telemetry.eta[2]) if math.isnan(alt) else -alt
        if not 0.0 <= depth <= min(self.scenario.world.seafloor_depth, RATED_DEPTH_M):
            return f"reposition: depth {depth:.1f} m outside the water column"
        n, e, _ = pymap3d.geodetic2ned(lat, lon, 0.0, *self._origin, 0.0)
        return c.goto(float(n), float(e), depth, nav)

    def _on_position_target(self, msg: Any, address: Address, now: float) -> None:
        if self.signing_required and not is_signed(msg):
            return
        why = self._position_target(msg)
        if why:
            self.statustext(Severity.WARNING, why)

    def _position_target(self, msg: Any) -> str | None:
        """Fly a SET_POSITION_TARGET_GLOBAL_INT as DO_REPOSITION (module docstring); None if done,
        else why not."""
        if msg.type_mask & _POSITION_IGNORED:
            return "position target: velocity and acceleration setpoints are not supported"
        if msg.coordinate_frame not in _GLOBAL_FRAMES:
            return f"position target: frame {msg.coordinate_frame} not supported"
        z_ignored = msg.type_mask & mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
        if not z_ignored and not math.isfinite(msg.alt):
            return "position target: altitude missing"
        p = (0.0, 0.0, 0.0, 0.0, msg.lat_int * 1e-7, msg.lon_int * 1e-7, math.nan if z_ignored else msg.alt)
        return self.formation_command(mavlink.MAV_CMD_DO_REPOSITION, p)

    def _on_set_mode(self, msg: Any, address: Address, now: float) -> None:
        if self.signing_required and not is_signed(msg):
            self.statustext(Severity.WARNING, "set mode refused: unsigned")
            return
        custom = msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        mode = mode_from_custom(msg.custom_mode) if custom else None
        if mode is None:
            why: str | None = f"no such mode: {msg.base_mode}/{msg.custom_mode}"
        else:
            why = self.commander.set_mode(mode, self.nav_snapshot())
        if why:
            self.statustext(Severity.WARNING, f"set mode refused: {why}")

    # ---- parameters --------------------------------------------------------------------------------

    def _param_value(self, index: int, address: Address | None = None) -> None:
        spec = self.params.specs[index]
        # REAL32 for every parameter: see the module docstring (the clients disagree on integers).
        self.link.send(self.mav.param_value_encode(spec.name.encode(), self.params.values[index],
                                                   mavlink.MAV_PARAM_TYPE_REAL32, len(self.params), index),
                       address)

    def _on_param_list(self, msg: Any, address: Address, now: float) -> None:
        for i in range(len(self.params)):
            self._param_value(i, address)

    def _on_param_read(self, msg: Any, address: Address, now: float) -> None:
        name = param_id(msg.param_id)
        index = msg.param_index if msg.param_index >= 0 else self.params.index.get(name, -1)
        if 0 <= index < len(self.params):
            self._param_value(index, address)
        else:
            self.statustext(Severity.WARNING, f"no parameter {name or msg.param_index}")

    def _on_param_set(self, msg: Any, address: Address, now: float) -> None:
        name = param_id(msg.param_id)
        index = self.params.index.get(name)
        if self.signing_required and not is_signed(msg):
            why: str | None = f"{name} not set: unsigned"
        else:
            value = decode_param_set(msg.param_value, msg.param_type)
            if index is not None and self.params.specs[index].kind == INT32 and math.isfinite(value):
                value = float(round(value)) if abs(value - round(value)) < 1e-6 else value
            why = self.params.set(name, value)
        if index is not None:
            self._param_value(index)  # to every client: the echo, with the old value if refused
        if why:
            self.statustext(Severity.WARNING, why)

    # ---- telemetry builders ------------------------------------------------------------------------

    def _time_ms(self) -> int:
        return int(self.telemetry.t * 1000.0) & 0xFFFFFFFF

    def _latlon(self) -> tuple[float, float]:
        eta = self.telemetry.eta
        return self._geodetic.latlon(float(eta[0]), float(eta[1]))

    def _heartbeat(self) -> Any:
        c = self.commander
        if c.failsafes:
            status = mavlink.MAV_STATE_CRITICAL
        elif c.armed:
            status = mavlink.MAV_STATE_ACTIVE
        else:
            status = mavlink.MAV_STATE_STANDBY
        encoding = ModeEncoding(int(self.params.get("MAV_MODE_ENC")))
        return self.mav.heartbeat_encode(mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_GENERIC,
                                         base_mode(c.mode, c.armed), custom_mode(c.mode, encoding), status)

    def _global_position(self) -> Any:
        t = self.telemetry
        if not t.has_fix:  # lat = lon = 0 reads as "no fix" to QGroundControl
            return self.mav.global_position_int_encode(self._time_ms(), 0, 0, 0, 0, 0, 0, 0, 65535)
        lat, lon = self._latlon()
        depth_mm = round(float(t.eta[2]) * 1000.0)
        v = t.velocity_ned
        hdg = round(math.degrees(float(t.eta[4])) * 100.0) % 36000
        return self.mav.global_position_int_encode(
            self._time_ms(), round(lat * 1e7), round(lon * 1e7), -depth_mm, -depth_mm,
            _cm(v[0]), _cm(v[1]), _cm(v[2]), hdg)

    def _local_position(self) -> Any:
        t = self.telemetry
        e, v = t.eta, t.velocity_ned
        return self.mav.local_position_ned_encode(self._time_ms(), float(e[0]), float(e[1]), float(e[2]),
                                                  float(v[0]), float(v[1]), float(v[2]))

    def _attitude(self) -> Any:
        e, nu = self.telemetry.eta, self.telemetry.nu
        return self.mav.attitude_encode(self._time_ms(), 0.0, float(e[3]), float(e[4]), 0.0, float(nu[3]),
                                        float(nu[4]))

    def _vfr_hud(self) -> Any:
        t = self.telemetry
        ground = math.hypot(float(t.velocity_ned[0]), float(t.velocity_ned[1]))
        heading = round(math.degrees(float(t.eta[4]))) % 360
        throttle = int(min(100.0, 100.0 * abs(float(t.tau[0])) / _THRUST_FULL_SCALE_N))
        return self.mav.vfr_hud_encode(float(t.nu[0]), ground, heading, throttle, -float(t.eta[2]),
                                       -float(t.velocity_ned[2]))

    def _nav_controller(self) -> Any:
        t = self.telemetry
        if t.target is None or not t.has_fix:
            return self.mav.nav_controller_output_encode(0.0, 0.0, 0, 0, 0, 0.0, 0.0, 0.0)
        d = np.asarray(t.target, dtype=float) - np.asarray(t.eta[:3], dtype=float)
        bearing = round(math.degrees(math.atan2(d[1], d[0]))) % 360
        dist = int(min(math.hypot(d[0], d[1]), 65535.0))
        return self.mav.nav_controller_output_encode(0.0, 0.0, bearing, bearing, dist, float(d[2]), 0.0, 0.0)

    def _pressure(self) -> Any:
        depth = max(float(self.telemetry.eta[2]), 0.0)
        hpa = _SURFACE_PRESSURE_HPA + _RHO * _GRAVITY * depth / 100.0
        return self.mav.scaled_pressure_encode(self._time_ms(), hpa, 0.0, _WATER_TEMPERATURE_CDEG)

    def _distance(self) -> Any:
        sonar = self.scenario.sensors.sonar
        max_cm = int(sonar.max_range * 100.0)
        r = self.telemetry.nearest_return
        current = max_cm + 1 if r is None else int(r * 100.0)  # beyond max: no return
        return self.mav.distance_sensor_encode(self._time_ms(), 10, max_cm, min(current, 65535),
                                               mavlink.MAV_DISTANCE_SENSOR_ULTRASOUND, 0,
                                               mavlink.MAV_SENSOR_ROTATION_NONE, 255)

    def _sensor_health(self) -> int:
        t = self.telemetry
        healthy = 0
        for name, bits in _SENSOR_BITS.items():
            seen = t.sensors_seen.get(name)
            if seen is not None and t.t - seen <= _SENSOR_FRESH_S and not t.sim_lost:
                healthy |= bits
        if self.battery.remaining > 0.0:
            healthy |= _BATTERY_BIT
        # No fence, so never breached: healthy, as ArduPilot reports a fence it does not have.
        # Without the bit MAVProxy announces "fence breach" on connecting.
        return healthy | _S.MAV_SYS_STATUS_GEOFENCE

    def _sys_status(self) -> Any:
        present = _BATTERY_BIT
        for bits in _SENSOR_BITS.values():
            present |= bits
        b = self.battery
        return self.mav.sys_status_encode(present, present, self._sensor_health(), 0,
                                          int(b.voltage * 1000.0), int(b.current * 100.0),
                                          round(b.remaining * 100.0), 0, 0, 0, 0, 0, 0)

    def _battery_status(self) -> Any:
        b = self.battery
        cells = [int(b.voltage * 1000.0)] + [65535] * 9
        consumed_wh = b.capacity_wh - b.energy_wh
        return self.mav.battery_status_encode(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LION, 32767, cells,
            int(b.current * 100.0), int(consumed_wh / b.voltage * 1000.0), int(consumed_wh * 36.0),
            round(b.remaining * 100.0))

    def _extended_state(self) -> Any:
        armed = self.commander.armed
        landed = mavlink.MAV_LANDED_STATE_IN_AIR if armed else mavlink.MAV_LANDED_STATE_ON_GROUND
        return self.mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)

    def _home(self) -> Any:
        home = self.commander.launch
        lat, lon, _ = pymap3d.ned2geodetic(float(home[0]), float(home[1]), 0.0, *self._origin, 0.0)
        return self.mav.home_position_encode(round(float(lat) * 1e7), round(float(lon) * 1e7),
                                             round(-float(home[2]) * 1000.0), float(home[0]), float(home[1]),
                                             float(home[2]), [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)

    def _version(self) -> Any:
        return self.mav.autopilot_version_encode(CAPABILITIES, FIRMWARE_VERSION, 0, 0, 0, [0] * 8, [0] * 8,
                                                 [0] * 8, 0, 0, self.sysid)


_THRUST_FULL_SCALE_N = 40.0  # N, surge thrust reported as 100 % throttle in VFR_HUD


_TEXT_CHUNK = 50  # bytes of STATUSTEXT's text


def _whole(value: float) -> int | None:
    """A wire float parameter as the whole number it must be; None if it is not one (NaN and the
    infinities are not)."""
    return int(value) if float(value).is_integer() else None


def _cm(v: float) -> int:
    return round(float(v) * 100.0)


class _AnchoredGeodetic:
    """Latitude and longitude (deg) of a point (north, east) m of the scenario's tangent plane at the
    origin, at telemetry rate.

    pymap3d's exact conversion (``ned2geodetic``, WGS 84) costs about 0.3 ms a call, a third of a
    vehicle's telemetry. Here it is taken at an anchor, re-taken once the point is ``ANCHOR_M`` from
    it, and expanded to first order in between, with the Jacobian from two more exact conversions
    1 m north and east of the anchor. The second-order remainder is about ``d^2 / R`` for a
    displacement ``d`` and the Earth's radius ``R``: under 0.5 mm at 50 m, well below
    GLOBAL_POSITION_INT's resolution (1e-7 deg, 11 mm).
    """

    ANCHOR_M = 50.0

    def __init__(self, lat0: float, lon0: float) -> None:
        self._origin = (lat0, lon0)
        self._anchor = (math.inf, math.inf)
        self._at = (0.0, 0.0)
        self._jacobian = (0.0, 0.0, 0.0, 0.0)  # d(lat, lon) / d(north, east), deg/m, row by row

    def _exact(self, north: float, east: float) -> tuple[float, float]:
        lat, lon, _ = pymap3d.ned2geodetic(north, east, 0.0, *self._origin, 0.0)
        return float(lat), float(lon)

    def latlon(self, north: float, east: float) -> tuple[float, float]:
        dn, de = north - self._anchor[0], east - self._anchor[1]
        if not dn * dn + de * de <= self.ANCHOR_M**2:  # also the first call (inf) and NaN
            self._anchor = (north, east)
            self._at = self._exact(north, east)
            lat_n, lon_n = self._exact(north + 1.0, east)
            lat_e, lon_e = self._exact(north, east + 1.0)
            lat, lon = self._at
            self._jacobian = (lat_n - lat, lat_e - lat, lon_n - lon, lon_e - lon)
            return self._at
        j = self._jacobian
        return self._at[0] + j[0] * dn + j[1] * de, self._at[1] + j[2] * dn + j[3] * de
