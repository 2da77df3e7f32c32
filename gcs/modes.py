"""Flight-mode names and numbers in the two spellings MAVLink vehicles use.

A vehicle's HEARTBEAT ``custom_mode`` is read, and DO_SET_MODE written, in one of two styles:

* **ArduSub** (ArduPilot's submarine numbers; pymavlink and MAVProxy read a submarine this way):
  STABILIZE 0, ACRO 1, ALT_HOLD 2, AUTO 3, GUIDED 4, CIRCLE 7, SURFACE 9, POSHOLD 16, MANUAL 19,
  MOTOR_DETECT 20, SURFTRAK 21; set with DO_SET_MODE(1, N, 0). ACRO, CIRCLE, MOTOR_DETECT and
  SURFTRAK are ArduSub's own: only an ArduPilot submarine is offered them by name; a vehicle that
  merely reports ArduSub numbers (GENERIC: Shoal's) flies the other seven. Other ArduPilot
  vehicles use pymavlink's table for their type.
* **PX4**: ``custom_mode = main << 16 | sub << 24`` with MANUAL 1, ALTCTL 2, POSCTL 3, AUTO 4
  (sub-modes READY 1, TAKEOFF 2, LOITER 3, MISSION 4, RTL 5, LAND 6), ACRO 5, OFFBOARD 6,
  STABILIZED 7; set with DO_SET_MODE(1, main, sub).

The numbers are the vocabulary the vehicle shares (:mod:`common.mavlink.modes`); what a ground
station offers by name, and how it guesses a vehicle's spelling, are this module's.

Which one (:func:`detect_style`), from the HEARTBEAT: ``autopilot`` MAV_AUTOPILOT_PX4 -> PX4;
MAV_AUTOPILOT_ARDUPILOTMEGA -> ArduPilot (ArduSub for a submarine); anything else (GENERIC: Shoal's
vehicles, MAVSDK's server) by the number itself: a ``custom_mode`` above 0xFFFF with its low 16
bits clear can only be PX4's (every PX4 main mode is >= 1, so >= 65536;
:func:`common.mavlink.modes.is_px4_custom_mode`), anything else is read as ArduSub's. Shoal's vehicles
report ArduSub numbers by default and PX4's with ``MAV_MODE_ENC`` 1; they accept both spellings.
The guess is only as good as the number: a GENERIC vehicle in PX4 style always reports > 0xFFFF,
so it is never mistaken; override with ``--mode-style``.

Names a person types (:func:`mode_request`) are matched without case; the usual aliases map to the
style's own mode: ``hold``/``loiter``/``poshold`` -> POSHOLD or AUTO.LOITER, ``mission``/``auto`` ->
AUTO or AUTO.MISSION, ``depth_hold``/``alt_hold`` -> ALT_HOLD or ALTCTL, ``guided``/``offboard`` ->
GUIDED or OFFBOARD, ``surface``/``land`` -> SURFACE or AUTO.LAND, ``rtl`` -> AUTO.RTL (ArduSub has
no RTL mode: use the ``rtl`` command). A number ``N`` or ``N:M`` is sent as it is.
"""

from __future__ import annotations

from enum import Enum

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from common.mavlink.modes import (
    ARDUSUB_BY_NUMBER,
    ARDUSUB_MODES,
    PX4_BY_NUMBER,
    PX4_MODES,
    custom_mode_enabled,
    is_px4_custom_mode,
    px4_main_sub,
)


class ModeStyle(Enum):
    ARDUSUB = "ardusub"
    ARDUPILOT = "ardupilot"  # another ArduPilot vehicle type: pymavlink's table
    PX4 = "px4"


#: The ArduSub modes a vehicle that is not ArduSub itself (autopilot GENERIC) flies: Shoal's seven.
ARDUSUB_COMMON = ("STABILIZE", "ALT_HOLD", "AUTO", "GUIDED", "SURFACE", "POSHOLD", "MANUAL")

_ALIASES: dict[ModeStyle, dict[str, str]] = {
    ModeStyle.ARDUSUB: {"HOLD": "POSHOLD", "LOITER": "POSHOLD", "POSITION": "POSHOLD", "MISSION": "AUTO",
                        "DEPTH_HOLD": "ALT_HOLD", "DEPTH": "ALT_HOLD", "ALTHOLD": "ALT_HOLD",
                        "OFFBOARD": "GUIDED", "STABILISE": "STABILIZE", "STABILIZED": "STABILIZE",
                        "LAND": "SURFACE"},
    ModeStyle.PX4: {"HOLD": "AUTO.LOITER", "LOITER": "AUTO.LOITER", "POSHOLD": "AUTO.LOITER",
                    "MISSION": "AUTO.MISSION", "AUTO": "AUTO.MISSION", "RTL": "AUTO.RTL",
                    "RETURN": "AUTO.RTL", "LAND": "AUTO.LAND", "SURFACE": "AUTO.LAND",
                    "ALT_HOLD": "ALTCTL", "DEPTH_HOLD": "ALTCTL", "DEPTH": "ALTCTL", "ALTHOLD": "ALTCTL",
                    "GUIDED": "OFFBOARD", "STABILIZE": "STABILIZED", "STABILISE": "STABILIZED",
                    "TAKEOFF": "AUTO.TAKEOFF", "READY": "AUTO.READY"},
    ModeStyle.ARDUPILOT: {"HOLD": "LOITER", "MISSION": "AUTO"},
}


class ModeError(ValueError):
    """A mode name this vehicle's style does not have; ``str()`` lists the ones it has."""


def detect_style(autopilot: int, vehicle_type: int, custom_mode: int) -> ModeStyle:
    """The mode spelling of a vehicle from its HEARTBEAT (see the module docstring)."""
    if autopilot == mavlink.MAV_AUTOPILOT_PX4:
        return ModeStyle.PX4
    if autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return ModeStyle.ARDUSUB if vehicle_type == mavlink.MAV_TYPE_SUBMARINE else ModeStyle.ARDUPILOT
    return ModeStyle.PX4 if is_px4_custom_mode(custom_mode) else ModeStyle.ARDUSUB


def _ardupilot_table(vehicle_type: int) -> dict[str, int]:
    table = mavutil.mode_mapping_byname(vehicle_type)
    return dict(table) if table else {}


def mode_name(style: ModeStyle, custom_mode: int, base_mode: int = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
              vehicle_type: int = mavlink.MAV_TYPE_SUBMARINE) -> str:
    """The name of a HEARTBEAT's mode in ``style`` (the number when it has none)."""
    if not custom_mode_enabled(base_mode):
        return "-" if base_mode == 0 else f"base:{base_mode}"
    if style is ModeStyle.PX4:
        main, sub = px4_main_sub(custom_mode)
        return PX4_BY_NUMBER.get((main, sub)) or PX4_BY_NUMBER.get((main, 0)) or f"{main}:{sub}"
    if style is ModeStyle.ARDUPILOT:
        by_number = {v: k for k, v in _ardupilot_table(vehicle_type).items()}
        return by_number.get(custom_mode, str(custom_mode))
    return ARDUSUB_BY_NUMBER.get(custom_mode, str(custom_mode))


def mode_names(style: ModeStyle, vehicle_type: int = mavlink.MAV_TYPE_SUBMARINE,
               autopilot: int = mavlink.MAV_AUTOPILOT_GENERIC) -> list[str]:
    """The mode names a vehicle of ``style``, ``vehicle_type`` and ``autopilot`` is offered."""
    if style is ModeStyle.PX4:
        return list(PX4_MODES)
    if style is ModeStyle.ARDUPILOT:
        return list(_ardupilot_table(vehicle_type))
    if autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return list(ARDUSUB_MODES)
    return list(ARDUSUB_COMMON)


def mode_request(style: ModeStyle, name: str, vehicle_type: int = mavlink.MAV_TYPE_SUBMARINE,
                 autopilot: int = mavlink.MAV_AUTOPILOT_GENERIC) -> tuple[str, int, int]:
    """``(canonical name, param2, param3)`` of DO_SET_MODE for ``name`` in ``style``.

    Raises ModeError for a name the vehicle is not offered (:func:`mode_names`)."""
    text = name.strip()
    if text.replace(":", "").isdigit() and text.count(":") <= 1:
        first, _, second = text.partition(":")
        return text, int(first), int(second or 0)
    key = text.upper().replace("-", "_").replace(" ", "_")
    key = _ALIASES.get(style, {}).get(key, key)
    if style is ModeStyle.PX4:
        if key in PX4_MODES:
            main, sub = PX4_MODES[key]
            return key, main, sub
    elif style is ModeStyle.ARDUPILOT:
        table = _ardupilot_table(vehicle_type)
        if key in table:
            return key, table[key], 0
    elif key in mode_names(style, vehicle_type, autopilot):
        return key, ARDUSUB_MODES[key], 0
    hint = " (ArduSub has no RTL mode: use the 'rtl' command)" if key == "RTL" else ""
    if style is ModeStyle.ARDUSUB and key in ARDUSUB_MODES:
        hint = f" (ArduSub's own: give its number, {ARDUSUB_MODES[key]}, to send it anyway)"
    raise ModeError(f"no mode {name!r} in {style.value} style{hint}; modes: "
                    f"{', '.join(mode_names(style, vehicle_type, autopilot))}")
