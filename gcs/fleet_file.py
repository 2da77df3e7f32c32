"""The MAVLink endpoints of a running Shoal fleet, read from its ``fleet.json`` as plain JSON.

The manifest (written by ``shoal-fleet``; format in its docstring) lists ``vehicles`` with
``sysid`` and ``mavlink_port``: the UDP port on 127.0.0.1 of each vehicle's MAVLink endpoint.
A vehicle whose ``mavlink_port`` is null is reached on the default port, 14560 + sysid.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

FILE_NAME = "fleet.json"
PORT_BASE = 14560
HOST = "127.0.0.1"


class FleetFileError(ValueError):
    """A fleet directory without a readable manifest; ``str()`` is one line naming the file."""


@dataclass(frozen=True)
class FleetVehicle:
    sysid: int
    endpoint: str
    state: str | None
    port_known: bool


def read_fleet(directory: str | Path) -> list[FleetVehicle]:
    """The vehicles of the fleet running in ``directory`` (or of the manifest file itself)."""
    path = Path(directory)
    if path.is_dir() or not path.suffix:
        path = path / FILE_NAME
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise FleetFileError(f"{path}: no such file (is a fleet running there? 'shoal-fleet up' writes it)") \
            from None
    except OSError as e:
        raise FleetFileError(f"{path}: cannot read: {e.strerror}") from None
    except json.JSONDecodeError as e:
        raise FleetFileError(f"{path}: line {e.lineno}: not JSON: {e.msg}") from None
    vehicles = doc.get("vehicles") if isinstance(doc, dict) else None
    if not isinstance(vehicles, list):
        raise FleetFileError(f"{path}: vehicles: missing or not a list (not a fleet manifest)")
    out = []
    for i, v in enumerate(vehicles):
        sysid = v.get("sysid") if isinstance(v, dict) else None
        if not isinstance(sysid, int) or not 1 <= sysid <= 255:
            raise FleetFileError(f"{path}: vehicles[{i}].sysid: expected an integer in 1..255")
        port = v.get("mavlink_port")
        if port is not None and (not isinstance(port, int) or not 0 < port < 65536):
            raise FleetFileError(f"{path}: vehicles[{i}].mavlink_port: expected a UDP port or null")
        state = v.get("state")
        out.append(FleetVehicle(sysid, f"udpout:{HOST}:{port if port else PORT_BASE + sysid}",
                                state if isinstance(state, str) else None, port is not None))
    if not out:
        raise FleetFileError(f"{path}: the fleet has no vehicles")
    return out
