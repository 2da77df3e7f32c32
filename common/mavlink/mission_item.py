"""One mission item as MAVLink carries it, its frames, and the exact int/float conversions.

:class:`MissionItem` is the fields of MISSION_ITEM_INT, shared by the vehicle's mission server and
the ground station (as MAVSDK's mission client and server plugins share one item type). Every
value is held as the wire holds it: ``seq``, ``frame``, ``command``, ``current``,
``autocontinue`` and ``mission_type`` in their unsigned ranges, x/y int32, parameters 1-4 and z
float32 (rounded when the item is made, so an item equals itself after an upload and a
download). NaN, a parameter the vehicle is to leave as it is, equals NaN.

Frames (MAV_FRAME, common.xml) and what x/y mean in them
--------------------------------------------------------
:data:`GLOBAL_FRAMES`
    x/y latitude/longitude: degrees in a float MISSION_ITEM or a file, degE7 in MISSION_ITEM_INT.
    GLOBAL (0) and GLOBAL_INT (5): z above mean sea level; GLOBAL_RELATIVE_ALT (3) and
    GLOBAL_RELATIVE_ALT_INT (6): z above home; GLOBAL_TERRAIN_ALT (10) and
    GLOBAL_TERRAIN_ALT_INT (11): z above the ground. The ``_INT`` twins are the same frames
    (common.xml deprecates them: "use the non-_INT frame with MISSION_ITEM_INT"); QGroundControl
    and MAVProxy still write either, so both are known here. Which a vehicle flies is its own choice.
:data:`LOCAL_FRAMES`
    x/y metres: as is in a float MISSION_ITEM or a file, metres x 1e4 in MISSION_ITEM_INT
    (MISSION_ITEM_INT's field description). LOCAL_NED (1), LOCAL_ENU (4), LOCAL_OFFSET_NED (7),
    BODY_NED (8), BODY_OFFSET_NED (9), LOCAL_FRD (20), LOCAL_FLU (21): every frame of metres a
    mission item may name.
:data:`MISSION_FRAME`
    MAV_FRAME_MISSION (2): the item has no position; x/y/z are parameters 5-7.

Conversions
-----------
x/y are scaled only for an item whose command has a position (``hasLocation`` in common.xml) in
a global or local frame; anything else (a DO_ command, whatever frame it names) carries parameters
5/6 as integers, unscaled. This is the rule of ArduPilot (``AP_Mission``'s MISSION_ITEM ->
MISSION_ITEM_INT conversion) and MAVProxy (``wp_to_mission_item_int``), so a DO_ command's
parameters reach either as written. A value becomes its integer by rounding to the nearest, half
away from zero (as MAVSDK's ``std::round``), exactly: ``0.49999999999999994`` gives 0, not 1.
The result must fit an int32, else :class:`MissionItemError` (MAV_MISSION_INVALID_PARAM5_X for x,
_PARAM6_Y for y). Back from the integer, degrees are ``x / 1e7`` and metres ``x / 1e4``.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any, Final

from pymavlink.dialects.v20 import common as mavlink

#: Frames whose x/y are latitude/longitude (degE7 in MISSION_ITEM_INT, degrees elsewhere).
GLOBAL_FRAMES: Final = frozenset({
    mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
})
#: The global frames whose z is above the terrain, not above sea level or home.
TERRAIN_FRAMES: Final = frozenset({mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                                   mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})
#: Frames whose x/y are metres (x 1e4 in MISSION_ITEM_INT).
LOCAL_FRAMES: Final = frozenset({
    mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_ENU, mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
    mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_OFFSET_NED, mavlink.MAV_FRAME_LOCAL_FRD,
    mavlink.MAV_FRAME_LOCAL_FLU,
})
#: The frame of an item without a position.
MISSION_FRAME: Final = mavlink.MAV_FRAME_MISSION

DEG_E7: Final = 1e7  #: MISSION_ITEM_INT's x/y per degree in a global frame
M_E4: Final = 1e4  #: MISSION_ITEM_INT's x/y per metre in a local frame
LAT_E7_MAX: Final = 900_000_000  #: 90 deg
LON_E7_MAX: Final = 1_800_000_000  #: 180 deg
INT32_MIN: Final = -(2**31)
INT32_MAX: Final = 2**31 - 1

_F32 = struct.Struct("<f")
#: MISSION_ITEM_INT's unsigned fields and their ranges.
_FIELD_RANGE: Final = {"seq": (0, 0xFFFF), "frame": (0, 0xFF), "command": (0, 0xFFFF), "current": (0, 0xFF),
                       "autocontinue": (0, 0xFF), "mission_type": (0, 0xFF)}
_INT_FIELDS: Final = ("seq", "frame", "command", "current", "autocontinue", "x", "y", "mission_type")
_FLOAT_FIELDS: Final = ("param1", "param2", "param3", "param4", "z")


class MissionItemError(ValueError):
    """A value no MISSION_ITEM_INT can carry; ``result`` is the MAV_MISSION_RESULT naming the field."""

    def __init__(self, result: int, message: str) -> None:
        super().__init__(message)
        self.result = result


def f32(value: float) -> float:
    """``value`` as the float32 a MAVLink float field carries (NaN and the infinities as they are).

    Raises
    ------
    ValueError
        For a finite value beyond the float32 range (it would pack as no number).
    """
    value = float(value)
    if not math.isfinite(value):
        return value
    try:
        return float(_F32.unpack(_F32.pack(value))[0])
    except OverflowError:
        raise ValueError(f"{value:g} is beyond a float32's range") from None


def round_half_away(value: float) -> int:
    """``value`` rounded to the nearest integer, halves away from zero (C's ``round``), exactly.

    ``math.floor(abs(v) + 0.5)`` is not exact: the sum rounds, so 0.49999999999999994 gave 1.
    ``abs(v) - floor(abs(v))`` is exact for every double, so the comparison with 0.5 is too.
    """
    magnitude = math.floor(abs(value))
    if abs(value) - magnitude >= 0.5:
        magnitude += 1
    return -magnitude if value < 0 else magnitude


def has_location(command: int) -> bool:
    """Whether MAV_CMD ``command`` carries a position in x/y/z (``hasLocation`` in common.xml)."""
    entry = mavlink.enums["MAV_CMD"].get(command)
    return bool(entry is not None and entry.has_location)


def xy_scale(frame: int, command: int) -> float | None:
    """MISSION_ITEM_INT's x/y per unit of a float x/y (1e7 per degree, 1e4 per metre), or None when
    x/y are parameters 5/6 carried as integers (no position, or a frame without coordinates)."""
    if not has_location(command):
        return None
    if frame in GLOBAL_FRAMES:
        return DEG_E7
    if frame in LOCAL_FRAMES:
        return M_E4
    return None


def xy_to_int(value: float, frame: int, command: int, result: int = mavlink.MAV_MISSION_INVALID_PARAM5_X,
              name: str = "x") -> int:
    """A float x or y (degrees, metres or a parameter) as MISSION_ITEM_INT's int32.

    Raises
    ------
    MissionItemError
        With ``result`` when the value is NaN, infinite or beyond int32 once scaled and rounded.
    """
    scale = xy_scale(frame, command)
    scaled = value * scale if scale is not None else value
    if not math.isfinite(scaled):
        raise MissionItemError(result, f"{name} = {value} does not fit MISSION_ITEM_INT's int32 {name}")
    n = round_half_away(scaled)
    if not INT32_MIN <= n <= INT32_MAX:
        raise MissionItemError(result, f"{name} = {value:g} does not fit MISSION_ITEM_INT's int32 {name} "
                                       f"({n})")
    return n


def xy_from_int(value: int, frame: int, command: int) -> float:
    """MISSION_ITEM_INT's x or y back in degrees, metres or as the parameter (the inverse of
    :func:`xy_to_int` up to its rounding)."""
    scale = xy_scale(frame, command)
    return value / scale if scale is not None else float(value)


@dataclass(frozen=True, eq=False)
class MissionItem:
    """One mission item: the fields of MISSION_ITEM_INT.

    Attributes
    ----------
    seq : int
        Index in the mission, from 0 (uint16).
    frame : int
        MAV_FRAME of x/y/z (see the module docstring).
    command : int
        MAV_CMD.
    current : int
        1 for the item to start from, else 0.
    autocontinue : int
        1 to go on to the next item when this one completes.
    param1, param2, param3, param4 : float
        Command parameters 1-4 (float32), in the units of the MAV_CMD definition.
    x, y : int
        Latitude/longitude in degE7 for a position in a global frame, metres x 1e4 in a local one,
        otherwise parameters 5/6 (int32).
    z : float
        Parameter 7: the altitude for a position, m (float32); up positive.
    mission_type : int
        MAV_MISSION_TYPE (0: the mission).

    Raises
    ------
    ValueError
        For a field outside what MISSION_ITEM_INT carries (an int out of range, a float beyond
        float32).
    """

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION

    def __post_init__(self) -> None:
        for name in _FLOAT_FIELDS:
            try:
                object.__setattr__(self, name, f32(getattr(self, name)))
            except ValueError as e:
                raise ValueError(f"{name}: {e}") from None
        for name in _INT_FIELDS:
            value = int(getattr(self, name))
            lo, hi = _FIELD_RANGE.get(name, (INT32_MIN, INT32_MAX))
            if not lo <= value <= hi:  # else struct.error when the message is packed
                raise ValueError(f"{name} {value} does not fit MISSION_ITEM_INT ({lo}..{hi})")
            object.__setattr__(self, name, value)

    def _key(self) -> tuple[Any, ...]:
        return tuple(getattr(self, f.name) for f in fields(self))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, MissionItem):
            return NotImplemented
        return all(a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b))
                   for a, b in zip(self._key(), other._key(), strict=True))

    def __hash__(self) -> int:
        return hash(tuple("nan" if isinstance(v, float) and math.isnan(v) else v for v in self._key()))

    # -- what x/y/z mean -----------------------------------------------------------------------------

    @property
    def has_location(self) -> bool:
        """Whether the command uses x/y/z as a position (see :func:`has_location`)."""
        return has_location(self.command)

    @property
    def is_global(self) -> bool:
        """Whether x/y are a latitude/longitude in degE7: a position in a global frame."""
        return self.frame in GLOBAL_FRAMES and self.has_location

    @property
    def lat(self) -> float:
        """x as the file writes it: degrees for a global position (see :func:`xy_from_int`)."""
        return xy_from_int(self.x, self.frame, self.command)

    @property
    def lon(self) -> float:
        """y as the file writes it: degrees for a global position."""
        return xy_from_int(self.y, self.frame, self.command)

    # -- the seven parameters of a float item or a file -------------------------------------------------

    @classmethod
    def from_degrees(cls, seq: int, frame: int, command: int, params: Sequence[float], *, current: int = 0,
                     autocontinue: int = 1, mission_type: int = 0) -> MissionItem:
        """An item from its seven parameters as a float MISSION_ITEM or a file holds them (5 and 6 in
        degrees or metres for a position). Raises MissionItemError (a ValueError) for an x/y no int32
        holds, ValueError for any other field out of range."""
        p = [float(v) for v in params]
        if len(p) != 7:
            raise ValueError(f"a mission item has 7 parameters, got {len(p)}")
        x = xy_to_int(p[4], frame, command, mavlink.MAV_MISSION_INVALID_PARAM5_X, "x")
        y = xy_to_int(p[5], frame, command, mavlink.MAV_MISSION_INVALID_PARAM6_Y, "y")
        return cls(seq, frame, command, current, autocontinue, p[0], p[1], p[2], p[3], x, y, p[6],
                   mission_type)

    def params7(self) -> list[float]:
        """The seven parameters as a float MISSION_ITEM or a file carries them (5 and 6 in degrees or
        metres for a position)."""
        return [self.param1, self.param2, self.param3, self.param4, self.lat, self.lon, self.z]

    # -- messages ---------------------------------------------------------------------------------------

    @classmethod
    def from_message(cls, msg: Any) -> MissionItem:
        """The item of a MISSION_ITEM_INT, or of a float MISSION_ITEM (x/y converted as the module
        docstring says).

        Raises
        ------
        MissionItemError
            For a float MISSION_ITEM whose x (INVALID_PARAM5_X) or y (INVALID_PARAM6_Y) is NaN,
            infinite or beyond int32 once scaled.
        TypeError
            For any other message.
        """
        kind = msg.get_type()
        if kind == "MISSION_ITEM_INT":
            x, y = int(msg.x), int(msg.y)
        elif kind == "MISSION_ITEM":
            x = xy_to_int(msg.x, msg.frame, msg.command, mavlink.MAV_MISSION_INVALID_PARAM5_X, "x")
            y = xy_to_int(msg.y, msg.frame, msg.command, mavlink.MAV_MISSION_INVALID_PARAM6_Y, "y")
        else:
            raise TypeError(f"not a mission item: {kind}")
        return cls(msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1, msg.param2,
                   msg.param3, msg.param4, x, y, msg.z, getattr(msg, "mission_type", 0))

    def to_message(self, target_system: int,
                   target_component: int) -> mavlink.MAVLink_mission_item_int_message:
        """This item as a MISSION_ITEM_INT addressed to ``target_system``/``target_component``."""
        return mavlink.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current,
            self.autocontinue, self.param1, self.param2, self.param3, self.param4, self.x, self.y,
            self.z, self.mission_type)

    def to_float_message(self, target_system: int,
                         target_component: int) -> mavlink.MAVLink_mission_item_message:
        """This item as a float MISSION_ITEM (x/y in degrees or metres for a position)."""
        return mavlink.MAVLink_mission_item_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current,
            self.autocontinue, self.param1, self.param2, self.param3, self.param4, self.lat, self.lon,
            self.z, self.mission_type)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields (NaN as None)."""
        return {f.name: (None if isinstance(v, float) and math.isnan(v) else v)
                for f, v in zip(fields(self), self._key(), strict=True)}
