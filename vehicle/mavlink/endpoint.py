"""The MAVLink face of one vehicle: a thin dispatcher over its microservices (as PX4's
``src/modules/mavlink`` is laid out).

================================ ==========================================================
:mod:`~vehicle.mavlink.telemetry`      streams, their rates and content (REQUEST_DATA_STREAM,
                                       SET/GET_MESSAGE_INTERVAL)
:mod:`~vehicle.mavlink.commands`       COMMAND_LONG/INT (one COMMAND_ACK each), SET_MODE,
                                       SET_POSITION_TARGET_GLOBAL_INT
:mod:`~vehicle.mavlink.parameters`     PARAM_*
:mod:`~vehicle.mavlink.standard_modes` AVAILABLE_MODES, CURRENT_MODE, DO_SET_STANDARD_MODE
:mod:`~vehicle.mavlink.mission_server` the mission protocol
:mod:`~vehicle.mavlink.ftp`            MAVLink FTP, not served: NAK at once
================================ ==========================================================

The transport is :class:`~vehicle.mavlink.link.MavlinkLink`; the vehicle's loop calls :meth:`handle`
for every received message, :meth:`update` once per control tick and :meth:`poll` whenever it wakes.

Identity: system id = vehicle id, component 1, MAV_TYPE_SUBMARINE, MAV_AUTOPILOT_GENERIC (the
honest choice: claiming ArduPilot or PX4 makes clients expect their parameters and modes).
AUTOPILOT_VERSION's capabilities (:data:`CAPABILITIES`) are exactly what the vehicle does: missions
as MISSION_ITEM_INT and as float MISSION_ITEM, COMMAND_INT, REAL32 parameters (PARAM_FLOAT, and
C-cast integers, PARAM_ENCODE_C_CAST), SET_POSITION_TARGET_GLOBAL_INT, MAVLink 2; no FTP, no fence,
no rally, no terrain.

Addressing: a message whose ``target_system`` is another vehicle's, or whose ``target_component`` is
another component of this system (neither 0 nor 1), is not acted on (the mission protocol also
takes component 190, MAV_COMP_ID_MISSIONPLANNER, as PX4 does).

STATUSTEXT longer than 50 bytes goes out in chunks (MAVLink 2): one nonzero ``id`` per text,
``chunk_seq`` from 0, the last chunk shorter than 50 bytes (empty after a multiple of 50).
STATUSTEXT is for what an operator must act on (refusals of what an operator asked, failsafes,
mode and mission events), never for a request a ground station makes by itself.

Signing (``--signing-key-file``): unsigned commands, parameter writes and mission writes are
refused (COMMAND_ACK DENIED, PARAM_VALUE with the old value, MISSION_ACK DENIED; an unsigned SET_MODE:
a STATUSTEXT; an unsigned SET_POSITION_TARGET_GLOBAL_INT is ignored), and an unsigned HEARTBEAT does
not count as a ground station's presence (else anyone could hold off the GCS-loss failsafe).
SETUP_SIGNING is accepted only signed with the current key -- a key rotation: everything after it is
signed and checked with the new key -- and refused with a STATUSTEXT otherwise (unsigned, or on a
vehicle without signing: a key sent in clear over an unauthenticated link is no secret); it is never
echoed or forwarded.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from common.scenario import Scenario
from vehicle.mavlink import ftp
from vehicle.mavlink.commands import CommandService
from vehicle.mavlink.link import COMPONENT_ID, Address, MavlinkLink, addressed_to_us, is_signed
from vehicle.mavlink.mission_server import BROADCAST, MissionItem, MissionLimits, MissionServer
from vehicle.mavlink.parameters import ParameterService
from vehicle.mavlink.standard_modes import (
    MSG_AVAILABLE_MODES,
    MSG_AVAILABLE_MODES_MONITOR,
    MSG_CURRENT_MODE,
    StandardModes,
    mode_of_standard,
)
from vehicle.mavlink.telemetry import StreamSchedule, Telemetry, TelemetryBuilder
from vehicle.operator.battery import Battery
from vehicle.operator.commander import RATED_DEPTH_M, SUPPORTED_COMMANDS, Commander, NavSnapshot, Severity
from vehicle.operator.params import ParamTable

__all__ = ["CAPABILITIES", "MavlinkEndpoint", "Telemetry"]

FIRMWARE_VERSION = 0x00010000  # 0.1.0, as AUTOPILOT_VERSION's flight_sw_version major.minor.patch.type
MISSION_CAPACITY = 256  # items: a vehicle's NavState carries its route waypoint in 8 bits
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)
_TEXT_CHUNK = 50  # bytes of STATUSTEXT's text
_MISSION_WRITES = (mavlink.MAVLink_mission_count_message, mavlink.MAVLink_mission_item_int_message,
                   mavlink.MAVLink_mission_item_message, mavlink.MAVLink_mission_clear_all_message,
                   mavlink.MAVLink_mission_set_current_message)
_MISSION_TYPES = frozenset({"MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_REQUEST",
                            "MISSION_REQUEST_INT", "MISSION_REQUEST_LIST", "MISSION_CLEAR_ALL",
                            "MISSION_SET_CURRENT", "MISSION_ACK"})
#: Requestable whatever the state (built elsewhere than the telemetry builder).
_ALWAYS = frozenset({mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_MISSION_CURRENT,
                     MSG_CURRENT_MODE})
_OUR_COMPONENTS = frozenset({mavlink.MAV_COMP_ID_ALL, COMPONENT_ID})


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
        w = scenario.world
        limits = MissionLimits(capacity=MISSION_CAPACITY, max_depth=min(w.seafloor_depth, RATED_DEPTH_M),
                               commands=SUPPORTED_COMMANDS)
        self.missions = MissionServer(limits, self._send_to, sysid=self.sysid, on_mission=self._uploaded,
                                      on_current=self._current_set)
        self.missions.load(list(commander.mission))
        self.schedule = StreamSchedule(params)
        self.builder = TelemetryBuilder(self.mav, scenario, commander, params, battery, link.stats,
                                        self.sysid)
        self.modes = StandardModes(commander, params)
        self.parameters = ParameterService(link, params, self.statustext, signing_required=signing_required)
        self.commands = CommandService(link, scenario, commander, params, self.missions, self.schedule,
                                       self._provide, mode_of_standard, self.nav_snapshot,
                                       lambda: float(self.telemetry.eta[2]), self.statustext,
                                       signing_required=signing_required,
                                       on_formation_command=on_formation_command)
        self._handlers: dict[str, Callable[[Any, Address, float], None]] = {
            "HEARTBEAT": self._on_heartbeat,
            "COMMAND_LONG": lambda m, a, now: self.commands.on_command(m, a),
            "COMMAND_INT": lambda m, a, now: self.commands.on_command(m, a),
            "PARAM_REQUEST_LIST": lambda m, a, now: self.parameters.on_list(m, a),
            "PARAM_REQUEST_READ": lambda m, a, now: self.parameters.on_read(m, a),
            "PARAM_SET": lambda m, a, now: self.parameters.on_set(m, a),
            "SET_POSITION_TARGET_GLOBAL_INT": lambda m, a, now: self.commands.on_position_target(m, a),
            "SET_MODE": lambda m, a, now: self.commands.on_set_mode(m, a),
            "REQUEST_DATA_STREAM": self._on_data_stream,
            "FILE_TRANSFER_PROTOCOL": self._on_ftp,
            "SETUP_SIGNING": self._on_setup_signing,
        }
        self._text_id = 0  # the id of the last chunked STATUSTEXT

    @property
    def telemetry(self) -> Telemetry:
        """The vehicle's state of the last control tick."""
        return self.builder.telemetry

    # ---- the loop's calls --------------------------------------------------------------------------

    def handle(self, msg: Any, address: Address, now: float) -> None:
        """Act on one received message (wall time ``now``)."""
        if not addressed_to_us(msg, self.sysid):
            return
        kind = msg.get_type()
        component = getattr(msg, "target_component", None)
        if component is not None and component not in _OUR_COMPONENTS and kind not in _MISSION_TYPES:
            return  # for another component of this system (the mission server checks its own)
        handler = self._handlers.get(kind)
        if handler is not None:
            handler(msg, address, now)
        elif isinstance(msg, _MISSION_WRITES) and self.signing_required and not is_signed(msg):
            self._refuse_mission_write(msg, address)
        else:
            self.missions.handle(msg, address, now)

    def update(self, telemetry: Telemetry) -> None:
        """The vehicle's state of this control tick."""
        self.builder.telemetry = telemetry

    def nav_snapshot(self) -> NavSnapshot | None:
        return self.builder.nav_ready()

    def poll(self, now: float) -> float:
        """Send what is due at wall time ``now`` (streams, STATUSTEXT, mission re-requests); returns
        the s until the next stream is due."""
        self.missions.poll(now)
        for severity, text in self.commander.messages:
            self.statustext(severity, text)
        self.commander.messages.clear()
        if self.modes.changed():
            self.schedule.changed(MSG_CURRENT_MODE)
        due, wait = self.schedule.due(now)
        for msgid in due:
            msg = self._stream_message(msgid)
            if msg is not None:
                self.link.send(msg)
        return wait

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

    def formation_command(self, command: int, p: tuple[float, ...]) -> str | None:
        """Carry out a formation command (from a ground station or from a formation member);
        None if done, else why not."""
        return self.commands.formation_command(command, p)

    # ---- what is sent ------------------------------------------------------------------------------

    def _stream_message(self, msgid: int) -> Any | None:
        if msgid == mavlink.MAVLINK_MSG_ID_MISSION_CURRENT:
            return self.missions.current_message()
        if msgid == MSG_CURRENT_MODE:
            return self.modes.current()
        if not self.builder.available(msgid):
            return None
        return self.builder.builders[msgid]()

    def _provide(self, msgid: int, p: tuple[float, ...]) -> list[Any] | None:
        """The messages answering a request for ``msgid`` (REQUEST_MESSAGE params ``p``); None if
        the vehicle does not provide it, empty if it has no content now."""
        if msgid == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return [self.mav.autopilot_version_encode(CAPABILITIES, FIRMWARE_VERSION, 0, 0, 0, [0] * 8,
                                                      [0] * 8, [0] * 8, 0, 0, self.sysid)]
        if msgid == MSG_AVAILABLE_MODES:
            index = p[1] if len(p) > 1 else 0.0
            return self.modes.available(int(index)) if float(index).is_integer() else None
        if msgid == MSG_AVAILABLE_MODES_MONITOR:
            return [self.modes.monitor()]
        if msgid in _ALWAYS or msgid in self.builder.builders:
            msg = self._stream_message(msgid)
            return [] if msg is None else [msg]  # empty: a position before the first fix
        return None

    # ---- receiving ---------------------------------------------------------------------------------

    def _send_to(self, msg: Any, client: Any) -> None:
        self.link.send(msg, None if client is BROADCAST else client)

    def _on_heartbeat(self, msg: Any, address: Address, now: float) -> None:
        if msg.type != mavlink.MAV_TYPE_GCS:
            return
        if self.signing_required and not is_signed(msg):
            return  # anyone can send an unsigned one: it proves no ground station is there
        self.commander.gcs_heartbeat(now)

    def _on_data_stream(self, msg: Any, address: Address, now: float) -> None:
        self.schedule.data_stream(msg.req_stream_id, msg.req_message_rate, bool(msg.start_stop))

    def _on_ftp(self, msg: Any, address: Address, now: float) -> None:
        reply = ftp.nak(msg, self.mav)
        if reply is not None:
            self.link.send(reply, address)

    def _on_setup_signing(self, msg: Any, address: Address, now: float) -> None:
        if not self.signing_required:
            self.statustext(Severity.WARNING, "signing setup refused: vehicle has no signing key")
            return
        if not is_signed(msg):
            self.statustext(Severity.WARNING, "signing setup refused: not signed with the key")
            return
        self.link.set_signing_key(bytes(msg.secret_key))
        self.statustext(Severity.NOTICE, "signing key changed")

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
