"""``shoal-sim``'s Zenoh edge: publishes sensor bundles and the clock, collects actuator commands.

Two clocks (:class:`common.scenario.ClockMode`):

* ``lockstep`` -- tick ``k`` is integrated only once every live vehicle has answered the bundle of
  tick ``k``. A vehicle silent for ``vehicle_timeout`` s of wall time (or whose liveliness token
  vanished) is declared dead and gets zero thrust, so it cannot stall the fleet; if it answers again
  it is revived. Given a seed the run is deterministic: the truth log is bit-identical.
* ``realtime`` -- ticks follow the wall clock times ``speed``; each vehicle's latest command is held.

Zenoh callbacks only enqueue (no Zenoh calls, no blocking inside them); the loop below owns all state.
Malformed or wrong-version payloads are dropped and counted, never raised.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from common import wire
from common.inbox import drain
from common.scenario import ClockMode
from sim.engine import SimEngine, TickResult
from sim.truthlog import TruthLog, write_world

log = logging.getLogger("shoal.sim")

_ALIVE = "alive"
_DATA = "data"


@dataclass
class SimStats:
    steps: int = 0
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    dropped_payloads: int = 0
    contacts: int = 0
    dead_vehicles: list[int] = field(default_factory=list)
    ended_by: str = ""


class SimServer:
    """Runs a :class:`SimEngine` against vehicle processes over a Zenoh session."""

    def __init__(
        self,
        engine: SimEngine,
        session: zenoh.Session,
        *,
        prefix: str = wire.DEFAULT_PREFIX,
        run_dir: Path | None = None,
        clock: ClockMode | None = None,
        speed: float | None = None,
        start_timeout: float = 30.0,
        stop_when_arrived: bool = True,
    ) -> None:
        sc = engine.scenario
        self.engine = engine
        self.session = session
        self.prefix = prefix
        self.clock = clock or sc.sim.clock
        self.speed = speed or sc.sim.speed
        self.vehicle_timeout = sc.sim.vehicle_timeout
        self.start_timeout = start_timeout
        self.stop_when_arrived = stop_when_arrived
        self.duration = sc.sim.duration
        self.run_dir = run_dir
        self.stats = SimStats()
        self._inbox: queue.Queue[tuple[str, str, Any]] = queue.Queue()
        self._ids = set(range(1, engine.n + 1))
        self._alive: set[int] = set()
        self._dead: set[int] = set()
        self._commands: dict[int, wire.ActuatorCommand] = {}
        self._arrived: dict[int, bool] = {}
        self._closed = False
        self._log = None
        if run_dir is not None:
            self._log = TruthLog(run_dir, engine.n)
            write_world(Path(run_dir), engine)
        self._pubs = {i: session.declare_publisher(wire.key_sensors(i, prefix)) for i in self._ids}
        self._clock_pub = session.declare_publisher(wire.key_clock(prefix))
        self._truth_pub = session.declare_publisher(wire.key_truth(prefix))
        self._token = session.liveliness().declare_token(wire.key_sim_alive(prefix))
        self._subs = [
            session.declare_subscriber(wire.key_actuators("*", prefix), self._on_data),
            session.declare_subscriber(wire.key_nav("*", prefix), self._on_data),
            session.liveliness().declare_subscriber(wire.key_vehicle_alive("*", prefix),
                                                    self._on_alive, history=True),
        ]

    # ---- Zenoh callbacks: enqueue only ------------------------------------------------------------

    def _on_data(self, sample: zenoh.Sample) -> None:
        self._inbox.put((_DATA, str(sample.key_expr), sample.payload.to_bytes()))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        self._inbox.put((_ALIVE, str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

    # ---- inbox handling ----------------------------------------------------------------------------

    def _handle(self, item: tuple[str, str, Any]) -> None:
        kind, key, value = item
        try:
            vid = wire.vehicle_from_key(key)
        except wire.WireError:
            self.stats.dropped_payloads += 1
            return
        if vid not in self._ids:
            self.stats.dropped_payloads += 1
            return
        if kind == _ALIVE:
            if value:
                self._alive.add(vid)
                if vid in self._dead:
                    log.info("vehicle %d is back", vid)
                    self._dead.discard(vid)
            else:
                self._alive.discard(vid)
                self._declare_dead(vid, "liveliness token lost")
            return
        try:
            msg = wire.decode(value)
        except wire.WireError as exc:
            self.stats.dropped_payloads += 1
            log.debug("dropped payload on %s: %s", key, exc)
            return
        if getattr(msg, "vehicle", None) != vid:
            self.stats.dropped_payloads += 1
            return
        if isinstance(msg, wire.ActuatorCommand):
            prev = self._commands.get(vid)
            if prev is None or msg.step >= prev.step:
                self._commands[vid] = msg
            if vid in self._dead and msg.step >= self.engine.step:
                log.info("vehicle %d answered again: revived", vid)
                self._dead.discard(vid)
        elif isinstance(msg, wire.NavState):
            self._arrived[vid] = bool(msg.flags & 1)
        else:
            self.stats.dropped_payloads += 1

    def _declare_dead(self, vid: int, why: str) -> None:
        if vid not in self._dead:
            log.warning("vehicle %d declared dead: %s", vid, why)
            self._dead.add(vid)
            self.stats.dead_vehicles = sorted(set(self.stats.dead_vehicles) | {vid})

    def _drain(self, timeout: float) -> None:
        drain(self._inbox, self._handle, timeout)

    # ---- main loop ---------------------------------------------------------------------------------

    def _publish(self, result: TickResult, answered: int) -> None:
        for b in result.bundles:
            self._pubs[b.vehicle].put(wire.encode(replace(b, answered=answered)))
        self._clock_pub.put(wire.encode(wire.Clock(result.truth.step, result.truth.t)))
        self._truth_pub.put(wire.encode(result.truth))
        if self._log is not None:
            tr = result.truth
            self._log.append(tr.step, tr.t, tr.eta, tr.nu, tr.tau)
            self._log.contacts(result.contacts)
        self.stats.contacts += len(result.contacts)

    def _wait_for_vehicles(self, stop: threading.Event) -> None:
        deadline = time.monotonic() + self.start_timeout
        while self._alive != self._ids and time.monotonic() < deadline and not stop.is_set():
            self._drain(min(0.1, deadline - time.monotonic()))
        for vid in sorted(self._ids - self._alive):
            self._declare_dead(vid, f"not up after {self.start_timeout:.0f} s")
        log.info("vehicles up: %s", sorted(self._alive))

    def _live(self) -> set[int]:
        return self._ids - self._dead

    def _thrust(self, step: int) -> tuple[np.ndarray, int]:
        """Commands for ``step`` -- each live vehicle's answer (lockstep) or latest command (realtime)
        -- and the bit mask of the vehicles whose command was applied."""
        tau = np.zeros((self.engine.n, 5))
        mask = 0
        for vid, cmd in self._commands.items():
            if vid in self._dead:
                continue
            if self.clock is ClockMode.LOCKSTEP and cmd.step != step:
                continue
            tau[vid - 1] = cmd.tau
            mask |= 1 << (vid - 1)
        return tau, mask

    def _await_answers(self, step: int, stop: threading.Event) -> None:
        started = time.monotonic()
        while not stop.is_set():
            pending = [v for v in self._live()
                       if (c := self._commands.get(v)) is None or c.step < step]
            if not pending:
                return
            waited = time.monotonic() - started
            if waited >= self.vehicle_timeout:
                for v in pending:
                    self._declare_dead(v, f"no answer to step {step} within {self.vehicle_timeout} s")
                return
            self._drain(min(0.05, self.vehicle_timeout - waited))

    def _all_arrived(self) -> bool:
        live = self._live()
        return bool(live) and all(self._arrived.get(v, False) for v in live)

    def run(self, stop: threading.Event | None = None) -> SimStats:
        """Run until ``duration``, until every live vehicle reports arrival, or until ``stop`` is set."""
        stop = stop or threading.Event()
        wall0 = time.monotonic()
        self._wait_for_vehicles(stop)
        result = self.engine.initial()
        answered = 0
        arrived_since: float | None = None
        period = 1.0 / (self.engine.scenario.sim.control_rate * self.speed)
        next_tick = time.monotonic()
        last_report = time.monotonic()
        ended_by = "duration"
        try:
            while True:
                self._publish(result, answered)
                step = result.truth.step
                if stop.is_set():
                    ended_by = "stopped"
                    break
                if result.truth.t >= self.duration - 1e-9:
                    break
                if self.stop_when_arrived and self._all_arrived():
                    arrived_since = result.truth.t if arrived_since is None else arrived_since
                    if result.truth.t - arrived_since >= self.engine.scenario.mission.settle_time:
                        ended_by = "arrived"
                        break
                else:
                    arrived_since = None
                if not self._live():
                    ended_by = "no live vehicles"
                    break
                if self.clock is ClockMode.LOCKSTEP:
                    self._await_answers(step, stop)
                else:
                    next_tick += period
                    while (left := next_tick - time.monotonic()) > 0 and not stop.is_set():
                        self._drain(left)
                    self._drain(0.0)
                tau, answered = self._thrust(step)
                result = self.engine.tick(tau)
                now = time.monotonic()
                if now - last_report >= 5.0:
                    last_report = now
                    log.info("t=%.1f s  rtf=%.1f  live=%s  dropped=%d", result.truth.t,
                             result.truth.t / max(now - wall0, 1e-9), sorted(self._live()),
                             self.stats.dropped_payloads)
        finally:
            self._clock_pub.put(wire.encode(wire.Clock(self.engine.step, self.engine.t, running=False)))
            self.stats.steps = self.engine.step
            self.stats.sim_time_s = self.engine.t
            self.stats.wall_time_s = time.monotonic() - wall0
            self.stats.ended_by = ended_by
            self.close()
        return self.stats

    def close(self) -> None:
        """Flush the log, write ``sim_stats.json`` and undeclare everything; idempotent."""
        if self._closed:
            return
        self._closed = True
        if self._log is not None:
            self._log.close()
            if self.run_dir is not None:
                (Path(self.run_dir) / "sim_stats.json").write_text(json.dumps(asdict(self.stats), indent=2))
        for s in self._subs:
            s.undeclare()
        self._subs = []
        self._token.undeclare()

