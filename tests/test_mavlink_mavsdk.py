"""MAVSDK-Python (its bundled C++ library) against a vehicle endpoint over real UDP: ``info`` reads the
firmware version, ``telemetry.gps_info`` the GPS receiver's own fix, ``telemetry.health`` the pre-arm
bit true to the arming checks, and ``action`` arms and returns to launch (never a go-to)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from tests import endpoint_support
from tests.endpoint_support import SYSID, Vehicle
from tests.waiting import wait_for
from vehicle.mavlink.endpoint import Telemetry

vehicle = endpoint_support.vehicle  # the fixture

mavsdk = pytest.importorskip("mavsdk", reason="MAVSDK-Python is not installed")
from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.info import Info, InfoError  # noqa: E402
from mavsdk.plugins.telemetry import FixType  # noqa: E402
from mavsdk.plugins.telemetry import Telemetry as SdkTelemetry  # noqa: E402

STEP_S = 20.0


@pytest.fixture
def system(vehicle: Vehicle) -> Iterator[Any]:
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    mavsdk.log_subscribe(lambda *_a: True)  # MAVSDK's own log kept off the test's output
    try:
        sdk.add_any_connection(f"udpout://127.0.0.1:{vehicle.port}")
        found = sdk.first_autopilot(STEP_S)
        assert found is not None and found.get_system_id() == SYSID
        yield found
    finally:
        sdk.destroy()


def state(vehicle: Vehicle, *, fix: bool, gps: Any = None) -> None:
    sc = vehicle.endpoint.scenario
    eta = np.array([*sc.vehicles[SYSID - 1].start, 0.0, 0.3])
    vehicle.endpoint.update(Telemetry(t=30.0, eta=eta, position_std=0.4 if fix else float("inf"),
                                      has_fix=fix, gps=gps, sensors_seen={"imu": 30.0, "depth": 30.0}))


def test_mavsdk_info_gps_health_and_action(vehicle: Vehicle, system: Any) -> None:
    info, tel, action = Info(system), SdkTelemetry(system), Action(system)
    version = wait_for("AUTOPILOT_VERSION", lambda: _version(info), STEP_S)
    assert (version.flight_sw_major, version.flight_sw_minor) == (0, 1)
    state(vehicle, fix=False)
    wait_for("gps_info NO_FIX under water", lambda: tel.gps_info().fix_type == FixType.NO_FIX, STEP_S)
    wait_for("not armable without a fix", lambda: tel.health().is_armable is False, STEP_S)
    state(vehicle, fix=True, gps=np.array([29.9, 59.9012, 10.7013, 2.0]))  # surfaced: the receiver fixes
    wait_for("gps_info 3-D fix", lambda: tel.gps_info().fix_type == FixType.FIX_3D, STEP_S)
    wait_for("armable once converged", lambda: tel.health().is_armable, STEP_S)
    action.arm()
    assert vehicle.endpoint.commander.armed
    action.return_to_launch()
    c = vehicle.endpoint.commander
    assert c.returning and c.plan().route.waypoints[-1].tolist() == pytest.approx(c.formation_home.tolist())


def _version(info: Any) -> Any:
    try:
        return info.get_version()
    except InfoError:  # until AUTOPILOT_VERSION has arrived
        return None
