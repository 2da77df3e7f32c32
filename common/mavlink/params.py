"""How a parameter's value travels in the float ``param_value`` of PARAM_VALUE and PARAM_SET.

The field is a float32 whatever the parameter's MAV_PARAM_TYPE; an integer type is put in it one
of two ways (MAVLink parameter protocol, "Parameter Encoding"; AUTOPILOT_VERSION says which):

* **C-cast** (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST; ArduPilot): the integer converted to
  the nearest float (``(float)value``): 3 travels as 3.0.
* **Bytewise** (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE; PX4): the integer's little-endian
  bytes in the float's first bytes, the rest zero (``mavlink_param_union_t``): INT32 3 travels as
  the bits 0x00000003, the float 4.2e-45; INT8 -1 as 0x000000FF.

REAL32 is the float itself in both. The 64-bit types do not fit the field and are not encoded.

A vehicle that takes either in a PARAM_SET (:func:`decode_param_set`) tells them apart by the
float: a C-cast integer is a whole number, never NaN and never subnormal; a bytewise one is NaN
(a negative INT32) or subnormal (below 0x00800000) for every value a small integer parameter has.

A Python float cannot hold a signalling NaN: pymavlink's unpacking quiets it (sets bit 22), so the
bytewise integers whose bits are one -- INT32/UINT32 values with bits 0x7F800001-0x7FBFFFFF or
0xFF800001-0xFFBFFFFF, far beyond any Shoal parameter -- arrive changed in any Python client.

``param_id`` is 16 bytes, NUL-padded, without a terminating NUL at 16 characters
(:func:`param_id`).
"""

from __future__ import annotations

import math
import struct
from typing import Any, Final

from pymavlink.dialects.v20 import common as mavlink

from common.mavlink.mission_item import f32

PARAM_ID_LEN: Final = 16  #: bytes of ``param_id``
#: struct formats of the integer MAV_PARAM_TYPEs a float carries.
INT_FORMATS: Final[dict[int, str]] = {
    mavlink.MAV_PARAM_TYPE_UINT8: "<B", mavlink.MAV_PARAM_TYPE_INT8: "<b",
    mavlink.MAV_PARAM_TYPE_UINT16: "<H", mavlink.MAV_PARAM_TYPE_INT16: "<h",
    mavlink.MAV_PARAM_TYPE_UINT32: "<I", mavlink.MAV_PARAM_TYPE_INT32: "<i",
}
_FLOAT: Final = struct.Struct("<f")
_FLT_MIN: Final = 1.1754943508222875e-38  # smallest normal float32


def is_integer_type(param_type: int) -> bool:
    """Whether MAV_PARAM_TYPE ``param_type`` is one of the integer types a float carries."""
    return param_type in INT_FORMATS


def _int_range(param_type: int) -> tuple[int, int]:
    fmt = INT_FORMATS[param_type]
    bits = 8 * struct.calcsize(fmt)
    return (0, 2**bits - 1) if fmt[1].isupper() else (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1)


def encode_param(value: float, param_type: int, bytewise: bool) -> float:
    """The float ``param_value`` that carries ``value`` of MAV_PARAM_TYPE ``param_type``.

    Raises
    ------
    ValueError
        For an integer type: a value that is not a whole number in the type's range; for REAL32 and
        the rest: a finite value beyond float32.
    """
    fmt = INT_FORMATS.get(param_type)
    if fmt is None:
        return f32(value)
    lo, hi = _int_range(param_type)
    if not (math.isfinite(value) and value == int(value) and lo <= value <= hi):
        raise ValueError(f"{value:g} is not a whole number in [{lo}, {hi}]")
    if not bytewise:
        return f32(float(int(value)))
    packed = struct.pack(fmt, int(value)).ljust(4, b"\x00")
    return float(_FLOAT.unpack(packed)[0])


def decode_param(raw: float, param_type: int, bytewise: bool) -> float:
    """The value a ``param_value`` float of MAV_PARAM_TYPE ``param_type`` carries."""
    fmt = INT_FORMATS.get(param_type)
    if fmt is None or not bytewise:
        return float(raw)
    return float(struct.unpack(fmt, _FLOAT.pack(raw)[:struct.calcsize(fmt)])[0])


def decode_param_set(raw: float, param_type: int) -> float:
    """The value of a PARAM_SET from a client of either encoding: C-cast as a rule; an integer type
    whose float is NaN or subnormal (never a C-cast whole number) was packed bytewise and is
    unpacked (see the module docstring)."""
    value = float(raw)
    if param_type not in INT_FORMATS or not (math.isnan(value) or 0.0 < abs(value) < _FLT_MIN):
        return value
    return decode_param(value, param_type, bytewise=True)


def param_id(raw: Any) -> str:
    """A ``param_id`` (pymavlink gives str or bytes, NUL-padded) as the name: up to the first NUL,
    exactly (no other character is dropped)."""
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0]
