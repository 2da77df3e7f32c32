"""Parameters that mean what their ArduSub names say, over real UDP: FS_GCS_ENABLE 2 disarms,
BATT_CAPACITY is mAh, FS_EKF_THRESH is ArduSub's variance scale; an earlier version's params file is
converted and the change announced; an unknown name is not answered (and not warned about)."""

from __future__ import annotations

import json
import queue
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from common.scenario import load_scenario
from tests import endpoint_support
from tests.endpoint_support import SYSID, Vehicle, command, recv
from vehicle.mavlink.link import MavlinkSettings
from vehicle.operator.commander import Commander, Failsafe, NavSnapshot
from vehicle.operator.params import BATT_NOMINAL_V, ParamTable, capacity_wh, vehicle_params
from vehicle.process.operations import Operations

vehicle, gcs = endpoint_support.vehicle, endpoint_support.gcs  # the fixtures


def test_unknown_parameter_read_gets_no_reply_and_no_warning(vehicle: Vehicle, gcs: Any) -> None:
    """The spec: no PARAM_VALUE for a name the vehicle does not have; no STATUSTEXT either (a read
    is a ground station's own request). A write of it is refused with the reason."""
    gcs.mav.param_request_read_send(SYSID, 1, b"NO_SUCH_PARAM", -1)
    gcs.mav.param_request_read_send(SYSID, 1, b"", 999)
    gcs.mav.param_request_read_send(SYSID, 1, b"CTL_SPEED", -1)  # answered: after the two above
    first = recv(gcs, "PARAM_VALUE")
    assert first.param_id == "CTL_SPEED"
    assert gcs.recv_match(type="STATUSTEXT", blocking=False) is None
    gcs.mav.param_set_send(SYSID, 1, b"NO_SUCH_PARAM", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    assert recv(gcs, "STATUSTEXT").text == "unknown parameter NO_SUCH_PARAM"


def test_ardusub_names_mean_what_ardusub_means() -> None:
    sc = load_scenario("paper")
    table = ParamTable(vehicle_params(sc))
    specs = {s.name: s for s in table.specs}
    assert (specs["FS_GCS_ENABLE"].lo, specs["FS_GCS_ENABLE"].hi) == (0, 4)
    assert (specs["FS_BATT_ENABLE"].lo, specs["FS_BATT_ENABLE"].hi) == (0, 3)
    assert specs["FS_EKF_THRESH"].default == pytest.approx(0.8) and specs["FS_EKF_THRESH"].hi == 1.0
    assert capacity_wh(table.get("BATT_CAPACITY")) == pytest.approx(1000.0)  # the REMUS 100's kWh
    assert table.get("BATT_CAPACITY") == pytest.approx(1e6 / BATT_NOMINAL_V)  # in mAh


def nav(t: float, variance: float) -> NavSnapshot:
    return NavSnapshot(t, np.zeros(3), np.zeros(3), 0.5, True, variance)


def test_fs_ekf_thresh_is_ardusubs_variance_check() -> None:
    """Both variances at or above FS_EKF_THRESH for 1 s of sim time: the estimator failsafe; a short
    excursion is not; 0 disables it."""
    sc = load_scenario("paper")
    params = ParamTable(vehicle_params(sc))
    c = Commander(sc, 1, params)
    assert c.arm(True, nav(0.0, 0.0)) is None
    c.check(0.0, nav(0.0, 0.9), False, 1.0)
    c.check(0.5, nav(0.5, 0.5), False, 1.0)  # back under: the clock restarts
    c.check(1.2, nav(1.2, 0.9), False, 1.0)
    c.check(2.1, nav(2.1, 0.9), False, 1.0)
    assert not c.failsafes
    c.check(2.3, nav(2.3, 0.9), False, 1.0)
    assert c.failsafes == {Failsafe.ESTIMATOR}
    params.set("FS_EKF_THRESH", 0.0)
    quiet = Commander(sc, 2, params)
    quiet.arm(True, nav(0.0, 0.0))
    for k in range(30):
        quiet.check(0.1 * k, nav(0.1 * k, 5.0), False, 1.0)
    assert not quiet.failsafes


def test_an_earlier_versions_params_file_is_converted(tmp_path: Path) -> None:
    """Wh, the old action numbers and the old FS_EKF_THRESH (a sigma in metres) are converted, the
    file rewritten, and each change named."""
    path = tmp_path / "params-1.json"
    path.write_text(json.dumps({"BATT_CAPACITY": 500.0, "FS_GCS_ENABLE": 2, "FS_BATT_ENABLE": 2,
                                "FS_EKF_THRESH": 20.0, "CTL_SPEED": 1.2}))
    table = ParamTable(vehicle_params(load_scenario("paper")), path)
    assert table.get("BATT_CAPACITY") == pytest.approx(500_000 / BATT_NOMINAL_V, abs=0.1)
    assert table.get("FS_GCS_ENABLE") == 3 and table.get("FS_BATT_ENABLE") == 3
    assert table.get("SH_EKF_SIGMA") == 20.0 and table.get("FS_EKF_THRESH") == pytest.approx(0.8)
    assert table.get("CTL_SPEED") == 1.2
    assert len(table.converted) == 4 and any("SH_EKF_SIGMA" in line for line in table.converted)
    saved = json.loads(path.read_text())
    assert saved["_format"] == 2 and saved["FS_GCS_ENABLE"] == 3
    again = ParamTable(vehicle_params(load_scenario("paper")), path)
    assert again.converted == [] and again.get("FS_GCS_ENABLE") == 3


def test_the_conversion_is_announced(tmp_path: Path) -> None:
    """The vehicle says what it converted, in STATUSTEXT, to whoever listens from the start."""
    listener = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255)
    port = listener.port.getsockname()[1]
    path = tmp_path / "params-1.json"
    path.write_text(json.dumps({"FS_GCS_ENABLE": 3}))
    ops = Operations(load_scenario("paper"), 1, MavlinkSettings(port=0, targets=(("127.0.0.1", port),)),
                     queue.Queue(), params_path=path)
    try:
        ops.poll(time.monotonic())
        text = recv(listener, "STATUSTEXT").text
        assert text.startswith("parameter converted: FS_GCS_ENABLE 3 is now 4")
    finally:
        ops.close()
        listener.close()


def test_fs_gcs_enable_2_disarms(vehicle: Vehicle, gcs: Any) -> None:
    """ArduSub's FS_GCS_ENABLE 2: disarm on ground-station loss (Shoal's 2 held position)."""
    ep = vehicle.endpoint
    vehicle.converged()
    assert ep.params.set("FS_GCS_ENABLE", 2) is None and ep.params.set("FS_GCS_TIMEOUT", 0.5) is None
    assert command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    ep.commander.gcs_heartbeat(time.monotonic())
    deadline = time.monotonic() + 5.0
    while ep.commander.armed and time.monotonic() < deadline:  # the test drives the failsafe check
        ep.commander.check(time.monotonic(), ep.nav_snapshot(), False, 1.0)
        gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.1)
    assert not ep.commander.armed
