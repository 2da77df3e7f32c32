"""What a ground station knows of one vehicle: :class:`VehicleInfo`, kept from its telemetry.

:func:`fold` takes one received message into it (HEARTBEAT fields are set by the connection, which
decides which system is a vehicle). Units: degrees, metres (depth positive down), m/s, volts, %.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from common.mavlink.modes import is_armed
from gcs.errors import short_name
from gcs.modes import ModeStyle, mode_name

HEARTBEAT_PERIOD = 1.0  # s, a vehicle's HEARTBEAT and ours (MAVLink's 1 Hz)


@dataclass
class VehicleInfo:
    """What the ground station knows of one vehicle (a copy: :meth:`GroundStation.info`)."""

    sysid: int
    compid: int
    type: int
    autopilot: int
    endpoint: str
    base_mode: int = 0
    custom_mode: int = 0
    system_status: int = 0
    mode_style: ModeStyle = ModeStyle.ARDUSUB
    last_heard: float = 0.0  # time.monotonic() of its last message
    heartbeats: int = 0  # HEARTBEATs received from it
    lat: float | None = None  # deg
    lon: float | None = None  # deg
    depth: float | None = None  # m below the surface
    speed: float | None = None  # m/s over ground
    heading: float | None = None  # deg
    battery: int | None = None  # %
    voltage: float | None = None  # V
    mission_seq: int | None = None
    mission_count: int | None = None
    distance: float | None = None  # m, nearest obstacle return (DISTANCE_SENSOR); None: none in range
    distance_seen: bool = False  # a DISTANCE_SENSOR arrived at all
    capabilities: int | None = None  # AUTOPILOT_VERSION
    home: tuple[float, float, float] | None = None  # lat, lon, alt (HOME_POSITION)
    statustexts: deque[tuple[float, int, str]] = field(default_factory=lambda: deque(maxlen=20))
    seen: set[str] = field(default_factory=set)  # message types received

    @property
    def armed(self) -> bool:
        return is_armed(self.base_mode)

    @property
    def mode(self) -> str:
        return mode_name(self.mode_style, self.custom_mode, self.base_mode, self.type)

    @property
    def type_name(self) -> str:
        return short_name("MAV_TYPE", self.type, "MAV_TYPE_")

    @property
    def autopilot_name(self) -> str:
        return short_name("MAV_AUTOPILOT", self.autopilot, "MAV_AUTOPILOT_")

    @property
    def status_name(self) -> str:
        return short_name("MAV_STATE", self.system_status, "MAV_STATE_")

    @property
    def failsafe(self) -> bool:
        return self.system_status in (mavlink.MAV_STATE_CRITICAL, mavlink.MAV_STATE_EMERGENCY)

    def link_age(self, now: float | None = None) -> float:
        return (time.monotonic() if now is None else now) - self.last_heard

    def copy(self) -> VehicleInfo:
        return replace(self, statustexts=deque(self.statustexts, maxlen=20), seen=set(self.seen))


def fold(v: VehicleInfo, kind: str, msg: Any, now: float) -> None:
    """Fold one telemetry message into ``v``."""
    if kind == "GLOBAL_POSITION_INT":
        if msg.lat == 0 and msg.lon == 0:
            v.lat = v.lon = None
        else:
            v.lat, v.lon = msg.lat * 1e-7, msg.lon * 1e-7
        v.depth = -msg.relative_alt / 1000.0
        v.speed = math.hypot(msg.vx, msg.vy) / 100.0
        if msg.hdg != 65535:
            v.heading = msg.hdg / 100.0
    elif kind == "VFR_HUD":
        v.speed = float(msg.groundspeed)
        if "GLOBAL_POSITION_INT" not in v.seen:
            v.heading = float(msg.heading)
    elif kind == "SYS_STATUS":
        v.battery = None if msg.battery_remaining < 0 else int(msg.battery_remaining)
        v.voltage = None if msg.voltage_battery in (0, 65535) else msg.voltage_battery / 1000.0
    elif kind == "BATTERY_STATUS" and "SYS_STATUS" not in v.seen:
        v.battery = None if msg.battery_remaining < 0 else int(msg.battery_remaining)
    elif kind == "MISSION_CURRENT":
        v.mission_seq = int(msg.seq)
        total = getattr(msg, "total", 0)
        if total == 0xFFFF:
            v.mission_count, v.mission_seq = 0, None
        elif total:
            v.mission_count = int(total)
    elif kind == "DISTANCE_SENSOR":
        v.distance_seen = True
        current, lo, hi = msg.current_distance, msg.min_distance, msg.max_distance
        v.distance = current / 100.0 if lo <= current <= hi else None
    elif kind == "HOME_POSITION":
        v.home = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude / 1000.0)
    elif kind == "AUTOPILOT_VERSION":
        v.capabilities = int(msg.capabilities)
    elif kind == "STATUSTEXT":
        v.statustexts.append((now, int(msg.severity), str(msg.text)))
