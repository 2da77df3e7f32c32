"""The commander: arming checks, modes, the mission as a route, and every failsafe."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from common.mavlink.mission_item import MissionItem
from common.scenario import load_scenario
from vehicle.guidance.autopilot import Route, formation_slots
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
