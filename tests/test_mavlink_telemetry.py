"""What the vehicle reports is true, over real UDP on loopback: no position before a fix (and no
arming), GPS_RAW_INT from the GPS receiver's own reading, SCALED_PRESSURE2 from the depth sensor's,
SYS_STATUS's pre-arm bit and link counters, ESTIMATOR_STATUS from a real filter, EXTENDED_SYS_STATE
from the vehicle's own depth."""

from __future__ import annotations

import socket
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from common.wire import Sample, SensorBundle, empty_samples
from tests import endpoint_support
from tests.endpoint_support import SYSID, Vehicle, command, recv, until_second_heartbeat
from vehicle.mavlink.endpoint import Telemetry
from vehicle.navigation.estimator import NavigationEstimator

vehicle, gcs = endpoint_support.vehicle, endpoint_support.gcs  # the fixtures

PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK


def state(vehicle: Vehicle, **kw: Any) -> None:
    """The vehicle's telemetry state at sim time ``kw['t']`` (default 20 s), with a fix unless told."""
    sc = vehicle.endpoint.scenario
    kw.setdefault("t", 20.0)
    kw.setdefault("has_fix", True)
    kw.setdefault("position_std", 0.4)
    kw.setdefault("eta", np.array([*sc.vehicles[SYSID - 1].start, 0.0, 0.3]))
    vehicle.endpoint.update(Telemetry(**kw))


def test_no_position_and_no_arming_before_a_fix(vehicle: Vehicle, gcs: Any) -> None:
    """A vehicle restarted mid-run, before its first fix: no GLOBAL_POSITION_INT or
    LOCAL_POSITION_NED, the pre-arm bit clear, arming refused with the reason; then a fix."""
    state(vehicle, has_fix=False, position_std=float("inf"))
    recv(gcs, "HEARTBEAT")  # from here on the vehicle has no fix
    after = until_second_heartbeat(gcs)  # over a second: ten position periods at the default 10 Hz
    assert "GLOBAL_POSITION_INT" not in after and "LOCAL_POSITION_NED" not in after, after
    assert "ATTITUDE" in after  # the streams go on
    st = recv(gcs, "SYS_STATUS")
    assert st.onboard_control_sensors_present & PREARM and not st.onboard_control_sensors_health & PREARM
    ack = command(gcs, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
    assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # provided, once there is a fix
    ack = command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == mavlink.MAV_RESULT_DENIED
    assert recv(gcs, "STATUSTEXT").text == "arming refused: no position estimate yet"
    state(vehicle)
    recv(gcs, "GLOBAL_POSITION_INT")
    recv(gcs, "LOCAL_POSITION_NED")
    assert recv(gcs, "SYS_STATUS").onboard_control_sensors_health & PREARM
    assert command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED


def test_gps_raw_int_is_the_receivers_own_reading(vehicle: Vehicle, gcs: Any) -> None:
    """3-D fix with the receiver's position and sigma while it reports (at the surface); NO_FIX
    under water. Never the estimate (which here is elsewhere)."""
    state(vehicle, gps=None)
    assert recv(gcs, "GPS_RAW_INT", timeout=5.0).fix_type == mavlink.GPS_FIX_TYPE_NO_FIX
    reading = np.array([19.8, 59.91234567, 10.70123456, 2.5])  # t, lat, lon, sigma m
    state(vehicle, t=20.0, gps=reading)
    fix = recv(gcs, "GPS_RAW_INT", lambda m: m.fix_type == mavlink.GPS_FIX_TYPE_3D_FIX, timeout=5.0)
    assert (fix.lat, fix.lon) == (599123457, 107012346)
    assert fix.h_acc == 2500 and fix.time_usec == 19_800_000
    estimate = recv(gcs, "GLOBAL_POSITION_INT")
    assert (estimate.lat, estimate.lon) != (fix.lat, fix.lon)
    state(vehicle, t=25.0, gps=reading)  # dived: the receiver's last reading is 5 s old
    dived = recv(gcs, "GPS_RAW_INT", lambda m: m.time_usec != 19_800_000, timeout=5.0)
    assert dived.fix_type == mavlink.GPS_FIX_TYPE_NO_FIX


def test_scaled_pressure2_is_the_depth_sensors_reading(vehicle: Vehicle, gcs: Any) -> None:
    """The external pressure sensor as ArduSub reports it: its own depth reading (12.0 m here,
    while the estimate says 5 m), as absolute pressure; SCALED_PRESSURE is the hull's barometer."""
    state(vehicle, depth=np.array([19.9, 12.0]))
    p2 = recv(gcs, "SCALED_PRESSURE2", timeout=5.0)
    assert p2.press_abs == pytest.approx(1013.25 + 1026.0 * 9.81 * 12.0 / 100.0, rel=1e-5)
    assert p2.time_boot_ms == 19_900
    assert recv(gcs, "SCALED_PRESSURE").press_abs == pytest.approx(1013.25)


def test_sys_status_counts_what_the_link_dropped(vehicle: Vehicle, gcs: Any) -> None:
    state(vehicle)
    before = recv(gcs, "SYS_STATUS", timeout=5.0)
    assert before.errors_comm == 0
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        bad = bytearray(gcs.mav.heartbeat_encode(6, 8, 0, 0, 0).pack(gcs.mav))
        bad[-1] ^= 0xFF  # broken CRC
        for _ in range(5):
            s.sendto(bytes(bad), ("127.0.0.1", vehicle.port))
    after = recv(gcs, "SYS_STATUS", lambda m: m.errors_comm > 0, timeout=5.0)
    assert after.errors_comm == 5
    assert 0 < after.drop_rate_comm <= 10_000


def bundle(t: float, depth: float) -> SensorBundle:
    empty = {k: empty_samples(s) for k, s in (("imu", Sample.IMU), ("dvl", Sample.DVL), ("ahrs", Sample.AHRS),
                                               ("gps", Sample.GPS), ("usbl", Sample.USBL))}
    return SensorBundle(SYSID, int(t * 10), t, depth=np.array([[t, depth]]), **empty)


def test_estimator_status_is_the_filters_health(vehicle: Vehicle, gcs: Any) -> None:
    """A real filter at 5 m depth fed a depth reading 0.1 m off (a small ratio) and then 30 m off
    (beyond the gate: ratio > 1); the accuracies are its own sigmas."""
    sc = vehicle.endpoint.scenario
    start = np.array(sc.vehicles[SYSID - 1].start)
    est = NavigationEstimator(sc.sensors, sc.world.origin_lat, sc.world.origin_lon, start,
                              initial_position_std=0.4)
    est.ingest(bundle(0.1, start[2] + 0.1))
    state(vehicle, estimator=est)
    ok = recv(gcs, "ESTIMATOR_STATUS", lambda m: m.flags != 0, timeout=5.0)
    assert ok.flags & mavlink.ESTIMATOR_POS_HORIZ_ABS and ok.flags & mavlink.ESTIMATOR_POS_VERT_ABS
    assert 0.0 < ok.pos_vert_ratio < 1.0
    sigma = est.state.position_std
    assert ok.pos_horiz_accuracy == pytest.approx(max(sigma[0], sigma[1]), rel=1e-5)
    assert ok.pos_vert_accuracy == pytest.approx(sigma[2], rel=1e-5)
    est.ingest(bundle(0.2, start[2] + 30.0))
    bad = recv(gcs, "ESTIMATOR_STATUS", lambda m: m.pos_vert_ratio > 1.0, timeout=5.0)
    assert bad.pos_horiz_ratio == 0.0  # no horizontal fix fused


def test_landed_state_from_the_vehicles_depth(vehicle: Vehicle, gcs: Any) -> None:
    state(vehicle)  # 5 m down: in the water
    assert recv(gcs, "EXTENDED_SYS_STATE", timeout=5.0).landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
    state(vehicle, eta=np.array([0.0, 0.0, 0.1, 0.0, 0.0]))  # at the surface
    recv(gcs, "EXTENDED_SYS_STATE", lambda m: m.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND,
         timeout=5.0)


def test_sensors_present_are_those_the_scenario_fits_and_healthy_those_that_reported(vehicle: Vehicle,
                                                                                      gcs: Any) -> None:
    """Present and enabled: every sensor the paper scenario fits; healthy: the IMU and the depth
    sensor, the two that reported in the last second (GPS, DVL, AHRS and sonar did not)."""
    state(vehicle, sensors_seen={"imu": 19.9, "depth": 19.8, "dvl": 10.0})
    gyro = mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    st = recv(gcs, "SYS_STATUS", lambda m: m.onboard_control_sensors_health & gyro, timeout=5.0)
    fitted = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
              | mavlink.MAV_SYS_STATUS_AHRS | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
              | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_OPTICAL_FLOW
              | mavlink.MAV_SYS_STATUS_SENSOR_PROXIMITY)
    assert st.onboard_control_sensors_present & fitted == fitted
    assert st.onboard_control_sensors_enabled == st.onboard_control_sensors_present
    healthy = st.onboard_control_sensors_health & fitted
    assert healthy == (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                       | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE)
