"""The command protocol of one vehicle: COMMAND_LONG / COMMAND_INT and their COMMAND_ACK, and the
actions built on it (arm, modes, mission start, go to, return).

A command is resent after ``timeout`` s without a COMMAND_ACK, ``retries`` times (COMMAND_LONG's
``confirmation`` counts the resends); IN_PROGRESS extends the wait to three timeouts; any result
but ACCEPTED raises :class:`~gcs.errors.CommandRefused` with the result's name and the STATUSTEXT
the vehicle sent with it. DO_SET_MODE, once accepted, waits for a HEARTBEAT showing the mode
(asked for with REQUEST_MESSAGE, else the next one); another mode raises
:class:`~gcs.errors.ModeNotReached`. Mode numbers are the vehicle's own spelling
(:mod:`gcs.modes`).
"""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from common.mavlink.mission_item import DEG_E7, round_half_away
from common.mavlink.modes import px4_main_sub
from gcs.channel import Build, Channel
from gcs.errors import CommandRefused, ModeNotReached, NoReply, enum_name
from gcs.modes import ModeStyle, mode_request
from gcs.retry import Done, Extend, RetriesExhausted, Step, exchange, explanation
from gcs.vehicle_info import HEARTBEAT_PERIOD, VehicleInfo

MODE_CONFIRM = 1.5 * HEARTBEAT_PERIOD  # s after an accepted DO_SET_MODE for a HEARTBEAT in that mode
COMMAND_TIMEOUT = 1.0  # s without a COMMAND_ACK before a resend
COMMAND_RETRIES = 3


class Commands:
    """Commands to the vehicle behind ``channel`` (MAVSDK's ``action`` plugin, roughly).

    Attributes
    ----------
    timeout : float
        s without a COMMAND_ACK before a resend.
    retries : int
        Resends before :class:`~gcs.errors.NoReply`.
    """

    def __init__(self, channel: Channel) -> None:
        self.channel = channel
        self.timeout = COMMAND_TIMEOUT
        self.retries = COMMAND_RETRIES

    def command(self, command: int, *params: float, use_int: bool = False, timeout: float | None = None,
                retries: int | None = None, frame: int = mavlink.MAV_FRAME_GLOBAL_INT) -> None:
        """Send MAV_CMD ``command`` with up to seven ``params`` and wait for its COMMAND_ACK.

        With ``use_int`` it goes as COMMAND_INT: params 5 and 6 are latitude and longitude in
        degrees (sent as degE7 in x/y, rounded half away from zero, in ``frame``), param 7 the
        altitude. Raises CommandRefused (result name and the vehicle's STATUSTEXT) or NoReply."""
        ch = self.channel
        timeout = self.timeout if timeout is None else timeout
        retries = self.retries if retries is None else retries
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        if len(p) != 7:
            raise ValueError(f"a command has at most 7 parameters, got {len(params)}")
        compid = ch.compid
        sysid = ch.sysid

        def match(msg: Any) -> bool:
            return msg.get_type() == "COMMAND_ACK" and msg.command == command and ch.from_vehicle(msg)

        def send(attempt: int) -> None:
            build: Build
            if use_int:
                x, y = round_half_away(p[4] * DEG_E7), round_half_away(p[5] * DEG_E7)

                def build(mav: Any) -> None:
                    mav.command_int_send(sysid, compid, frame, command, 0, 0, p[0], p[1], p[2], p[3], x, y,
                                         p[6])
            else:
                def build(mav: Any) -> None:
                    mav.command_long_send(sysid, compid, command, min(attempt, 255), *p)
            ch.send(build)

        texts: list[str] = []
        with ch.subscribe(ch.statustext_or(match)) as inbox:
            def reply(msg: Any) -> Step:
                if msg.result == mavlink.MAV_RESULT_ACCEPTED:
                    return Done()
                if msg.result == mavlink.MAV_RESULT_IN_PROGRESS:
                    return Extend(3 * timeout)
                raise CommandRefused(sysid, command, msg.result, explanation(inbox, texts))

            try:
                exchange(inbox, send, reply, timeout=timeout, retries=retries, texts=texts)
            except RetriesExhausted as e:
                raise NoReply([sysid], f"no COMMAND_ACK for {enum_name('MAV_CMD', command)} after "
                                       f"{e.tries} tries, {timeout:g} s each") from None

    def arm(self) -> None:
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def disarm(self) -> None:
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)

    def set_mode(self, name: str, confirm: float = MODE_CONFIRM) -> str:
        """DO_SET_MODE to mode ``name`` in the vehicle's own numbers, then wait up to ``confirm`` s
        for a HEARTBEAT in that mode; returns the mode that heartbeat shows.

        Raises CommandRefused or NoReply (as :meth:`command`), ModeNotReached when the heartbeats
        after the ACK show another mode or none arrives."""
        ch = self.channel
        info = ch.info
        canonical, main, sub = mode_request(info.mode_style, name, info.type, info.autopilot)
        self.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)
        seen = ch.info.heartbeats
        px4 = info.mode_style is ModeStyle.PX4

        def shows(custom_mode: int) -> bool:  # PX4's low 16 bits are reserved
            return px4_main_sub(custom_mode) == (main, sub) if px4 else custom_mode == main
        # Ask for the heartbeat now rather than within the vehicle's next second.
        ch.request_message(mavlink.MAVLINK_MSG_ID_HEARTBEAT, info.compid)

        def reached(vs: dict[int, VehicleInfo]) -> bool:
            v = vs[ch.sysid]
            return v.heartbeats > seen and shows(v.custom_mode)

        if ch.station.wait_for(reached, confirm):
            return ch.info.mode
        after = ch.info
        if after.heartbeats == seen:
            raise ModeNotReached(f"vehicle {ch.sysid} accepted mode {canonical}, but sent no HEARTBEAT "
                                 f"within {confirm:g} s to show it")
        raise ModeNotReached(f"vehicle {ch.sysid} accepted mode {canonical}, but its HEARTBEAT shows "
                             f"{after.mode}")

    def mission_start(self) -> None:
        """MISSION_START (first to last item); a vehicle that answers UNSUPPORTED -- or a PX4-style
        one that does not answer -- is put in its mission mode instead (what MAVSDK and QGC do)."""
        try:
            self.command(mavlink.MAV_CMD_MISSION_START, 0, 0)
        except CommandRefused as e:
            if e.result != mavlink.MAV_RESULT_UNSUPPORTED:
                raise
            self.set_mode("mission")
        except NoReply:
            if self.channel.info.mode_style is not ModeStyle.PX4:
                raise
            self.set_mode("mission")

    def goto(self, lat: float, lon: float, depth: float) -> None:
        """DO_REPOSITION (COMMAND_INT, MAV_FRAME_GLOBAL_INT) to ``depth`` m below the surface
        (z = -depth), switching to the vehicle's guided mode, at its default speed."""
        self.command(mavlink.MAV_CMD_DO_REPOSITION, -1, mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0,
                     math.nan, lat, lon, -depth, use_int=True)

    def rtl(self) -> None:
        """NAV_RETURN_TO_LAUNCH; as :meth:`mission_start`, a PX4-style vehicle that does not take it
        is put in AUTO.RTL."""
        try:
            self.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)
        except CommandRefused as e:
            px4 = self.channel.info.mode_style is ModeStyle.PX4
            if e.result != mavlink.MAV_RESULT_UNSUPPORTED or not px4:
                raise
            self.set_mode("rtl")
        except NoReply:
            if self.channel.info.mode_style is not ModeStyle.PX4:
                raise
            self.set_mode("rtl")
