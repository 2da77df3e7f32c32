"""A scripting client as older libraries write it, over real UDP: it calls a vehicle ready only once
GPS_RAW_INT has come, uploads a mission with float MISSION_ITEMs answered to MISSION_REQUEST only
(it has no handler for MISSION_REQUEST_INT) and downloads it with MISSION_REQUEST."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from tests import endpoint_support
from tests.endpoint_support import SYSID, Vehicle

vehicle = endpoint_support.vehicle  # the fixture

WAYPOINTS = [(59.9010, 10.7010, -5.0), (59.9020, 10.7030, -8.0), (59.9030, 10.7010, -5.0)]


class FloatOnlyClient:
    """Speaks only the float mission messages; ignores everything it has no handler for."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=250,
                                               source_component=0)
        self.ignored_int_requests = 0

    def wait_ready(self, timeout: float = 10.0) -> None:
        """What such libraries' ``wait_ready`` waits for: HEARTBEAT, then GPS_RAW_INT."""
        self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        seen: set[str] = set()
        deadline = time.monotonic() + timeout
        while seen != {"HEARTBEAT", "GPS_RAW_INT"} and time.monotonic() < deadline:
            m = self.conn.recv_match(type=["HEARTBEAT", "GPS_RAW_INT"], blocking=True, timeout=0.5)
            if m is not None:
                seen.add(m.get_type())
        assert seen == {"HEARTBEAT", "GPS_RAW_INT"}, f"never ready: saw only {seen}"

    def next(self, kinds: list[str], timeout: float = 10.0) -> Any:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = self.conn.recv_match(type=[*kinds, "MISSION_REQUEST_INT"], blocking=True, timeout=0.5)
            if m is None:
                continue
            if m.get_type() == "MISSION_REQUEST_INT":
                self.ignored_int_requests += 1  # no handler for it
                continue
            return m
        pytest.fail(f"no {kinds} within {timeout} s")

    def upload(self, points: list[tuple[float, float, float]]) -> int:
        self.conn.mav.mission_count_send(SYSID, 1, len(points))
        while True:
            m = self.next(["MISSION_REQUEST", "MISSION_ACK"])
            if m.get_type() == "MISSION_ACK":
                return int(m.type)
            lat, lon, alt = points[m.seq]
            self.conn.mav.mission_item_send(SYSID, 1, m.seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                            mavlink.MAV_CMD_NAV_WAYPOINT, int(m.seq == 0), 1, 0, 0, 0, 0,
                                            lat, lon, alt)

    def download(self) -> list[Any]:
        self.conn.mav.mission_request_list_send(SYSID, 1)
        n = self.next(["MISSION_COUNT"]).count
        items = []
        for seq in range(n):
            self.conn.mav.mission_request_send(SYSID, 1, seq)
            items.append(self.next(["MISSION_ITEM"]))
        self.conn.mav.mission_ack_send(SYSID, 1, mavlink.MAV_MISSION_ACCEPTED)
        return items


def test_a_float_only_client_is_ready_uploads_and_downloads(vehicle: Vehicle) -> None:
    client = FloatOnlyClient(vehicle.port)
    try:
        client.wait_ready()  # GPS_RAW_INT comes (NO_FIX: the vehicle is under water)
        assert client.upload(WAYPOINTS) == mavlink.MAV_MISSION_ACCEPTED
        assert client.ignored_int_requests >= 1  # asked with MISSION_REQUEST_INT first, then in kind
        got = vehicle.endpoint.missions.items
        f32 = [(float(np.float32(a)), float(np.float32(b)), c) for a, b, c in WAYPOINTS]  # as sent
        assert [(it.x, it.y, it.z) for it in got] == [(round(a * 1e7), round(b * 1e7), c) for a, b, c in f32]
        items = client.download()
        assert [m.get_type() for m in items] == ["MISSION_ITEM"] * 3
        np.testing.assert_allclose([(m.x, m.y, m.z) for m in items], f32, atol=1e-6)
        assert [m.current for m in items] == [1, 0, 0]
    finally:
        client.conn.close()
