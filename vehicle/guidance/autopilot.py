"""The APF-consensus formation autopilot: the compiled law of :mod:`vehicle.guidance.law` and its memory.

:class:`FormationAutopilot` holds what the law needs from tick to tick (its
:class:`~vehicle.guidance.law_state.LawMemory`, the route and slots, the random draws ``r_n``) and
turns a vehicle's estimate, its sonar reference points and its neighbours' messages
(:class:`FleetView`) into thrust. The law itself -- the paper's eqs. (15)-(33) in stages, with
Shoal's observer, route, planner hand-off and stall escape -- is :func:`vehicle.guidance.law.control_law`.

Route guidance (the ``planned`` controller) leads the formation through :meth:`FormationAutopilot.lead`:
a formation-centre target that replaces the route's waypoint, a hold, and a slot table for a shape
change (:class:`~vehicle.guidance.law_state.Handoff`); its :class:`~vehicle.guidance.route_state.RouteState`
comes back in :attr:`AutopilotOutput.route` for the operator side.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from common.auv_model import BoolArray, FloatArray, IntArray, VehicleParams
from common.scenario import Controller, ControllerKind, Scenario
from vehicle.guidance.consensus import adjacency, formation_offsets
from vehicle.guidance.law import control_law_flat
from vehicle.guidance.law_state import (
    Handoff,
    LawGains,
    LawMemory,
    LawRoute,
    new_memory,
    no_handoff,
)
from vehicle.guidance.route_guide import PLANNED_REPULSION_K, Plan, RouteGuide, planned_stand_off
from vehicle.guidance.route_state import RouteState, RouteStatus
from vehicle.navigation.sonar_map import Cells, SonarMap

_R_N_BLOCK = 256  # draws of r_n per refill


@dataclass(frozen=True)
class FleetView:
    """What one vehicle knows of the whole fleet at a tick, indexed by fleet row (N,)."""

    position: FloatArray  # (N, 3) NED m
    velocity: FloatArray  # (N, 3) NED m/s
    offset: FloatArray  # (N, 3) corrected desired offsets h_j, NED m
    waypoint: IntArray  # (N,) index of the waypoint each vehicle is heading for
    known: BoolArray  # (N,)
    # (N,) who flies the formation (armed, in a formation mode); None: every known vehicle. The
    # others are still kept clear of (F_in), but their slots do not pull (consensus).
    in_formation: BoolArray | None = None
    # What the ``planned`` controller hears besides (N,): each neighbour's plan and sonar-map digest
    # of its last message (None: none, or not heard), and the sim time of the tick, s.
    plans: tuple[Plan | None, ...] | None = None
    digests: tuple[Cells | None, ...] | None = None
    t: float = 0.0


@dataclass(frozen=True)
class AutopilotOutput:
    tau: FloatArray  # (R, 5) saturated body forces and moments
    offset: FloatArray  # (R, 3) corrected desired offset h_i, NED m
    waypoint: IntArray  # (R,)
    arrived: BoolArray  # (R,)
    obstacle_in_view: BoolArray  # (R,)
    force: FloatArray  # (R, 3) field force F_i, m/s^2 (for logs and plots)
    # (R,) what route guidance told each row this tick (the planned controller), None for a row it
    # does not lead; None: it leads none
    route: tuple[RouteState | None, ...] | None = None


def field_gain(c: Controller) -> float:
    """``G = omega V lambda^2 / kappa``: the acceleration the law applies per unit field force.

    ``v_des = V F / (kappa / lambda^2)`` and ``u_tilde = omega (v_des - v)`` give
    ``u_tilde = G F - omega v``; the free-field attraction ``kappa / lambda^2`` then yields ``V``.
    """
    return c.omega * c.cruise_speed * c.lam**2 / c.kappa


@dataclass(frozen=True)
class Route:
    """The route of the formation centre (W waypoints) and how each leg is flown.

    A scenario's ``[mission]`` gives one (:meth:`from_scenario`); a MAVLink mission replaces it at
    run time. ``start`` fixes the course of the first leg, and so the orientation of the formation's
    slots on it: every vehicle must be given the same route to compute the same slots.
    """

    start: FloatArray  # (3,) NED m, where the formation centre starts from
    waypoints: FloatArray  # (W, 3) NED m
    acceptance: FloatArray  # (W,) m: a vehicle within it of its slot at waypoint w has reached it
    hold: FloatArray  # (W,) s to stay there before the formation moves on
    speed: FloatArray  # (W,) m/s, cruise speed on the leg that ends at waypoint w; NaN: the controller's

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> Route:
        """The scenario's mission, started from the centroid of the vehicles' starts."""
        starts = np.array([v.start for v in scenario.vehicles], dtype=float)
        waypoints = np.array(scenario.mission.waypoints, dtype=float)
        w = waypoints.shape[0]
        return cls(starts.mean(axis=0), waypoints, np.full(w, float(scenario.mission.acceptance_radius)),
                   np.zeros(w), np.full(w, np.nan))


def formation_slots(route: Route, scenario: Scenario) -> FloatArray:
    """The formation's nominal slots per leg of ``route`` (W, N, 3), NED m."""
    f = scenario.formation
    return np.stack([formation_offsets(scenario.n_vehicles, f.shape, f.spacing, crs)
                     for crs in leg_courses(route.start[None, :], route.waypoints)])


def route_slots(scenario: Scenario) -> tuple[FloatArray, FloatArray]:
    """The formation's nominal slots per route leg (W, N, 3) and the waypoints (W, 3), NED m."""
    route = Route.from_scenario(scenario)
    return formation_slots(route, scenario), route.waypoints


def leg_courses(starts: FloatArray, waypoints: FloatArray) -> FloatArray:
    """Course (rad) of each route leg (W,): from the start centroid to waypoint 0, then between waypoints."""
    pts = np.vstack([starts.mean(axis=0, keepdims=True), waypoints])
    d = np.diff(pts, axis=0)
    return np.arctan2(d[:, 1], d[:, 0])


def law_gains(scenario: Scenario) -> LawGains:
    """The scalars of the control law of ``scenario``."""
    c, f = scenario.controller, scenario.formation
    return LawGains(
        iapf=c.kind.improved_field, kappa=float(c.kappa), lam=float(c.lam),
        gamma2=float(c.gamma**2 * c.repulsion_scale), repulsion_k=float(c.repulsion_k),
        influence_radius=float(c.influence_radius), k_o=float(c.k_o), k_p=float(c.k_p),
        k_v=float(c.k_v), omega=float(c.omega), gain=float(field_gain(c)),
        cruise_speed=float(c.cruise_speed), max_speed=float(c.max_speed),
        accel_max=float(c.accel_max), brake_accel=float(c.brake_accel),
        formation_correction=float(c.formation_correction), max_offset_shift=2.0 * f.spacing,
        separation_radius=float(c.separation_radius), dt=1.0 / scenario.sim.control_rate,
        stall_escape_time=float(c.stall_escape_time))


def _c(a: FloatArray) -> FloatArray:
    """``a`` as a C-contiguous float64 array: one compiled specialisation of the law for all callers."""
    return np.ascontiguousarray(a, dtype=np.float64)


class FormationAutopilot:
    """The control law for the fleet rows ``rows``: one row in a vehicle process, all in the lab.

    Each row is controlled as its own vehicle would be: with its own estimate for itself and the
    neighbours' last messages (:class:`FleetView`) for the others.
    """

    def __init__(self, scenario: Scenario, rows: IntArray, params: VehicleParams) -> None:
        c = scenario.controller
        self.rows = np.asarray(rows, dtype=np.int64)
        self.params = params.scaled(c.model_mismatch) if c.model_mismatch != 1.0 else params
        self.tau_max = np.asarray(self.params.tau_max, dtype=np.float64)
        n = scenario.n_vehicles
        f = scenario.formation
        r = self.rows.shape[0]
        self._scenario = scenario
        self.graph = adjacency(n, f.graph, shape=f.shape, degree=f.degree)
        self._no_graph = np.zeros_like(self.graph)
        self.formation = True  # consensus on: the formation flies together (off: each on its own)
        self._memory = new_memory(r)
        self._handoff = no_handoff(r, n)
        self._route_states: list[RouteState | None] = [None] * r
        self._leading = False  # some row is led: the output carries the route states
        # The hand-off's and the memory's arrays, as the law takes them (both are updated in place).
        self._kept = (*self._handoff, *self._memory)
        self.set_route(Route.from_scenario(scenario))
        self.gains = law_gains(scenario)
        self._rng = [np.random.default_rng(np.random.SeedSequence([c.seed, int(row), 22]))
                     for row in self.rows]
        # r_n of eq. (21), one per row and tick, drawn in blocks (a block is the same stream as the
        # draws one by one).
        self._r_n = np.empty((0, r))  # (block, R)
        self._r_n_next = 0
        # The planned controller's route guidance (attach_maps): one guide per row, on its sonar map.
        self.guides: list[RouteGuide] | None = None
        self.maps: list[SonarMap] = []

    def attach_maps(self, maps: list[SonarMap]) -> None:
        """Give each row its sonar map (R maps): the ``planned`` controller then leads the formation
        along routes round what the maps hold (:mod:`vehicle.guidance.route_guide`), through
        :meth:`lead`; any other controller ignores them.

        Led, the law's repulsion is short-ranged and the auxiliary field off: the route keeps the
        formation clear of what was seen, the field is the last resort under it (see
        :data:`~vehicle.guidance.route_guide.PLANNED_REPULSION_K`)."""
        sc = self._scenario
        if sc.controller.kind is not ControllerKind.PLANNED:
            return
        self.maps = list(maps)
        f = sc.formation
        clearance = planned_stand_off(sc.controller)
        self.guides = [RouteGuide(int(row), sc.n_vehicles, f.shape, f.spacing, clearance,
                                  float(sc.mission.acceptance_radius)) for row in self.rows]
        self.gains = self._guided_gains(law_gains(sc))

    def _guided_gains(self, g: LawGains) -> LawGains:
        """The law's gains with route guidance attached."""
        if self.guides is None:
            return g
        return g._replace(iapf=False, repulsion_k=PLANNED_REPULSION_K)

    def _guide(self, eta: FloatArray, fleet: FleetView) -> None:
        """Each row's route guide for this tick, into the hand-off (:meth:`lead`)."""
        assert self.guides is not None
        n = fleet.position.shape[0]
        member = fleet.known.copy() if fleet.in_formation is None else fleet.known & fleet.in_formation
        last = self.waypoints.shape[0] - 1
        for i, (guide, row) in enumerate(zip(self.guides, self.rows, strict=True)):
            smap = self.maps[i]
            if fleet.digests is not None:
                for j in range(n):
                    d = fleet.digests[j]
                    if j != row and fleet.known[j] and d is not None:
                        smap.merge(d)
            pos = fleet.position.copy()
            pos[row] = eta[i, :3]
            inside = member.copy()
            inside[row] = True
            pos[~inside] = np.nan
            leader = int(np.flatnonzero(inside)[0]) == row
            heard: list[Plan | None] = []
            if fleet.plans is not None:
                heard = [fleet.plans[j] for j in range(n) if j != row and fleet.known[j]]
            item = int(self.wp[i])
            table = self.slots[item]
            state, target = guide.step(fleet.t, smap, pos, self.waypoints[item], item, item == last,
                                       leader, heard, table)
            if state.status is RouteStatus.ITEM_BLOCKED and item < last:
                self.wp[i] = item + 1  # given up: on to the next item (its guide starts afresh)
                self.memory.held[i] = 0.0
                target = None
            if target is None:  # the law flies the route itself (the events still reported)
                direct = replace(state, status=RouteStatus.DIRECT,
                                 target_ned=self.waypoints[self.wp[i]].copy())
                self.lead(i, direct if state.events else None)
                continue
            flown = np.array(table, dtype=np.float64)
            flown[row] = target.offset
            self.lead(i, replace(state, target_ned=target.target), flown)

    @property
    def memory(self) -> LawMemory:
        """The law's memory (its arrays are updated in place every tick)."""
        return self._memory

    @property
    def handoff(self) -> Handoff:
        """The planner hand-off the law reads every tick (:meth:`lead` writes it)."""
        return self._handoff

    @property
    def wp(self) -> IntArray:
        """The route waypoint each row heads for (R,): the law's own array (writable)."""
        return self.memory.wp

    def set_route(self, route: Route, waypoint: int = 0) -> None:
        """Fly ``route`` from its waypoint ``waypoint`` on (a new mission, a go-to, a hold point).

        The hand-off of route guidance (:meth:`lead`) is left as it is: the guidance leads on."""
        self.route = route
        self.slots = formation_slots(route, self._scenario)
        self.waypoints = np.ascontiguousarray(route.waypoints, dtype=np.float64)
        self._law_route()
        self.wp[:] = min(max(waypoint, 0), route.waypoints.shape[0] - 1)
        self.memory.held[:] = 0.0

    def _law_route(self) -> None:
        """The route as the law takes it, from :attr:`route` and :attr:`slots` (W, N, 3)."""
        r = self.route
        self._route = LawRoute(
            self.waypoints, np.ascontiguousarray(self.slots, dtype=np.float64),
            np.ascontiguousarray(r.acceptance, dtype=np.float64),
            np.ascontiguousarray(r.hold, dtype=np.float64), np.ascontiguousarray(r.speed, dtype=np.float64))

    def retune(self, scenario: Scenario) -> None:
        """Gains and formation of ``scenario`` (parameters changed at run time); the route, the
        waypoint and the law's memory stay."""
        f = scenario.formation
        self._scenario = scenario
        self.gains = self._guided_gains(law_gains(scenario))
        self.graph = adjacency(scenario.n_vehicles, f.graph, shape=f.shape, degree=f.degree)
        self._no_graph = np.zeros_like(self.graph)
        self.slots = formation_slots(self.route, scenario)
        self._law_route()

    def lead(self, i: int, state: RouteState | None, slots: FloatArray | None = None) -> None:
        """Route guidance leads controlled row ``i`` from the next tick on (None: it flies the route).

        The formation centre's target becomes ``state.target_ned``; ``slots`` (N, 3) NED m is the
        slot table flown (None: the route's, of the leg the row is on). The row holds -- the route
        does not advance, it is never ``arrived`` -- while ``state.status`` is ``NO_ROUTE`` or
        ``ITEM_BLOCKED`` (moving on past a blocked item is the commander's: a new route or waypoint).
        ``state`` comes back in the next :meth:`step`'s :attr:`AutopilotOutput.route`, its events once.
        """
        h = self.handoff
        self._route_states[i] = state
        self._leading = any(s is not None for s in self._route_states)
        if state is None:
            h.active[i] = False
            h.hold[i] = False
            return
        h.active[i] = True
        h.target[i] = state.target_ned
        h.hold[i] = state.status in (RouteStatus.NO_ROUTE, RouteStatus.ITEM_BLOCKED)
        h.slots[i] = self.slots[self.wp[i]] if slots is None else slots

    def _graph_for(self, fleet: FleetView) -> FloatArray:
        """The consensus graph of this tick: none when not flying the formation; links to vehicles
        that do not fly it cut."""
        if not self.formation:
            return self._no_graph
        member = fleet.in_formation
        if member is None or bool(np.all(member)):
            return self.graph
        m = np.asarray(member, dtype=np.float64).copy()
        m[self.rows] = 1.0
        return np.ascontiguousarray(self.graph * np.outer(m, m))

    @property
    def current_estimate(self) -> FloatArray:
        """The estimated horizontal current (R, 2), NED m/s (:mod:`vehicle.guidance.law_observer`)."""
        return self.memory.current.copy()

    def _route_output(self) -> tuple[RouteState | None, ...]:
        """The route states given by :meth:`lead` for this tick; their events are reported once."""
        states = self._route_states
        out = tuple(states)
        self._route_states = [None if s is None else replace(s, events=()) for s in states]
        return out

    def step(self, eta: FloatArray, nu: FloatArray, velocity_ned: FloatArray, fleet: FleetView,
             obstacle_points: Sequence[FloatArray]) -> AutopilotOutput:
        """One control tick.

        Parameters
        ----------
        eta, nu : (R, 5) estimated state of the controlled vehicles (see :mod:`common.auv_model`)
        velocity_ned : (R, 3) their estimated NED velocity, m/s
        fleet : neighbours' last known states (N rows; of a controlled row's own entry only the
            waypoint and ``known`` are used)
        obstacle_points : R arrays (K_i, 3) of obstacle reference points, NED m
        """
        r = self.rows.shape[0]
        kmax = max(max((p.shape[0] for p in obstacle_points), default=0), 1)
        pts = np.zeros((r, kmax, 3))
        mask = np.zeros((r, kmax), dtype=bool)
        for i, p in enumerate(obstacle_points):
            pts[i, : p.shape[0]] = p
            mask[i, : p.shape[0]] = True
        eta = np.array(eta, dtype=np.float64, order="C")  # copies: kept as the last tick's state
        nu = np.array(nu, dtype=np.float64, order="C")
        if self._r_n_next == self._r_n.shape[0]:
            self._r_n = np.ascontiguousarray(np.reshape([g.random(_R_N_BLOCK) for g in self._rng], (r, -1)).T)
            self._r_n_next = 0
        r_n = self._r_n[self._r_n_next]
        self._r_n_next += 1
        if self.guides is not None:
            self._guide(eta, fleet)
        # The records' fields in order (LawFleet, LawRoute, LawPerception, Handoff, LawMemory).
        tau, offset, arrived, in_view, force = control_law_flat(
            self.gains, self.params.coefficients, self.tau_max, self.rows, eta, nu, _c(velocity_ned),
            _c(fleet.position), _c(fleet.velocity), _c(fleet.offset),
            np.ascontiguousarray(fleet.waypoint, dtype=np.int64),
            np.ascontiguousarray(fleet.known, dtype=np.bool_), self._graph_for(fleet),
            *self._route, pts, mask, r_n, *self._kept)
        return AutopilotOutput(tau, offset, self.memory.wp.copy(), arrived, in_view, force,
                               self._route_output() if self._leading else None)
