"""The launcher's own view of a running fleet, from a Zenoh session of its own: the sim clock, the
simulator's live set (``SimStatus``), each vehicle's state (``VehicleStatus``) and the liveliness
tokens. Callbacks only enqueue; :meth:`FleetWatch.poll` applies what arrived and returns it as
events for the launcher to report.
"""

from __future__ import annotations

import logging
import queue
from dataclasses import dataclass
from typing import Any

import zenoh

from common import wire
from common.zenoh_config import ZenohSettings

log = logging.getLogger("shoal.fleet")


@dataclass(frozen=True)
class FleetEvent:
    """Something the launcher reports: ``vehicle`` 0 is the simulator."""

    vehicle: int
    text: str


class FleetWatch:
    """Latest clock, live set, vehicle states and tokens of the fleet under ``prefix``, from a
    session connected to ``endpoint`` (the simulator's) and, if given, listening on ``listen``."""

    def __init__(self, endpoint: str, prefix: str, n_vehicles: int, *, listen: str | None = None) -> None:
        self.n = n_vehicles
        self.t = 0.0
        self.step = 0
        self.sim_up = False
        self.clock_stopped = False  # the simulator's last Clock said the run is over
        self.tokens: set[int] = set()  # vehicles whose liveliness token is up
        self.states: dict[int, wire.VehicleState] = {}
        self.mavlink_ports: dict[int, int] = {}
        self.pids: dict[int, int] = {}  # the pid each process reports in its status (0: the simulator)
        self.declared_dead: set[int] = set()
        self._q: queue.Queue[tuple[str, str, Any]] = queue.Queue()
        self._session = ZenohSettings(connect=(endpoint,), listen=(listen,) if listen else ()).open()
        s = self._session
        self._subs = [
            s.declare_subscriber(wire.key_clock(prefix), self._on("data")),
            s.declare_subscriber(wire.key_sim_status(prefix), self._on("data")),
            s.declare_subscriber(wire.key_vehicle_status("*", prefix), self._on("data")),
            s.liveliness().declare_subscriber(wire.key_sim_alive(prefix), self._on("sim_token"),
                                              history=True),
            s.liveliness().declare_subscriber(wire.key_vehicle_alive("*", prefix), self._on("token"),
                                              history=True),
        ]

    def _on(self, kind: str) -> Any:
        def callback(sample: zenoh.Sample) -> None:
            value: Any = (sample.kind == zenoh.SampleKind.PUT if kind != "data"
                          else sample.payload.to_bytes())
            self._q.put((kind, str(sample.key_expr), value))
        return callback

    def poll(self) -> list[FleetEvent]:
        """Apply everything received since the last call; the events it amounts to."""
        events: list[FleetEvent] = []
        while True:
            try:
                kind, key, value = self._q.get_nowait()
            except queue.Empty:
                return events
            if kind == "sim_token":
                if value != self.sim_up:
                    events.append(FleetEvent(0, "up" if value else "gone from the network"))
                self.sim_up = value
            elif kind == "token":
                try:
                    vid = wire.vehicle_from_key(key)
                except wire.WireError:
                    continue
                if value and vid not in self.tokens:
                    self.tokens.add(vid)
                elif not value and vid in self.tokens:
                    self.tokens.discard(vid)
                    events.append(FleetEvent(vid, "left the network"))
            else:
                events += self._data(value)

    def _data(self, raw: bytes) -> list[FleetEvent]:
        try:
            msg = wire.decode(raw)
        except wire.WireError:
            return []
        if isinstance(msg, wire.Clock):
            self.t, self.step = msg.t, msg.step
            self.clock_stopped = not msg.running
        elif isinstance(msg, wire.SimStatus):
            if msg.pid:
                self.pids[0] = msg.pid
            dead = {v for v in range(1, self.n + 1) if msg.dead >> (v - 1) & 1}
            events = [FleetEvent(v, "declared dead by the simulator")
                      for v in sorted(dead - self.declared_dead)]
            events += [FleetEvent(v, "rejoined: the simulator flies it again")
                       for v in sorted(self.declared_dead - dead)]
            self.declared_dead = dead
            return events
        elif isinstance(msg, wire.VehicleStatus) and 1 <= msg.vehicle <= self.n:
            before = self.states.get(msg.vehicle)
            self.states[msg.vehicle] = msg.state
            if msg.mavlink_port:
                self.mavlink_ports[msg.vehicle] = msg.mavlink_port
            if msg.pid:
                self.pids[msg.vehicle] = msg.pid
            if before is not None and before is not msg.state:
                return [FleetEvent(msg.vehicle, f"{before.name.lower()} -> {msg.state.name.lower()}")]
            if before is None and msg.state is not wire.VehicleState.WAITING:
                # First heard already past waiting (its first status went out after the first
                # bundle): its state, so that no vehicle's start goes unreported.
                return [FleetEvent(msg.vehicle, msg.state.name.lower())]
        return []

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._session.close()
