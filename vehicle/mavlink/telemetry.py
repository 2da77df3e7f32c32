"""Telemetry of one vehicle: which messages it streams, how often, and what they say.

:class:`Telemetry` is the vehicle's state of a control tick (its estimates and its sensors' own
readings, never the truth); :class:`TelemetryBuilder` turns it into MAVLink messages;
:class:`StreamSchedule` decides when each stream is due (message rates run on the wall clock; time
fields carry sim time).

Streams and their default rates (Hz; SET_MESSAGE_INTERVAL changes one, 0 = default, -1 = off;
REQUEST_DATA_STREAM changes a MAV_DATA_STREAM group, :data:`DATA_STREAMS`; the ``SR_*`` parameters
change a group's default). An interval shorter than 20000 us is accepted and flown at 50 Hz, the
fastest an ``SR_*`` parameter allows (an interval of 1 us streamed some 3000 messages a second, most of
a core); a NaN or infinite one is DENIED. HEARTBEAT cannot be switched off (a ground station takes a
silent vehicle for a lost one):

==================================================== ===== ==============
HEARTBEAT                                             1     fixed
GLOBAL_POSITION_INT, LOCAL_POSITION_NED               10    SR_POSITION
ATTITUDE                                              10    SR_ATTITUDE
VFR_HUD, NAV_CONTROLLER_OUTPUT, SCALED_PRESSURE,      2     SR_EXTRA
SCALED_PRESSURE2, DISTANCE_SENSOR
SYS_STATUS, BATTERY_STATUS, MISSION_CURRENT,          1     SR_STATUS
EXTENDED_SYS_STATE, GPS_RAW_INT, ESTIMATOR_STATUS
CURRENT_MODE                                          0.5   (and on every change)
HOME_POSITION                                         0.2   (and on request)
==================================================== ===== ==============

Position: before the estimator has a fix (a vehicle restarted mid-run, until its first USBL or
surface GPS fix) GLOBAL_POSITION_INT and LOCAL_POSITION_NED are not sent at all -- a ground station
keeps "no position" rather than a made-up one.

GPS_RAW_INT is the simulated GPS receiver's own last reading (``Telemetry.gps``), never the
estimate: 3-D fix with the receiver's position and its sigma while it reports (at the surface), fix
type NO_FIX under water (as ArduSub reports). SCALED_PRESSURE is the hull's internal barometer (one
atmosphere); SCALED_PRESSURE2 is the external depth sensor's own reading (``Telemetry.depth``) as
ArduSub sends it: absolute pressure in hPa of the water column at that depth.

SYS_STATUS sensor bits: IMU as 3D_GYRO and 3D_ACCEL, AHRS as AHRS, the depth sensor as
ABSOLUTE_PRESSURE, GPS as GPS, the DVL as OPTICAL_FLOW (the nearest common bit: a velocity over
ground sensor), the sonar as PROXIMITY; present and enabled when the scenario fits it (a rate above
0), healthy when that sensor's samples arrived in the last second (GPS: while at the surface).
GEOFENCE is healthy (there is no fence to breach) but neither present nor enabled. PREARM_CHECK is
present and enabled, healthy when the commander's arming checks pass. ``load`` is the vehicle
process's share of one core (per mille),
``drop_rate_comm`` the share of received frames the link dropped (centi-percent) and
``errors_comm`` their number.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pymap3d
from pymavlink.dialects.v20 import common as mavlink

from common.mavlink.modes import ModeEncoding
from common.scenario import Scenario
from vehicle.mavlink.link import LinkStats
from vehicle.mavlink.standard_modes import MSG_CURRENT_MODE, reported_custom
from vehicle.operator.battery import Battery
from vehicle.operator.commander import Commander, NavSnapshot
from vehicle.operator.modes import base_mode
from vehicle.operator.params import ParamTable

_S = mavlink
_GRAVITY = 9.81  # m/s^2
_RHO = 1026.0  # kg/m^3, sea water
_SURFACE_PRESSURE_HPA = 1013.25
_WATER_TEMPERATURE_CDEG = 1000  # 10 degC
_SENSOR_FRESH_S = 1.0  # s: a sensor whose samples are older than this is unhealthy
_THRUST_FULL_SCALE_N = 40.0  # N, surge thrust reported as 100 % throttle in VFR_HUD
_FASTEST_INTERVAL_US = 20_000  # 50 Hz, the SR_* parameters' maximum

_SENSOR_BITS = {
    "imu": _S.MAV_SYS_STATUS_SENSOR_3D_GYRO | _S.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
    "ahrs": _S.MAV_SYS_STATUS_AHRS,
    "depth": _S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE,
    "gps": _S.MAV_SYS_STATUS_SENSOR_GPS,
    "dvl": _S.MAV_SYS_STATUS_SENSOR_OPTICAL_FLOW,
    "sonar": _S.MAV_SYS_STATUS_SENSOR_PROXIMITY,
}
_BATTERY_BIT = _S.MAV_SYS_STATUS_SENSOR_BATTERY
_PREARM_BIT = _S.MAV_SYS_STATUS_PREARM_CHECK


#: Parameter group of each stream (None: a fixed rate) and its default rate, Hz.
STREAMS: dict[int, tuple[str | None, float]] = {
    _S.MAVLINK_MSG_ID_HEARTBEAT: (None, 1.0),
    _S.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: ("SR_POSITION", 10.0),
    _S.MAVLINK_MSG_ID_LOCAL_POSITION_NED: ("SR_POSITION", 10.0),
    _S.MAVLINK_MSG_ID_ATTITUDE: ("SR_ATTITUDE", 10.0),
    _S.MAVLINK_MSG_ID_VFR_HUD: ("SR_EXTRA", 2.0),
    _S.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT: ("SR_EXTRA", 2.0),
    _S.MAVLINK_MSG_ID_SCALED_PRESSURE: ("SR_EXTRA", 2.0),
    _S.MAVLINK_MSG_ID_SCALED_PRESSURE2: ("SR_EXTRA", 2.0),
    _S.MAVLINK_MSG_ID_DISTANCE_SENSOR: ("SR_EXTRA", 2.0),
    _S.MAVLINK_MSG_ID_SYS_STATUS: ("SR_STATUS", 1.0),
    _S.MAVLINK_MSG_ID_BATTERY_STATUS: ("SR_STATUS", 1.0),
    _S.MAVLINK_MSG_ID_MISSION_CURRENT: ("SR_STATUS", 1.0),
    _S.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: ("SR_STATUS", 1.0),
    _S.MAVLINK_MSG_ID_GPS_RAW_INT: ("SR_STATUS", 1.0),
    _S.MAVLINK_MSG_ID_ESTIMATOR_STATUS: ("SR_STATUS", 1.0),
    MSG_CURRENT_MODE: (None, 0.5),
    _S.MAVLINK_MSG_ID_HOME_POSITION: (None, 0.2),
}
#: Streams that cannot be switched off.
FIXED_ON = frozenset({_S.MAVLINK_MSG_ID_HEARTBEAT})
#: Streams with no content while the estimator has no fix (not sent then).
_NEED_FIX = frozenset({_S.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, _S.MAVLINK_MSG_ID_LOCAL_POSITION_NED})

#: The messages of each MAV_DATA_STREAM group (REQUEST_DATA_STREAM), grouped as ArduPilot does
#: (``GCS_Common.cpp``, ``STREAM_*``). RC_CHANNELS and RAW_CONTROLLER hold nothing here.
DATA_STREAMS: dict[int, frozenset[int]] = {
    _S.MAV_DATA_STREAM_RAW_SENSORS: frozenset({_S.MAVLINK_MSG_ID_SCALED_PRESSURE,
                                               _S.MAVLINK_MSG_ID_SCALED_PRESSURE2}),
    _S.MAV_DATA_STREAM_EXTENDED_STATUS: frozenset({
        _S.MAVLINK_MSG_ID_SYS_STATUS, _S.MAVLINK_MSG_ID_MISSION_CURRENT, _S.MAVLINK_MSG_ID_GPS_RAW_INT,
        _S.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT}),
    _S.MAV_DATA_STREAM_RC_CHANNELS: frozenset(),
    _S.MAV_DATA_STREAM_RAW_CONTROLLER: frozenset(),
    _S.MAV_DATA_STREAM_POSITION: frozenset({_S.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                                            _S.MAVLINK_MSG_ID_LOCAL_POSITION_NED}),
    _S.MAV_DATA_STREAM_EXTRA1: frozenset({_S.MAVLINK_MSG_ID_ATTITUDE}),
    _S.MAV_DATA_STREAM_EXTRA2: frozenset({_S.MAVLINK_MSG_ID_VFR_HUD}),
    _S.MAV_DATA_STREAM_EXTRA3: frozenset({
        _S.MAVLINK_MSG_ID_BATTERY_STATUS, _S.MAVLINK_MSG_ID_DISTANCE_SENSOR,
        _S.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, _S.MAVLINK_MSG_ID_ESTIMATOR_STATUS}),
}
DATA_STREAMS[_S.MAV_DATA_STREAM_ALL] = frozenset().union(*DATA_STREAMS.values())


@dataclass
class Telemetry:
    """The vehicle's state for telemetry, set once per control tick (estimates and the sensors' own
    readings, never truth)."""

    t: float = 0.0  # s sim time
    eta: Any = field(default_factory=lambda: np.zeros(5))  # (5,) [n, e, d, theta, psi]
    nu: Any = field(default_factory=lambda: np.zeros(5))  # (5,) [u, v, w, q, r]
    velocity_ned: Any = field(default_factory=lambda: np.zeros(3))  # (3,) m/s
    position_std: float = math.inf  # m
    has_fix: bool = False
    tau: Any = field(default_factory=lambda: np.zeros(5))  # (5,) commanded
    nearest_return: float | None = None  # m, nearest sonar return of the last scan
    target: Any = None  # (3,) NED m, the slot the autopilot steers for, or None
    waypoint: int = 0  # route waypoint of the autopilot
    sensors_seen: dict[str, float] = field(default_factory=dict)  # sensor -> sim time of its last sample
    sim_lost: bool = False
    gps: Any = None  # (4,) the GPS receiver's last row: t s, lat deg, lon deg, sigma m; None: none yet
    depth: Any = None  # (2,) the depth sensor's last row: t s, depth m; None: none yet
    estimator: Any = None  # the NavigationEstimator (its health()), or None before it runs
    load: float = 0.0  # the vehicle loop's share of one core, 0..1


class StreamSchedule:
    """When each stream of :data:`STREAMS` is due (wall clock, s).

    Parameters
    ----------
    params : ParamTable
        The ``SR_*`` group rates.
    """

    def __init__(self, params: ParamTable) -> None:
        self.params = params
        self._interval: dict[int, float] = {}  # msgid -> s, overrides (inf: off)
        self._due: dict[int, float] = dict.fromkeys(STREAMS, 0.0)
        self._next_due = 0.0  # the earliest of _due: no stream to look at before then

    def period(self, msgid: int) -> float | None:
        """s between two messages ``msgid`` (None: off)."""
        if msgid in self._interval:
            value = self._interval[msgid]
            return None if math.isinf(value) else value
        group, rate = STREAMS[msgid]
        if group is not None:
            rate = self.params.get(group)
        return 1.0 / rate if rate > 0 else None

    def interval_us(self, msgid: int) -> int:
        """MESSAGE_INTERVAL's ``interval_us`` of ``msgid``: -1 off, 0 not available, else us."""
        if msgid not in STREAMS:
            return 0
        period = self.period(msgid)
        return -1 if period is None else round(period * 1e6)

    def set_interval(self, msgid: int | None, interval_us: float) -> bool:
        """SET_MESSAGE_INTERVAL: whether taken (a stream we have, a finite interval, not switching
        off a stream that must stay on)."""
        if msgid not in STREAMS or not math.isfinite(interval_us):
            return False
        if interval_us == 0:
            self._interval.pop(msgid, None)
        elif interval_us < 0:
            if msgid in FIXED_ON:
                return False
            self._interval[msgid] = math.inf
        else:
            self._interval[msgid] = max(interval_us, _FASTEST_INTERVAL_US) * 1e-6
        self._due[msgid] = self._next_due = 0.0
        return True

    def data_stream(self, stream_id: int, rate_hz: int, start: bool) -> None:
        """REQUEST_DATA_STREAM: the messages of group ``stream_id`` at ``rate_hz`` (clamped to 50 Hz),
        or off when ``start`` is false or the rate 0 (as ArduPilot reads it); an unknown group does
        nothing (the message has no reply)."""
        for msgid in DATA_STREAMS.get(stream_id, ()):
            if start and rate_hz > 0:
                self.set_interval(msgid, 1e6 / rate_hz)
            else:
                self.set_interval(msgid, -1)

    def changed(self, msgid: int) -> None:
        """Send ``msgid`` at the next look (its content changed)."""
        self._due[msgid] = self._next_due = 0.0

    def due(self, now: float) -> tuple[list[int], float]:
        """The streams due at ``now``, and the s until the next one is."""
        if now < self._next_due:
            return [], self._next_due - now
        out = []
        nearest = math.inf
        for msgid, due_at in self._due.items():
            period = self.period(msgid)
            if period is None:
                continue
            if now >= due_at:
                out.append(msgid)
                # On schedule; after a stall, from now (no burst of the messages missed).
                self._due[msgid] = now + period if now - due_at > period else due_at + period
            nearest = min(nearest, self._due[msgid] - now)
        # A rate changed meanwhile (an SR_* parameter) takes effect at the next look, at most a
        # position period (0.1 s at the default rates) later.
        self._next_due = now + nearest
        return out, max(nearest, 0.0)


class TelemetryBuilder:
    """The MAVLink messages of a vehicle's :class:`Telemetry` and its operator state.

    Parameters
    ----------
    mav : pymavlink MAVLink
        The link's encoder.
    scenario, commander, params, battery
        The vehicle's.
    stats : LinkStats
        The link's counters (SYS_STATUS's communication figures).
    """

    def __init__(self, mav: Any, scenario: Scenario, commander: Commander, params: ParamTable,
                 battery: Battery, stats: LinkStats, sysid: int) -> None:
        self.mav = mav
        self.scenario = scenario
        self.commander = commander
        self.params = params
        self.battery = battery
        self.stats = stats
        self.sysid = sysid
        self.telemetry = Telemetry()
        w = scenario.world
        self._origin = (w.origin_lat, w.origin_lon)
        self._geodetic = _AnchoredGeodetic(w.origin_lat, w.origin_lon)
        self.builders: dict[int, Callable[[], Any]] = {
            _S.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat,
            _S.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.global_position,
            _S.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self.local_position,
            _S.MAVLINK_MSG_ID_ATTITUDE: self.attitude,
            _S.MAVLINK_MSG_ID_VFR_HUD: self.vfr_hud,
            _S.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT: self.nav_controller,
            _S.MAVLINK_MSG_ID_SCALED_PRESSURE: self.pressure,
            _S.MAVLINK_MSG_ID_SCALED_PRESSURE2: self.depth_pressure,
            _S.MAVLINK_MSG_ID_DISTANCE_SENSOR: self.distance,
            _S.MAVLINK_MSG_ID_SYS_STATUS: self.sys_status,
            _S.MAVLINK_MSG_ID_BATTERY_STATUS: self.battery_status,
            _S.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self.extended_state,
            _S.MAVLINK_MSG_ID_GPS_RAW_INT: self.gps_raw,
            _S.MAVLINK_MSG_ID_ESTIMATOR_STATUS: self.estimator_status,
            _S.MAVLINK_MSG_ID_HOME_POSITION: self.home,
        }

    def available(self, msgid: int) -> bool:
        """Whether message ``msgid`` has content now (the position streams need a fix)."""
        return msgid not in _NEED_FIX or self.telemetry.has_fix

    def time_ms(self) -> int:
        return int(self.telemetry.t * 1000.0) & 0xFFFFFFFF

    def _latlon(self) -> tuple[float, float]:
        eta = self.telemetry.eta
        return self._geodetic.latlon(float(eta[0]), float(eta[1]))

    def heartbeat(self) -> Any:
        c = self.commander
        if c.failsafes:
            status = mavlink.MAV_STATE_CRITICAL
        elif c.armed:
            status = mavlink.MAV_STATE_ACTIVE
        else:
            status = mavlink.MAV_STATE_STANDBY
        encoding = ModeEncoding(int(self.params.get("MAV_MODE_ENC")))
        return self.mav.heartbeat_encode(mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_GENERIC,
                                         base_mode(c.mode, c.armed), reported_custom(c, encoding), status)

    def global_position(self) -> Any:
        t = self.telemetry
        lat, lon = self._latlon()
        depth_mm = round(float(t.eta[2]) * 1000.0)
        v = t.velocity_ned
        hdg = round(math.degrees(float(t.eta[4])) * 100.0) % 36000
        return self.mav.global_position_int_encode(
            self.time_ms(), round(lat * 1e7), round(lon * 1e7), -depth_mm, -depth_mm,
            _cm(v[0]), _cm(v[1]), _cm(v[2]), hdg)

    def local_position(self) -> Any:
        t = self.telemetry
        e, v = t.eta, t.velocity_ned
        return self.mav.local_position_ned_encode(self.time_ms(), float(e[0]), float(e[1]), float(e[2]),
                                                  float(v[0]), float(v[1]), float(v[2]))

    def attitude(self) -> Any:
        e, nu = self.telemetry.eta, self.telemetry.nu
        return self.mav.attitude_encode(self.time_ms(), 0.0, float(e[3]), float(e[4]), 0.0, float(nu[3]),
                                        float(nu[4]))

    def vfr_hud(self) -> Any:
        t = self.telemetry
        ground = math.hypot(float(t.velocity_ned[0]), float(t.velocity_ned[1]))
        heading = round(math.degrees(float(t.eta[4]))) % 360
        throttle = int(min(100.0, 100.0 * abs(float(t.tau[0])) / _THRUST_FULL_SCALE_N))
        return self.mav.vfr_hud_encode(float(t.nu[0]), ground, heading, throttle, -float(t.eta[2]),
                                       -float(t.velocity_ned[2]))

    def nav_controller(self) -> Any:
        t = self.telemetry
        if t.target is None or not t.has_fix:
            return self.mav.nav_controller_output_encode(0.0, 0.0, 0, 0, 0, 0.0, 0.0, 0.0)
        d = np.asarray(t.target, dtype=float) - np.asarray(t.eta[:3], dtype=float)
        bearing = round(math.degrees(math.atan2(d[1], d[0]))) % 360
        dist = int(min(math.hypot(d[0], d[1]), 65535.0))
        return self.mav.nav_controller_output_encode(0.0, 0.0, bearing, bearing, dist, float(d[2]), 0.0, 0.0)

    def pressure(self) -> Any:
        """The internal barometer: the sealed hull at one atmosphere (ArduSub's SCALED_PRESSURE)."""
        return self.mav.scaled_pressure_encode(self.time_ms(), _SURFACE_PRESSURE_HPA, 0.0,
                                               _WATER_TEMPERATURE_CDEG)

    def depth_pressure(self) -> Any:
        """The external depth sensor's own reading as absolute pressure (ArduSub's SCALED_PRESSURE2);
        before its first sample, one atmosphere."""
        row = self.telemetry.depth
        depth = 0.0 if row is None else max(float(row[1]), 0.0)
        hpa = _SURFACE_PRESSURE_HPA + _RHO * _GRAVITY * depth / 100.0
        t_ms = self.time_ms() if row is None else int(float(row[0]) * 1000.0) & 0xFFFFFFFF
        return self.mav.scaled_pressure2_encode(t_ms, hpa, 0.0, _WATER_TEMPERATURE_CDEG)

    def distance(self) -> Any:
        sonar = self.scenario.sensors.sonar
        max_cm = int(sonar.max_range * 100.0)
        r = self.telemetry.nearest_return
        current = max_cm + 1 if r is None else int(r * 100.0)  # beyond max: no return
        return self.mav.distance_sensor_encode(self.time_ms(), 10, max_cm, min(current, 65535),
                                               mavlink.MAV_DISTANCE_SENSOR_ULTRASOUND, 0,
                                               mavlink.MAV_SENSOR_ROTATION_NONE, 255)

    def gps_raw(self) -> Any:
        """The GPS receiver's last reading: a 3-D fix while it reports, NO_FIX under water."""
        t = self.telemetry
        row = t.gps
        fresh = row is not None and t.t - float(row[0]) <= _SENSOR_FRESH_S and not t.sim_lost
        if not fresh:
            return self.mav.gps_raw_int_encode(int(t.t * 1e6), mavlink.GPS_FIX_TYPE_NO_FIX, 0, 0, 0,
                                               65535, 65535, 65535, 65535, 0)
        sigma_mm = min(round(float(row[3]) * 1000.0), 0xFFFFFFFF)
        cog = 65535
        ground = math.hypot(float(t.velocity_ned[0]), float(t.velocity_ned[1]))
        # eph (HDOP x 100) unknown: the receiver gives its accuracy in metres (h_acc, mm) instead.
        return self.mav.gps_raw_int_encode(int(float(row[0]) * 1e6), mavlink.GPS_FIX_TYPE_3D_FIX,
                                           round(float(row[1]) * 1e7), round(float(row[2]) * 1e7), 0,
                                           65535, 65535, _cm(ground), cog, 255, 0, sigma_mm, 0, 0, 0, 0)

    def estimator_status(self) -> Any:
        """ESTIMATOR_STATUS from the filter's own health (nothing known before it runs)."""
        estimator = self.telemetry.estimator
        if estimator is None or not self.telemetry.has_fix:
            return self.mav.estimator_status_encode(int(self.telemetry.t * 1e6), 0, 0.0, 0.0, 0.0, 0.0,
                                                    0.0, 0.0, 0.0, 0.0)
        h = estimator.health()
        return self.mav.estimator_status_encode(int(self.telemetry.t * 1e6), h.flags, h.vel_ratio,
                                                h.pos_horiz_ratio, h.pos_vert_ratio, 0.0, 0.0, 0.0,
                                                h.pos_horiz_accuracy, h.pos_vert_accuracy)

    def _sensor_health(self) -> int:
        t = self.telemetry
        healthy = 0
        for name, bits in _SENSOR_BITS.items():
            seen = t.sensors_seen.get(name)
            if seen is not None and t.t - seen <= _SENSOR_FRESH_S and not t.sim_lost:
                healthy |= bits
        if self.battery.remaining > 0.0:
            healthy |= _BATTERY_BIT
        if self.commander.prearm_failure(self.nav_ready()) is None:
            healthy |= _PREARM_BIT
        # No fence, so never breached: healthy, as ArduPilot reports a fence it does not have.
        # Without the bit MAVProxy announces "fence breach" on connecting.
        return healthy | _S.MAV_SYS_STATUS_GEOFENCE

    def nav_ready(self) -> NavSnapshot | None:
        """The commander's view of the estimate (a NavSnapshot, or None without a fix)."""
        t = self.telemetry
        if not t.has_fix:
            return None
        variance = 0.0
        if t.estimator is not None:  # ArduSub's variances: square roots of the test ratios
            h = t.estimator.health()
            variance = math.sqrt(min(h.vel_ratio, h.pos_horiz_ratio))
        return NavSnapshot(t.t, np.asarray(t.eta[:3]), np.asarray(t.velocity_ned), t.position_std, True,
                           variance)

    def _present(self) -> int:
        """The sensors the scenario fits (a rate above 0), the battery and the pre-arm check."""
        s = self.scenario.sensors
        rates = {"imu": min(s.imu_accel.rate, s.imu_gyro.rate), "ahrs": s.ahrs.rate, "depth": s.depth.rate,
                 "gps": s.gps.rate, "dvl": s.dvl.rate, "sonar": s.sonar.rate}
        present = _BATTERY_BIT | _PREARM_BIT
        for name, bits in _SENSOR_BITS.items():
            if rates[name] > 0.0:
                present |= bits
        return present

    def sys_status(self) -> Any:
        present = self._present()
        b, s = self.battery, self.stats
        received = s.messages_in + s.bad_frames
        drop = round(10_000 * s.bad_frames / received) if received else 0
        load = min(round(self.telemetry.load * 1000.0), 1000)
        return self.mav.sys_status_encode(present, present, self._sensor_health(), load,
                                          int(b.voltage * 1000.0), int(b.current * 100.0),
                                          round(b.remaining * 100.0), min(drop, 10_000),
                                          min(s.bad_frames, 65535), 0, 0, 0, 0)

    def battery_status(self) -> Any:
        b = self.battery
        cells = [int(b.voltage * 1000.0)] + [65535] * 9
        consumed_wh = b.capacity_wh - b.energy_wh
        return self.mav.battery_status_encode(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LION, 32767, cells,
            int(b.current * 100.0), int(consumed_wh / b.voltage * 1000.0), int(consumed_wh * 36.0),
            round(b.remaining * 100.0))

    def extended_state(self) -> Any:
        """Landed state as the vehicle knows it: on the surface (ON_GROUND: a ground station's
        "landed"), resting on the seafloor (ON_GROUND too), else in the water (IN_AIR)."""
        t = self.telemetry
        depth = float(t.eta[2]) if t.has_fix else 0.0
        floor = self.scenario.world.seafloor_depth
        at_rest = depth <= _SURFACE_BAND_M or depth >= floor - _SURFACE_BAND_M
        landed = mavlink.MAV_LANDED_STATE_ON_GROUND if at_rest else mavlink.MAV_LANDED_STATE_IN_AIR
        return self.mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)

    def home(self) -> Any:
        home = self.commander.launch
        lat, lon, _ = pymap3d.ned2geodetic(float(home[0]), float(home[1]), 0.0, *self._origin, 0.0)
        return self.mav.home_position_encode(round(float(lat) * 1e7), round(float(lon) * 1e7),
                                             round(-float(home[2]) * 1000.0), float(home[0]), float(home[1]),
                                             float(home[2]), [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)


_SURFACE_BAND_M = 0.5  # m: within this of the surface (or the seafloor) the vehicle is "landed"


def _cm(v: float) -> int:
    return round(float(v) * 100.0)


class _AnchoredGeodetic:
    """Latitude and longitude (deg) of a point (north, east) m of the scenario's tangent plane at the
    origin, at telemetry rate.

    pymap3d's exact conversion (``ned2geodetic``, WGS 84) costs about 0.3 ms a call, a third of a
    vehicle's telemetry. Here it is taken at an anchor, re-taken once the point is ``ANCHOR_M`` from
    it, and expanded to first order in between, with the Jacobian from two more exact conversions
    1 m north and east of the anchor. The second-order remainder is about ``d^2 / R`` for a
    displacement ``d`` and the Earth's radius ``R``: under 0.5 mm at 50 m, well below
    GLOBAL_POSITION_INT's resolution (1e-7 deg, 11 mm).
    """

    ANCHOR_M = 50.0

    def __init__(self, lat0: float, lon0: float) -> None:
        self._origin = (lat0, lon0)
        self._anchor = (math.inf, math.inf)
        self._at = (0.0, 0.0)
        self._jacobian = (0.0, 0.0, 0.0, 0.0)  # d(lat, lon) / d(north, east), deg/m, row by row

    def _exact(self, north: float, east: float) -> tuple[float, float]:
        lat, lon, _ = pymap3d.ned2geodetic(north, east, 0.0, *self._origin, 0.0)
        return float(lat), float(lon)

    def latlon(self, north: float, east: float) -> tuple[float, float]:
        dn, de = north - self._anchor[0], east - self._anchor[1]
        if not dn * dn + de * de <= self.ANCHOR_M**2:  # also the first call (inf) and NaN
            self._anchor = (north, east)
            self._at = self._exact(north, east)
            lat_n, lon_n = self._exact(north + 1.0, east)
            lat_e, lon_e = self._exact(north, east + 1.0)
            lat, lon = self._at
            self._jacobian = (lat_n - lat, lat_e - lat, lon_n - lon, lon_e - lon)
            return self._at
        j = self._jacobian
        return self._at[0] + j[0] * dn + j[1] * de, self._at[1] + j[2] * dn + j[3] * de
