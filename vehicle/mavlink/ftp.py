"""MAVLink FTP (FILE_TRANSFER_PROTOCOL), which this vehicle does not serve: every request is
answered at once with a NAK, so a client falls back to the parameter and mission protocols without
waiting for its time-out (MAVProxy's parameter fetch first asks FTP for ``@PARAM/param.pck``).

A reply carries the request's session and opcode, ``seq`` one more than the request's, opcode
NAK (129) and one data byte, the error: FileNotFound (10) for an open or a listing (there are no
files), UnknownCommand (7) for anything else. AUTOPILOT_VERSION does not claim
MAV_PROTOCOL_CAPABILITY_FTP.
"""

from __future__ import annotations

import struct
from typing import Any

_HEADER = struct.Struct("<HBBBBBBI")  # seq, session, opcode, size, req_opcode, burst_complete, pad, offset
_NAK = 129
_ERR_UNKNOWN_COMMAND = 7
_ERR_FILE_NOT_FOUND = 10
_OPEN_OR_LIST = frozenset({3, 4, 14})  # ListDirectory, OpenFileRO, CalcFileCRC32: they name a file
_PAYLOAD = 251


def nak(msg: Any, mav: Any) -> Any | None:
    """The NAK answering FILE_TRANSFER_PROTOCOL ``msg`` (built with encoder ``mav``); None for a
    payload too short to be a request, or for a NAK or ACK (a reply is never answered)."""
    data = bytes(msg.payload)
    if len(data) < _HEADER.size:
        return None
    seq, session, opcode, _size, _req, _burst, _pad, _offset = _HEADER.unpack_from(data)
    if opcode >= 128:  # 128 ACK, 129 NAK
        return None
    error = _ERR_FILE_NOT_FOUND if opcode in _OPEN_OR_LIST else _ERR_UNKNOWN_COMMAND
    reply = _HEADER.pack((seq + 1) & 0xFFFF, session, _NAK, 1, opcode, 0, 0, 0) + bytes([error])
    payload = list(reply.ljust(_PAYLOAD, b"\0"))
    return mav.file_transfer_protocol_encode(0, msg.get_srcSystem(), msg.get_srcComponent(), payload)
