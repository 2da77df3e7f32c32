"""Flight modes of a Shoal vehicle and how MAVLink clients spell them.

Clients read a vehicle's ``custom_mode`` in one of two spellings, ArduSub's numbers or PX4's
``main << 16 | sub << 24`` (the tables and encodings: :mod:`common.mavlink.modes`). Each mode of
this vehicle has a name in both (:data:`ARDUSUB_NAME`, :data:`PX4_NAME`): ArduSub's STABILIZE,
ALT_HOLD, AUTO, GUIDED, SURFACE, POSHOLD and MANUAL; PX4's STABILIZED, ALTCTL, AUTO.MISSION,
OFFBOARD, AUTO.LAND, AUTO.LOITER and MANUAL.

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

from enum import Enum
from typing import Final

from common.mavlink import modes as spelling
from common.mavlink.modes import ModeEncoding


class FlightMode(Enum):
    MANUAL = "manual"
    STABILIZE = "stabilize"
    DEPTH_HOLD = "depth_hold"
    POSHOLD = "poshold"
    AUTO = "auto"
    GUIDED = "guided"
    SURFACE = "surface"


#: Each mode by ArduSub's name for it (its number: :data:`common.mavlink.modes.ARDUSUB_MODES`).
ARDUSUB_NAME: Final[dict[FlightMode, str]] = {
    FlightMode.STABILIZE: "STABILIZE", FlightMode.DEPTH_HOLD: "ALT_HOLD", FlightMode.AUTO: "AUTO",
    FlightMode.GUIDED: "GUIDED", FlightMode.SURFACE: "SURFACE", FlightMode.POSHOLD: "POSHOLD",
    FlightMode.MANUAL: "MANUAL",
}
#: Each mode by the PX4 mode the HEARTBEAT reports it as (:data:`common.mavlink.modes.PX4_MODES`).
PX4_NAME: Final[dict[FlightMode, str]] = {
    FlightMode.MANUAL: "MANUAL", FlightMode.STABILIZE: "STABILIZED", FlightMode.DEPTH_HOLD: "ALTCTL",
    FlightMode.POSHOLD: "AUTO.LOITER", FlightMode.AUTO: "AUTO.MISSION", FlightMode.GUIDED: "OFFBOARD",
    FlightMode.SURFACE: "AUTO.LAND",
}
_BY_ARDUSUB_NUMBER = {spelling.ARDUSUB_MODES[name]: mode for mode, name in ARDUSUB_NAME.items()}
#: The PX4 main modes (no sub-mode) and AUTO sub-modes a DO_SET_MODE may name, as this vehicle's.
_PX4_BY_MAIN = {spelling.PX4_MAIN_MANUAL: FlightMode.MANUAL, spelling.PX4_MAIN_ALTCTL: FlightMode.DEPTH_HOLD,
                spelling.PX4_MAIN_POSCTL: FlightMode.POSHOLD, spelling.PX4_MAIN_OFFBOARD: FlightMode.GUIDED,
                spelling.PX4_MAIN_STABILIZED: FlightMode.STABILIZE}
_PX4_BY_AUTO_SUB = {spelling.PX4_AUTO_LOITER: FlightMode.POSHOLD, spelling.PX4_AUTO_MISSION: FlightMode.AUTO,
                    spelling.PX4_AUTO_RTL: FlightMode.GUIDED, spelling.PX4_AUTO_LAND: FlightMode.SURFACE}


def custom_mode(mode: FlightMode, encoding: ModeEncoding) -> int:
    """The HEARTBEAT ``custom_mode`` of ``mode``."""
    name = PX4_NAME[mode] if encoding is ModeEncoding.PX4 else ARDUSUB_NAME[mode]
    return spelling.custom_mode_of(encoding, name)


def base_mode(mode: FlightMode, armed: bool) -> int:
    """The HEARTBEAT ``base_mode`` flags true to ``mode`` and the arming state."""
    return spelling.base_mode(
        armed=armed,
        manual_input=mode in (FlightMode.MANUAL, FlightMode.STABILIZE, FlightMode.DEPTH_HOLD),
        stabilize=mode is not FlightMode.MANUAL,
        guided=mode in (FlightMode.GUIDED, FlightMode.POSHOLD, FlightMode.SURFACE),
        auto=mode is FlightMode.AUTO)


def mode_from_command(param2: float, param3: float, encoding: ModeEncoding) -> FlightMode | None:
    """The mode DO_SET_MODE(param1 = custom, param2, param3) asks for of a vehicle reporting its modes
    in ``encoding``; None if it names no mode of this vehicle (or is no whole number: NaN, inf). A
    non-zero ``param3`` is PX4's AUTO sub-mode (MAVSDK's mission start and hold) in either encoding;
    without one ``param2`` is an ArduSub number or a PX4 main mode, as ``encoding`` says."""
    if not (float(param2).is_integer() and float(param3).is_integer()):
        return None
    main, sub = int(param2), int(param3)
    if sub != 0:
        return _PX4_BY_AUTO_SUB.get(sub) if main == spelling.PX4_MAIN_AUTO else None
    if encoding is ModeEncoding.PX4:
        return _PX4_BY_MAIN.get(main)
    return _BY_ARDUSUB_NUMBER.get(main)


def mode_from_custom(custom: int) -> FlightMode | None:
    """The mode a SET_MODE ``custom_mode`` names, in either spelling (unambiguous:
    :func:`common.mavlink.modes.is_px4_custom_mode`); None if none."""
    if custom > 0xFFFF:
        if not spelling.is_px4_custom_mode(custom):
            return None
        main, sub = spelling.px4_main_sub(custom)
        return mode_from_command(main, sub, ModeEncoding.PX4)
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
