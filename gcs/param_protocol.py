"""The parameter protocol of one vehicle, the client side (MAVLink developer guide, "Parameter Protocol").

List
    PARAM_REQUEST_LIST -> PARAM_VALUE x count; indices still missing after ``timeout`` s are asked
    for with PARAM_REQUEST_READ (64 at a time), ``retries`` times without progress.
Read
    PARAM_REQUEST_READ(name) -> PARAM_VALUE(name); a vehicle's STATUSTEXT naming the parameter
    ends the wait early (it has none).
Write
    PARAM_SET -> PARAM_VALUE: the value the vehicle keeps; another one raises
    :class:`~gcs.errors.ParamError` with the vehicle's STATUSTEXT.

Integer values travel in the float as the vehicle says in AUTOPILOT_VERSION (PARAM_ENCODE_C_CAST or
_BYTEWISE), else bytewise for PX4-style vehicles and C-cast for the rest; the encodings are
:mod:`common.mavlink.params`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from common.mavlink.mission_item import f32
from common.mavlink.params import PARAM_ID_LEN, decode_param, encode_param, is_integer_type, param_id
from gcs.channel import Build, Channel, Match
from gcs.errors import NoReply, ParamError, short_name
from gcs.modes import ModeStyle
from gcs.retry import Done, Progress, RetriesExhausted, Step, exchange, explanation

Progressed = Callable[[int, int], None]  # progress(done, total)

PARAM_TIMEOUT = 1.0  # s without a PARAM_VALUE before asking again
PARAM_RETRIES = 3
VERSION_TIMEOUT = 0.5  # s to wait for an AUTOPILOT_VERSION asked for
_READ_BATCH = 64  # missing indices asked for at once


class Params:
    """The parameters of the vehicle behind ``channel``.

    Attributes
    ----------
    timeout : float
        s without a PARAM_VALUE before asking again.
    retries : int
        Requests without progress before giving up.
    types : dict of str to int
        The MAV_PARAM_TYPE of every parameter heard, by name.
    """

    def __init__(self, channel: Channel) -> None:
        self.channel = channel
        self.timeout = PARAM_TIMEOUT
        self.retries = PARAM_RETRIES
        self.types: dict[str, int] = {}

    def bytewise(self) -> bool:
        """Whether integer parameters travel bytewise (see the module docstring)."""
        ch = self.channel
        info = ch.info
        if info.capabilities is None:
            with ch.subscribe(lambda m: m.get_type() == "AUTOPILOT_VERSION"
                              and m.get_srcSystem() == ch.sysid) as inbox:
                ch.request_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, info.compid)
                inbox.get(VERSION_TIMEOUT)
            info = ch.info
        caps = info.capabilities or 0
        if caps & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE:
            return True
        if caps & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST:
            return False
        return info.mode_style is ModeStyle.PX4

    def _match(self, name: str | None = None) -> Match:
        ch = self.channel

        def match(msg: Any) -> bool:
            return (msg.get_srcSystem() == ch.sysid and msg.get_type() == "PARAM_VALUE"
                    and (name is None or param_id(msg.param_id) == name))
        return ch.statustext_or(match)

    def all(self, progress: Progressed | None = None) -> dict[str, float]:
        """Every parameter, by name (see the module docstring); raises NoReply."""
        ch = self.channel
        sysid, compid = ch.sysid, ch.compid
        bytewise = self.bytewise()
        got: dict[int, tuple[str, float]] = {}
        count: list[int | None] = [None]

        def request_list(mav: Any) -> None:
            mav.param_request_list_send(sysid, compid)

        def read_index(index: int) -> Build:
            return lambda mav: mav.param_request_read_send(sysid, compid, b"", index)

        def send(attempt: int) -> None:
            total = count[0]
            if attempt == 0 or total is None:
                ch.send(request_list)
                return
            for index in [i for i in range(total) if i not in got][:_READ_BATCH]:
                ch.send(read_index(index))

        def reply(msg: Any) -> Step:
            name = param_id(msg.param_id)
            self.types[name] = msg.param_type
            if msg.param_index >= msg.param_count:
                return None
            count[0] = total = msg.param_count
            new = msg.param_index not in got
            got[msg.param_index] = (name, decode_param(msg.param_value, msg.param_type, bytewise))
            if progress is not None:
                progress(len(got), total)
            if len(got) >= total:
                return Done()
            return Progress() if new else None

        with ch.subscribe(self._match()) as inbox:
            try:
                exchange(inbox, send, reply, timeout=self.timeout, retries=self.retries, texts=[])
            except RetriesExhausted as e:
                have = f"{len(got)} of {count[0]}" if count[0] is not None else "none"
                raise NoReply([sysid], f"parameter list incomplete ({have}) after {e.tries} "
                                       "requests") from None
        return {name: value for name, value in sorted(got.values())}

    def get(self, name: str) -> float:
        """One parameter (PARAM_REQUEST_READ by name); raises ParamError for one the vehicle lacks."""
        if not name or len(name) > PARAM_ID_LEN:
            raise ParamError(f"{name!r} is not a parameter name (1 to {PARAM_ID_LEN} characters)")
        ch = self.channel
        sysid, compid = ch.sysid, ch.compid
        bytewise = self.bytewise()
        texts: list[str] = []

        def send(attempt: int) -> None:
            if attempt:
                self._refused(name, texts)
            ch.send(lambda mav: mav.param_request_read_send(sysid, compid, name.encode(), -1))

        def reply(msg: Any) -> Step:
            self.types[name] = msg.param_type
            return Done(decode_param(msg.param_value, msg.param_type, bytewise))

        with ch.subscribe(self._match(name)) as inbox:
            try:
                value: float = exchange(inbox, send, reply, timeout=self.timeout, retries=self.retries,
                                        texts=texts)
            except RetriesExhausted as e:
                self._refused(name, texts)
                raise ParamError(f"vehicle {sysid} did not report parameter {name} after {e.tries} "
                                 "requests: no such parameter?") from None
        return value

    def _refused(self, name: str, texts: list[str]) -> None:
        """Raise ParamError if a STATUSTEXT of the exchange names parameter ``name`` (the vehicle has
        none): in the vehicle's words only when they say more than that."""
        said = next((t for t in texts if name in t), None)
        if said is None:
            return
        same = f"no parameter {name}".lower() in said.lower()
        raise ParamError(f"vehicle {self.channel.sysid} has no parameter {name}"
                         + ("" if same else f" ({said})"))

    def set(self, name: str, value: float) -> float:
        """Set a parameter; returns the value the vehicle reports. Raises ParamError when it keeps
        another value (with its STATUSTEXT) or the value cannot be sent, NoReply when it does not
        answer."""
        if not math.isfinite(value):
            raise ParamError(f"{name}: {value} is not a finite number")
        ptype = self.types.get(name)
        if ptype is None:
            self.get(name)
            ptype = self.types[name]
        if is_integer_type(ptype) and value != int(value):
            kind = short_name("MAV_PARAM_TYPE", ptype, "MAV_PARAM_TYPE_")
            raise ParamError(f"{name} is an integer parameter ({kind}): {value:g} is not an integer")
        bytewise = self.bytewise()
        try:
            wire = encode_param(value, ptype, bytewise)
        except ValueError as e:
            kind = short_name("MAV_PARAM_TYPE", ptype, "MAV_PARAM_TYPE_")
            raise ParamError(f"{name} ({kind}): {e}") from None
        want = decode_param(wire, ptype, bytewise)
        ch = self.channel
        sysid, compid = ch.sysid, ch.compid
        texts: list[str] = []
        with ch.subscribe(self._match(name)) as inbox:
            def reply(msg: Any) -> Step:
                got = decode_param(msg.param_value, msg.param_type, bytewise)
                if got == want or f32(got) == f32(want):
                    return Done(got)
                said = explanation(inbox, texts)
                raise ParamError(f"vehicle {sysid} kept {name} = {got:g}, refusing {value:g}"
                                 + (f" ({said})" if said else ""))

            def send(_attempt: int) -> None:
                ch.send(lambda mav: mav.param_set_send(sysid, compid, name.encode(), wire, ptype))

            try:
                result: float = exchange(inbox, send, reply, timeout=self.timeout, retries=self.retries,
                                         texts=texts)
            except RetriesExhausted as e:
                raise NoReply([sysid], f"no PARAM_VALUE for {name} after {e.tries} PARAM_SETs") from None
        return result
