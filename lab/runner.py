"""In-process lab runner: the simulator and every vehicle's estimator, perception and autopilot in one
process, through the same classes the process stack runs, minus Zenoh and MAVLink.

Timing matches the lockstep process stack: at tick ``k`` each vehicle sees its own sensor bundle of
tick ``k`` and, on the ideal medium, its neighbours' navigation messages of tick ``k - 1`` (a one-tick
communication delay), each lost with probability ``[comms] loss_probability``. On the acoustic medium
each vehicle sees the latest message of each neighbour that the medium (:mod:`common.acoustic`, the
simulator's own :class:`~common.acoustic.AcousticChannel`) has delivered to it, predicted to the tick
(:mod:`vehicle.guidance.neighbour_prediction`), as its vehicle process does; the views then differ
between vehicles, so each vehicle has its own autopilot, as in the process stack.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.acoustic import AcousticChannel, message_lost
from common.auv_model import BoolArray, FloatArray, IntArray, VehicleParams, kinematics
from common.kernel import kernel
from common.scenario import CommsMedium, Scenario
from lab.metrics import STUCK_SPEED, STUCK_TIME_S, rms_distance, summarize
from sim.engine import SimEngine
from sim.truthlog import write_world
from vehicle.guidance.autopilot import AutopilotOutput, FleetView, FormationAutopilot
from vehicle.guidance.neighbour_prediction import NEVER, neighbour_known, predict_positions
from vehicle.guidance.route_guide import Plan
from vehicle.navigation.front_end import VehicleNav
from vehicle.navigation.sonar_map import CellArray

STALL_END_S = 3.0 * STUCK_TIME_S  # s every unarrived vehicle must sit still before a run is ended


@dataclass
class RunRecord:
    """Time series of a run, preallocated for the scenario's duration and trimmed at the end."""

    t: FloatArray
    eta: FloatArray  # (T, N, 5) truth
    nu: FloatArray  # (T, N, 5) truth
    tau: FloatArray  # (T, N, 5)
    est_pos: FloatArray  # (T, N, 3) estimate
    offset: FloatArray  # (T, N, 3) corrected desired offsets
    obstacle_in_view: BoolArray  # (T, N)
    rows: int = 0
    contacts: list[object] = field(default_factory=list)

    @classmethod
    def allocate(cls, steps: int, n: int) -> RunRecord:
        return cls(np.zeros(steps), np.zeros((steps, n, 5)), np.zeros((steps, n, 5)),
                   np.zeros((steps, n, 5)), np.zeros((steps, n, 3)), np.zeros((steps, n, 3)),
                   np.zeros((steps, n), dtype=bool))

    def trimmed(self) -> RunRecord:
        k = self.rows
        return RunRecord(self.t[:k], self.eta[:k], self.nu[:k], self.tau[:k], self.est_pos[:k],
                         self.offset[:k], self.obstacle_in_view[:k], k, self.contacts)


@dataclass(frozen=True)
class LabResult:
    summary: dict[str, object]
    record: RunRecord
    engine: SimEngine


#: A navigation message in the lab's acoustic medium: step, position, velocity, offset, waypoint,
#: and the planned controller's plan and sonar-map digest.
_Message = tuple[int, FloatArray, FloatArray, FloatArray, int, Plan | None, CellArray | None]


class _AcousticFleet:
    """The acoustic medium between the lab's vehicles, and what each has heard of the others: the
    vehicle process's neighbour handling (``vehicle/process/node.py``) for every receiver at once.

    Arrays are (receiver, sender): the latest message each vehicle has heard of each other one.
    """

    def __init__(self, scenario: Scenario, seed: int, slots: FloatArray) -> None:
        n = scenario.n_vehicles
        self.n = n
        self.channel: AcousticChannel[_Message] = AcousticChannel(
            scenario.comms, n, scenario.sim.control_rate, seed)
        self.seed = seed
        self.loss = scenario.comms.loss_probability
        self.dt = 1.0 / scenario.sim.control_rate
        self.stale_steps = round(scenario.comms.timeout * scenario.sim.control_rate)
        # Defaults for the unknown, as the vehicle process's fleet view has them (masked out anyway).
        self.default_pos = np.array([v.start for v in scenario.vehicles], dtype=float)
        self.default_off = slots.copy()
        self.pos = np.zeros((n, n, 3))
        self.vel = np.zeros((n, n, 3))
        self.off = np.zeros((n, n, 3))
        self.wp = np.zeros((n, n), dtype=int)
        self.msg_step = np.full((n, n), NEVER)
        self.lost_step = np.full((n, n), NEVER)
        self.plan: list[list[Plan | None]] = [[None] * n for _ in range(n)]
        self.digest: list[list[CellArray | None]] = [[None] * n for _ in range(n)]

    def views(self, step: int, t: float) -> list[FleetView]:
        """Each vehicle's fleet view at ``step`` (sim time ``t`` s), from what the medium has
        delivered to it by then."""
        for r in range(self.n):
            for sender, (sent, pos, vel, off, wp, plan, digest) in self.channel.receive(r + 1, step):
                j = sender - 1
                if message_lost(self.seed, sender, sent, self.loss):
                    self.lost_step[r, j] = max(self.lost_step[r, j], sent)
                elif sent > self.msg_step[r, j]:
                    self.msg_step[r, j] = sent
                    self.pos[r, j], self.vel[r, j], self.off[r, j], self.wp[r, j] = pos, vel, off, wp
                    self.plan[r][j], self.digest[r][j] = plan, digest
        known = neighbour_known(self.msg_step, self.lost_step, step, self.stale_steps)
        pred = predict_positions(self.pos, self.vel, np.where(known, self.msg_step, NEVER), step, self.dt)
        k3 = known[:, :, None]
        return [FleetView(np.where(k3[r], pred[r], self.default_pos), np.where(k3[r], self.vel[r], 0.0),
                          np.where(k3[r], self.off[r], self.default_off), np.where(known[r], self.wp[r], 0),
                          known[r].copy(), known[r].copy(), tuple(self.plan[r]), tuple(self.digest[r]), t)
                for r in range(self.n)]

    def send(self, step: int, position: FloatArray, velocity: FloatArray, out: AutopilotOutput,
             truth_position: FloatArray, plans: list[Plan | None], digests: list[CellArray | None]) -> None:
        """Every vehicle's message of ``step`` into the water (each in its slot only); the ranges are
        the true ones, ``truth_position`` (N, 3) NED m."""
        for i in range(self.n):
            msg = (step, position[i].copy(), velocity[i].copy(), out.offset[i].copy(), int(out.waypoint[i]),
                   plans[i], digests[i])
            self.channel.send(i + 1, step, msg, truth_position)


def _step_each(pilots: list[FormationAutopilot], eta: FloatArray, nu: FloatArray, vel: FloatArray,
               views: list[FleetView], points: list[FloatArray]) -> AutopilotOutput:
    """Each vehicle's own autopilot on its own fleet view, the outputs stacked by fleet row."""
    outs = [p.step(eta[i:i + 1], nu[i:i + 1], vel[i:i + 1], views[i], [points[i]])
            for i, p in enumerate(pilots)]
    fields = ("tau", "offset", "waypoint", "arrived", "obstacle_in_view", "force")
    stacked = {f: np.concatenate([getattr(o, f) for o in outs]) for f in fields}
    routes = tuple(r for o in outs for r in (o.route or (None,) * o.tau.shape[0]))
    return AutopilotOutput(**stacked, route=routes if any(r is not None for r in routes) else None)


@kernel
def _stalled(nu: FloatArray, arrived: BoolArray, still_ticks: IntArray, stall_ticks: int) -> bool:
    """Count each vehicle's ticks (N,) slower than ``STUCK_SPEED`` away from its goal, in place; True
    once some vehicle has not arrived and every such one has been still for ``stall_ticks``."""
    some_left, all_still = False, True
    for i in range(nu.shape[0]):
        still = nu[i, 0] ** 2 + nu[i, 1] ** 2 + nu[i, 2] ** 2 < STUCK_SPEED**2 and not arrived[i]
        still_ticks[i] = still_ticks[i] + 1 if still else 0
        if not arrived[i]:
            some_left = True
            all_still = all_still and still_ticks[i] >= stall_ticks
    return some_left and all_still


def run_lab(
    scenario: Scenario,
    *,
    ideal_nav: bool = False,
    params: VehicleParams | None = None,
    progress: Callable[[float, float], None] | None = None,
) -> LabResult:
    """Run ``scenario`` to arrival or its duration; returns the summary, the record and the engine."""
    wall0 = time.perf_counter()
    params = params or VehicleParams.from_toml()
    engine = SimEngine(scenario, params, navigation_sensors=not ideal_nav)
    n = engine.n
    rows = np.arange(n)
    autopilot = FormationAutopilot(scenario, rows, params)
    navs = [VehicleNav(scenario, i, ideal=ideal_nav) for i in range(n)]
    autopilot.attach_maps([nav.map for nav in navs])
    loss = scenario.comms.loss_probability
    acoustic = (_AcousticFleet(scenario, engine.seed, autopilot.slots[0])
                if scenario.comms.medium is CommsMedium.ACOUSTIC else None)
    pilots = ([FormationAutopilot(scenario, np.array([i]), params) for i in range(n)]
              if acoustic is not None else [])
    for i, pilot in enumerate(pilots):
        pilot.attach_maps([navs[i].map])
    steps = round(scenario.sim.duration * scenario.sim.control_rate) + 1
    rec = RunRecord.allocate(steps, n)
    # Last navigation message of every vehicle, as its neighbours receive it.
    msg_pos = np.array([v.start for v in scenario.vehicles], dtype=float)
    msg_vel = np.zeros((n, 3))
    msg_off = autopilot.slots[0].copy()
    msg_wp = np.zeros(n, dtype=int)
    msg_known = np.zeros(n, dtype=bool)
    # The planned controller's blocks of the messages: each vehicle's plan and sonar-map digest.
    msg_plan: list[Plan | None] = [None] * n
    msg_digest: list[CellArray | None] = [None] * n
    result = engine.initial()
    settled_since: float | None = None
    still_ticks = np.zeros(n, dtype=np.int64)
    stall_ticks = round(STALL_END_S * scenario.sim.control_rate)
    eta = np.zeros((n, 5))
    nu = np.zeros((n, 5))
    vel = np.zeros((n, 3))
    collisions = 0
    for k in range(steps):
        tr = result.truth
        collisions += len(result.contacts)
        rec.contacts.extend(result.contacts)
        points = []
        true_vel = kinematics(tr.eta, tr.nu)[:, :3] if ideal_nav else None
        for i in range(n):
            truth = None if true_vel is None else (tr.eta[i], tr.nu[i], true_vel[i])
            nav = navs[i].update(result.bundles[i], truth)
            eta[i], nu[i], vel[i] = nav.eta, nav.nu, nav.velocity_ned
            points.append(nav.reference_points)
        # The neighbours' messages of the last tick, each lost as the vehicle processes lose it (the
        # autopilot overwrites a vehicle's own row with its own estimate).
        if acoustic is None:
            heard = (np.array([not message_lost(engine.seed, j + 1, k - 1, loss) for j in range(n)])
                     if loss > 0.0 else msg_known)
            fleet = FleetView(msg_pos, msg_vel, msg_off, msg_wp, msg_known & heard, plans=tuple(msg_plan),
                              digests=tuple(msg_digest), t=tr.t)
            out: AutopilotOutput = autopilot.step(eta, nu, vel, fleet, points)
            if autopilot.guides is not None:
                msg_plan = [g.plan for g in autopilot.guides]
                msg_digest = [nav.map.digest() for nav in navs]
        else:
            out = _step_each(pilots, eta, nu, vel, acoustic.views(k, tr.t), points)
            guided = [p.guides is not None for p in pilots]
            acoustic.send(k, eta[:, :3], vel, out, tr.eta[:, :3],
                          [p.guides[0].plan if p.guides is not None else None for p in pilots],
                          [navs[i].map.digest() if guided[i] else None for i in range(n)])
        rec.t[k], rec.eta[k], rec.nu[k], rec.tau[k] = tr.t, tr.eta, tr.nu, out.tau
        rec.est_pos[k], rec.offset[k], rec.obstacle_in_view[k] = eta[:, :3], out.offset, out.obstacle_in_view
        rec.rows = k + 1
        msg_pos, msg_vel, msg_off, msg_wp = eta[:, :3].copy(), vel.copy(), out.offset, out.waypoint
        msg_known = np.ones(n, dtype=bool)
        if out.arrived.all():
            settled_since = tr.t if settled_since is None else settled_since
            if tr.t - settled_since >= scenario.mission.settle_time:
                break
        else:
            settled_since = None
        # A run whose every vehicle has arrived or sat still for STALL_END_S is over: a local
        # minimum does not let go by itself, and sweeps should not pay the rest of the duration.
        if _stalled(tr.nu, out.arrived, still_ticks, stall_ticks):
            break
        if progress is not None and k % 200 == 0:
            progress(tr.t, scenario.sim.duration)
        if k + 1 < steps:
            result = engine.tick(out.tau)
    rec = rec.trimmed()
    nav_err = None
    if not ideal_nav:
        err = rec.est_pos - rec.eta[:, :, :3]
        nav_err = rms_distance([err[:, j] for j in range(err.shape[1])])
    summary = summarize(scenario, engine.obstacles, params.hull_radius, rec.t, rec.eta, rec.nu,
                        collisions, time.perf_counter() - wall0, nav_err)
    return LabResult(summary, rec, engine)


def save_run(result: LabResult, run_dir: Path) -> None:
    """Write ``summary.json``, the time series (``record.npz``) and the world of a lab run."""
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "summary.json").write_text(json.dumps(result.summary, indent=2))
    r = result.record
    np.savez_compressed(run_dir / "record.npz", t=r.t, eta=r.eta, nu=r.nu, tau=r.tau, est_pos=r.est_pos,
                        offset=r.offset, obstacle_in_view=r.obstacle_in_view)
    write_world(run_dir, result.engine)
