"""The MAVLink command microservice of one vehicle: COMMAND_LONG / COMMAND_INT, SET_MODE and
SET_POSITION_TARGET_GLOBAL_INT.

Every COMMAND_LONG and COMMAND_INT addressed to this vehicle is answered with exactly one
COMMAND_ACK, to its sender (0 ACCEPTED, 2 DENIED, 3 UNSUPPORTED, ...), and a requested message
follows its ACK. A STATUSTEXT goes with a refusal only where an operator must act on it (arming,
mode, mission and formation commands); a request a ground station makes on its own -- a message
the vehicle does not provide (REQUEST_MESSAGE: DENIED, the message id being an invalid parameter of
a supported command; TEMPORARILY_REJECTED for one it provides but cannot fill yet, a position
before the first fix), MAV_CMD_REQUEST_PROTOCOL_VERSION (UNSUPPORTED; QGroundControl then reads
AUTOPILOT_VERSION's MAVLINK2 bit), an unknown command (UNSUPPORTED), a refused message interval --
is answered by its ACK alone, as ArduPilot and PX4 do.

Command parameters are wire floats: one the command reads must be a finite number (whole where
it is a number of something) or the command is DENIED; NaN is taken only where MAVLink gives it a
meaning (DO_REPOSITION: yaw and altitude unchanged); parameters a command does not read are ignored,
NaN or not.

DO_SET_MODE and SET_MODE take only the modes this vehicle has (:mod:`vehicle.operator.modes`) and
RTL (:mod:`vehicle.mavlink.standard_modes`): a PX4-style AUTO.RTL is the return to launch (the
formation goes home), never a go-to. SET_MODE has no
ACK, so a refused one is answered with a STATUSTEXT. MAV_CMD_DO_SET_STANDARD_MODE takes the standard
modes of :mod:`vehicle.mavlink.standard_modes`.

SET_POSITION_TARGET_GLOBAL_INT is a position setpoint for the formation, flown as DO_REPOSITION:
``type_mask`` must leave latitude and longitude in (velocity and acceleration setpoints are
refused), with Z ignored the depth is kept; the frame must be MAV_FRAME_GLOBAL(_INT) or
GLOBAL_RELATIVE_ALT(_INT), whose altitude is read as minus the depth (the surface is both sea level
and home's altitude datum, as in GLOBAL_POSITION_INT). COMMAND_INT's frame is held to the same. The
message has no ACK and is meant to be streamed: the same setpoint again changes nothing and says
nothing, and a refusal is said once until the refusal changes (a stream of them does not flood
STATUSTEXT).

With signing required (``--signing-key-file``), unsigned commands are DENIED (with a STATUSTEXT: the
operator must sign), an unsigned SET_MODE is refused with a STATUSTEXT, and an unsigned
SET_POSITION_TARGET_GLOBAL_INT is ignored.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import pymap3d
from pymavlink.dialects.v20 import common as mavlink

from common.mavlink.modes import ModeEncoding
from common.scenario import Scenario
from vehicle.mavlink.link import Address, MavlinkLink, is_signed
from vehicle.mavlink.mission_server import MissionServer
from vehicle.mavlink.standard_modes import RTL_STANDARD, is_rtl_command, is_rtl_custom
from vehicle.mavlink.telemetry import StreamSchedule
from vehicle.operator.commander import RATED_DEPTH_M, Commander, NavSnapshot, Severity
from vehicle.operator.modes import FlightMode, mode_from_command, mode_from_custom
from vehicle.operator.params import ParamTable

#: Frames whose altitude is minus the depth (see the module docstring).
GLOBAL_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT,
                           mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
_POSITION_IGNORED = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE)
_ACCEPTED, _DENIED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED
_UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
MAV_CMD_DO_SET_STANDARD_MODE = 262  # development dialect
#: The commands the formation obeys as one (shared with the other vehicles once accepted here).
FORMATION_COMMANDS = frozenset({mavlink.MAV_CMD_MISSION_START, mavlink.MAV_CMD_DO_REPOSITION,
                                mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH})
#: Requests answered by a message after the ACK: the command, the message id it asks for.
_LEGACY_REQUESTS = {mavlink.MAV_CMD_GET_HOME_POSITION: mavlink.MAVLINK_MSG_ID_HOME_POSITION,
                    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION}

#: ``provide(msgid, params)``: the messages answering a request for ``msgid``; None if it is not
#: provided, empty if it is but has no content now.
Provider = Callable[[int, tuple[float, ...]], list[Any] | None]
#: ``standard(mode_id)``: the flight mode a standard mode id names, or None.
StandardLookup = Callable[[int], FlightMode | None]


class CommandService:
    """Commands, SET_MODE and position setpoints for one vehicle (see the module docstring)."""

    def __init__(self, link: MavlinkLink, scenario: Scenario, commander: Commander, params: ParamTable,
                 missions: MissionServer, schedule: StreamSchedule, provide: Provider,
                 standard_mode: StandardLookup, nav: Callable[[], NavSnapshot | None],
                 depth: Callable[[], float], say: Callable[[int, str], None], *,
                 signing_required: bool = False,
                 on_formation_command: Callable[[int, tuple[float, ...]], None] | None = None) -> None:
        self.link = link
        self.mav = link.mav
        self.scenario = scenario
        self.commander = commander
        self.params = params
        self.missions = missions
        self.schedule = schedule
        self.provide = provide
        self.standard_mode = standard_mode
        self.nav = nav
        self.depth = depth
        self.say = say
        self.signing_required = signing_required
        self.on_formation_command = on_formation_command
        w = scenario.world
        self._origin = (w.origin_lat, w.origin_lon)
        self._last_target: tuple[Any, ...] | None = None  # the last SET_POSITION_TARGET and its outcome

    # ---- COMMAND_LONG / COMMAND_INT ----------------------------------------------------------------

    def on_command(self, msg: Any, address: Address) -> None:
        """Exactly one COMMAND_ACK to the sender; a requested message after it."""
        if self.signing_required and not is_signed(msg):
            self._ack(msg, address, _DENIED)
            self.say(Severity.WARNING, f"command {msg.command} refused: unsigned")
            return
        if msg.get_type() == "COMMAND_INT":
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7, msg.z)
        else:
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        reason: str | None
        replies: list[Any] = []
        if (msg.get_type() == "COMMAND_INT" and msg.command == mavlink.MAV_CMD_DO_REPOSITION
                and msg.frame not in GLOBAL_FRAMES):
            result, reason = _DENIED, f"reposition: frame {msg.frame} not supported"
        elif msg.command == mavlink.MAV_CMD_REQUEST_MESSAGE or msg.command in _LEGACY_REQUESTS:
            msgid = _whole(p[0]) if msg.command == mavlink.MAV_CMD_REQUEST_MESSAGE \
                else _LEGACY_REQUESTS[msg.command]
            found = None if msgid is None else self.provide(msgid, p)
            if found is None:
                result = _DENIED
            else:  # provided, but with nothing to say yet (a position before the first fix)
                result = _ACCEPTED if found else mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            reason, replies = None, found or []
        elif msg.command == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            msgid = _whole(p[0])
            ok = msgid is not None and 0 <= msgid <= 0xFFFF
            result, reason = (_ACCEPTED if ok else _DENIED), None
            if msgid is not None and ok:
                replies = [self.mav.message_interval_encode(msgid, self.schedule.interval_us(msgid))]
        else:
            result, reason = self._command(msg.command, p)
        self._ack(msg, address, result)
        if reason:
            self.say(Severity.WARNING if result != _ACCEPTED else Severity.INFO, reason)
        for reply in replies:
            self.link.send(reply, address)

    def _ack(self, msg: Any, address: Address, result: int) -> None:
        self.link.send(self.mav.command_ack_encode(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                   msg.get_srcComponent()), address)

    def _command(self, command: int, p: tuple[float, ...]) -> tuple[int, str | None]:
        """The MAV_RESULT of ``command`` with params ``p`` (1..7; 5 and 6 in degrees) and what to say."""
        c = self.commander
        nav = self.nav()
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] not in (0.0, 1.0):
                return _DENIED, f"arm: param1 must be 0 or 1, got {p[0]}"
            why = c.arm(p[0] == 1.0, nav)
            return (_DENIED, why) if why else (_ACCEPTED, None)
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            flags = _whole(p[0])
            custom = flags is not None and flags & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            encoding = ModeEncoding(int(self.params.get("MAV_MODE_ENC")))
            if custom and is_rtl_command(p[1], p[2], encoding):
                return self._formation(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, p)
            mode = mode_from_command(p[1], p[2], encoding) if custom else None
            if mode is None:
                return _DENIED, f"no such mode: {p[1]:g}/{p[2]:g}"
            why = c.set_mode(mode, nav)
            return (_DENIED, why) if why else (_ACCEPTED, None)
        if command == MAV_CMD_DO_SET_STANDARD_MODE:
            standard = _whole(p[0])
            if standard == RTL_STANDARD:
                return self._formation(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, p)
            mode = None if standard is None else self.standard_mode(standard)
            if mode is None:
                return _DENIED, f"no such standard mode: {p[0]:g}"
            why = c.set_mode(mode, nav)
            return (_DENIED, why) if why else (_ACCEPTED, None)
        if command == mavlink.MAV_CMD_MISSION_START and _whole(p[0]) is None:
            return _DENIED, f"mission start: no item {p[0]:g}"
        if command in FORMATION_COMMANDS:
            return self._formation(command, p)
        if command == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            if p[1] == -1.0:  # "no change"
                return _ACCEPTED, None
            if not math.isfinite(p[1]):
                return _DENIED, f"change speed: speed {p[1]:g}"
            why = self.params.set("CTL_SPEED", p[1])
            return (_DENIED, why) if why else (_ACCEPTED, None)
        if command == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            seq = _whole(p[0])
            if seq is None or not self.missions.set_current(seq):
                return _DENIED, f"no mission item {p[0]:g}"
            c.set_current(seq)
            return _ACCEPTED, None
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            return (_ACCEPTED if self.schedule.set_interval(_whole(p[0]), p[1]) else _DENIED), None
        return _UNSUPPORTED, None

    def _formation(self, command: int, p: tuple[float, ...]) -> tuple[int, str | None]:
        why = self.formation_command(command, p)
        if why is None and self.on_formation_command is not None:
            self.on_formation_command(command, p)
        return (_DENIED, why) if why else (_ACCEPTED, None)

    def formation_command(self, command: int, p: tuple[float, ...]) -> str | None:
        """Carry out a formation command (from a ground station or from a formation member);
        None if done, else why not."""
        c = self.commander
        nav = self.nav()
        if command == mavlink.MAV_CMD_MISSION_START:
            first = _whole(p[0])  # checked where the command was taken: a whole number
            return c.start_mission(first if first else None, nav)
        if command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return c.return_to_launch(nav)
        lat, lon, alt = p[4], p[5], p[6]
        if not (math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90 and -180 <= lon <= 180):
            return "reposition: latitude/longitude missing or out of range"
        # NaN: keep the depth (MAVLink's "unchanged"); an infinity is refused just below.
        depth = self.depth() if math.isnan(alt) else -alt
        if not 0.0 <= depth <= min(self.scenario.world.seafloor_depth, RATED_DEPTH_M):
            return f"reposition: depth {depth:.1f} m outside the water column"
        n, e, _ = pymap3d.geodetic2ned(lat, lon, 0.0, *self._origin, 0.0)
        return c.goto(float(n), float(e), depth, nav)

    # ---- SET_POSITION_TARGET_GLOBAL_INT ------------------------------------------------------------

    def on_position_target(self, msg: Any, address: Address) -> None:
        if self.signing_required and not is_signed(msg):
            return
        z_ignored = msg.type_mask & mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
        key = (msg.type_mask, msg.coordinate_frame, msg.lat_int, msg.lon_int,
               None if z_ignored else msg.alt)
        last = self._last_target
        if last is not None and last[0] == key and self.commander.mode is last[1]:
            return  # the same setpoint again (a stream): already flown, or already refused
        why = self._position_target(msg)
        self._last_target = (key, self.commander.mode)
        if why:
            self.say(Severity.WARNING, why)

    def _position_target(self, msg: Any) -> str | None:
        """Fly a SET_POSITION_TARGET_GLOBAL_INT as DO_REPOSITION (module docstring); None if done,
        else why not."""
        if msg.type_mask & _POSITION_IGNORED:
            return "position target: velocity and acceleration setpoints are not supported"
        if msg.coordinate_frame not in GLOBAL_FRAMES:
            return f"position target: frame {msg.coordinate_frame} not supported"
        z_ignored = msg.type_mask & mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
        if not z_ignored and not math.isfinite(msg.alt):
            return "position target: altitude missing"
        p = (0.0, 0.0, 0.0, 0.0, msg.lat_int * 1e-7, msg.lon_int * 1e-7, math.nan if z_ignored else msg.alt)
        why = self.formation_command(mavlink.MAV_CMD_DO_REPOSITION, p)
        if why is None and self.on_formation_command is not None:
            self.on_formation_command(mavlink.MAV_CMD_DO_REPOSITION, p)
        return why

    # ---- SET_MODE ----------------------------------------------------------------------------------

    def on_set_mode(self, msg: Any, address: Address) -> None:
        if self.signing_required and not is_signed(msg):
            self.say(Severity.WARNING, "set mode refused: unsigned")
            return
        custom = msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if custom and is_rtl_custom(msg.custom_mode):
            why = self._formation(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, (0.0,) * 7)[1]
        else:
            mode = mode_from_custom(msg.custom_mode) if custom else None
            if mode is None:
                why = f"no such mode: {msg.base_mode}/{msg.custom_mode}"
            else:
                why = self.commander.set_mode(mode, self.nav())
        if why:
            self.say(Severity.WARNING, f"set mode refused: {why}")


def _whole(value: float) -> int | None:
    """A wire float parameter as the whole number it must be; None if it is not one (NaN and the
    infinities are not)."""
    return int(value) if float(value).is_integer() else None
