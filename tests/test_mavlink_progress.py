"""MISSION_CURRENT's ``mission_state`` and ``mission_mode`` true to the vehicle, through its operator
side (:class:`~vehicle.process.operations.Operations`) ticked with a real autopilot: NOT_STARTED
until a start, ACTIVE in AUTO, PAUSED out of it, and a mission flown again after COMPLETE reports its
progress again."""

from __future__ import annotations

import queue
from collections.abc import Iterator

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from common.auv_model import VehicleParams
from common.scenario import load_scenario
from common.wire import Sample, SensorBundle, empty_samples
from vehicle.guidance.autopilot import FleetView, FormationAutopilot
from vehicle.mavlink.link import MavlinkSettings
from vehicle.navigation.front_end import NavOutput
from vehicle.operator.modes import FlightMode
from vehicle.process.operations import Operations

SC = load_scenario("paper")


@pytest.fixture
def ops() -> Iterator[Operations]:
    o = Operations(SC, 1, MavlinkSettings(port=0, targets=()), queue.Queue())
    try:
        yield o
    finally:
        o.close()


def tick(ops: Operations, autopilot: FormationAutopilot, t: float) -> tuple[int, int]:
    """One control tick at the launch point; MISSION_CURRENT's (mission_state, mission_mode) after it."""
    start = np.array(SC.vehicles[0].start, dtype=float)
    n = SC.n_vehicles
    starts = np.array([v.start for v in SC.vehicles], dtype=float)
    fleet = FleetView(starts, np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n, dtype=np.int64),
                      np.ones(n, dtype=bool))
    kinds = (("imu", Sample.IMU), ("dvl", Sample.DVL), ("depth", Sample.DEPTH), ("ahrs", Sample.AHRS),
             ("gps", Sample.GPS), ("usbl", Sample.USBL))
    empty = {k: empty_samples(s) for k, s in kinds}
    nav = NavOutput(np.array([*start, 0.0, 0.0]), np.zeros(5), np.zeros(3), np.zeros((0, 3)))
    ops.control(SensorBundle(1, int(t * 10), t, **empty), nav, 0.4, autopilot, fleet, False)
    m = ops.endpoint.missions.current_message()
    return m.mission_state, m.mission_mode


def test_mission_state_follows_the_vehicle_and_a_second_flight_reports_again(ops: Operations) -> None:
    autopilot = FormationAutopilot(SC, np.array([0]), VehicleParams.from_toml())
    c = ops.commander
    ops.at_launch(np.array(SC.vehicles[0].start, dtype=float), 0.0, 0.4)
    assert c.arm(True, ops.snapshot()) is None
    assert tick(ops, autopilot, 0.1) == (mavlink.MISSION_STATE_NOT_STARTED, 2)  # MANUAL: suspended
    assert c.start_mission(None, ops.snapshot()) is None
    assert tick(ops, autopilot, 0.2) == (mavlink.MISSION_STATE_ACTIVE, 1)
    assert c.set_mode(FlightMode.POSHOLD, ops.snapshot()) is None
    assert tick(ops, autopilot, 0.3) == (mavlink.MISSION_STATE_PAUSED, 2)
    ops.endpoint.missions.mission_state = mavlink.MISSION_STATE_COMPLETE  # as on arrival
    assert tick(ops, autopilot, 0.4)[0] == mavlink.MISSION_STATE_COMPLETE  # stays, out of AUTO
    assert c.start_mission(None, ops.snapshot()) is None  # flown again
    assert tick(ops, autopilot, 0.5) == (mavlink.MISSION_STATE_ACTIVE, 1)
    assert ops.endpoint.missions.current_message().total == len(c.mission)
