"""One vehicle process's loop (``shoal-vehicle``): sensor bundle in, navigation state and thrust out.

Per sensor bundle of step ``k`` the node

1. feeds the bundle to its :class:`~vehicle.navigation.estimator.NavigationEstimator` and its sonar fan to its
   :class:`~vehicle.navigation.perception.ObstacleMemory` (the vehicle knows the world only through these),
2. builds a :class:`~vehicle.guidance.autopilot.FleetView` from the latest :class:`~common.wire.NavState`
   heard of each neighbour, predicted to this tick (:mod:`vehicle.guidance.neighbour_prediction`). They
   come in the bundle itself (``SensorBundle.neighbours``): the simulator plays the acoustic medium
   (:mod:`common.acoustic`) and relays the answers of step ``k - 1`` with the bundles of step ``k`` --
   on the ideal medium every one of them, the lab runner's one-tick delay; on the acoustic medium
   those of the TDMA slot, with the bundle of the tick they arrive at -- so a lockstep run is
   deterministic however loaded the machine is, with nothing to wait for,
3. runs :class:`~vehicle.guidance.autopilot.FormationAutopilot` for its own fleet row and answers with its
   ActuatorCommand of step ``k``, which carries its NavState of step ``k`` for the simulator to relay.

Faults (:class:`~common.wire.VehicleState`, published as ``VehicleStatus``):

* the simulator's liveliness token vanishes, or neither a bundle nor a Clock (the simulator repeats
  it while its clock waits) arrives for ``sim_timeout`` s of wall time: ``SIM_LOST``. The vehicle
  commands zero thrust and waits; it does not exit. When bundles flow again it carries on; if the
  simulator is a new one (its token came back, or the steps went backwards) or the steps jumped by
  more than ``_MAX_GAP_S`` of sim time, the vehicle re-initialises its estimator from its sensors;
* a vehicle that joins a run under way (its first bundle is not step 0: it was restarted) does not
  know where the plant has taken it. It answers with zero thrust and a NavState flagged
  ``FLAG_NO_FIX`` (``INITIALISING``) until its first USBL or GPS fix starts its estimator, and takes
  the formation's waypoint from its neighbours' messages;
* a neighbour not heard for ``[comms] timeout`` s of sim time, or whose latest message was lost,
  leaves this vehicle's consensus graph until it is heard again.

Zenoh callbacks only enqueue; the loop in :meth:`VehicleNode.run` owns every piece of state.
Malformed payloads are dropped and counted. With ``[comms] loss_probability > 0`` each neighbour
message is dropped deterministically (a hash of seed, sender and step, the same for every receiver),
so a lossy lockstep run is still reproducible and the receiver knows the sender was not heard.
"""

from __future__ import annotations

import json
import logging
import os
import struct
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
import zenoh

from common import wire
from common.acoustic import message_lost
from common.auv_model import FloatArray, VehicleParams
from common.inbox import Inbox
from common.mavlink.mission_item import MissionItem
from common.scenario import CommsMedium, Scenario
from vehicle.guidance.autopilot import FleetView, FormationAutopilot
from vehicle.guidance.neighbour_prediction import NEVER, neighbour_known, predict_positions
from vehicle.guidance.route_guide import Plan
from vehicle.guidance.route_planner import warm_up as warm_planner
from vehicle.mavlink.link import MavlinkSettings
from vehicle.navigation.front_end import LAUNCH_POSITION_STD, NavOutput, VehicleNav
from vehicle.navigation.sonar_map import Cells
from vehicle.operator.commander import NavSnapshot
from vehicle.operator.modes import FlightMode
from vehicle.process.operations import MAVLINK_TAG, Operations

log = logging.getLogger("shoal.vehicle")

_SENSORS = "sensors"
_CLOCK = "clock"
_SIM_ALIVE = "sim_alive"
_MISSION = "mission"
_COMMAND = "command"
_MISSION_QUERY = "mission_query"

FLAG_ARRIVED = 1 << 0
FLAG_OBSTACLE = 1 << 1
FLAG_NO_FIX = 1 << 2  # the sender has no position estimate yet: its position is not to be used
FLAG_IN_FORMATION = 1 << 3  # the sender flies the formation (armed, AUTO or GUIDED)
WAYPOINT_SHIFT = 8  # bits 8..15 of NavState.flags: index of the waypoint the vehicle heads for
MISSION_SHIFT = 16  # bits 16..31: the formation mission's version (mod 2^16) that waypoint is of
_MISSION_MASK = 0xFFFF
_MISSION_ASK_S = 2.0  # s wall between two queries for the formation's mission (and a query's timeout)

_MAX_GAP_S = 2.0  # s of sim time: a longer gap between bundles restarts the estimator from a fix
_ZERO_TAU = (0.0, 0.0, 0.0, 0.0, 0.0)

_NAV_ROW = struct.Struct("<4d")  # t, n, e, d of the estimate


@dataclass
class NodeStats:
    """Counters of one vehicle run, logged at exit."""

    steps: int = 0
    dropped_payloads: int = 0
    comms_dropped: int = 0
    sim_lost: int = 0  # times the simulator was lost
    reinitialised: int = 0  # times the estimator restarted from a fix
    ended_by: str = ""
    cpu_time_s: float = 0.0  # CPU time of the process (every thread) during run()


@dataclass
class _Neighbour:
    """What this vehicle has heard of one neighbour."""

    latest: wire.NavState | None = None  # its latest message heard, as of the last settled tick
    lost_step: int = NEVER  # step of its latest message known lost (message_lost)
    # heard but not yet settled, as (tick of the bundle it came with, its step, it or None if lost):
    # on the realtime clock a bundle may come in before the tick before it is flown
    waiting: list[tuple[int, int, wire.NavState | None]] = field(default_factory=list)


class VehicleNode:
    """The estimator, perception and autopilot of vehicle ``vehicle_id`` behind a Zenoh session.

    Parameters
    ----------
    scenario : Scenario
        The vehicle reads its start, the mission, the formation, the controller, the comms settings
        and its sensors' datasheet; never the obstacles.
    vehicle_id : int
        1-based id (fleet row ``vehicle_id - 1``).
    session : zenoh.Session
        An open session; the caller owns (and closes) it.
    prefix : str
        Key-expression prefix of the fleet.
    params : VehicleParams, optional
        The controller's vehicle model (default: the shipped REMUS 100 file).
    run_dir : Path, optional
        If given, the estimated position per tick is appended to ``run_dir/nav_<id>.bin``.
    sim_timeout : float
        s of wall time without a bundle or a Clock after which the simulator is taken as lost.
    mavlink : MavlinkSettings, optional
        The vehicle's MAVLink endpoint (default: port 14560 + id, telemetry to 127.0.0.1:14550).
    arm_on_start : bool
        Arm and fly the scenario's mission (AUTO) from the first tick, with no ground station (the
        arming checks still apply).
    express : bool
        Publish the command as a Zenoh express message (on its own, no batching).
    direct_callbacks : bool
        Run the Zenoh callbacks in Zenoh's receiving thread (:class:`common.inbox.Inbox`).
    """

    def __init__(
        self,
        scenario: Scenario,
        vehicle_id: int,
        session: zenoh.Session,
        prefix: str = wire.DEFAULT_PREFIX,
        params: VehicleParams | None = None,
        *,
        run_dir: Path | None = None,
        sim_timeout: float = 1.0,
        flush_interval: float = 1.0,
        mavlink: MavlinkSettings | None = None,
        arm_on_start: bool = False,
        express: bool = False,
        direct_callbacks: bool = True,
    ) -> None:
        n = scenario.n_vehicles
        if not 1 <= vehicle_id <= n:
            raise ValueError(f"vehicle id {vehicle_id} out of range 1..{n}")
        params = params or VehicleParams.from_toml()
        self.scenario = scenario
        self.id = vehicle_id
        self.row = vehicle_id - 1
        self.n = n
        self.prefix = prefix
        self.sim_timeout = sim_timeout
        self.stats = NodeStats()
        self.state = wire.VehicleState.WAITING
        self._params = params
        self.nav = VehicleNav(scenario, self.row)
        self.autopilot = FormationAutopilot(scenario, np.array([self.row]), params)
        self.autopilot.attach_maps([self.nav.map])
        self._seed = scenario.sim.seed
        self._loss = scenario.comms.loss_probability
        self._dt = 1.0 / scenario.sim.control_rate
        self._stale_steps = round(scenario.comms.timeout * scenario.sim.control_rate)
        # The ideal medium's view is every neighbour one tick old, as the paper's law is flown; its
        # stand-ins under faults (a silent neighbour, the realtime clock) stay as they were.
        self._predict = scenario.comms.medium is CommsMedium.ACOUSTIC
        self._max_gap = round(_MAX_GAP_S * scenario.sim.control_rate)
        # Defaults of the fleet view for neighbours never heard of: their starts and first-leg slots,
        # as in the lab runner (masked out by ``known`` anyway).
        self._default_pos = np.array([v.start for v in scenario.vehicles], dtype=float)
        self._default_off = self.autopilot.slots[0].copy()

        self._inbox: Inbox[tuple[str, Any, Any]] = Inbox(direct=direct_callbacks)
        self._nav: dict[int, _Neighbour] = {}  # sender -> what has been heard of it
        self._pending: list[wire.SensorBundle] = []
        self._last_step = -1
        self._last_answer: bytes | None = None  # the command (with the NavState) of _last_step
        self._sim_seen = False  # the simulator's token has been seen
        self._sim_gone = False  # ... and has vanished since
        self._new_sim = False  # a simulator appeared after one was lost: start a new session
        self._sim_heard = 0.0  # wall time of the latest bundle or Clock
        self._lost_at = 0.0
        self._status_sent = (self.state, 0.0)
        self._pid = os.getpid()  # in its status: a launcher adopts a vehicle started again by hand
        self._done = ""
        self._closed = False
        self._arm_on_start = arm_on_start
        self._mission_version = (0, 0)  # (version, -origin) of the formation mission flown
        self._mission_start = np.zeros(3)  # its start, NED m
        self._saved_armed = False
        self._command_seq = 0
        self._next_mission_ask = 0.0  # wall time before which the formation's mission is not asked again
        self._state_path = None if run_dir is None else Path(run_dir) / f"state-{vehicle_id}.json"
        params_path = None if run_dir is None else Path(run_dir) / f"params-{vehicle_id}.json"
        self.ops = Operations(scenario, vehicle_id, mavlink or MavlinkSettings(), self._inbox,
                              params_path=params_path, on_mission=self._share_mission,
                              on_formation_command=self._share_command)
        self._restore = _read_state(self._state_path)
        start = scenario.vehicles[self.row]
        self.ops.at_launch(np.asarray(start.start, dtype=float), start.heading, LAUNCH_POSITION_STD)

        self._nav_file: IO[bytes] | None = None
        self._nav_rows: list[bytes] = []
        self._flush_interval = flush_interval
        self._last_flush = time.monotonic()
        if run_dir is not None:
            Path(run_dir).mkdir(parents=True, exist_ok=True)
            self._nav_file = open(Path(run_dir) / f"nav_{vehicle_id}.bin", "wb")  # noqa: SIM115

        self._act_pub = session.declare_publisher(wire.key_actuators(vehicle_id, prefix), express=express)
        self._status_pub = session.declare_publisher(wire.key_vehicle_status(vehicle_id, prefix))
        self._mission_pub = session.declare_publisher(wire.key_fleet_mission(prefix))
        self._command_pub = session.declare_publisher(wire.key_fleet_command(prefix))
        self._session = session
        # Subscribers first, token last: whoever sees the token can rely on the subscriptions.
        self._subs: list[Any] = [
            session.declare_subscriber(wire.key_sensors(vehicle_id, prefix),
                                       self._inbox.handler(self._on_sensors)),
            session.declare_subscriber(wire.key_clock(prefix), self._inbox.handler(self._on_clock)),
            session.liveliness().declare_subscriber(wire.key_sim_alive(prefix),
                                                    self._inbox.handler(self._on_sim_alive), history=True),
            session.declare_subscriber(wire.key_fleet_mission(prefix), self._inbox.handler(self._on_mission)),
            session.declare_subscriber(wire.key_fleet_command(prefix), self._inbox.handler(self._on_command)),
            # Remote queries only: this vehicle's own query for the mission (a late joiner's, made
            # from its loop) would wait for an answer only that blocked loop could give, until the
            # query's timeout (2 s of every rejoin).
            session.declare_queryable(wire.key_fleet_mission(prefix), self._inbox.handler(self._on_query),  # type: ignore[arg-type]
                                      allowed_origin=zenoh.Locality.REMOTE),
        ]
        warm_up(scenario, vehicle_id, params)  # before the token: the sim times out a slow answer
        self._token = session.liveliness().declare_token(wire.key_vehicle_alive(vehicle_id, prefix))

    # ---- Zenoh callbacks: enqueue only ------------------------------------------------------------

    def _on_sensors(self, sample: zenoh.Sample) -> None:
        self._inbox.put((_SENSORS, str(sample.key_expr), sample.payload.to_bytes()))

    # The Clock is needed only within sim_timeout: it queues quietly, never waking the loop.
    def _on_clock(self, sample: zenoh.Sample) -> None:
        self._inbox.put_quiet((_CLOCK, str(sample.key_expr), sample.payload.to_bytes()))

    def _on_sim_alive(self, sample: zenoh.Sample) -> None:
        self._inbox.put((_SIM_ALIVE, str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

    def _on_mission(self, sample: zenoh.Sample) -> None:
        self._inbox.put((_MISSION, str(sample.key_expr), sample.payload.to_bytes()))

    def _on_command(self, sample: zenoh.Sample) -> None:
        self._inbox.put((_COMMAND, str(sample.key_expr), sample.payload.to_bytes()))

    def _on_query(self, query: Any) -> None:
        self._inbox.put((_MISSION_QUERY, "", query))  # answered by the loop: no Zenoh call here

    # ---- inbox handling ----------------------------------------------------------------------------

    def _drop(self, key: str, why: object) -> None:
        self.stats.dropped_payloads += 1
        log.debug("dropped payload on %s: %s", key, why)

    def _handle(self, item: tuple[str, Any, Any]) -> None:
        kind, key, value = item
        if kind == MAVLINK_TAG:
            self.ops.receive(key, value, time.monotonic())
            return
        if kind == _MISSION_QUERY:
            self._answer_mission_query(value)
            return
        if kind in (_MISSION, _COMMAND):
            self._formation_message(key, value)
            return
        if kind == _SIM_ALIVE:
            if value:
                if self._sim_gone:
                    log.info("a simulator is back")
                    self._new_sim = True
                self._sim_seen, self._sim_gone = True, False
            elif self._sim_seen:
                self._sim_gone = True
                self._lose_sim("the simulator's liveliness token vanished")
            return
        try:
            msg = wire.decode(value)
        except wire.WireError as exc:
            self._drop(key, exc)
            return
        if kind == _CLOCK:
            if not isinstance(msg, wire.Clock):
                self._drop(key, "not a Clock")
            elif not msg.running:
                self._done = self._done or "clock stopped"
            else:
                self._sim_heard = time.monotonic()
            return
        if kind == _SENSORS:
            if not isinstance(msg, wire.SensorBundle) or msg.vehicle != self.id:
                self._drop(key, "not this vehicle's SensorBundle")
                return
            self._sim_heard = time.monotonic()
            if self._new_sim or msg.step < self._last_step:
                self._new_session(msg.step)
            for state in msg.neighbours:
                self._hear(state, msg.step)
            if msg.step == self._last_step and self._last_answer is not None:
                # The simulator sent it again: our answer was lost on the way (a link was down).
                self._act_pub.put(self._last_answer)
            elif msg.step > self._last_step and all(msg.step != b.step for b in self._pending):
                self._pending.append(msg)
                self._pending.sort(key=lambda b: b.step)
            return
        self._drop(key, "not a message for this vehicle")

    def _hear(self, msg: wire.NavState, tick: int) -> None:
        """A neighbour's NavState, relayed by the simulator with the bundle of ``tick``."""
        sender = msg.vehicle
        if sender == self.id or not 1 <= sender <= self.n:
            return  # our own (one block of relayed states serves every bundle of a tick)
        if msg.flags & FLAG_NO_FIX:
            self._nav.pop(sender, None)  # restarted: what it said before no longer holds
            return
        # A formation under way (we just joined it), or a member flying another mission than ours
        # (its broadcast missed us, or our first query went unanswered): ask for the formation's.
        if ((self.stats.steps == 0 and msg.step > 0)
                or (msg.flags & FLAG_IN_FORMATION and (msg.flags >> MISSION_SHIFT) & _MISSION_MASK
                    != self._mission_version[0] & _MISSION_MASK)):
            self._ask_for_mission()
        lost = message_lost(self._seed, sender, msg.step, self._loss)
        self.stats.comms_dropped += lost
        self._nav.setdefault(sender, _Neighbour()).waiting.append((tick, msg.step, None if lost else msg))

    def _settle(self, step: int) -> None:
        """Take in the messages heard by tick ``step`` and sent before it (monotone in ``step``)."""
        for nb in self._nav.values():
            if not nb.waiting:
                continue
            keep = []
            for tick, sent, msg in nb.waiting:
                if tick > step or sent >= step:
                    keep.append((tick, sent, msg))
                elif msg is None:
                    nb.lost_step = max(nb.lost_step, sent)
                elif nb.latest is None or sent > nb.latest.step:
                    nb.latest = msg
            nb.waiting = keep

    def _drain(self, timeout: float) -> None:
        self._inbox.drain(self._handle, timeout)

    # ---- the formation's mission and commands ----------------------------------------------------

    def _formation_centre(self) -> FloatArray:
        """Where the formation centre is now, as this vehicle knows it: the launch centroid before
        the run, else the mean of the known positions minus their slots."""
        if self.stats.steps == 0 or self.ops.snapshot() is None:
            return self.ops.commander.formation_home
        view = self._fleet_view(self._last_step + 1)
        pos, off = view.position.copy(), view.offset.copy()
        pos[self.row] = self.ops.snapshot().position  # type: ignore[union-attr]
        known = view.known.copy()
        known[self.row] = True
        return (pos[known] - off[known]).mean(axis=0)

    def _mission_message(self) -> wire.FleetMission:
        """The formation mission this vehicle flies, as the wire carries it."""
        version, neg_origin = self._mission_version
        mission = self.ops.commander.mission
        items = np.array([[getattr(it, f) for f in wire.MISSION_COLUMNS] for it in mission],
                         dtype=float).reshape(-1, len(wire.MISSION_COLUMNS))
        return wire.FleetMission(-neg_origin, version, self.ops.endpoint.missions.current,
                                 _vec3(self._mission_start), items)

    def _share_mission(self, items: tuple[MissionItem, ...]) -> None:
        """A ground station uploaded ``items`` here: the formation's mission from now on."""
        self._mission_version = (self._mission_version[0] + 1, -self.id)
        self._mission_start = np.array(self._formation_centre(), dtype=float)
        self.ops.commander.set_mission(items, self._mission_start)
        self._mission_pub.put(wire.encode(self._mission_message()))
        log.info("mission of %d items uploaded here: shared with the formation (version %d)", len(items),
                 self._mission_version[0])

    def _share_command(self, command: int, params: tuple[float, ...]) -> None:
        self._command_seq += 1
        p = tuple(float(x) for x in params[:7])
        msg = wire.FleetCommand(self.id, self._command_seq, command, p)  # type: ignore[arg-type]
        self._command_pub.put(wire.encode(msg))
        self._save_state()

    def _formation_message(self, key: str, value: bytes) -> None:
        try:
            msg = wire.decode(value)
        except wire.WireError as exc:
            self._drop(key, exc)
            return
        if isinstance(msg, wire.FleetMission):
            self._adopt(msg)
        elif isinstance(msg, wire.FleetCommand):
            if msg.origin != self.id:
                log.info("formation command %d from vehicle %d", msg.command, msg.origin)
                self.ops.formation_command(msg.command, msg.params)
                self._save_state()
        else:
            self._drop(key, "not a formation message")

    def _adopt(self, msg: wire.FleetMission) -> None:
        """Fly ``msg`` if it is newer than the mission flown (latest version wins, then lower origin)."""
        if msg.origin == self.id or (msg.version, -msg.origin) <= self._mission_version:
            return
        try:
            items = tuple(_mission_item(row) for row in msg.items)
            self.ops.adopt_mission(items, np.array(msg.start))
        except ValueError as exc:
            log.warning("formation mission version %d from vehicle %d refused: %s", msg.version,
                        msg.origin, exc)
            return
        self._mission_version = (msg.version, -msg.origin)
        self._mission_start = np.array(msg.start, dtype=float)
        log.info("formation mission version %d from vehicle %d: %d items", msg.version, msg.origin,
                 len(items))

    def _ask_for_mission(self) -> None:
        """Ask the neighbours for the formation's mission (at most every ``_MISSION_ASK_S``); their
        replies come through the inbox like a broadcast mission, the loop never waits for them."""
        now = time.monotonic()
        if now < self._next_mission_ask:
            return
        self._next_mission_ask = now + _MISSION_ASK_S
        try:
            self._session.get(wire.key_fleet_mission(self.prefix),
                              self._inbox.handler(self._on_mission_reply), timeout=_MISSION_ASK_S)
        except Exception as exc:  # zenoh's own ZError
            log.warning("could not ask for the formation's mission: %s", exc)

    def _on_mission_reply(self, reply: Any) -> None:
        ok = getattr(reply, "ok", None)
        if ok is not None:
            self._inbox.put((_MISSION, str(ok.key_expr), ok.payload.to_bytes()))

    def _answer_mission_query(self, query: zenoh.Query) -> None:
        if self._mission_version[0] > 0:
            query.reply(wire.key_fleet_mission(self.prefix), wire.encode(self._mission_message()))
        query.drop()

    def _save_state(self) -> None:
        """Arming and mode, kept for a vehicle restarted in the same run (see :func:`_read_state`)."""
        if self._state_path is None:
            return
        c = self.ops.commander
        _write_state(self._state_path, c.armed, c.mode.value)

    # ---- faults ------------------------------------------------------------------------------------

    def _lose_sim(self, why: str) -> None:
        if self.state is wire.VehicleState.SIM_LOST:
            return
        log.warning("simulator lost (%s): zero thrust, waiting for it", why)
        self.state = wire.VehicleState.SIM_LOST
        self.stats.sim_lost += 1
        self._lost_at = time.monotonic()
        self._act_pub.put(wire.encode(wire.ActuatorCommand(self.id, max(self._last_step, 0), _ZERO_TAU)))

    def _new_session(self, step: int) -> None:
        """A new simulator (restarted, or resumed from its log): forget the old one's steps."""
        log.info("new simulator session at step %d: re-initialising", step)
        self._new_sim = False
        self._pending = []
        self._nav = {}
        self._last_step = -1
        self._last_answer = None
        if step > 0:
            self._restart_navigation()

    def _restart_navigation(self) -> None:
        """Estimator from the next fix, and a fresh control memory (its last tick is stale); the
        waypoint the formation heads for is kept (the neighbours' messages would restore it too)."""
        self.stats.reinitialised += 1
        self.nav = VehicleNav.from_sensors(self.scenario, self.row)
        wp = self.autopilot.wp.copy()
        self.autopilot = FormationAutopilot(self.scenario, np.array([self.row]),
                                            self._params or VehicleParams.from_toml())
        self.autopilot.attach_maps([self.nav.map])
        self.autopilot.wp[:] = wp
        self.ops.reset_plan()

    def _watch_sim(self, now: float) -> None:
        """``SIM_LOST`` after ``sim_timeout`` s of silence; the state of the vehicle on its return."""
        if self.state is wire.VehicleState.SIM_LOST:
            if now - self._sim_heard < self.sim_timeout and not self._sim_gone:
                log.info("simulator back after %.1f s", now - self._lost_at)
                self.state = (wire.VehicleState.ACTIVE if self.nav.has_fix
                              else wire.VehicleState.INITIALISING)
        elif self.state is not wire.VehicleState.WAITING and now - self._sim_heard > self.sim_timeout:
            self._lose_sim(f"nothing from it for {self.sim_timeout:.1f} s")

    def _publish_status(self, now: float) -> None:
        state, sent = self._status_sent
        if state is not self.state or now - sent >= wire.STATUS_PERIOD_S:
            self._status_sent = (self.state, now)
            self._status_pub.put(wire.encode(wire.VehicleStatus(self.id, self.state, self._last_step,
                                                                self.ops.port, self._pid)))

    # ---- control tick ------------------------------------------------------------------------------

    def _fleet_view(self, step: int, t: float = 0.0) -> FleetView:
        """Each neighbour's latest NavState heard by tick ``step`` (unknown when its latest message
        was lost, when it is older than ``[comms] timeout``, or never heard), predicted to ``step`` on
        the acoustic medium; on the ideal lockstep medium its NavState of ``step - 1``, as the lab
        runner has it. ``t`` s, the sim time of ``step`` (for the route guide only)."""
        self._settle(step)
        pos = self._default_pos.copy()
        vel = np.zeros((self.n, 3))
        off = self._default_off.copy()
        wp = np.zeros(self.n, dtype=int)
        member = np.zeros(self.n, dtype=bool)
        plans: list[Plan | None] = [None] * self.n
        digests: list[Cells | None] = [None] * self.n
        msg_step = np.full(self.n, NEVER)
        lost_step = np.full(self.n, NEVER)
        for sender, nb in self._nav.items():
            lost_step[sender - 1] = nb.lost_step
            if nb.latest is not None:
                msg_step[sender - 1] = nb.latest.step
        known = neighbour_known(msg_step, lost_step, step, self._stale_steps)
        mission = self._mission_version[0] & _MISSION_MASK
        for sender, nb in self._nav.items():
            j = sender - 1
            msg = nb.latest
            if msg is None or not known[j]:
                continue
            pos[j], vel[j], off[j] = msg.position, msg.velocity, msg.offset
            plans[j] = None if msg.plan is None else Plan.from_block(msg.plan)
            digests[j] = msg.digest
            # A neighbour's waypoint moves this vehicle on only if it flies the same mission with the
            # formation: one still on an older mission, or holding, would skip the new one's items.
            member[j] = bool(msg.flags & FLAG_IN_FORMATION)
            if member[j] and (msg.flags >> MISSION_SHIFT) & _MISSION_MASK == mission:
                wp[j] = (msg.flags >> WAYPOINT_SHIFT) & 0xFF
        if self._predict:
            pos = predict_positions(pos, vel, np.where(known, msg_step, NEVER), step, self._dt)
        return FleetView(pos, vel, off, wp, known, member, tuple(plans), tuple(digests), t)

    def _tick(self, bundle: wire.SensorBundle) -> None:
        if self.stats.steps == 0 and bundle.step > 0:
            log.info("joining a run under way at step %d: waiting for a position fix", bundle.step)
            self._restart_navigation()
        elif self._last_step >= 0 and bundle.step - self._last_step > self._max_gap:
            log.warning("%.1f s of sensor data missed: re-initialising from the next fix",
                        (bundle.step - self._last_step) * self._dt)
            self._restart_navigation()
        if not self.nav.seek_fix(bundle):
            self.state = wire.VehicleState.INITIALISING
            self._settle(bundle.step)  # no fleet view this tick: what was heard is taken in all the same
            self.ops.without_fix(bundle, sim_lost=False)
            self._answer(wire.NavState(self.id, bundle.step, bundle.t, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                       (0.0, 0.0, 0.0), FLAG_NO_FIX), _ZERO_TAU)
            return
        if self.state is not wire.VehicleState.ACTIVE:
            log.info("estimating and flying from step %d", bundle.step)
        self.state = wire.VehicleState.ACTIVE
        nav = self.nav.update(bundle)
        assert self.nav.estimator is not None  # seek_fix succeeded
        position_std = float(np.sqrt(np.max(np.diag(self.nav.estimator.state.covariance)[:3])))
        self._operator_start(position_std, nav)
        self.ops.retune(self.autopilot)
        tau, out = self.ops.control(bundle, nav, position_std, self.autopilot,
                                    self._fleet_view(bundle.step, bundle.t),
                                    self.state is wire.VehicleState.SIM_LOST, estimator=self.nav.estimator)
        wp = int(self.autopilot.wp[0])
        if out is None:  # not flying: the nominal slot, for the neighbours
            flags, offset = 0, self.autopilot.slots[wp, self.row]
        else:
            flags = (FLAG_ARRIVED if bool(out.arrived[0]) else 0) | (
                FLAG_OBSTACLE if bool(out.obstacle_in_view[0]) else 0)
            offset = out.offset[0]
        if self.ops.in_formation:
            flags |= FLAG_IN_FORMATION
        flags |= (wp & 0xFF) << WAYPOINT_SHIFT | (self._mission_version[0] & _MISSION_MASK) << MISSION_SHIFT
        digest: tuple[tuple[int, int], ...] = ()
        plan = None
        if self.autopilot.guides is not None:  # the planned controller shares its map and its plan
            digest = tuple((n, e) for n, e in self.nav.map.digest().tolist())
            own = self.autopilot.guides[0].plan
            plan = None if own is None else own.to_block()
        state = wire.NavState(self.id, bundle.step, bundle.t, _vec3(nav.eta[:3]),
                              _vec3(nav.velocity_ned), _vec3(offset), flags, digest, plan)
        self._answer(state, tuple(float(x) for x in tau))  # type: ignore[arg-type]
        self._record(bundle.t, nav.eta[:3])

    def _operator_start(self, position_std: float, nav: NavOutput) -> None:
        """Once the estimate runs: ``arm_on_start``, or the arming and mode a restarted vehicle had."""
        if self._restore is None and not self._arm_on_start:
            return
        c = self.ops.commander
        snap = self.ops.snapshot() or NavSnapshot(0.0, nav.eta[:3], nav.velocity_ned, position_std, True)
        armed, mode = (True, FlightMode.AUTO) if self._restore is None else self._restore
        self._restore, self._arm_on_start = None, False
        why = c.arm(True, snap) if armed else None
        if why is None and mode is not c.mode:
            why = c.set_mode(mode, snap)
        if why:
            log.warning("could not resume flying: %s", why)
        else:
            log.info("armed, %s", c.mode.name)
        self._save_state()

    def _answer(self, state: wire.NavState, tau: tuple[float, float, float, float, float]) -> None:
        """Publish the tick's command, with its NavState for the simulator to relay."""
        arrived = bool(state.flags & FLAG_ARRIVED)
        answer = wire.encode(wire.ActuatorCommand(self.id, state.step, tau, arrived, state))
        self._act_pub.put(answer)
        self._last_answer = answer
        self._last_step = state.step
        self.stats.steps += 1

    def _record(self, t: float, position: FloatArray) -> None:
        if self._nav_file is None:
            return
        self._nav_rows.append(_NAV_ROW.pack(t, *(float(x) for x in position)))
        if time.monotonic() - self._last_flush >= self._flush_interval:
            self._flush()

    def _flush(self) -> None:
        if self._nav_file is not None and self._nav_rows:
            self._nav_file.write(b"".join(self._nav_rows))
            self._nav_file.flush()
        self._nav_rows = []
        self._last_flush = time.monotonic()

    # ---- main loop ---------------------------------------------------------------------------------

    def run(self, stop: threading.Event | None = None, first_bundle_timeout: float | None = None
            ) -> NodeStats:
        """Serve bundles until the clock stops, the simulator vanishes or ``stop`` is set.

        Parameters
        ----------
        stop : threading.Event, optional
            Set it (e.g. from a signal handler) to end the loop.
        first_bundle_timeout : float, optional
            s of wall time to wait for the first bundle before giving up (default: wait for ever).
        """
        stop = stop or threading.Event()
        started = time.monotonic()
        cpu0 = time.process_time()
        try:
            while not stop.is_set() and not self._done:
                now = time.monotonic()
                due = self.ops.poll(now)
                self._drain(min(0.1, due))
                now = time.monotonic()
                self._watch_sim(now)
                self.ops.check(now, self.state is wire.VehicleState.SIM_LOST)
                if self.ops.commander.armed != self._saved_armed:
                    self._saved_armed = self.ops.commander.armed
                    self._save_state()
                while self._pending and not self._done:
                    self._tick(self._pending.pop(0))
                if (first_bundle_timeout is not None and self.stats.steps == 0 and not self._pending
                        and now - started > first_bundle_timeout):
                    self._done = "no sensor bundle"
                self._publish_status(now)
            self.stats.ended_by = self._done or "stopped"
        finally:
            self.stats.cpu_time_s = time.process_time() - cpu0
            self.close()
        return self.stats

    def close(self) -> None:
        """Flush the navigation log and undeclare everything; idempotent."""
        if self._closed:
            return
        self._closed = True
        self._flush()
        if self._nav_file is not None:
            self._nav_file.close()
        for s in self._subs:
            s.undeclare()
        self._subs = []
        self._token.undeclare()
        self.ops.close()


_FLOAT_COLUMNS = {"param1", "param2", "param3", "param4", "z"}


def _mission_item(row: FloatArray) -> MissionItem:
    """A FleetMission row (MISSION_COLUMNS) as a mission item."""
    v = dict(zip(wire.MISSION_COLUMNS, row.tolist(), strict=True))
    return MissionItem(**{k: (float(x) if k in _FLOAT_COLUMNS else int(x)) for k, x in v.items()})  # type: ignore[arg-type]


def _read_state(path: Path | None) -> tuple[bool, FlightMode] | None:
    """Arming and mode saved by an earlier process of this vehicle in the same run, if any."""
    if path is None or not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
        return bool(data["armed"]), FlightMode(data["mode"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _write_state(path: Path, armed: bool, mode: str) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"armed": armed, "mode": mode}))
    os.replace(tmp, path)


def _vec3(x: FloatArray) -> tuple[float, float, float]:
    return (float(x[0]), float(x[1]), float(x[2]))


def read_nav(path: Path) -> FloatArray:
    """Rows ``(t, n, e, d)`` of a ``nav_<id>.bin`` (K, 4); a torn last row is dropped."""
    data = Path(path).read_bytes()
    rows = len(data) // _NAV_ROW.size
    return np.frombuffer(data[: rows * _NAV_ROW.size], dtype="<f8").reshape(rows, 4).copy()


def warm_up(scenario: Scenario, vehicle_id: int, params: VehicleParams | None = None) -> None:
    """Run vehicle ``vehicle_id``'s per-tick maths twice on made-up samples (a level vehicle at rest
    at its start), so that numba compiles its kernels -- estimator, perception, control law -- or
    loads them from its cache now. A first compile takes seconds, longer than the simulator waits
    for an answer (``[sim] vehicle_timeout``)."""
    row = vehicle_id - 1
    start = np.asarray(scenario.vehicles[row].start, dtype=float)
    nav = VehicleNav(scenario, row)
    pilot = FormationAutopilot(scenario, np.array([row]), params or VehicleParams.from_toml())
    pilot.attach_maps([nav.map])
    warm_planner()
    n = scenario.n_vehicles
    fleet = FleetView(np.array([v.start for v in scenario.vehicles], dtype=float), np.zeros((n, 3)),
                      pilot.slots[0].copy(), np.zeros(n, dtype=int), np.ones(n, dtype=bool))
    sonar = scenario.sensors.sonar
    ranges = np.full(sonar.directions().shape[:2], 0.5 * sonar.max_range, dtype=np.float32)
    w = scenario.world
    for step in (1, 2):
        t = 0.1 * step
        imu = np.array([[t - 0.02 * k, 0.0, 0.0, -9.81, 0.0, 0.0, 0.0] for k in (1, 0)])
        bundle = wire.SensorBundle(
            vehicle=vehicle_id, step=step, t=t, imu=imu,
            dvl=np.array([[t, 1.0, 0.0, 0.0, 0.0, w.seafloor_depth - start[2]]]),
            depth=np.array([[t, start[2]]]), ahrs=np.array([[t, 0.0, 0.0]]),
            gps=np.array([[t, w.origin_lat, w.origin_lon, 1.0]]), usbl=np.array([[t, *start, 1.0]]),
            sonar_t=t, sonar=ranges)
        out = nav.update(bundle)
        pilot.step(out.eta[None, :], out.nu[None, :], out.velocity_ned[None, :], fleet,
                   [out.reference_points])
