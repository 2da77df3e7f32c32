"""The MAVLink parameter microservice of one vehicle: PARAM_REQUEST_LIST, PARAM_REQUEST_READ, PARAM_SET.

Replies go where the spec says: the list and a read to the client that asked, the echo of a
PARAM_SET (its PARAM_VALUE, with the old value if the set was refused) to every client, so that
all ground stations see the change. A read of a name or index the vehicle does not have is not
answered (the spec: no PARAM_VALUE; the client times out). A refused write is answered with the old
value and a STATUSTEXT saying why (the operator typed it); a write of an unknown name only with the
STATUSTEXT.

Parameters travel as MAV_PARAM_TYPE_REAL32 on the wire, the integer ones too (their values are
small whole numbers, exact in a float; the table still refuses a fraction): the encoding of an
integer type in PARAM_VALUE's float is read differently by each client for a GENERIC autopilot --
MAVProxy C-casts (bytewise only for PX4), MAVSDK reads bytewise (C-cast only for ArduPilot) -- and
a REAL32 value reads the same to both. A PARAM_SET of an integer type is taken in either encoding
(a NaN or subnormal float is an integer packed bytewise: :mod:`common.mavlink.params`).

With signing required, an unsigned PARAM_SET is refused (the old value, and a STATUSTEXT).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from common.mavlink.params import decode_param_set, param_id
from vehicle.mavlink.link import Address, MavlinkLink, is_signed
from vehicle.operator.commander import Severity
from vehicle.operator.params import INT32, ParamTable


class ParameterService:
    """PARAM_* for one vehicle's :class:`~vehicle.operator.params.ParamTable` (module docstring)."""

    def __init__(self, link: MavlinkLink, params: ParamTable, say: Callable[[int, str], None], *,
                 signing_required: bool = False) -> None:
        self.link = link
        self.mav = link.mav
        self.params = params
        self.say = say
        self.signing_required = signing_required

    def _param_value(self, index: int, address: Address | None = None) -> None:
        spec = self.params.specs[index]
        # REAL32 for every parameter: see the module docstring (the clients disagree on integers).
        self.link.send(self.mav.param_value_encode(spec.name.encode(), self.params.values[index],
                                                   mavlink.MAV_PARAM_TYPE_REAL32, len(self.params), index),
                       address)

    def on_list(self, msg: Any, address: Address) -> None:
        for i in range(len(self.params)):
            self._param_value(i, address)

    def on_read(self, msg: Any, address: Address) -> None:
        name = param_id(msg.param_id)
        index = msg.param_index if msg.param_index >= 0 else self.params.index.get(name, -1)
        if 0 <= index < len(self.params):
            self._param_value(index, address)

    def on_set(self, msg: Any, address: Address) -> None:
        name = param_id(msg.param_id)
        index = self.params.index.get(name)
        if self.signing_required and not is_signed(msg):
            why: str | None = f"{name} not set: unsigned"
        else:
            value = decode_param_set(msg.param_value, msg.param_type)
            if index is not None and self.params.specs[index].kind == INT32 and math.isfinite(value):
                value = float(round(value)) if abs(value - round(value)) < 1e-6 else value
            why = self.params.set(name, value)
        if index is not None:
            self._param_value(index)  # to every client: the echo, with the old value if refused
        if why:
            self.say(Severity.WARNING, why)
