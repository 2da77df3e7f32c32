"""ArduSub's and PX4's flight-mode numbers, and how a HEARTBEAT spells them.

A HEARTBEAT's ``custom_mode`` (with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED in ``base_mode``) is read
in one of two spellings, and DO_SET_MODE(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2, param3) is
written in the same:

* **ArduSub** (``ArduSub/mode.h``, ``enum class Mode::Number``; pymavlink's ``mode_mapping_sub``):
  STABILIZE 0, ACRO 1, ALT_HOLD 2, AUTO 3, GUIDED 4, CIRCLE 7, SURFACE 9, POSHOLD 16, MANUAL 19,
  MOTOR_DETECT 20, SURFTRAK 21. ``custom_mode`` is the number; DO_SET_MODE(1, number, 0).
* **PX4** (``src/modules/commander/px4_custom_mode.h``): main modes MANUAL 1, ALTCTL 2,
  POSCTL 3, AUTO 4, ACRO 5, OFFBOARD 6, STABILIZED 7; AUTO's sub-modes READY 1, TAKEOFF 2,
  LOITER 3, MISSION 4, RTL 5, LAND 6, FOLLOW_TARGET 8, PRECLAND 9. ``custom_mode`` is the
  ``px4_custom_mode`` union read as a uint32: ``main << 16 | sub << 24`` (the low 16 bits
  reserved, 0); DO_SET_MODE(1, main, sub).

The two never collide in a ``custom_mode``: every PX4 main mode is >= 1, so its ``custom_mode``
is >= 0x10000 with the low 16 bits clear, and every ArduSub number is below 0x10000
(:func:`is_px4_custom_mode`).

``base_mode`` (MAV_MODE_FLAG): :func:`base_mode` builds the flags a vehicle reports;
:func:`is_armed` and :func:`custom_mode_enabled` read them.
"""

from __future__ import annotations

from enum import IntEnum
from typing import Final

from pymavlink.dialects.v20 import common as mavlink

#: ArduSub's mode numbers (``ArduSub/mode.h``).
ARDUSUB_MODES: Final[dict[str, int]] = {
    "STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "CIRCLE": 7, "SURFACE": 9,
    "POSHOLD": 16, "MANUAL": 19, "MOTOR_DETECT": 20, "SURFTRAK": 21,
}

PX4_MAIN_MANUAL: Final = 1
PX4_MAIN_ALTCTL: Final = 2
PX4_MAIN_POSCTL: Final = 3
PX4_MAIN_AUTO: Final = 4
PX4_MAIN_ACRO: Final = 5
PX4_MAIN_OFFBOARD: Final = 6
PX4_MAIN_STABILIZED: Final = 7
PX4_AUTO_READY: Final = 1
PX4_AUTO_TAKEOFF: Final = 2
PX4_AUTO_LOITER: Final = 3
PX4_AUTO_MISSION: Final = 4
PX4_AUTO_RTL: Final = 5
PX4_AUTO_LAND: Final = 6
PX4_AUTO_FOLLOW_TARGET: Final = 8
PX4_AUTO_PRECLAND: Final = 9

#: PX4's modes by the names QGroundControl and MAVSDK show: (main mode, sub-mode).
PX4_MODES: Final[dict[str, tuple[int, int]]] = {
    "MANUAL": (PX4_MAIN_MANUAL, 0), "ALTCTL": (PX4_MAIN_ALTCTL, 0), "POSCTL": (PX4_MAIN_POSCTL, 0),
    "AUTO.READY": (PX4_MAIN_AUTO, PX4_AUTO_READY), "AUTO.TAKEOFF": (PX4_MAIN_AUTO, PX4_AUTO_TAKEOFF),
    "AUTO.LOITER": (PX4_MAIN_AUTO, PX4_AUTO_LOITER), "AUTO.MISSION": (PX4_MAIN_AUTO, PX4_AUTO_MISSION),
    "AUTO.RTL": (PX4_MAIN_AUTO, PX4_AUTO_RTL), "AUTO.LAND": (PX4_MAIN_AUTO, PX4_AUTO_LAND),
    "AUTO.FOLLOW_TARGET": (PX4_MAIN_AUTO, PX4_AUTO_FOLLOW_TARGET),
    "AUTO.PRECLAND": (PX4_MAIN_AUTO, PX4_AUTO_PRECLAND), "ACRO": (PX4_MAIN_ACRO, 0),
    "OFFBOARD": (PX4_MAIN_OFFBOARD, 0), "STABILIZED": (PX4_MAIN_STABILIZED, 0),
}

ARDUSUB_BY_NUMBER: Final[dict[int, str]] = {v: k for k, v in ARDUSUB_MODES.items()}
PX4_BY_NUMBER: Final[dict[tuple[int, int], str]] = {v: k for k, v in PX4_MODES.items()}


class ModeEncoding(IntEnum):
    """How a HEARTBEAT spells ``custom_mode``; the values are Shoal's ``MAV_MODE_ENC`` parameter."""

    ARDUSUB = 0
    PX4 = 1


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's ``custom_mode`` of main mode ``main`` and sub-mode ``sub`` (each 0..255)."""
    if not (0 <= main <= 0xFF and 0 <= sub <= 0xFF):
        raise ValueError(f"a PX4 main mode and sub-mode are bytes, got {main}, {sub}")
    return main << 16 | sub << 24


def px4_main_sub(custom_mode: int) -> tuple[int, int]:
    """The (main mode, sub-mode) of a PX4 ``custom_mode`` (bits 16-23 and 24-31)."""
    return custom_mode >> 16 & 0xFF, custom_mode >> 24 & 0xFF


def is_px4_custom_mode(custom_mode: int) -> bool:
    """Whether ``custom_mode`` can only be PX4's: not 0, the low 16 bits (reserved in PX4's, the
    whole number in ArduSub's) clear -- so a main or sub-mode byte is set."""
    return custom_mode != 0 and not custom_mode & 0xFFFF


def custom_mode_of(encoding: ModeEncoding, name: str) -> int:
    """The ``custom_mode`` of mode ``name`` (a key of :data:`ARDUSUB_MODES` or :data:`PX4_MODES`)."""
    if encoding is ModeEncoding.PX4:
        return px4_custom_mode(*PX4_MODES[name])
    return ARDUSUB_MODES[name]


def mode_name_of(encoding: ModeEncoding, custom_mode: int) -> str | None:
    """The name of ``custom_mode`` in ``encoding``; None for a number that is no mode."""
    if encoding is ModeEncoding.PX4:
        if custom_mode & 0xFFFF:
            return None
        return PX4_BY_NUMBER.get(px4_main_sub(custom_mode))
    return ARDUSUB_BY_NUMBER.get(custom_mode)


def base_mode(*, armed: bool, manual_input: bool = False, stabilize: bool = False, guided: bool = False,
              auto: bool = False) -> int:
    """HEARTBEAT ``base_mode``: MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (the mode is in ``custom_mode``)
    and the flags given (SAFETY_ARMED, MANUAL_INPUT_ENABLED, STABILIZE_ENABLED, GUIDED_ENABLED,
    AUTO_ENABLED)."""
    flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    for on, flag in ((armed, mavlink.MAV_MODE_FLAG_SAFETY_ARMED),
                     (manual_input, mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED),
                     (stabilize, mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED),
                     (guided, mavlink.MAV_MODE_FLAG_GUIDED_ENABLED),
                     (auto, mavlink.MAV_MODE_FLAG_AUTO_ENABLED)):
        if on:
            flags |= flag
    return flags


def is_armed(base_mode: int) -> bool:
    """Whether a HEARTBEAT's ``base_mode`` says the vehicle is armed (MAV_MODE_FLAG_SAFETY_ARMED)."""
    return bool(base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


def custom_mode_enabled(base_mode: int) -> bool:
    """Whether a HEARTBEAT's mode is in its ``custom_mode`` (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)."""
    return bool(base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
