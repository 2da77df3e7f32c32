"""MAVLink benchmarks of one vehicle's endpoint on loopback.

* ``mission_upload_100_s``: wall time of a 100-item mission upload from Shoal's ground station
  (``gcs.connection``) to a vehicle endpoint, median of 5 (goal < 0.25 s);
* ``telemetry_cpu_ms_per_s``: CPU time the endpoint spends per second of wall time at its default
  rates with one ground station connected (goal < 20 ms/s: 32 vehicles then cost under a core's 64 %).

The endpoint is driven by a thread as the vehicle loop drives it. Run: ``python -m bench.bench_mavlink``.
"""

from __future__ import annotations

import queue
import statistics
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from common.mavlink.mission_item import MissionItem
from common.scenario import load_scenario
from gcs.connection import GroundStation
from vehicle.mavlink.endpoint import MavlinkEndpoint, Telemetry
from vehicle.mavlink.link import MavlinkLink
from vehicle.operator.battery import Battery
from vehicle.operator.commander import Commander
from vehicle.operator.params import ParamTable, vehicle_params


class _Vehicle:
    def __init__(self) -> None:
        sc = load_scenario("paper")
        self.inbox: queue.Queue[tuple[str, tuple[str, int], bytes]] = queue.Queue()
        self.link = MavlinkLink(1, "127.0.0.1", 0, targets=(), inbox=self.inbox)
        params = ParamTable(vehicle_params(sc))
        self.endpoint = MavlinkEndpoint(self.link, sc, Commander(sc, 1, params), params,
                                        Battery(1000.0, 15.0))
        eta = np.array([*sc.vehicles[0].start, 0.0, 0.0])
        self.endpoint.update(Telemetry(t=1.0, eta=eta, position_std=0.5, has_fix=True,
                                       sensors_seen={"imu": 1.0}))
        self.stop = threading.Event()
        self.cpu_s = 0.0
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        ep = self.endpoint
        cpu0 = time.thread_time()
        while not self.stop.is_set():
            wait = ep.poll(time.monotonic())
            try:
                _tag, address, data = self.inbox.get(timeout=min(wait, 0.1))
            except queue.Empty:
                self.cpu_s = time.thread_time() - cpu0
                continue
            for msg in ep.link.parse(address, data):
                ep.handle(msg, address, time.monotonic())
            self.cpu_s = time.thread_time() - cpu0

    def close(self) -> None:
        self.stop.set()
        self.thread.join()
        self.link.close()


@contextmanager
def _vehicle() -> Iterator[_Vehicle]:
    v = _Vehicle()
    try:
        yield v
    finally:
        v.close()


def bench_mission_upload(items: int = 100, repeats: int = 5) -> float:
    """Median s of an upload of ``items`` waypoints."""
    mission = [MissionItem(i, mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_CMD_NAV_WAYPOINT, int(i == 0), 1,
                           0.0, 0.0, 0.0, float("nan"), 599000000 + 10 * i, 107000000, -5.0)
               for i in range(items)]
    times = []
    with _vehicle() as v, GroundStation([f"udpout:127.0.0.1:{v.link.address[1]}"]) as gcs:
        gcs.wait_for_vehicles([1], timeout=10.0)
        handle = gcs.vehicle(1)
        for _ in range(repeats):
            t0 = time.perf_counter()
            handle.upload_mission(mission)
            times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench_telemetry_cpu(seconds: float = 10.0) -> float:
    """CPU ms the endpoint spends per s of wall time at its default rates, one client connected."""
    with _vehicle() as v, GroundStation([f"udpout:127.0.0.1:{v.link.address[1]}"]) as gcs:
        gcs.wait_for_vehicles([1], timeout=10.0)
        cpu0, t0 = v.cpu_s, time.monotonic()
        deadline = t0 + seconds
        while (left := deadline - time.monotonic()) > 0:
            v.stop.wait(left)
        return (v.cpu_s - cpu0) / (time.monotonic() - t0) * 1000.0


def main() -> int:
    upload = bench_mission_upload()
    print(f"mission_upload_100_s: {upload:.3f}", flush=True)
    cpu = bench_telemetry_cpu()
    print(f"telemetry_cpu_ms_per_s: {cpu:.2f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
