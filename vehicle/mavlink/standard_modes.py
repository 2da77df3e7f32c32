"""The MAVLink standard modes microservice of one vehicle: AVAILABLE_MODES, CURRENT_MODE,
AVAILABLE_MODES_MONITOR (answered to REQUEST_MESSAGE; CURRENT_MODE also streamed) and
MAV_CMD_DO_SET_STANDARD_MODE (:mod:`vehicle.mavlink.commands`).

QGroundControl builds its mode menu from AVAILABLE_MODES for an autopilot it does not know
(MAV_AUTOPILOT_GENERIC). The messages are in pymavlink's ``development`` dialect (2.4.50: not in
``common``); they are built from that dialect's classes and packed by the link's ``common``
encoder -- the framing, signing and CRC of a message come from its own class -- so a client of
either dialect parses the rest of the stream as before (a ``common`` client skips ids 435-437 as
unknown).

Every mode, with the standard mode where one fits (``MAV_STANDARD_MODE``), else 0 and its name:

============ ====================== ==========================================================
MANUAL       NON_STANDARD (0)
STABILIZE    NON_STANDARD (0)
DEPTH_HOLD   ALTITUDE_HOLD (4)       ArduSub's ALT_HOLD: depth is a submarine's altitude
POSHOLD      POSITION_HOLD (1)
AUTO         MISSION (6)
RTL          SAFE_RECOVERY (5)       the formation returns to its launch point (the spec: "more
                                     commonly referred to as RTL"; 2.4.50 has no RETURN_HOME)
GUIDED       NON_STANDARD (0)
SURFACE      LAND (7)                rises where it is and ends there: the spec's "lands the
                                     vehicle at the current location", a submarine's recovery
============ ====================== ==========================================================

RTL is the return to launch (:meth:`~vehicle.operator.commander.Commander.return_to_launch`), flown
in GUIDED to the formation's launch point. It has a custom mode of its own (:data:`RTL_CUSTOM`), which
the HEARTBEAT reports while the vehicle returns, since QGroundControl keys modes by custom mode and
selects one by sending it: PX4's AUTO.RTL (``4 << 16 | 5 << 24``) and, in the ArduSub spelling, 6 --
ArduCopter's RTL, a number ArduSub leaves free. DO_SET_MODE and SET_MODE with those numbers (PX4's
in either spelling, as MAVSDK sends it) are the return, never a go-to.
The set of modes never changes, so AVAILABLE_MODES_MONITOR (sequence 0) is sent only on request,
as the spec says ("only emitted after the first change").

CURRENT_MODE: ``standard_mode``, ``custom_mode`` (the HEARTBEAT's) and ``intended_custom_mode``
(the same: a mode change here is immediate), streamed at 0.5 Hz and on every change.
"""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import development as dev

from common.mavlink import modes as spelling
from common.mavlink.modes import ModeEncoding
from vehicle.operator.commander import Commander
from vehicle.operator.modes import FlightMode, custom_mode
from vehicle.operator.params import ParamTable

MSG_AVAILABLE_MODES = dev.MAVLINK_MSG_ID_AVAILABLE_MODES
MSG_CURRENT_MODE = dev.MAVLINK_MSG_ID_CURRENT_MODE
MSG_AVAILABLE_MODES_MONITOR = dev.MAVLINK_MSG_ID_AVAILABLE_MODES_MONITOR

#: (name, flight mode it is flown in, standard mode), in AVAILABLE_MODES order (mode_index - 1).
MODES: tuple[tuple[str, FlightMode, int], ...] = (
    ("MANUAL", FlightMode.MANUAL, dev.MAV_STANDARD_MODE_NON_STANDARD),
    ("STABILIZE", FlightMode.STABILIZE, dev.MAV_STANDARD_MODE_NON_STANDARD),
    ("DEPTH_HOLD", FlightMode.DEPTH_HOLD, dev.MAV_STANDARD_MODE_ALTITUDE_HOLD),
    ("POSHOLD", FlightMode.POSHOLD, dev.MAV_STANDARD_MODE_POSITION_HOLD),
    ("AUTO", FlightMode.AUTO, dev.MAV_STANDARD_MODE_MISSION),
    ("RTL", FlightMode.GUIDED, dev.MAV_STANDARD_MODE_SAFE_RECOVERY),
    ("GUIDED", FlightMode.GUIDED, dev.MAV_STANDARD_MODE_NON_STANDARD),
    ("SURFACE", FlightMode.SURFACE, dev.MAV_STANDARD_MODE_LAND),
)
RTL_STANDARD = dev.MAV_STANDARD_MODE_SAFE_RECOVERY
_ARDUSUB_RTL = 6  # ArduCopter's RTL; ArduSub has no RTL and leaves 6 free (common.mavlink.modes)
#: The custom mode of RTL in each spelling (module docstring).
RTL_CUSTOM = {ModeEncoding.ARDUSUB: _ARDUSUB_RTL,
              ModeEncoding.PX4: spelling.px4_custom_mode(spelling.PX4_MAIN_AUTO, spelling.PX4_AUTO_RTL)}


def reported_custom(commander: Commander, encoding: ModeEncoding) -> int:
    """The HEARTBEAT's ``custom_mode``: RTL's while the vehicle returns, else its mode's."""
    return RTL_CUSTOM[encoding] if commander.returning else custom_mode(commander.mode, encoding)


def is_rtl_command(param2: float, param3: float, encoding: ModeEncoding) -> bool:
    """Whether DO_SET_MODE(custom, ``param2``, ``param3``) asks for RTL: PX4's AUTO.RTL in either
    spelling, or 6 in the ArduSub one."""
    if float(param3) != 0.0:
        return float(param2) == spelling.PX4_MAIN_AUTO and float(param3) == spelling.PX4_AUTO_RTL
    return encoding is ModeEncoding.ARDUSUB and float(param2) == _ARDUSUB_RTL


def is_rtl_custom(custom: int) -> bool:
    """Whether a SET_MODE ``custom_mode`` is RTL, in either spelling."""
    return custom in RTL_CUSTOM.values()
_BY_STANDARD = {std: mode for _, mode, std in MODES if std not in (0, RTL_STANDARD)}


def mode_of_standard(standard: int) -> FlightMode | None:
    """The flight mode standard mode ``standard`` is (RTL, a behaviour, is the caller's); None if
    the vehicle has no such standard mode."""
    return _BY_STANDARD.get(standard)


class StandardModes:
    """The standard-modes messages of one vehicle (module docstring)."""

    def __init__(self, commander: Commander, params: ParamTable) -> None:
        self.commander = commander
        self.params = params
        self._reported: tuple[int, int] | None = None  # the (standard, custom) last sent

    def _encoding(self) -> ModeEncoding:
        return ModeEncoding(int(self.params.get("MAV_MODE_ENC")))

    def available(self, index: int) -> list[Any] | None:
        """AVAILABLE_MODES for ``mode_index`` ``index`` (1-based), or all of them for 0; None for an
        index the vehicle does not have."""
        n = len(MODES)
        if not 0 <= index <= n:
            return None
        wanted = range(1, n + 1) if index == 0 else (index,)
        enc = self._encoding()
        out = []
        for i in wanted:
            name, mode, standard = MODES[i - 1]
            custom = RTL_CUSTOM[enc] if standard == RTL_STANDARD else custom_mode(mode, enc)
            out.append(dev.MAVLink_available_modes_message(n, i, standard, custom, 0, name.encode()))
        return out

    def current_standard(self) -> int:
        """The standard mode flown now (0: none)."""
        c = self.commander
        if c.returning:
            return RTL_STANDARD
        return next((std for _, mode, std in MODES if mode is c.mode and std != RTL_STANDARD), 0)

    def current(self) -> Any:
        """CURRENT_MODE now."""
        custom = reported_custom(self.commander, self._encoding())
        standard = self.current_standard()
        self._reported = (standard, custom)
        return dev.MAVLink_current_mode_message(standard, custom, custom)

    def changed(self) -> bool:
        """Whether the mode differs from the one last sent in CURRENT_MODE."""
        return self._reported != (self.current_standard(), reported_custom(self.commander, self._encoding()))

    @staticmethod
    def monitor() -> Any:
        """AVAILABLE_MODES_MONITOR: the set of modes never changes (sequence 0)."""
        return dev.MAVLink_available_modes_monitor_message(0)
