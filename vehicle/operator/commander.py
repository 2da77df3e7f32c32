"""What a vehicle flies: arming, flight mode, the mission as a route, and the failsafes.

The commander turns ground-station commands (through :mod:`vehicle.mavlink.endpoint`), the
formation's shared mission and commands (over Zenoh, :mod:`vehicle.process.node`) and the vehicle's own
state (:class:`NavSnapshot`: the estimator, never the truth) into what the autopilot should do:
a :class:`~vehicle.guidance.autopilot.Route`, whether the formation flies together (consensus on), and
which thrust channels the mode uses. No I/O: it is driven by method calls and returns its
decisions; what the operator must hear is queued in :attr:`Commander.messages`.

Failsafes (each reported in a STATUSTEXT and, while active, in the HEARTBEAT's system status
MAV_STATE_CRITICAL):

* ground-station loss -- no heartbeat from a ground station for ``FS_GCS_TIMEOUT`` s of wall time
  while armed, after one was heard: ``FS_GCS_ENABLE`` as ArduSub reads it, 1 warns, 2 disarms,
  3 holds depth (DEPTH_HOLD, ArduSub's ALT_HOLD), 4 surfaces;
* simulator (sensor) loss -- the node's ``SIM_LOST`` state: zero thrust until it is back;
* low battery -- below ``BATT_LOW_PCT``: ``FS_BATT_ENABLE`` as ArduSub reads it, 1 warns,
  2 disarms, 3 surfaces;
* estimator divergence -- position 1-sigma above ``SH_EKF_SIGMA`` m, or (ArduSub's check) both the
  velocity and the horizontal position "variance" -- the square root of the filter's innovation test
  ratio, 1 at the gate -- at or above ``FS_EKF_THRESH`` (0 off) for 1 s of sim time: the vehicle
  surfaces (a GPS fix is what an AUV that no longer knows where it is needs).

A failsafe refuses arming while it is active; the mode it switched to stays when it clears.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum, IntEnum

import numpy as np
import pymap3d
from pymavlink.dialects.v20 import common as mavlink

from common.auv_model import FloatArray
from common.mavlink.mission_item import MissionItem
from common.scenario import Scenario
from vehicle.guidance.autopilot import Route
from vehicle.guidance.consensus import formation_offsets
from vehicle.operator.modes import FlightMode
from vehicle.operator.params import ParamTable

#: Mission commands a Shoal vehicle flies (MissionLimits.commands).
SUPPORTED_COMMANDS = frozenset({
    mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_TIME, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    mavlink.MAV_CMD_DO_CHANGE_SPEED,
})
RATED_DEPTH_M = 100.0  # m, the REMUS 100's rating

#: Thrust channels [X, Y, Z, M, N] each mode drives (the others are zero).
_THRUST_MASK = {
    FlightMode.MANUAL: (0.0, 0.0, 0.0, 0.0, 0.0),  # no pilot input in SITL: no thrust
    FlightMode.STABILIZE: (0.0, 0.0, 0.0, 1.0, 1.0),  # attitude only
    FlightMode.DEPTH_HOLD: (0.0, 0.0, 1.0, 1.0, 1.0),  # depth and attitude; drifts horizontally
}
_ALL = (1.0, 1.0, 1.0, 1.0, 1.0)


class Failsafe(Enum):
    GCS_LOSS = "ground-station link lost"
    SIM_LOST = "simulator lost"
    LOW_BATTERY = "battery low"
    ESTIMATOR = "estimator diverged"


class FailsafeAction(Enum):
    """What a failsafe does."""

    OFF = "off"
    WARN = "warn"
    DISARM = "disarm"
    DEPTH_HOLD = "depth hold"
    SURFACE = "surface"


#: ``FS_GCS_ENABLE`` and ``FS_BATT_ENABLE`` values, as ArduSub reads them.
GCS_ACTIONS = (FailsafeAction.OFF, FailsafeAction.WARN, FailsafeAction.DISARM, FailsafeAction.DEPTH_HOLD,
               FailsafeAction.SURFACE)
BATT_ACTIONS = (FailsafeAction.OFF, FailsafeAction.WARN, FailsafeAction.DISARM, FailsafeAction.SURFACE)
_EKF_SUSTAIN_S = 1.0  # s of sim time over FS_EKF_THRESH before the failsafe (ArduSub: 10 checks at 10 Hz)


class Severity(IntEnum):
    """STATUSTEXT severities used (MAV_SEVERITY)."""

    CRITICAL = mavlink.MAV_SEVERITY_CRITICAL
    WARNING = mavlink.MAV_SEVERITY_WARNING
    NOTICE = mavlink.MAV_SEVERITY_NOTICE
    INFO = mavlink.MAV_SEVERITY_INFO


@dataclass(frozen=True)
class NavSnapshot:
    """What the vehicle knows of itself at a tick (its estimate)."""

    t: float  # s sim time
    position: FloatArray  # (3,) NED m
    velocity: FloatArray  # (3,) NED m/s
    position_std: float  # m, largest 1-sigma of the position estimate
    has_fix: bool  # the estimator runs
    #: the smaller of ArduSub's velocity and horizontal position "variances" (sqrt of the filter's
    #: innovation test ratios), 0 when unknown
    ekf_variance: float = 0.0


@dataclass(frozen=True)
class Plan:
    """What the autopilot is to fly; ``version`` changes whenever the route does."""

    version: int
    route: Route
    waypoint: int
    formation: bool  # consensus on: the formation flies together
    thrust_mask: tuple[float, float, float, float, float]


@dataclass
class MissionRoute:
    """A mission's NAV items as a route, and the mission seq of each route waypoint."""

    route: Route
    nav_seq: list[int] = field(default_factory=list)


def mission_route(items: tuple[MissionItem, ...] | list[MissionItem], start: FloatArray,
                  scenario: Scenario, home: FloatArray) -> MissionRoute | None:
    """The route of the formation centre of ``items`` (None if they hold no waypoint).

    NAV_WAYPOINT: the point, ``param1`` hold time s, ``param2`` acceptance radius m (0: the
    scenario's); NAV_LOITER_TIME: the point, ``param1`` s; NAV_RETURN_TO_LAUNCH: ``home`` (the
    formation's launch centroid, NED m); DO_CHANGE_SPEED ``param2`` m/s (-1: no change) for the legs
    after it. Coordinates through the scenario's ``[world] origin``; ``z`` is negative below the
    surface.
    """
    w = scenario.world
    default_radius = scenario.mission.acceptance_radius
    speed = math.nan  # the controller's cruise speed (CTL_SPEED) until a DO_CHANGE_SPEED
    points, acceptance, hold, speeds, seqs = [], [], [], [], []
    for it in items:
        if it.command == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            if it.param2 > 0:
                speed = float(it.param2)
            continue
        if it.command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            point = np.array(home, dtype=float)
            radius, held = default_radius, 0.0
        elif it.command in (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_TIME):
            n, e, d = pymap3d.geodetic2ned(it.x * 1e-7, it.y * 1e-7, float(it.z), w.origin_lat,
                                           w.origin_lon, 0.0)
            point = np.array([float(n), float(e), float(d)])
            radius = float(it.param2) if it.command == mavlink.MAV_CMD_NAV_WAYPOINT and it.param2 > 0 \
                else default_radius
            held = max(float(it.param1), 0.0)
        else:
            continue
        points.append(point)
        acceptance.append(radius)
        hold.append(held)
        speeds.append(speed)
        seqs.append(it.seq)
    if not points:
        return None
    return MissionRoute(Route(np.asarray(start, dtype=float), np.array(points), np.array(acceptance),
                              np.array(hold), np.array(speeds)), seqs)


def scenario_mission(scenario: Scenario) -> list[MissionItem]:
    """The scenario's ``[mission]`` as MAVLink mission items (NAV_WAYPOINT, GLOBAL_INT), exactly as
    they would come back from a MAVLink round trip."""
    w = scenario.world
    items = []
    for seq, (n, e, d) in enumerate(scenario.mission.waypoints):
        lat, lon, alt = pymap3d.ned2geodetic(n, e, d, w.origin_lat, w.origin_lon, 0.0)
        items.append(MissionItem(
            seq=seq, frame=mavlink.MAV_FRAME_GLOBAL_INT, command=mavlink.MAV_CMD_NAV_WAYPOINT,
            current=int(seq == 0), autocontinue=1, param1=0.0, param2=0.0, param3=0.0, param4=float("nan"),
            # z as MAVLink carries it (float32): the same items uploaded again compare equal
            x=round(float(lat) * 1e7), y=round(float(lon) * 1e7), z=float(np.float32(alt))))
    return items


def _same_items(a: tuple[MissionItem, ...], b: tuple[MissionItem, ...]) -> bool:
    """Equal missions, ``current`` flags aside (NaN params compare equal)."""
    if len(a) != len(b):
        return False
    fields_a = [(i.seq, i.frame, i.command, i.autocontinue, i.x, i.y, i.z, i.mission_type) for i in a]
    fields_b = [(i.seq, i.frame, i.command, i.autocontinue, i.x, i.y, i.z, i.mission_type) for i in b]
    params_a = np.array([[i.param1, i.param2, i.param3, i.param4] for i in a], dtype=float)
    params_b = np.array([[i.param1, i.param2, i.param3, i.param4] for i in b], dtype=float)
    return fields_a == fields_b and bool(np.array_equal(params_a, params_b, equal_nan=True))


class Commander:
    """Arming, mode, mission and failsafes of vehicle ``vehicle_id`` of ``scenario``.

    Parameters
    ----------
    scenario : Scenario
    vehicle_id : int
        1-based.
    params : ParamTable
        The vehicle's parameters (failsafe settings, autostart).
    """

    def __init__(self, scenario: Scenario, vehicle_id: int, params: ParamTable) -> None:
        self.scenario = scenario
        self.row = vehicle_id - 1
        self.params = params
        self.armed = False
        self.mode = FlightMode.MANUAL
        self.failsafes: set[Failsafe] = set()
        self.messages: list[tuple[Severity, str]] = []
        starts = np.array([v.start for v in scenario.vehicles], dtype=float)
        self.launch = starts[self.row].copy()  # this vehicle's home, NED m
        self.formation_home = starts.mean(axis=0)  # the formation centre's, NED m
        self.mission: tuple[MissionItem, ...] = ()
        self._mission_route: MissionRoute | None = None
        self._route_version = 0
        self._plan: Plan | None = None
        self._guided: Route | None = None
        self._hold: Route | None = None
        self._gcs_seen_at: float | None = None
        self._started = False  # a mission start was commanded (or autostarted)
        self.returning = False  # GUIDED is the return to launch (RTL), not a go-to
        self._ekf_since: float | None = None  # sim time the EKF variances went over FS_EKF_THRESH
        # It boots with the scenario's mission, flown on its exact route.
        self.set_mission(scenario_mission(scenario), Route.from_scenario(scenario).start)

    # ---- mission -----------------------------------------------------------------------------------

    def set_mission(self, items: list[MissionItem] | tuple[MissionItem, ...], start: FloatArray) -> bool:
        """Fly ``items`` (validated already) as the formation's route from ``start`` (NED m); whether
        the route changed. The same items again change nothing: progress is kept, and the
        scenario's mission keeps its exact route (MAVLink's degE7 coordinates round to ~1 cm)."""
        items = tuple(items)
        if self._mission_route is not None and _same_items(items, self.mission):
            return False
        self.mission = items
        self._started = False
        if not self._mission_route and _same_items(items, tuple(scenario_mission(self.scenario))):
            route = Route.from_scenario(self.scenario)
            self._mission_route = MissionRoute(route, [it.seq for it in items])
        else:
            self._mission_route = mission_route(items, start, self.scenario, self.formation_home)
        if self.mode is FlightMode.AUTO:
            self._new_plan()
        return True

    @property
    def nav_seq(self) -> list[int]:
        """Mission seq of each route waypoint of the mission (empty without one)."""
        return [] if self._mission_route is None else self._mission_route.nav_seq

    def seq_of(self, waypoint: int) -> int:
        """The mission seq of route waypoint ``waypoint`` (0 without a mission)."""
        seqs = self.nav_seq
        return seqs[min(waypoint, len(seqs) - 1)] if seqs else 0

    def waypoint_of(self, seq: int) -> int:
        """The route waypoint that mission item ``seq`` is, or the next NAV item after it."""
        seqs = self.nav_seq
        return next((i for i, s in enumerate(seqs) if s >= seq), max(len(seqs) - 1, 0))

    # ---- commands ----------------------------------------------------------------------------------

    def arm(self, on: bool, nav: NavSnapshot | None) -> str | None:
        """Arm or disarm; None on success, else why not (arming is refused while the estimator has
        not converged or a failsafe is active; disarming is always allowed)."""
        if not on:
            if self.armed:
                self._say(Severity.INFO, "disarmed")
            self.armed = False
            return None
        why = self.prearm_failure(nav)
        if why is not None:
            return f"arming refused: {why}"
        if not self.armed:
            self._say(Severity.INFO, "armed")
        self.armed = True
        if self.params.get("MIS_AUTOSTART") and self._mission_route is not None:
            self.start_mission(None, nav)
        return None

    def prearm_failure(self, nav: NavSnapshot | None) -> str | None:
        """The first arming check that fails now (None: the vehicle may be armed): no failsafe
        active, a position estimate (a fix), and its sigma within half ``SH_EKF_SIGMA``."""
        if self.failsafes:
            return "failsafe active (" + ", ".join(f.value for f in self.failsafes) + ")"
        if nav is None or not nav.has_fix:
            return "no position estimate yet"
        limit = 0.5 * self.params.get("SH_EKF_SIGMA")
        if not math.isfinite(nav.position_std) or nav.position_std > limit:
            return f"estimator not converged (position sigma {nav.position_std:.1f} m > {limit:.1f})"
        return None

    def set_mode(self, mode: FlightMode, nav: NavSnapshot | None) -> str | None:
        """Switch to ``mode``; None on success, else why not."""
        if mode is FlightMode.AUTO and self._mission_route is None:
            return "AUTO refused: no mission loaded"
        if mode in (FlightMode.GUIDED,) and self._guided is None:
            # Guided with no target yet: hold here until one comes (ArduSub does the same).
            if nav is None:
                return "GUIDED refused: no position estimate yet"
            self._guided = self._hold_route(nav, self.scenario.mission.acceptance_radius)
        if mode in (FlightMode.POSHOLD, FlightMode.SURFACE, FlightMode.DEPTH_HOLD, FlightMode.STABILIZE,
                    FlightMode.MANUAL):
            if nav is None and mode is not FlightMode.MANUAL:
                return f"{mode.name} refused: no position estimate yet"
            if nav is not None:
                self._hold = self._hold_route(nav, self.scenario.mission.acceptance_radius,
                                              surface=mode is FlightMode.SURFACE)
        if mode is not self.mode:
            self._say(Severity.INFO, f"mode {mode.name}")
        self.mode = mode
        self.returning = False
        self._new_plan()
        return None

    def start_mission(self, first_seq: int | None, nav: NavSnapshot | None) -> str | None:
        """MISSION_START: AUTO from item ``first_seq`` (None: where the mission stands)."""
        why = self.set_mode(FlightMode.AUTO, nav)
        if why is not None:
            return why
        self._started = True
        if first_seq is not None:
            self._new_plan(self.waypoint_of(first_seq))
        return None

    @property
    def mission_started(self) -> bool:
        """Whether a mission start was commanded (or autostarted) since the mission was loaded."""
        return self._started

    def set_current(self, seq: int) -> None:
        """Fly the mission on from item ``seq`` (MISSION_SET_CURRENT, DO_SET_MISSION_CURRENT)."""
        if self.mode is FlightMode.AUTO:
            self._new_plan(self.waypoint_of(seq))

    def goto(self, north: float, east: float, down: float, nav: NavSnapshot | None,
             formation_centre: FloatArray | None = None) -> str | None:
        """GUIDED: the formation centre goes to ``(north, east, down)`` NED m."""
        if nav is None or not nav.has_fix:
            return "refused: no position estimate yet"
        start = formation_centre if formation_centre is not None else nav.position
        self._guided = Route(np.asarray(start, dtype=float), np.array([[north, east, down]]),
                             np.array([self.scenario.mission.acceptance_radius]), np.zeros(1),
                             np.array([math.nan]))
        self.mode = FlightMode.GUIDED
        self.returning = False
        self._say(Severity.INFO, f"going to N {north:.1f} E {east:.1f} D {down:.1f} m")
        self._new_plan()
        return None

    def return_to_launch(self, nav: NavSnapshot | None,
                         formation_centre: FloatArray | None = None) -> str | None:
        """The formation goes back to its launch point (GUIDED to the launch centroid)."""
        home = self.formation_home
        why = self.goto(float(home[0]), float(home[1]), float(home[2]), nav, formation_centre)
        self.returning = why is None
        return why

    def gcs_heartbeat(self, now: float) -> None:
        """A ground station's HEARTBEAT arrived at wall time ``now``."""
        self._gcs_seen_at = now
        if Failsafe.GCS_LOSS in self.failsafes:
            self.failsafes.discard(Failsafe.GCS_LOSS)
            self._say(Severity.NOTICE, "ground-station link back")

    # ---- failsafes ---------------------------------------------------------------------------------

    def check(self, now: float, nav: NavSnapshot | None, sim_lost: bool, battery_remaining: float) -> None:
        """Evaluate every failsafe at wall time ``now``."""
        self._toggle(Failsafe.SIM_LOST, sim_lost, FailsafeAction.WARN, nav)
        p = self.params
        gcs_lost = (self.armed and p.get("FS_GCS_ENABLE") > 0 and self._gcs_seen_at is not None
                    and now - self._gcs_seen_at > p.get("FS_GCS_TIMEOUT"))
        if gcs_lost:
            self._toggle(Failsafe.GCS_LOSS, True, GCS_ACTIONS[int(p.get("FS_GCS_ENABLE"))], nav)
        low = p.get("FS_BATT_ENABLE") > 0 and 100.0 * battery_remaining < p.get("BATT_LOW_PCT")
        if low:  # latched: a battery does not come back
            self._toggle(Failsafe.LOW_BATTERY, True, BATT_ACTIONS[int(p.get("FS_BATT_ENABLE"))], nav)
        if nav is not None and nav.has_fix:
            sigma = p.get("SH_EKF_SIGMA")
            if nav.position_std > sigma or self._ekf_over(nav):
                self._toggle(Failsafe.ESTIMATOR, True, FailsafeAction.SURFACE, nav)
            elif nav.position_std < 0.5 * sigma and self._ekf_since is None:
                self._toggle(Failsafe.ESTIMATOR, False, FailsafeAction.OFF, nav)

    def _ekf_over(self, nav: NavSnapshot) -> bool:
        """ArduSub's EKF check: both variances at or above ``FS_EKF_THRESH`` for 1 s of sim time."""
        thresh = self.params.get("FS_EKF_THRESH")
        if thresh <= 0.0 or nav.ekf_variance < thresh:
            self._ekf_since = None
            return False
        if self._ekf_since is None:
            self._ekf_since = nav.t
        return nav.t - self._ekf_since >= _EKF_SUSTAIN_S

    def _toggle(self, fs: Failsafe, on: bool, action: FailsafeAction, nav: NavSnapshot | None) -> None:
        if on and fs not in self.failsafes:
            self.failsafes.add(fs)
            what = {FailsafeAction.DISARM: ": disarming", FailsafeAction.DEPTH_HOLD: ": holding depth",
                    FailsafeAction.SURFACE: ": surfacing"}
            self._say(Severity.CRITICAL, f"failsafe: {fs.value}{what.get(action, '')}")
            if self.armed and action is FailsafeAction.DISARM:
                self.arm(False, nav)
            elif self.armed and nav is not None and action is FailsafeAction.DEPTH_HOLD:
                self.set_mode(FlightMode.DEPTH_HOLD, nav)
            elif self.armed and nav is not None and action is FailsafeAction.SURFACE:
                self.set_mode(FlightMode.SURFACE, nav)
        elif not on and fs in self.failsafes:
            self.failsafes.discard(fs)
            self._say(Severity.NOTICE, f"failsafe cleared: {fs.value}")

    # ---- what to fly -------------------------------------------------------------------------------

    def plan(self) -> Plan:
        if self._plan is None:
            self._new_plan()
        assert self._plan is not None
        return self._plan

    def _new_plan(self, waypoint: int = 0) -> None:
        self._route_version += 1
        mode = self.mode
        if mode is FlightMode.AUTO and self._mission_route is not None:
            route, formation = self._mission_route.route, True
        elif mode is FlightMode.GUIDED and self._guided is not None:
            route, formation = self._guided, True
        elif self._hold is not None:
            route, formation = self._hold, False
        else:  # nothing to hold yet (MANUAL at boot): the scenario's route, unused with no thrust
            route, formation = Route.from_scenario(self.scenario), False
        self._plan = Plan(self._route_version, route, waypoint, formation, _THRUST_MASK.get(mode, _ALL))

    def _hold_route(self, nav: NavSnapshot, radius: float, *, surface: bool = False) -> Route:
        """Hold this vehicle where it is (its own slot at the hold point is the point itself)."""
        point = np.array(nav.position, dtype=float)
        if surface:
            point[2] = 0.0
        # A route that starts at its only waypoint has course 0 (atan2(0, 0)), so its slots are those
        # of course 0: put the waypoint one slot away, and this vehicle's target is the point itself.
        f = self.scenario.formation
        slot = formation_offsets(self.scenario.n_vehicles, f.shape, f.spacing, 0.0)[self.row]
        waypoint = point - slot
        return Route(waypoint, waypoint[None, :], np.array([radius]), np.zeros(1),
                     np.array([math.nan]))

    def _say(self, severity: Severity, text: str) -> None:
        self.messages.append((severity, text))
