"""The vehicle's mode spellings, parameter table and battery: small pure pieces of its MAVLink side."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from common.mavlink.modes import ModeEncoding
from common.scenario import load_scenario
from vehicle.operator.battery import Battery
from vehicle.operator.modes import (
    FlightMode,
    base_mode,
    custom_mode,
    mode_from_command,
    mode_from_name,
)
from vehicle.operator.params import INT32, ParamTable, vehicle_params


@pytest.mark.parametrize("param2, param3, mode", [
    (3, 0, FlightMode.AUTO),  # MAVProxy "mode AUTO" on a submarine: DO_SET_MODE(1, 3, 0)
    (19, 0, FlightMode.MANUAL), (0, 0, FlightMode.STABILIZE), (2, 0, FlightMode.DEPTH_HOLD),
    (16, 0, FlightMode.POSHOLD), (4, 0, FlightMode.GUIDED), (9, 0, FlightMode.SURFACE),
    (4, 4, FlightMode.AUTO),  # MAVSDK start_mission: DO_SET_MODE(1, 4 AUTO, 4 MISSION)
    (4, 3, FlightMode.POSHOLD),  # MAVSDK hold
    (4, 5, FlightMode.GUIDED),  # PX4 AUTO.RTL
    # ArduSub's ACRO, CIRCLE and an unused number: no mode of this vehicle, never read as another
    (1, 0, None), (7, 0, None), (6, 0, None),
    (1, 4, None), (5, 0, None), (3.5, 0, None), (4, 9, None),
    (float("nan"), 0, None), (4, float("inf"), None),
])
def test_do_set_mode_in_ardusub_numbers(param2: float, param3: float, mode: FlightMode | None) -> None:
    assert mode_from_command(param2, param3, ModeEncoding.ARDUSUB) is mode


@pytest.mark.parametrize("param2, param3, mode", [
    (1, 0, FlightMode.MANUAL), (2, 0, FlightMode.DEPTH_HOLD), (3, 0, FlightMode.POSHOLD),
    (7, 0, FlightMode.STABILIZE), (4, 4, FlightMode.AUTO), (4, 3, FlightMode.POSHOLD),
    (19, 0, None), (4, 9, None),
])
def test_do_set_mode_in_px4_numbers(param2: float, param3: float, mode: FlightMode | None) -> None:
    # The same numbers mean other modes to a vehicle reporting PX4's: 3 is POSCTL, not AUTO.
    assert mode_from_command(param2, param3, ModeEncoding.PX4) is mode


def test_heartbeat_custom_mode_round_trips_through_the_command() -> None:
    for mode in FlightMode:
        assert mode_from_command(custom_mode(mode, ModeEncoding.ARDUSUB), 0, ModeEncoding.ARDUSUB) is mode
        px4 = custom_mode(mode, ModeEncoding.PX4)
        main, sub = px4 >> 16 & 0xFF, px4 >> 24 & 0xFF
        assert mode_from_command(main, sub, ModeEncoding.PX4) is mode
    assert custom_mode(FlightMode.AUTO, ModeEncoding.PX4) == 4 << 16 | 4 << 24
    assert custom_mode(FlightMode.AUTO, ModeEncoding.ARDUSUB) == 3


def test_base_mode_flags_are_true_to_the_state() -> None:
    armed_auto = base_mode(FlightMode.AUTO, True)
    assert armed_auto & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and armed_auto & mavlink.MAV_MODE_FLAG_AUTO_ENABLED
    assert armed_auto & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not base_mode(FlightMode.AUTO, False) & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert base_mode(FlightMode.GUIDED, True) & mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    assert not base_mode(FlightMode.MANUAL, True) & mavlink.MAV_MODE_FLAG_AUTO_ENABLED


def test_mode_names() -> None:
    assert mode_from_name("ALT_HOLD") is FlightMode.DEPTH_HOLD
    assert mode_from_name("auto") is FlightMode.AUTO and mode_from_name("hold") is FlightMode.POSHOLD
    assert mode_from_name("warp") is None


def test_parameters_set_refuse_persist(tmp_path: Path) -> None:
    sc = load_scenario("paper")
    specs = vehicle_params(sc)
    assert all(len(s.name) <= 16 for s in specs) and len({s.name for s in specs}) == len(specs)
    path = tmp_path / "params-1.json"
    table = ParamTable(specs, path)
    assert table.get("APF_KAPPA") == sc.controller.kappa
    seen: list[tuple[str, float]] = []
    table.on_change = lambda name, value: seen.append((name, value))
    assert table.set("CTL_SPEED", 1.2) is None and table.get("CTL_SPEED") == 1.2
    assert seen == [("CTL_SPEED", 1.2)]
    refused = [("CTL_SPEED", 9.0, "in [0.1, 3]"), ("NO_SUCH_PARAM", 1.0, "unknown"),
               ("FS_GCS_ENABLE", 1.5, "integer"), ("FORM_SPACING", float("nan"), "FORM_SPACING")]
    for name, value, why in refused:
        reason = table.set(name, value)
        assert reason is not None and why in reason, reason
    assert table.get("CTL_SPEED") == 1.2 and seen == [("CTL_SPEED", 1.2)]
    # Kept for a vehicle started again in the same run; defaults are not written out.
    assert json.loads(path.read_text()) == {"_format": 2, "CTL_SPEED": 1.2}
    again = ParamTable(vehicle_params(sc), path)
    assert again.get("CTL_SPEED") == 1.2
    assert [s.kind for s in specs if s.name == "FS_GCS_ENABLE"] == [INT32]


def test_a_corrupt_parameter_file_falls_back_to_the_defaults(tmp_path: Path) -> None:
    path = tmp_path / "params-1.json"
    path.write_text('{"CTL_SPEED": "fast", "APF_KAPPA": 1e9, "FORM_SPACING": 12.0')  # torn
    table = ParamTable(vehicle_params(load_scenario("paper")), path)
    assert table.get("FORM_SPACING") == 10.0
    path.write_text('{"CTL_SPEED": "fast", "APF_KAPPA": 1e9, "FORM_SPACING": 12.0}')
    table = ParamTable(vehicle_params(load_scenario("paper")), path)
    assert table.get("FORM_SPACING") == 12.0
    assert table.get("CTL_SPEED") == 1.5 and table.get("APF_KAPPA") == 0.1


def test_battery_drains_by_power() -> None:
    b = Battery(capacity_wh=100.0, hotel_w=20.0)
    assert b.remaining == 1.0 and b.voltage == pytest.approx(33.6)
    tau = np.array([10.0, 0.0, -4.0, 0.0, 0.0])
    nu = np.array([1.5, 0.3, -0.5, 0.0, 0.1])
    for _ in range(3600):  # an hour at 15 W + 2 W mechanical, through eta_p = 0.4, plus 20 W hotel
        b.drain(tau, nu, 1.0)
    assert b.power_w == pytest.approx(17.0 / 0.4 + 20.0)
    assert b.energy_wh == pytest.approx(100.0 - 62.5)
    assert b.current == pytest.approx(b.power_w / b.voltage)
    for _ in range(10000):
        b.drain(tau, nu, 1.0)
    assert b.energy_wh == 0.0 and b.remaining == 0.0 and b.voltage == pytest.approx(25.6)


def test_a_parameter_set_retunes_the_autopilot_at_once(tmp_path: Path) -> None:
    import queue  # noqa: PLC0415 -- this test only

    from common.auv_model import VehicleParams  # noqa: PLC0415
    from vehicle.guidance.autopilot import FormationAutopilot  # noqa: PLC0415
    from vehicle.mavlink.link import MavlinkSettings  # noqa: PLC0415
    from vehicle.process.operations import Operations  # noqa: PLC0415

    sc = load_scenario("paper")
    ops = Operations(sc, 1, MavlinkSettings(port=0, targets=()), queue.Queue(),
                     params_path=tmp_path / "params-1.json")
    try:
        pilot = FormationAutopilot(sc, np.array([0]), VehicleParams.from_toml())
        wp_before = pilot.waypoints.copy()
        assert ops.params.set("CTL_SPEED", 1.1) is None and ops.params.set("FORM_SPACING", 20.0) is None
        ops.retune(pilot)
        assert pilot.gains.cruise_speed == 1.1
        assert np.isnan(pilot.route.speed).all()  # legs without DO_CHANGE_SPEED fly CTL_SPEED
        # the slots follow the new spacing: 20 m between neighbours on a line abreast
        gaps = np.linalg.norm(np.diff(pilot.slots[0], axis=0), axis=1)
        np.testing.assert_allclose(gaps, 20.0)
        np.testing.assert_array_equal(pilot.waypoints, wp_before)  # the route stays
    finally:
        ops.close()
