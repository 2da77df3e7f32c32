"""The launcher as a ground station: ``shoal-fleet run`` prepares its fleet through MAVLink.

Before the simulator starts, as a person with a ground station would: upload the scenario's
mission to vehicle 1 (the formation adopts it), arm every vehicle, start the mission, and wait
until every vehicle reports itself armed in AUTO. Only then does the clock start, so a lockstep
run flies from its first tick exactly as the lab runner does.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from common.scenario import Scenario

if TYPE_CHECKING:
    from gcs.vehicle_info import VehicleInfo


class PreparationError(RuntimeError):
    """The fleet could not be readied through MAVLink (a vehicle unreachable or refusing)."""


def prepare_fleet(scenario: Scenario, ports: dict[int, int], *, timeout: float = 30.0,
                  signing_key: bytes | None = None, report: Callable[[str], None] | None = None) -> float:
    """Upload, arm and start the fleet whose vehicle ``i`` listens on UDP ``ports[i]`` (127.0.0.1);
    returns the wall time it took, s. Raises :class:`PreparationError`."""
    # A ground station's client (pymavlink and its dialect), loaded only when the launcher acts as one.
    from common.mavlink.mission_item import MissionItem  # noqa: PLC0415
    from gcs.connection import GroundStation  # noqa: PLC0415
    from gcs.errors import GcsError  # noqa: PLC0415
    from vehicle.operator.commander import scenario_mission  # noqa: PLC0415

    say = report or (lambda _line: None)
    t0 = time.monotonic()
    items = [MissionItem(it.seq, it.frame, it.command, it.current, it.autocontinue, it.param1, it.param2,
                         it.param3, it.param4, it.x, it.y, it.z) for it in scenario_mission(scenario)]
    ids = sorted(ports)
    try:
        with GroundStation([f"udpout:127.0.0.1:{ports[i]}" for i in ids], signing_key=signing_key) as gcs:
            gcs.wait_for_vehicles(ids, timeout=timeout)
            first = gcs.vehicle(ids[0])
            first.upload_mission(items)
            say(f"mission of {len(items)} item{'' if len(items) == 1 else 's'} uploaded to vehicle {ids[0]}")
            for i in ids:
                gcs.vehicle(i).arm()
            first.mission_start()
            def flying(vs: dict[int, VehicleInfo]) -> bool:
                return all(i in vs and vs[i].armed and vs[i].mode == "AUTO" for i in ids)

            ready = gcs.wait_for(flying, timeout)
            if not ready:
                late = [i for i, v in gcs.vehicles().items() if not (v.armed and v.mode == "AUTO")]
                raise PreparationError(f"vehicles {late} not armed in AUTO after {timeout:.0f} s")
            say(f"{len(ids)} vehicles armed, mission started")
    except GcsError as exc:
        raise PreparationError(str(exc)) from exc
    return time.monotonic() - t0
