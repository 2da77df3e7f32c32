"""Shared by the endpoint tests: a vehicle endpoint driven by a thread, as the vehicle loop drives
it (fixture ``vehicle``; ``request.param`` a signing key), a pymavlink ground station on real UDP
(fixture ``gcs``), and a ground station's wait for a message."""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from common.scenario import load_scenario
from tests.waiting import wait_for
from vehicle.mavlink.endpoint import MavlinkEndpoint, Telemetry
from vehicle.mavlink.link import MavlinkLink
from vehicle.operator.battery import Battery
from vehicle.operator.commander import Commander
from vehicle.operator.params import ParamTable, vehicle_params

Datagrams = queue.Queue[tuple[str, tuple[str, int], bytes]]


def serve(ep: MavlinkEndpoint, inbox: Datagrams, stop: threading.Event, *, failsafes: bool = False) -> None:
    """Messages and telemetry (and, with ``failsafes``, the commander's checks) until ``stop``."""
    while not stop.is_set():
        now = time.monotonic()
        if failsafes:
            ep.commander.check(now, ep.nav_snapshot(), False, 1.0)
        wait = ep.poll(now)
        try:
            _tag, address, data = inbox.get(timeout=min(wait, 0.05))
        except queue.Empty:
            continue
        for msg in ep.link.parse(address, data):
            ep.handle(msg, address, time.monotonic())


def recv(conn: mavutil.mavudp, kind: str, cond: Callable[[Any], bool] | None = None,
         timeout: float = 5.0) -> Any:
    """The next ``kind`` message that satisfies ``cond``; fails the test after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        msg = conn.recv_match(type=kind, blocking=True, timeout=left)
        if msg is not None and (cond is None or cond(msg)):
            return msg
    pytest.fail(f"no {kind} within {timeout} s")


SYSID = 3


@dataclass
class Vehicle:
    endpoint: MavlinkEndpoint
    port: int
    stop: threading.Event
    thread: threading.Thread

    def converged(self) -> None:
        sc = self.endpoint.scenario
        eta = np.array([*sc.vehicles[SYSID - 1].start, 0.0, 0.3])
        self.endpoint.update(Telemetry(t=12.3, eta=eta, position_std=0.4, has_fix=True,
                                       sensors_seen={"imu": 12.3, "depth": 12.3}))


@pytest.fixture
def vehicle(request: pytest.FixtureRequest) -> Iterator[Vehicle]:
    key = getattr(request, "param", None)
    sc = load_scenario("paper")
    inbox: queue.Queue[tuple[str, tuple[str, int], bytes]] = queue.Queue()
    link = MavlinkLink(SYSID, "127.0.0.1", 0, targets=(), inbox=inbox, signing_key=key)
    params = ParamTable(vehicle_params(sc))
    ep = MavlinkEndpoint(link, sc, Commander(sc, SYSID, params), params, Battery(1000.0, 15.0),
                         signing_required=key is not None)
    stop = threading.Event()
    thread = threading.Thread(target=serve, args=(ep, inbox, stop), daemon=True)
    thread.start()
    try:
        yield Vehicle(ep, link.address[1], stop, thread)
    finally:
        stop.set()
        thread.join()
        link.close()


@pytest.fixture
def gcs(vehicle: Vehicle) -> Iterator[mavutil.mavudp]:
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{vehicle.port}", source_system=255,
                                      source_component=190)
    conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    try:
        yield conn
    finally:
        conn.close()


def command(conn: mavutil.mavudp, cmd: int, *p: float, target: int = SYSID) -> mavlink.MAVLink_message:
    params = list(p) + [0.0] * (7 - len(p))
    conn.mav.command_long_send(target, 1, cmd, 0, *params)
    return recv(conn, "COMMAND_ACK", lambda m: m.command == cmd)


def heartbeat_now(conn: mavutil.mavudp) -> mavlink.MAVLink_message:
    """The vehicle's HEARTBEAT asked for (REQUEST_MESSAGE): the state after everything sent before,
    without waiting for the 1 Hz stream (the endpoint handles a client's messages in order)."""
    ack = command(conn, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HEARTBEAT)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    return recv(conn, "HEARTBEAT")


def until_second_heartbeat(conn: mavutil.mavudp) -> list[str]:
    """The types of every message received up to the second HEARTBEAT from now."""
    seen: list[str] = []

    def second() -> bool:
        msg = conn.recv_match(blocking=True, timeout=0.5)
        if msg is not None:
            seen.append(msg.get_type())
        return seen.count("HEARTBEAT") >= 2

    wait_for("two HEARTBEATs", second, 10.0, interval=0.0)
    return seen
