"""Flight modes of a Shoal vehicle and how MAVLink clients spell them.

Clients read a vehicle's ``custom_mode`` in one of two ways (``../shared/reference``):

* ArduSub numbers (pymavlink and MAVProxy name a submarine's modes this way): STABILIZE 0,
  ALT_HOLD 2, AUTO 3, GUIDED 4, SURFACE 9, POSHOLD 16, MANUAL 19;
* PX4's ``custom_mode = main_mode << 16 | sub_mode << 24`` (MAVSDK): MANUAL 1, ALTCTL 2, POSCTL 3,
  AUTO 4 (sub-modes LOITER 3, MISSION 4, RTL 5, LAND 6), OFFBOARD 6, STABILIZED 7.

A vehicle reports one of them in its HEARTBEAT (:class:`ModeEncoding`, parameter ``MAV_MODE_ENC``).
DO_SET_MODE's ``param2`` alone is read in that encoding (the two spellings share numbers: 1 is PX4's
MANUAL and ArduSub's ACRO, 3 PX4's POSCTL and ArduSub's AUTO); a non-zero ``param3`` is PX4's AUTO
sub-mode in either (what MAVSDK sends whatever the vehicle reports). A number that is no mode of
this vehicle (ArduSub's ACRO, CIRCLE, PX4's ACRO, AUTO.READY...) is refused, never read as another.

What each mode does (thrust, with no pilot input in SITL):

=========== ============================================================================
MANUAL      no thrust
STABILIZE   holds the attitude (level, heading): pitch and yaw moments only
DEPTH_HOLD  holds depth and attitude; drifts horizontally (ArduSub's ALT_HOLD)
POSHOLD     holds its position and depth, on its own (consensus off)
AUTO        flies the mission with the formation: the paper's APF-consensus law
GUIDED      the formation goes to a point (DO_REPOSITION, SET_POSITION_TARGET, RTL)
SURFACE     rises to the surface where it is, on its own
=========== ============================================================================
"""

from __future__ import annotations

from enum import Enum, IntEnum

from pymavlink.dialects.v20 import common as mavlink


class FlightMode(Enum):
    MANUAL = "manual"
    STABILIZE = "stabilize"
    DEPTH_HOLD = "depth_hold"
    POSHOLD = "poshold"
    AUTO = "auto"
    GUIDED = "guided"
    SURFACE = "surface"


class ModeEncoding(IntEnum):
    """How the HEARTBEAT spells ``custom_mode``."""

    ARDUSUB = 0
    PX4 = 1


ARDUSUB_NUMBER: dict[FlightMode, int] = {
    FlightMode.STABILIZE: 0, FlightMode.DEPTH_HOLD: 2, FlightMode.AUTO: 3, FlightMode.GUIDED: 4,
    FlightMode.SURFACE: 9, FlightMode.POSHOLD: 16, FlightMode.MANUAL: 19,
}
_ARDUSUB_MODE = {v: k for k, v in ARDUSUB_NUMBER.items()}

_PX4_MAIN_MANUAL, _PX4_MAIN_ALTCTL, _PX4_MAIN_POSCTL, _PX4_MAIN_AUTO = 1, 2, 3, 4
_PX4_MAIN_OFFBOARD, _PX4_MAIN_STABILIZED = 6, 7
_PX4_AUTO_LOITER, _PX4_AUTO_MISSION, _PX4_AUTO_RTL, _PX4_AUTO_LAND = 3, 4, 5, 6

PX4_MODE: dict[FlightMode, tuple[int, int]] = {
    FlightMode.MANUAL: (_PX4_MAIN_MANUAL, 0), FlightMode.STABILIZE: (_PX4_MAIN_STABILIZED, 0),
    FlightMode.DEPTH_HOLD: (_PX4_MAIN_ALTCTL, 0), FlightMode.POSHOLD: (_PX4_MAIN_AUTO, _PX4_AUTO_LOITER),
    FlightMode.AUTO: (_PX4_MAIN_AUTO, _PX4_AUTO_MISSION), FlightMode.GUIDED: (_PX4_MAIN_OFFBOARD, 0),
    FlightMode.SURFACE: (_PX4_MAIN_AUTO, _PX4_AUTO_LAND),
}
_PX4_BY_MAIN = {_PX4_MAIN_MANUAL: FlightMode.MANUAL, _PX4_MAIN_ALTCTL: FlightMode.DEPTH_HOLD,
                _PX4_MAIN_POSCTL: FlightMode.POSHOLD, _PX4_MAIN_OFFBOARD: FlightMode.GUIDED,
                _PX4_MAIN_STABILIZED: FlightMode.STABILIZE}
_PX4_BY_AUTO_SUB = {_PX4_AUTO_LOITER: FlightMode.POSHOLD, _PX4_AUTO_MISSION: FlightMode.AUTO,
                    _PX4_AUTO_RTL: FlightMode.GUIDED, _PX4_AUTO_LAND: FlightMode.SURFACE}


def custom_mode(mode: FlightMode, encoding: ModeEncoding) -> int:
    """The HEARTBEAT ``custom_mode`` of ``mode``."""
    if encoding is ModeEncoding.PX4:
        main, sub = PX4_MODE[mode]
        return main << 16 | sub << 24
    return ARDUSUB_NUMBER[mode]


def base_mode(mode: FlightMode, armed: bool) -> int:
    """The HEARTBEAT ``base_mode`` flags true to ``mode`` and the arming state."""
    flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if armed:
        flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    if mode is not FlightMode.MANUAL:
        flags |= mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    if mode in (FlightMode.MANUAL, FlightMode.STABILIZE, FlightMode.DEPTH_HOLD):
        flags |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    if mode is FlightMode.AUTO:
        flags |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
    if mode in (FlightMode.GUIDED, FlightMode.POSHOLD, FlightMode.SURFACE):
        flags |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    return flags


def mode_from_command(param2: float, param3: float, encoding: ModeEncoding) -> FlightMode | None:
    """The mode DO_SET_MODE(param1 = custom, param2, param3) asks for of a vehicle reporting its modes
    in ``encoding``; None if it names no mode of this vehicle (or is no whole number: NaN, inf). A
    non-zero ``param3`` is PX4's AUTO sub-mode (MAVSDK's mission start and hold) in either encoding;
    without one ``param2`` is an ArduSub number or a PX4 main mode, as ``encoding`` says."""
    if not (float(param2).is_integer() and float(param3).is_integer()):
        return None
    main, sub = int(param2), int(param3)
    if sub != 0:
        return _PX4_BY_AUTO_SUB.get(sub) if main == _PX4_MAIN_AUTO else None
    if encoding is ModeEncoding.PX4:
        return _PX4_BY_MAIN.get(main)
    return _ARDUSUB_MODE.get(main)


def mode_from_custom(custom: int) -> FlightMode | None:
    """The mode a SET_MODE ``custom_mode`` names, in either spelling (unambiguous here: every PX4
    ``main << 16 | sub << 24`` is above 0xFFFF with the low 16 bits clear, every ArduSub number
    below); None if none."""
    if custom > 0xFFFF:
        if custom & 0xFFFF:
            return None
        return mode_from_command(custom >> 16 & 0xFF, custom >> 24 & 0xFF, ModeEncoding.PX4)
    return mode_from_command(custom, 0, ModeEncoding.ARDUSUB)


def mode_from_name(name: str) -> FlightMode | None:
    """A mode by its name, as people and GCS tools say it (``auto``, ``ALT_HOLD``, ``hold``...)."""
    key = name.strip().lower().replace("-", "_")
    aliases = {"alt_hold": FlightMode.DEPTH_HOLD, "althold": FlightMode.DEPTH_HOLD,
               "depth": FlightMode.DEPTH_HOLD, "hold": FlightMode.POSHOLD, "loiter": FlightMode.POSHOLD,
               "mission": FlightMode.AUTO, "stabilise": FlightMode.STABILIZE, "offboard": FlightMode.GUIDED}
    if key in aliases:
        return aliases[key]
    try:
        return FlightMode(key)
    except ValueError:
        return None
