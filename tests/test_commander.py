"""The commander: arming checks, modes, the mission as a route, and every failsafe."""

from __future__ import annotations

import queue
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from common.auv_model import VehicleParams
from common.mavlink.mission_item import MissionItem
from common.scenario import FormationShape, load_scenario
from common.wire import SensorBundle
from tests.waiting import wait_for
from vehicle.guidance.autopilot import AutopilotOutput, FleetView, FormationAutopilot, Route, formation_slots
from vehicle.guidance.route_state import RouteEvent, RouteEventKind, RouteState, RouteStatus
from vehicle.mavlink.link import MavlinkSettings
from vehicle.navigation.front_end import NavOutput
from vehicle.operator.commander import (
    Commander,
    Failsafe,
    NavSnapshot,
    Severity,
    mission_route,
    scenario_mission,
)
from vehicle.operator.modes import FlightMode
from vehicle.operator.params import ParamTable, vehicle_params
from vehicle.process.operations import Operations

SC = load_scenario("paper")


def commander(**params: float) -> Commander:
    table = ParamTable(vehicle_params(SC))
    for name, value in params.items():
        assert table.set(name, value) is None
    return Commander(SC, 2, table)


def nav(std: float = 0.5, position: tuple[float, float, float] = (35.0, 50.0, 5.0)) -> NavSnapshot:
    return NavSnapshot(10.0, np.array(position), np.zeros(3), std, True)


def texts(c: Commander) -> list[str]:
    return [t for _, t in c.messages]


def test_boots_disarmed_in_manual_with_the_scenarios_exact_route() -> None:
    c = commander()
    assert not c.armed and c.mode is FlightMode.MANUAL and c.plan().thrust_mask == (0.0,) * 5
    assert c.arm(True, nav()) is None and c.set_mode(FlightMode.AUTO, nav()) is None
    plan = c.plan()
    exact = Route.from_scenario(SC)
    np.testing.assert_array_equal(plan.route.waypoints, exact.waypoints)
    np.testing.assert_array_equal(plan.route.start, exact.start)
    assert plan.formation and plan.thrust_mask == (1.0,) * 5
    # Uploading the same items again changes nothing (the route stays exact, progress is kept).
    assert not c.set_mission(scenario_mission(SC), np.zeros(3))
    assert c.plan().version == plan.version


@pytest.mark.parametrize("snapshot, why", [
    (None, "no position estimate"),
    (NavSnapshot(1.0, np.zeros(3), np.zeros(3), 0.0, False), "no position estimate"),
    (nav(std=8.0), "estimator not converged"),
    (nav(std=float("nan")), "estimator not converged"),
])
def test_arming_is_refused_without_a_converged_estimate(snapshot: NavSnapshot | None, why: str) -> None:
    c = commander()
    reason = c.arm(True, snapshot)
    assert reason is not None and why in reason and not c.armed


def test_arming_is_refused_during_a_failsafe_and_disarming_always_works() -> None:
    c = commander()
    c.check(0.0, nav(), sim_lost=True, battery_remaining=1.0)
    reason = c.arm(True, nav())
    assert reason is not None and "simulator lost" in reason
    c.check(1.0, nav(), sim_lost=False, battery_remaining=1.0)
    assert c.arm(True, nav()) is None and c.arm(False, None) is None and not c.armed


def test_autostart_flies_the_mission_when_armed() -> None:
    c = commander(MIS_AUTOSTART=1)
    assert c.arm(True, nav()) is None
    assert c.mode is FlightMode.AUTO


def test_auto_needs_a_mission() -> None:
    c = commander()
    c.set_mission([], np.zeros(3))
    reason = c.set_mode(FlightMode.AUTO, nav())
    assert reason is not None and "no mission" in reason and c.mode is FlightMode.MANUAL


def _item(seq: int, command: int, lat: float = 59.9, lon: float = 10.7, z: float = -5.0,
          p1: float = 0.0, p2: float = 0.0) -> MissionItem:
    return MissionItem(seq, mavlink.MAV_FRAME_GLOBAL_INT, command, 0, 1, p1, p2, 0.0, 0.0,
                       round(lat * 1e7), round(lon * 1e7), z)


def test_mission_items_become_the_route() -> None:
    items = [_item(0, mavlink.MAV_CMD_NAV_WAYPOINT, 59.9009, 10.7, -8.0, p1=20.0, p2=3.0),
             _item(1, mavlink.MAV_CMD_DO_CHANGE_SPEED, p2=0.9),
             _item(2, mavlink.MAV_CMD_NAV_LOITER_TIME, 59.9009, 10.702, -5.0, p1=30.0),
             _item(3, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)]
    home = np.array([25.0, 70.0, 5.0])
    mr = mission_route(items, np.array([1.0, 2.0, 5.0]), SC, home)
    assert mr is not None and mr.nav_seq == [0, 2, 3]
    r = mr.route
    assert r.waypoints[0] == pytest.approx([100.1, 0.0, 8.0], abs=0.2)  # 0.0009 deg of latitude
    assert r.waypoints[1][1] == pytest.approx(111.9, abs=0.1)  # 0.002 deg of longitude at 59.9 N (WGS-84)
    np.testing.assert_array_equal(r.waypoints[2], home)
    np.testing.assert_array_equal(r.hold, [20.0, 30.0, 0.0])
    radius = SC.mission.acceptance_radius
    np.testing.assert_array_equal(r.acceptance, [3.0, radius, radius])
    # NaN: the controller's cruise speed; 0.9 as the wire's float32 carries it
    np.testing.assert_array_equal(r.speed, [np.nan, np.float32(0.9), np.float32(0.9)])
    c = commander()
    c.set_mission(items, np.zeros(3))
    assert c.waypoint_of(1) == 1 and c.seq_of(1) == 2 and c.waypoint_of(3) == 2


def test_goto_and_rtl_are_guided_routes_of_the_formation() -> None:
    c = commander()
    assert c.goto(100.0, 20.0, 10.0, nav()) is None
    plan = c.plan()
    assert c.mode is FlightMode.GUIDED and plan.formation
    np.testing.assert_array_equal(plan.route.waypoints, [[100.0, 20.0, 10.0]])
    assert c.return_to_launch(nav()) is None
    np.testing.assert_array_equal(c.plan().route.waypoints[0], c.formation_home)


def test_hold_modes_hold_this_vehicle_where_it_is() -> None:
    c = commander()
    masks = [(FlightMode.POSHOLD, (1.0,) * 5), (FlightMode.DEPTH_HOLD, (0.0, 0.0, 1.0, 1.0, 1.0)),
             (FlightMode.STABILIZE, (0.0, 0.0, 0.0, 1.0, 1.0)), (FlightMode.SURFACE, (1.0,) * 5)]
    for mode, mask in masks:
        assert c.set_mode(mode, nav(position=(80.0, 40.0, 7.0))) is None
        plan = c.plan()
        assert not plan.formation and plan.thrust_mask == mask
        target = plan.route.waypoints[0] + formation_slots(plan.route, SC)[0, 1]
        expected = [80.0, 40.0, 0.0 if mode is FlightMode.SURFACE else 7.0]
        np.testing.assert_allclose(target, expected, atol=1e-9)


@pytest.mark.parametrize("action, mode", [(1, FlightMode.AUTO), (2, FlightMode.AUTO),
                                          (3, FlightMode.DEPTH_HOLD), (4, FlightMode.SURFACE)])
def test_gcs_loss_failsafe(action: int, mode: FlightMode) -> None:
    """FS_GCS_ENABLE as ArduSub reads it: 1 warn, 2 disarm, 3 depth hold, 4 surface."""
    c = commander(FS_GCS_ENABLE=action, FS_GCS_TIMEOUT=5.0)
    c.arm(True, nav())
    c.set_mode(FlightMode.AUTO, nav())
    c.check(100.0, nav(), False, 1.0)
    assert not c.failsafes  # no ground station ever heard: nothing to lose
    c.gcs_heartbeat(100.0)
    c.check(104.9, nav(), False, 1.0)
    assert not c.failsafes
    c.check(105.1, nav(), False, 1.0)
    assert c.failsafes == {Failsafe.GCS_LOSS} and c.mode is mode
    what = {1: "", 2: ": disarming", 3: ": holding depth", 4: ": surfacing"}[action]
    assert (Severity.CRITICAL, "failsafe: ground-station link lost" + what) in c.messages
    assert c.armed is (action != 2)
    c.gcs_heartbeat(106.0)
    assert not c.failsafes and c.mode is mode and "ground-station link back" in texts(c)


def test_low_battery_failsafe_latches_and_holds() -> None:
    c = commander(BATT_LOW_PCT=20.0)
    c.arm(True, nav())
    c.set_mode(FlightMode.AUTO, nav())
    c.check(0.0, nav(), False, 0.25)
    assert not c.failsafes
    c.check(1.0, nav(), False, 0.19)
    assert c.failsafes == {Failsafe.LOW_BATTERY} and c.mode is FlightMode.SURFACE  # FS_BATT_ENABLE 3
    c.check(2.0, nav(), False, 0.19)
    assert texts(c).count("failsafe: battery low: surfacing") == 1


def test_estimator_divergence_surfaces_and_clears_with_hysteresis() -> None:
    c = commander(SH_EKF_SIGMA=10.0)
    c.arm(True, nav())
    c.set_mode(FlightMode.AUTO, nav())
    c.check(0.0, nav(std=12.0), False, 1.0)
    assert c.failsafes == {Failsafe.ESTIMATOR} and c.mode is FlightMode.SURFACE
    c.check(1.0, nav(std=7.0), False, 1.0)
    assert c.failsafes == {Failsafe.ESTIMATOR}  # not yet below half the threshold
    c.check(2.0, nav(std=4.0), False, 1.0)
    assert not c.failsafes and c.mode is FlightMode.SURFACE


def test_a_new_mission_changes_the_plan() -> None:
    c = commander()
    c.arm(True, nav())
    c.set_mode(FlightMode.AUTO, nav())
    before = c.plan().version
    items = [replace(_item(0, mavlink.MAV_CMD_NAV_WAYPOINT, 59.9005, 10.7), current=1)]
    assert c.set_mission(items, np.array([0.0, 0.0, 5.0]))
    assert c.plan().version > before and c.plan().route.waypoints.shape == (1, 3)


# ---- route guidance: its events through the real endpoint, over UDP ------------------------------

class _Vehicle:
    """Vehicle 1's operator side (:class:`Operations`, a real MAVLink socket) and autopilot, ticked by
    the test, with a ground station that has said hello."""

    def __init__(self) -> None:
        self.inbox: queue.Queue[tuple[str, tuple[str, int], bytes]] = queue.Queue()
        self.ops = Operations(SC, 1, MavlinkSettings(port=0, targets=()), self.inbox)
        self.pilot = FormationAutopilot(SC, np.array([0]), VehicleParams.from_toml())
        self.gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{self.ops.port}", source_system=255,
                                              source_component=190)
        self.start = np.array(SC.vehicles[0].start, dtype=float)
        self.k = 0

    def close(self) -> None:
        self.gcs.close()
        self.ops.close()

    def pump(self) -> None:
        """What the vehicle loop does between ticks: the datagrams in, then what is due out."""
        while not self.inbox.empty():
            _tag, address, data = self.inbox.get_nowait()
            self.ops.receive(address, data, time.monotonic())
        self.ops.poll(time.monotonic())

    def hello(self) -> None:
        self.gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

        def heard() -> bool:
            self.pump()
            return bool(self.ops.endpoint.link.clients())

        wait_for("the vehicle to hear the ground station", heard, 5.0, interval=0.01)

    def tick(self, position: np.ndarray) -> AutopilotOutput | None:
        self.k += 1
        eta = np.array([*position, 0.0, 0.0])
        z = np.zeros
        bundle = SensorBundle(1, self.k, 0.1 * self.k, z((0, 7)), z((0, 6)), z((0, 2)), z((0, 3)), z((0, 4)),
                              z((0, 5)))
        n = SC.n_vehicles
        fleet = FleetView(np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n, dtype=int),
                          np.zeros(n, dtype=bool))
        _, out = self.ops.control(bundle, NavOutput(eta, np.zeros(5), np.zeros(3), np.zeros((0, 3))), 0.5,
                                  self.pilot, fleet, False)
        self.pump()
        return out

    def until(self, kind: str, cond: Callable[[Any], bool]) -> list[Any]:
        """Every message up to the first ``kind`` that satisfies ``cond`` (that one last)."""
        seen = []
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            self.pump()
            msg = self.gcs.recv_match(blocking=True, timeout=0.05)
            if msg is None:
                continue
            seen.append(msg)
            if msg.get_type() == kind and cond(msg):
                return seen
        pytest.fail(f"no {kind} as expected within 5 s; got {[m.get_type() for m in seen]}")


@pytest.fixture
def flying() -> Iterator[_Vehicle]:
    """Vehicle 1 armed in AUTO on a two-item mission (seq 0 and 1), a ground station listening."""
    v = _Vehicle()
    try:
        v.hello()
        two = replace(SC, mission=replace(SC.mission, waypoints=((150.0, 70.0, 5.0), (300.0, 70.0, 5.0))))
        v.ops.adopt_mission(tuple(scenario_mission(two)), Route.from_scenario(two).start)
        snapshot = NavSnapshot(0.0, v.start, np.zeros(3), 0.5, True)
        assert v.ops.commander.arm(True, snapshot) is None
        assert v.ops.commander.set_mode(FlightMode.AUTO, snapshot) is None
        v.tick(v.start)
        yield v
    finally:
        v.close()


def _state(v: _Vehicle, status: RouteStatus, *events: RouteEvent, item: int = 0) -> RouteState:
    target = v.pilot.waypoints[item]
    return RouteState(status, item, target, FormationShape.COLUMN, 6.0, 1, events)


def _text(msg: Any) -> str:
    return str(msg.text).rstrip("\x00")


def test_route_events_are_said_in_statustext_naming_the_item(flying: _Vehicle) -> None:
    v = flying
    for kind, severity, text in [
        (RouteEventKind.REPLANNED, mavlink.MAV_SEVERITY_NOTICE, "item 0: route replanned round an obstacle"),
        (RouteEventKind.SHAPE_CHANGED, mavlink.MAV_SEVERITY_NOTICE, "item 0: column 6 m for a gap"),
        (RouteEventKind.SHAPE_RESTORED, mavlink.MAV_SEVERITY_NOTICE, "item 0: back to column 6 m"),
        (RouteEventKind.NO_ROUTE, mavlink.MAV_SEVERITY_WARNING, "item 0: no route found, holding"),
    ]:
        v.pilot.lead(0, _state(v, RouteStatus.DETOUR, RouteEvent(kind, 0, "guide's own words")))
        v.tick(v.start)
        said = v.until("STATUSTEXT", lambda m, text=text: _text(m) == text)[-1]
        assert said.severity == severity
    # an event is said once: the next ticks carry the state without it
    v.tick(v.start)
    v.tick(v.start)
    assert v.ops.commander.messages == []


def test_an_item_inside_an_obstacle_is_given_up_for_the_next(flying: _Vehicle) -> None:
    v = flying
    v.pilot.lead(0, _state(v, RouteStatus.ITEM_BLOCKED, RouteEvent(RouteEventKind.ITEM_BLOCKED, 0, "")))
    v.tick(v.start)  # the event: the commander plans on from item 1 ...
    v.tick(v.start)  # ... which the autopilot flies from the next tick
    seen = v.until("MISSION_CURRENT", lambda m: m.seq == 1)
    assert "MISSION_ITEM_REACHED" not in [m.get_type() for m in seen]  # given up, not reached
    said = [m for m in seen if m.get_type() == "STATUSTEXT" and _text(m).startswith("item")]
    assert [(_text(m), m.severity) for m in said] == [("item 0: inside an obstacle, skipped",
                                                       mavlink.MAV_SEVERITY_WARNING)]
    assert v.pilot.wp[0] == 1 and v.ops.endpoint.missions.current == 1


def test_a_last_item_inside_an_obstacle_holds_the_formation_short_of_it(flying: _Vehicle) -> None:
    v = flying
    v.ops.commander.set_current(1)
    v.tick(v.start)
    v.until("MISSION_CURRENT", lambda m: m.seq == 1)
    here = v.start + np.array([100.0, 0.0, 0.0])
    v.pilot.lead(0, _state(v, RouteStatus.ITEM_BLOCKED, RouteEvent(RouteEventKind.ITEM_BLOCKED, 1, ""),
                           item=1))
    v.tick(here)
    said = v.until("STATUSTEXT", lambda m: _text(m) == "item 1: inside an obstacle, holding off it")[-1]
    assert said.severity == mavlink.MAV_SEVERITY_WARNING
    v.pilot.lead(0, None)  # the guide let go: the commander's route alone holds it there
    v.tick(here)
    target = v.pilot.waypoints[1] + v.pilot.slots[1, 0]
    assert np.linalg.norm(target - here) < 0.5  # its slot at the new last waypoint is where it is
    # sitting there it "arrives", but the item was given up: never reached, the mission not complete
    seen = []
    for _ in range(5):
        out = v.tick(here)
        assert out is not None and out.arrived[0]
        seen += v.until("MISSION_CURRENT", lambda m: m.seq == 1)
    assert "MISSION_ITEM_REACHED" not in [m.get_type() for m in seen]
    assert v.ops.endpoint.missions.mission_state != mavlink.MISSION_STATE_COMPLETE


def test_form_shape_from_a_ground_station_still_reshapes_a_guided_formation(flying: _Vehicle) -> None:
    v = flying
    v.pilot.lead(0, _state(v, RouteStatus.DIRECT))  # the guide flies the route's own slots
    line = v.pilot.slots[0].copy()
    v.gcs.mav.param_set_send(1, 1, b"FORM_SHAPE", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)  # column
    v.until("PARAM_VALUE", lambda m: m.param_id == "FORM_SHAPE" and m.param_value == 1.0)
    v.ops.retune(v.pilot)  # the vehicle loop's retune on a changed formation parameter
    v.pilot.lead(0, _state(v, RouteStatus.DIRECT))
    column = v.pilot.slots[0]
    assert not np.allclose(column, line)
    out = v.tick(v.start)
    assert out is not None
    np.testing.assert_array_equal(v.pilot.handoff.slots[0], column)
