"""``shoal-sim``'s Zenoh edge: publishes sensor bundles and the clock, collects actuator commands.

Two clocks (:class:`common.scenario.ClockMode`):

* ``lockstep`` -- tick ``k`` is integrated only once every live vehicle has answered the bundle of
  tick ``k``. A vehicle silent for ``vehicle_timeout`` s of wall time (2.5 s at least) while others
  are heard (their answers, or the status each vehicle sends every second), or whose liveliness
  token vanished, is declared dead and gets zero thrust, so it cannot stall the fleet; when it
  answers a current bundle again it is revived. When *no* vehicle is heard at all, the fleet has
  lost its link to the simulator (or is restarting) -- some may have answered this tick just before
  it went: nobody is declared dead and the clock waits; once the first words come back, the silent
  ones are given twice ``vehicle_timeout`` (restored TCP links deliver seconds apart). Given a seed
  the run is deterministic: the truth log is bit-identical.
* ``realtime`` -- ticks follow the wall clock times ``speed``; each vehicle's latest command is held
  for at most ``vehicle_timeout`` s of wall time, after which the vehicle is declared dead.

The simulator is also the vehicles' acoustic medium: each answer carries the vehicle's NavState.
On the ``ideal`` medium every bundle of the next tick carries the NavStates received since the last
one (one encoded block for all the bundles of a tick; :mod:`common.wire`): a vehicle hears one
message a tick, and a lockstep bundle holds exactly the answers of the step before. On the
``acoustic`` medium (:mod:`common.acoustic`) a NavState goes into the water only in its sender's TDMA
slot, with the true ranges of its step, and each receiver's bundle carries what reaches that
receiver by the bundle's step (range loss, maximum range, latency plus range over the speed of
sound). Lockstep determinism holds through the delay: which answers exist at step ``k`` does not
depend on the wall clock (the clock waits for all of them), every delivery is a step computed from
them and the truth, and a bundle of step ``k`` is published only once the answers of ``k - 1`` are in,
so a message due at ``k`` is always in the bundle of ``k`` -- as in the lab runner, which uses the same
:class:`~common.acoustic.AcousticChannel`.

While the clock waits (for the vehicles at start, or for answers) the Clock is repeated every
``HEARTBEAT_S`` of wall time: a vehicle tells a waiting simulator from a lost one by it. The live set
is published as :class:`~common.wire.SimStatus` on every change and at 1 Hz.

``serve=True`` is the fleet service (``shoal-fleet up``): no end on arrival or with no live
vehicle, only on ``stop`` or the duration. ``resume=True`` continues the run of ``run_dir``'s truth
log from its last row (a restarted simulator), appending to it.

Zenoh callbacks only enqueue (no Zenoh calls, no blocking inside them); the loop below owns all state.
Malformed or wrong-version payloads are dropped and counted, never raised.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from common import wire
from common.acoustic import AcousticChannel
from common.inbox import Inbox
from common.scenario import ClockMode, CommsMedium
from sim.engine import SimEngine, TickResult
from sim.truthlog import TruthLog, last_state, write_world

log = logging.getLogger("shoal.sim")

_ALIVE = "alive"
_DATA = "data"

HEARTBEAT_S = 0.25  # s wall between Clock repeats while the clock waits
_RESEND_S = 1.0  # s wall between repeats of a bundle nobody has answered
#: s wall without a word from any vehicle (each sends its status every wire.STATUS_PERIOD_S) after
#: which the simulator takes their silence for a lost link, not for dead vehicles; a status late on
#: a loaded machine only delays a declaration.
_OUTAGE_S = 1.5 * wire.STATUS_PERIOD_S
#: s wall a lockstep vehicle is given at least, whatever its vehicle_timeout: long enough for a cut
#: right after the others' last words to be seen as one (their next status is then overdue).
_MIN_ANSWER_WAIT_S = _OUTAGE_S + wire.STATUS_PERIOD_S
_LATENESS_SAMPLES = 1 << 16  # realtime tick lateness kept for the percentiles (a ring)
#: s wall: the Clock goes out with a tick at most this often (plus the heartbeats while the clock
#: waits, and the final one). Every vehicle receives it, yet none needs it while bundles arrive (a
#: bundle says the simulator is alive too): at 50 ms it was a reception a tick for every realtime
#: vehicle, as many as the bundles. The launcher's progress shows it twice a second.
CLOCK_PERIOD_S = HEARTBEAT_S
_TRUTH = "truth"
#: Steps of true positions kept for the acoustic medium's ranges at transmission: a lockstep answer
#: is of the step just before, a realtime one a few steps late at most (older ones use the latest).
_POSITIONS_KEPT = 64


@dataclass
class SimStats:
    steps: int = 0
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    dropped_payloads: int = 0
    contacts: int = 0
    dead_vehicles: list[int] = field(default_factory=list)
    ended_by: str = ""
    resumed_from_step: int | None = None
    # realtime clock: how late the ticks were against the wall-clock schedule, s
    tick_lateness_p50_s: float | None = None
    tick_lateness_p99_s: float | None = None
    # realtime clock: s wall from a bundle's publication to the arrival of the command answering it,
    # and how many times a tick applied an older command because the answer to the last was not in
    answer_latency_p50_s: float | None = None
    answer_latency_p99_s: float | None = None
    late_answers: int = 0
    answers_due: int = 0
    start_wait_s: float = 0.0  # of wall_time_s, waiting for the vehicles before the first tick
    cpu_time_s: float = 0.0  # CPU time of the simulator process over wall_time_s (every thread)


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
        serve: bool = False,
        resume: bool = False,
        express: bool = False,
        direct_callbacks: bool = True,
        clock_period: float = CLOCK_PERIOD_S,
    ) -> None:
        sc = engine.scenario
        self.engine = engine
        self.session = session
        self.prefix = prefix
        self.clock = clock or sc.sim.clock
        self.speed = speed or sc.sim.speed
        self.vehicle_timeout = sc.sim.vehicle_timeout
        self.start_timeout = start_timeout
        self.serve = serve
        self.stop_when_arrived = stop_when_arrived and not serve
        self.duration = sc.sim.duration
        self.run_dir = run_dir
        self.stats = SimStats()
        self._resume_from = last_state(Path(run_dir), engine.n) if resume and run_dir is not None else None
        self._inbox: Inbox[tuple[str, str, Any]] = Inbox(direct=direct_callbacks)
        # The realtime clock takes the latest command at each tick: no need to be woken by each one.
        self._put = self._inbox.put if self.clock is ClockMode.LOCKSTEP else self._inbox.put_quiet
        self._ids = set(range(1, engine.n + 1))
        self._alive: set[int] = set()
        self._dead: set[int] = set()
        self._commands: dict[int, wire.ActuatorCommand] = {}
        self._heard: dict[int, float] = {}  # wall time of each vehicle's latest command
        self._last_word: dict[int, float] = {}  # wall time of each vehicle's latest command or status
        self._arrived: dict[int, bool] = {}
        self._relay: dict[int, wire.NavState] = {}  # NavStates heard since the last bundles
        self._relayed: dict[int, bytes] = {}  # receiver -> neighbours record last sent (for resends)
        # The acoustic medium's messages in the water, and the true positions of the recent steps.
        self._medium: AcousticChannel[wire.NavState] | None = (
            AcousticChannel(sc.comms, engine.n, sc.sim.control_rate, engine.seed)
            if sc.comms.medium is CommsMedium.ACOUSTIC else None)
        self._positions: dict[int, np.ndarray] = {}
        self._closed = False
        self._log = None
        self._last_heartbeat = 0.0
        self._clock_period = clock_period
        self._truth_wanted = True
        self._vid_of: dict[str, int] = {}  # key expression -> vehicle id
        self._last_status = 0.0
        self._status_sent: tuple[int, int] | None = None
        self._silent_since: float | None = None  # wall time since which no vehicle has been live
        self._lateness = np.zeros(_LATENESS_SAMPLES)
        self._late_count = 0
        self._sent_at: dict[int, float] = {}  # realtime: wall time each recent step's bundles went out
        self._answer_latency = np.zeros(_LATENESS_SAMPLES)
        self._answer_count = 0
        if run_dir is not None:
            self._log = TruthLog(run_dir, engine.n, append=self._resume_from is not None)
            write_world(Path(run_dir), engine)
        self._pubs = {i: session.declare_publisher(wire.key_sensors(i, prefix), express=express)
                      for i in self._ids}
        self._clock_pub = session.declare_publisher(wire.key_clock(prefix), express=express)
        self._status_pub = session.declare_publisher(wire.key_sim_status(prefix))
        self._truth_pub = session.declare_publisher(wire.key_truth(prefix))
        self._token = session.liveliness().declare_token(wire.key_sim_alive(prefix))
        self._subs: list[Any] = [
            *(session.declare_subscriber(key("*", prefix), self._inbox.handler(self._on_data))
              for key in (wire.key_actuators, wire.key_vehicle_status)),
            session.liveliness().declare_subscriber(wire.key_vehicle_alive("*", prefix),
                                                    self._inbox.handler(self._on_alive), history=True),
            # Nobody listening to the truth (the usual case: it is logged here): not even encoded.
            self._truth_pub.declare_matching_listener(self._inbox.handler(self._on_truth_matching)),
        ]
        # then the listener's word (zenoh-python's stub calls matching_status a bool: it is a MatchingStatus)
        self._truth_wanted = bool(getattr(self._truth_pub.matching_status, "matching", True))

    # ---- Zenoh callbacks: enqueue only ------------------------------------------------------------

    def _on_data(self, sample: zenoh.Sample) -> None:
        self._put((_DATA, str(sample.key_expr), (sample.payload.to_bytes(), time.monotonic())))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        self._inbox.put((_ALIVE, str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

    def _on_truth_matching(self, status: zenoh.MatchingStatus) -> None:
        self._inbox.put((_TRUTH, "", status.matching))

    # ---- inbox handling ----------------------------------------------------------------------------

    def _handle(self, item: tuple[str, str, Any]) -> None:
        kind, key, value = item
        if kind == _TRUTH:
            self._truth_wanted = bool(value)
            return
        vid = self._vid_of.get(key)
        if vid is None:
            try:
                vid = wire.vehicle_from_key(key)
            except wire.WireError:
                self.stats.dropped_payloads += 1
                return
            if len(self._vid_of) < 4 * len(self._ids) + 64:  # bounded: keys come from the network
                self._vid_of[key] = vid
        if vid not in self._ids:
            self.stats.dropped_payloads += 1
            return
        if kind == _ALIVE:
            if value:
                self._alive.add(vid)
                if vid in self._dead:
                    # Revived by its first answer to a current bundle, not by the token: a restarted
                    # vehicle missed the bundle now pending, and waiting for it would stall the clock.
                    log.info("vehicle %d is back on the network", vid)
            else:
                self._alive.discard(vid)
                self._declare_dead(vid, "liveliness token lost")
            return
        payload, received = value
        try:
            msg = wire.decode(payload)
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
                self._heard[vid] = received
                self._arrived[vid] = msg.arrived
                if msg.state is not None and (self._medium is None
                                              or self._medium.may_send(vid, msg.state.step)):
                    self._relay[vid] = msg.state
                sent = self._sent_at.get(msg.step)
                if sent is not None and (prev is None or msg.step > prev.step):
                    self._answer_latency[self._answer_count % _LATENESS_SAMPLES] = received - sent
                    self._answer_count += 1
            if vid in self._dead and msg.step >= self.engine.step:
                log.info("vehicle %d answered again: revived", vid)
                self._dead.discard(vid)
            self._last_word[vid] = received
        elif isinstance(msg, wire.VehicleStatus):
            self._last_word[vid] = received
        else:
            self.stats.dropped_payloads += 1

    def _declare_dead(self, vid: int, why: str) -> None:
        if vid not in self._dead:
            log.warning("vehicle %d declared dead: %s", vid, why)
            self._dead.add(vid)
            self.stats.dead_vehicles = sorted(set(self.stats.dead_vehicles) | {vid})

    def _drain(self, timeout: float) -> None:
        self._inbox.drain(self._handle, timeout)

    def _wait(self, timeout: float) -> None:
        """Drain for up to ``timeout`` s while the clock waits, repeating the Clock as a heartbeat."""
        now = time.monotonic()
        if now - self._last_heartbeat >= HEARTBEAT_S:
            self._last_heartbeat = now
            self._clock_pub.put(wire.encode(wire.Clock(self.engine.step, self.engine.t)))
        self._publish_status()
        self._drain(min(timeout, HEARTBEAT_S))

    def _publish_status(self) -> None:
        """SimStatus on a change of the live set, and every ``wire.STATUS_PERIOD_S``."""
        live = sum(1 << (v - 1) for v in self._live())
        dead = sum(1 << (v - 1) for v in self._dead)
        now = time.monotonic()
        if (live, dead) != self._status_sent or now - self._last_status >= wire.STATUS_PERIOD_S:
            self._status_sent, self._last_status = (live, dead), now
            self._status_pub.put(wire.encode(wire.SimStatus(self.engine.step, self.engine.t, live, dead,
                                                            os.getpid())))

    # ---- main loop ---------------------------------------------------------------------------------

    def _relay_states(self, step: int, positions: np.ndarray) -> None:
        """The neighbours records of the bundles of ``step``: the NavStates heard since the last
        bundles (ideal medium), or what the acoustic medium delivers to each receiver by ``step``."""
        if self._medium is None:
            block = wire.encode_neighbours([self._relay[v] for v in sorted(self._relay)])
            self._relayed = dict.fromkeys(self._ids, block)
        else:
            self._positions[step] = positions.copy()
            for s in [s for s in self._positions if s <= step - _POSITIONS_KEPT]:
                del self._positions[s]
            for v in sorted(self._relay):
                msg = self._relay[v]
                self._medium.send(v, msg.step, msg, self._positions.get(msg.step, positions))
            self._relayed = {v: wire.encode_neighbours([m for _, m in self._medium.receive(v, step)])
                             for v in self._ids}
        self._relay = {}

    def _publish(self, result: TickResult, answered: int, *, log_truth: bool = True) -> None:
        self._relay_states(result.truth.step, result.truth.eta[:, :3])
        for b in result.bundles:
            self._pubs[b.vehicle].put(wire.encode_bundle(replace(b, answered=answered),
                                                         self._relayed[b.vehicle]))
        now = time.monotonic()
        if self.clock is ClockMode.REALTIME:
            self._sent_at[result.truth.step] = now
            self._sent_at.pop(result.truth.step - 8, None)
        if now - self._last_heartbeat >= self._clock_period:
            self._clock_pub.put(wire.encode(wire.Clock(result.truth.step, result.truth.t)))
            self._last_heartbeat = now
        if self._truth_wanted:
            self._truth_pub.put(wire.encode(result.truth))
        self._publish_status()
        if self._log is not None and log_truth:
            tr = result.truth
            self._log.append(tr.step, tr.t, tr.eta, tr.nu, tr.tau)
            self._log.contacts(result.contacts)
        self.stats.contacts += len(result.contacts)

    def _wait_for_vehicles(self, stop: threading.Event) -> None:
        deadline = time.monotonic() + self.start_timeout
        while self._alive != self._ids and time.monotonic() < deadline and not stop.is_set():
            self._wait(deadline - time.monotonic())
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
        realtime = self.clock is ClockMode.REALTIME
        for vid, cmd in self._commands.items():
            if vid in self._dead:
                continue
            if not realtime and cmd.step != step:
                continue
            if realtime:
                self.stats.answers_due += 1
                self.stats.late_answers += cmd.step < step
            tau[vid - 1] = cmd.tau
            mask |= 1 << (vid - 1)
        return tau, mask

    def _await_answers(self, result: TickResult, answered: int, stop: threading.Event) -> None:
        """Lockstep: wait until every live vehicle has answered the bundle of ``result``."""
        step = result.truth.step
        started = last_resend = time.monotonic()
        waiting_logged = False
        while not stop.is_set():
            live = self._live()
            pending = [v for v in live if (c := self._commands.get(v)) is None or c.step < step]
            if not pending:
                return
            now = time.monotonic()
            # No vehicle heard at all -- no answer, and not even the status each sends every second:
            # the link is down (or the fleet restarting), not one broken vehicle. Some may have
            # answered this step just before the link went.
            quiet = self._fleet_quiet(now)
            if waiting_logged and (quiet or len(pending) == len(live)):
                # The time a silent vehicle is given runs from the fleet's first word after the
                # outage (a restored link delivers the vehicles' messages one by one).
                started = now
            waited = now - started
            # After an outage the links come back one by one: TCP's retransmission back-off delivers
            # each up to about as long after the first as the outage lasted, so the silent ones are
            # given twice the timeout then.
            limit = max(2.0 * self.vehicle_timeout if waiting_logged else self.vehicle_timeout,
                        _MIN_ANSWER_WAIT_S)
            if len(pending) < len(live) and not quiet and waited >= limit:
                for v in pending:
                    self._declare_dead(v, f"no answer to step {step} within {limit:g} s")
                return
            if (quiet or len(pending) == len(live)) and waited >= self.vehicle_timeout and not waiting_logged:
                waiting_logged = True
                log.warning("step %d unanswered for %.1f s, no vehicle heard: the clock waits", step, waited)
            if now - last_resend >= _RESEND_S:
                # A bundle published while a link was down is gone: send it again (receivers drop
                # the copies of a step they have), else both sides would wait for each other.
                last_resend = now
                self._resend(result, answered, pending)
            self._wait(max(min(limit - waited, _RESEND_S), 0.01))

    def _fleet_quiet(self, now: float) -> bool:
        """Whether no live vehicle has said anything (an answer or its status) for ``_OUTAGE_S``."""
        heard = [self._last_word.get(v, 0.0) for v in self._live()]
        return not heard or now - max(heard) >= _OUTAGE_S

    def _resend(self, result: TickResult, answered: int, vehicles: list[int] | set[int]) -> None:
        for b in result.bundles:
            if b.vehicle in vehicles:
                self._pubs[b.vehicle].put(wire.encode_bundle(replace(b, answered=answered),
                                                             self._relayed.get(b.vehicle, b"")))

    def _await_any(self, result: TickResult, answered: int, stop: threading.Event) -> bool:
        """No vehicle is live: wait for one to answer ``result``'s bundles (sent again every
        ``_RESEND_S``, so a vehicle that (re)joins gets them). False if the run is over instead."""
        last_resend = 0.0
        while not stop.is_set():
            if self._live():
                return True
            if self._no_vehicles_left():
                return False
            now = time.monotonic()
            if now - last_resend >= _RESEND_S:
                last_resend = now
                self._resend(result, answered, self._ids)
            self._wait(HEARTBEAT_S)
        return True

    def _expire_silent(self) -> None:
        """Realtime: a vehicle whose latest command is older than ``vehicle_timeout`` is dead."""
        now = time.monotonic()
        for v in self._live():
            heard = self._heard.get(v)
            if heard is not None and now - heard > self.vehicle_timeout:
                self._declare_dead(v, f"no command for {self.vehicle_timeout} s")

    def _no_vehicles_left(self) -> bool:
        """No live vehicle for ``start_timeout`` s (a grace for a restart or a reconnection); never
        when serving."""
        if self._live():
            self._silent_since = None
            return False
        now = time.monotonic()
        if self._silent_since is None:
            self._silent_since = now
        return not self.serve and now - self._silent_since >= self.start_timeout

    def _lateness_percentiles(self) -> None:
        k = min(self._late_count, _LATENESS_SAMPLES)
        if k:
            p50, p99 = np.percentile(self._lateness[:k], [50.0, 99.0])
            self.stats.tick_lateness_p50_s, self.stats.tick_lateness_p99_s = float(p50), float(p99)
        k = min(self._answer_count, _LATENESS_SAMPLES)
        if k:
            p50, p99 = np.percentile(self._answer_latency[:k], [50.0, 99.0])
            self.stats.answer_latency_p50_s, self.stats.answer_latency_p99_s = float(p50), float(p99)

    def _all_arrived(self) -> bool:
        live = self._live()
        return bool(live) and all(self._arrived.get(v, False) for v in live)

    def run(self, stop: threading.Event | None = None) -> SimStats:
        """Run until ``duration``, until every live vehicle reports arrival, or until ``stop`` is set."""
        stop = stop or threading.Event()
        wall0 = time.monotonic()
        cpu0 = time.process_time()
        # The state the clock starts from, before the wait: the Clock repeated meanwhile says so (a
        # restarted simulator's is the resumed step, not 0).
        if self._resume_from is not None:
            step, eta, nu = self._resume_from
            log.info("resuming the run of %s at step %d", self.run_dir, step)
            self.stats.resumed_from_step = step
            result = self.engine.resume(step, eta, nu)
        else:
            result = self.engine.initial()
        t0 = result.truth.t
        self._wait_for_vehicles(stop)
        self.stats.start_wait_s = time.monotonic() - wall0
        log_truth = self._resume_from is None  # the resumed row is in the log already
        answered = 0
        arrived_since: float | None = None
        period = 1.0 / (self.engine.scenario.sim.control_rate * self.speed)
        next_tick = time.monotonic()
        last_report = time.monotonic()
        ended_by = "duration"
        try:
            while True:
                self._publish(result, answered, log_truth=log_truth)
                log_truth = True
                step = result.truth.step
                if stop.is_set():
                    ended_by = "stopped"
                    break
                if result.truth.t >= self.duration - 1e-9:
                    break
                if not self._live():
                    if not self._await_any(result, answered, stop):
                        ended_by = "no live vehicles"
                        break
                    next_tick = time.monotonic()
                if self.clock is ClockMode.LOCKSTEP:
                    self._await_answers(result, answered, stop)
                else:
                    next_tick += period
                    while (left := next_tick - time.monotonic()) > 0 and not stop.is_set():
                        self._drain(left)
                    self._drain(0.0)
                    late = time.monotonic() - next_tick
                    self._lateness[self._late_count % _LATENESS_SAMPLES] = late
                    self._late_count += 1
                    if late > 1.0:  # far behind (a stall): catch up with the wall clock, do not race
                        next_tick = time.monotonic()
                    self._expire_silent()
                # Arrival as the answers to this tick report it (the lab runner's rule: the run ends
                # on the tick whose commands all say "arrived" for settle_time).
                if self.stop_when_arrived and self._all_arrived():
                    arrived_since = result.truth.t if arrived_since is None else arrived_since
                    if result.truth.t - arrived_since >= self.engine.scenario.mission.settle_time:
                        ended_by = "arrived"
                        break
                else:
                    arrived_since = None
                tau, answered = self._thrust(step)
                result = self.engine.tick(tau)
                now = time.monotonic()
                if now - last_report >= 5.0:
                    last_report = now
                    log.info("t=%.1f s  rtf=%.1f  live=%s  dropped=%d", result.truth.t,
                             (result.truth.t - t0) / max(now - wall0, 1e-9), sorted(self._live()),
                             self.stats.dropped_payloads)
        finally:
            self._clock_pub.put(wire.encode(wire.Clock(self.engine.step, self.engine.t, running=False)))
            self.stats.steps = self.engine.step
            self.stats.sim_time_s = self.engine.t
            self.stats.wall_time_s = time.monotonic() - wall0
            self.stats.cpu_time_s = time.process_time() - cpu0
            self.stats.ended_by = ended_by
            self._lateness_percentiles()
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

