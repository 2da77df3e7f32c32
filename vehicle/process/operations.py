"""A vehicle as its operators see it: the MAVLink endpoint, the commander, the parameters and the
battery, and what they decide at each control tick.

:class:`Operations` is what the vehicle loop (:mod:`vehicle.process.node`) holds besides its estimator and
autopilot. The loop feeds it the datagrams of the MAVLink socket (:meth:`Operations.receive`), wakes
it for telemetry (:meth:`Operations.poll`) and asks it, every tick, what to fly
(:meth:`Operations.control`): the autopilot's route and formation flag follow the commander's
plan, thrust is zero unless the vehicle is armed and the simulator is there, and the mode picks
the thrust channels. Mission progress goes out as MISSION_ITEM_REACHED / MISSION_CURRENT (with its
``mission_state`` and ``mission_mode`` true to the commander).

What it reports is the vehicle's own knowledge: the estimate once the estimator has a fix (before
that, :meth:`Operations.without_fix`: no position, no arming), and the sensors' own last readings
(the GPS receiver's fix, the depth sensor's depth) for GPS_RAW_INT and SCALED_PRESSURE2.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from common.auv_model import FloatArray
from common.mavlink.mission_item import MissionItem
from common.scenario import Scenario
from common.wire import SensorBundle
from vehicle.guidance.autopilot import AutopilotOutput, FleetView, FormationAutopilot
from vehicle.mavlink.endpoint import MavlinkEndpoint, Telemetry
from vehicle.mavlink.link import Address, Inbox, MavlinkLink, MavlinkSettings, default_port
from vehicle.navigation.front_end import NavOutput
from vehicle.operator.battery import Battery
from vehicle.operator.commander import Commander, NavSnapshot, Severity
from vehicle.operator.modes import FlightMode
from vehicle.operator.params import SHAPES, ParamTable, capacity_wh, vehicle_params

MAVLINK_TAG = "mavlink"  # inbox tag of the MAVLink socket's datagrams


#: Which sensor record of a bundle feeds which SYS_STATUS health bit.
_SENSOR_RECORDS = {"imu": "imu", "ahrs": "ahrs", "depth": "depth", "gps": "gps", "dvl": "dvl"}


class Operations:
    """The operator-facing side of vehicle ``vehicle_id``.

    Parameters
    ----------
    scenario : Scenario
    vehicle_id : int
    settings : MavlinkSettings
    inbox : Inbox
        The vehicle loop's inbox: the MAVLink socket's datagrams go there, tagged :data:`MAVLINK_TAG`.
    params_path : Path, optional
        Where changed parameters are kept (a restarted vehicle reads them back).
    on_mission : callable, optional
        ``on_mission(items)``: a ground station uploaded a mission here; the vehicle shares it.
    on_formation_command : callable, optional
        ``on_formation_command(command, params)``: a command the formation obeys was accepted here.
    """

    def __init__(self, scenario: Scenario, vehicle_id: int, settings: MavlinkSettings,
                 inbox: Inbox, *, params_path: Path | None = None,
                 on_mission: Callable[[tuple[MissionItem, ...]], None] | None = None,
                 on_formation_command: Callable[[int, tuple[float, ...]], None] | None = None) -> None:
        self.scenario = scenario
        self.id = vehicle_id
        self.row = vehicle_id - 1
        self.params = ParamTable(vehicle_params(scenario), params_path)
        self.commander = Commander(scenario, vehicle_id, self.params)
        self.battery = Battery(capacity_wh(self.params.get("BATT_CAPACITY")), self.params.get("BATT_HOTEL_W"))
        for line in self.params.converted:  # an earlier version's parameters: say what changed
            self.commander.messages.append((Severity.NOTICE, f"parameter converted: {line}"))
        port = default_port(vehicle_id) if settings.port is None else settings.port
        self.link = MavlinkLink(vehicle_id, settings.host, port, targets=settings.targets, inbox=inbox,
                                tag=MAVLINK_TAG, signing_key=settings.signing_key, tlog_path=settings.tlog)
        self.endpoint = MavlinkEndpoint(self.link, scenario, self.commander, self.params, self.battery,
                                        signing_required=settings.signing_key is not None,
                                        on_mission=on_mission, on_formation_command=on_formation_command)
        self.params.on_change = self._param_changed
        self._dt = 1.0 / scenario.sim.control_rate
        self._plan_version = -1
        self._waypoint = 0
        self._sensors_seen: dict[str, float] = {}
        self._restarted = False  # the mission was (re)started since the last tick
        self._gps: Any = None  # the GPS receiver's last row (t, lat, lon, sigma)
        self._depth: Any = None  # the depth sensor's last row (t, depth)
        self._load = 0.0  # the process's share of a core over the last second or so
        self._cpu_mark = (time.monotonic(), time.process_time())

    @property
    def port(self) -> int:
        """The UDP port the MAVLink endpoint listens on."""
        return self.link.address[1]

    # ---- the loop ----------------------------------------------------------------------------------

    def receive(self, address: Address, data: bytes, now: float) -> None:
        """A datagram of the MAVLink socket."""
        for msg in self.link.parse(address, data):
            self.endpoint.handle(msg, address, now)

    def poll(self, now: float) -> float:
        """Telemetry and timers; s until something is due again."""
        return self.endpoint.poll(now)

    # ---- the tick ----------------------------------------------------------------------------------

    def flying(self, sim_lost: bool) -> bool:
        """Whether thrust may be applied: armed, and the simulator there."""
        return self.commander.armed and not sim_lost

    @property
    def in_formation(self) -> bool:
        """Whether this vehicle flies the formation now (armed, AUTO or GUIDED)."""
        c = self.commander
        return c.armed and c.mode in (FlightMode.AUTO, FlightMode.GUIDED) and c.plan().formation

    def control(self, bundle: SensorBundle, nav: NavOutput, position_std: float,
                autopilot: FormationAutopilot, fleet: FleetView,
                sim_lost: bool, estimator: Any = None) -> tuple[FloatArray, AutopilotOutput | None]:
        """This tick's thrust (5,) and the autopilot's output (None when it did not fly);
        ``estimator`` (a NavigationEstimator) reports its health in ESTIMATOR_STATUS."""
        plan = self.commander.plan()
        if plan.version != self._plan_version:
            waypoint = int(autopilot.wp[0]) if self._plan_version == _REAPPLY else plan.waypoint
            if self._plan_version != _REAPPLY and self.commander.mode is FlightMode.AUTO:
                self._waypoint = waypoint  # a mission (re)started here: its progress from here on
                self._restarted = True
            self._plan_version = plan.version
            autopilot.set_route(plan.route, waypoint)
            autopilot.formation = plan.formation
        out: AutopilotOutput | None = None
        tau = np.zeros(5)
        if self.flying(sim_lost):
            out = autopilot.step(nav.eta[None, :], nav.nu[None, :], nav.velocity_ned[None, :], fleet,
                                 [nav.reference_points])
            tau = out.tau[0]
            mask = plan.thrust_mask
            if mask != (1.0, 1.0, 1.0, 1.0, 1.0):
                tau = tau * np.asarray(mask)
            self._progress(int(out.waypoint[0]), bool(out.arrived[0]))
        self._mission_status()
        self.battery.drain(tau, nav.nu, self._dt)
        self._telemetry(bundle, nav, position_std, autopilot, tau, sim_lost, estimator)
        return tau, out

    def without_fix(self, bundle: SensorBundle, sim_lost: bool) -> None:
        """A tick before the estimator has a fix (a vehicle restarted mid-run, until its first USBL
        or surface GPS fix): no position to report, no arming; the sensors still report."""
        self._sensors(bundle)
        self.endpoint.update(Telemetry(t=bundle.t, has_fix=False, sensors_seen=self._sensors_seen,
                                       sim_lost=sim_lost, gps=self._gps, depth=self._depth,
                                       load=self._cpu_load()))

    def at_launch(self, position: FloatArray, heading: float, position_std: float) -> None:
        """Before the first sensor bundle: the vehicle knows its planned launch point (with the
        estimator's initial sigma), so it can report it and be armed before the run starts."""
        eta = np.array([*position, 0.0, heading], dtype=float)
        self.endpoint.update(Telemetry(t=0.0, eta=eta, position_std=position_std, has_fix=True))

    def reset_plan(self) -> None:
        """A new autopilot (the vehicle restarted its navigation): give it the plan and the
        parameters again, from the waypoint it was given."""
        self._plan_version = _REAPPLY
        self.law_changed = True

    def check(self, now: float, sim_lost: bool) -> None:
        """Failsafes at wall time ``now`` (also between ticks: a lost simulator sends none)."""
        self.commander.check(now, self.endpoint.nav_snapshot(), sim_lost, self.battery.remaining)

    def _mission_status(self) -> None:
        """MISSION_CURRENT's ``mission_state`` and ``mission_mode`` true to the commander: NOT_STARTED
        until a start, ACTIVE while AUTO flies it armed, PAUSED when it left AUTO (or was disarmed)
        after a start, COMPLETE once arrived until it is started again; mode 1 in AUTO, 2 (suspended)
        in any other."""
        c, missions = self.commander, self.endpoint.missions
        auto = c.mode is FlightMode.AUTO
        missions.mission_mode = _IN_MISSION_MODE if auto else _SUSPENDED
        if missions.mission_state == _COMPLETE and not (auto and self._restarted):
            return
        self._restarted = False
        if not c.mission_started:
            missions.mission_state = _NOT_STARTED
        elif auto and c.armed:
            missions.mission_state = _ACTIVE
        else:
            missions.mission_state = _PAUSED

    def _progress(self, waypoint: int, arrived: bool) -> None:
        """MISSION_ITEM_REACHED for the waypoints passed, MISSION_CURRENT for the new one."""
        if self.commander.mode is not FlightMode.AUTO or not self.commander.nav_seq:
            self._waypoint = waypoint
            return
        missions = self.endpoint.missions
        while self._waypoint < waypoint:
            missions.reached(self.commander.seq_of(self._waypoint))
            self._waypoint += 1
        self._waypoint = min(self._waypoint, waypoint)  # a new route, or the current item set back
        seq = self.commander.seq_of(waypoint)
        if missions.current != seq and seq < len(missions.items):
            missions.set_current(seq)
        if arrived and missions.mission_state != _COMPLETE:
            missions.mission_state = _COMPLETE
            missions.reached(seq)

    def _sensors(self, bundle: SensorBundle) -> None:
        """Which sensors reported, and the GPS receiver's and depth sensor's own last readings."""
        for name, record in _SENSOR_RECORDS.items():
            rows = getattr(bundle, record)
            if rows.shape[0]:
                self._sensors_seen[name] = float(rows[-1, 0])
        if bundle.sonar_t is not None:
            self._sensors_seen["sonar"] = float(bundle.sonar_t)
        if bundle.gps.shape[0]:
            self._gps = bundle.gps[-1].copy()
        if bundle.depth.shape[0]:
            self._depth = bundle.depth[-1].copy()

    def _cpu_load(self) -> float:
        """The vehicle process's share of one core (all its threads), over at least the last second."""
        wall, cpu = time.monotonic(), time.process_time()
        if wall - self._cpu_mark[0] >= 1.0:
            self._load = (cpu - self._cpu_mark[1]) / (wall - self._cpu_mark[0])
            self._cpu_mark = (wall, cpu)
        return self._load

    def _telemetry(self, bundle: SensorBundle, nav: NavOutput, position_std: float,
                   autopilot: FormationAutopilot, tau: FloatArray, sim_lost: bool, estimator: Any) -> None:
        self._sensors(bundle)
        nearest = None
        if bundle.sonar is not None and np.isfinite(bundle.sonar).any():
            nearest = float(np.nanmin(bundle.sonar))
        elif self.endpoint.telemetry.nearest_return is not None and bundle.sonar_t is None:
            nearest = self.endpoint.telemetry.nearest_return  # no scan this tick: keep the last one
        wp = int(autopilot.wp[0])
        target = autopilot.waypoints[wp] + autopilot.slots[wp, self.row]
        self.endpoint.update(Telemetry(
            t=bundle.t, eta=nav.eta, nu=nav.nu, velocity_ned=nav.velocity_ned, position_std=position_std,
            has_fix=True, tau=tau, nearest_return=nearest, target=target, waypoint=wp,
            sensors_seen=self._sensors_seen, sim_lost=sim_lost, gps=self._gps, depth=self._depth,
            estimator=estimator, load=self._cpu_load()))

    def snapshot(self) -> NavSnapshot | None:
        return self.endpoint.nav_snapshot()

    # ---- the formation -----------------------------------------------------------------------------

    def adopt_mission(self, items: tuple[MissionItem, ...], start: FloatArray) -> None:
        """The formation's mission, accepted on another vehicle (or re-sent): fly and serve it."""
        self.endpoint.missions.load(list(items))
        self.commander.set_mission(items, start)

    def formation_command(self, command: int, params: tuple[float, ...]) -> None:
        """A command the formation obeys, accepted on another vehicle."""
        why = self.endpoint.formation_command(command, params)
        if why:
            self.endpoint.statustext(4, f"formation command {command}: {why}")

    # ---- parameters with an effect -----------------------------------------------------------------

    def _param_changed(self, name: str, value: float) -> None:
        if name == "BATT_CAPACITY":
            fraction = self.battery.remaining
            self.battery.capacity_wh = capacity_wh(value)
            self.battery.energy_wh = fraction * self.battery.capacity_wh
        elif name == "BATT_HOTEL_W":
            self.battery.hotel_w = value
        elif name in _LAW_PARAMS or name in ("FORM_SHAPE", "FORM_SPACING"):
            self.law_changed = True

    law_changed = False  # a control-law or formation parameter changed: the vehicle rebuilds its law

    def retune(self, autopilot: FormationAutopilot) -> None:
        """Apply changed control-law and formation parameters to ``autopilot`` (live effect)."""
        if self.law_changed:
            self.law_changed = False
            autopilot.retune(self.scenario_with_params())

    def scenario_with_params(self) -> Scenario:
        """The vehicle's scenario with its control-law and formation parameters applied."""
        p = self.params
        sc = self.scenario
        c = replace(sc.controller, kappa=p.get("APF_KAPPA"), lam=p.get("APF_LAMBDA"),
                    gamma=p.get("APF_GAMMA"),
                    repulsion_k=p.get("APF_REP_K"), influence_radius=p.get("APF_INFL_RAD"),
                    k_o=p.get("APF_AUX_K"), k_p=p.get("CNS_KP"), k_v=p.get("CNS_KV"),
                    cruise_speed=p.get("CTL_SPEED"), max_speed=p.get("CTL_SPEED_MAX"),
                    separation_radius=p.get("CTL_SEP_RAD"))
        f = replace(sc.formation, shape=SHAPES[int(p.get("FORM_SHAPE"))], spacing=p.get("FORM_SPACING"))
        return replace(sc, controller=c, formation=f)

    def close(self) -> None:
        self.link.close()


_NOT_STARTED, _ACTIVE, _PAUSED, _COMPLETE = 2, 3, 4, 5  # MISSION_STATE
_IN_MISSION_MODE, _SUSPENDED = 1, 2  # MISSION_CURRENT.mission_mode
_REAPPLY = -2  # _plan_version: apply the current plan to a new autopilot, keeping its waypoint
_LAW_PARAMS = frozenset({"APF_KAPPA", "APF_LAMBDA", "APF_GAMMA", "APF_REP_K", "APF_INFL_RAD", "APF_AUX_K",
                         "CNS_KP", "CNS_KV", "CTL_SPEED", "CTL_SPEED_MAX", "CTL_SEP_RAD"})
