"""Shared by the endpoint tests: a vehicle endpoint driven by a thread, as the vehicle loop drives
it, and a ground station's wait for a message."""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import pytest
from pymavlink import mavutil

from vehicle.mavlink.endpoint import MavlinkEndpoint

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
