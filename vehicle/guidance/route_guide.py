"""The ``planned`` controller's behaviour: lead the formation centre round what the sonar has seen.

One :class:`RouteGuide` per controlled row, MOOS-IvP style: a behaviour that watches the formation
and, on events only, asks the planner (:mod:`vehicle.guidance.route_planner`) for a route; every
tick it turns the agreed route into a target for the row (:class:`RouteTarget`) and a
:class:`~vehicle.guidance.route_state.RouteState` for the operator side.

Events that plan (the leader only, at most every ``CHECK_S`` s of sim time):

* the way is blocked: the formation, flown by the law as it is (each member to its slot about the
  centre, then the shape along the centre's straight line to the user's item), would pass closer to
  a seen cell than one vehicle's clearance; or the remaining planned route would;
* no progress: the centre has not come ``PROGRESS_M`` closer to its target in ``STALL_S`` s;
* the user's item lies inside an obstacle: on an occupied cell, or enclosed by seen cells (no way
  out of it even for a lone vehicle) -- it is given up (``ITEM_BLOCKED``), the formation goes on to
  the next item or, for the last, holds where it is, outside the obstacle;
* after ``MAX_STALLS`` re-plans for want of progress to one item, it is given up the same way:
  the formation never circles an obstacle for ever.

Width counts: the leader plans the centre's route with the formation's clearance (its half-width plus
one vehicle's) and, with one vehicle's, for the formation in a column; the formation keeps its shape
unless only the column gets through or the shape's way round is much longer (a gate ahead, not a
wall's end far off); if neither exists, ``NO_ROUTE``: the formation holds (and tries again as the map
grows). After the gap -- the way clear for the formation in its own shape, as above -- the law flies
the scenario's shape again.

Agreement. Only the leader -- the lowest fleet row alive in the formation -- plans; its plan is a
:class:`Plan` block in its NavState, versioned (one more than any version it has heard). Every
vehicle flies the best plan it has heard (highest version; equal versions: lowest owner) and repeats
it in its own NavState, so that one lost message does not split the fleet, and a new leader (the old
one gone) goes on from the fleet's latest version. Progress along a plan (its ``leg``) is shared the
same way: the most advanced wins. So the vehicles never split round one obstacle in opposite
directions.

Following a plan. A column follows the route itself: the slot ``along`` ahead of the centre (the
shape's offsets for a course of 0) is flown at the route point ``along`` ahead of the centre's
carrot, so the vehicles take the route's turns one behind the other, each inside the one-vehicle
clearance the route was planned with. A shape with width turns as one about the carrot, to the
route's course there, inside the clearance of its half-width the route was planned with. The carrot
is ``LOOKAHEAD_M`` along the route from the centre's projection on it, close enough not to cut a
corner through the clearance; the target the law flies is moved on along each row's way to its
route point by what is left of the route (at most ``BRAKE_REACH_M``), since the law brakes on the
distance to its target: full speed along the route, a stop at its end.

Everything is a function of the sim time, the estimates and the messages, so the lab and the process
stack guide alike bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.auv_model import FloatArray
from common.scenario import Controller, FormationShape
from common.wire import PlanBlock
from vehicle.guidance.consensus import formation_offsets
from vehicle.guidance.route_planner import plan_route
from vehicle.guidance.route_state import RouteEvent, RouteEventKind, RouteState, RouteStatus
from vehicle.navigation.sonar_map import CELL_M, SonarMap

#: 1/m^2, ``K`` of the planned controller's repulsion (the field's 0.05 holds a vehicle 12 m off every
#: surface and closes a 24 m gap; at 0.5 the repulsion outweighs the attraction within 4.4 m only, and
#: still stops a vehicle at cruise speed and the law's 0.4 m/s^2 short of the surface)
PLANNED_REPULSION_K = 0.5
STAND_OFF_MARGIN_M = 1.0  #: m a route keeps beyond the field's stand-off, for one vehicle
CHECK_S = 1.0  #: s of sim time between the leader's looks at the map
STALL_S = 25.0  #: s without PROGRESS_M of progress before a re-plan
PROGRESS_M = 3.0  #: m
MAX_STALLS = 4  #: re-plans for want of progress to one item before it is given up
DETOUR_RATIO = 1.3  #: a route in shape this much longer than the column's is not taken ...
DETOUR_SLACK_M = 40.0  #: ... beyond this many metres
LOOKAHEAD_M = 8.0  #: m, the carrot's lead along the route
BRAKE_REACH_M = 15.0  #: m the route target keeps ahead beyond the carrot (cruise speed at 0.05 m/s^2)
REACHED_M = 6.0  #: m, a route point is passed within this of the centre
MAX_ROUTE_POINTS = 12  #: route points a plan carries at most
ITEM_MARGIN_M = 0.5  #: m, an item this close to an occupied cell is inside the obstacle
_CHECK_TOLERANCE = CELL_M  # m: a planned route runs on its clearance's edge; the check allows a cell


_SHAPES = (FormationShape.LINE, FormationShape.COLUMN, FormationShape.WEDGE)  # wire codes 0, 1, 2


@dataclass(frozen=True)
class Plan:
    """The formation's agreed route to one user item, as shared in the NavState."""

    owner: int  # fleet row of the vehicle that planned it
    version: int  # one more than every version its owner had heard
    item: int  # the user's item (0-based) it leads to
    status: RouteStatus  # DETOUR, NO_ROUTE or ITEM_BLOCKED
    shape: FormationShape
    spacing: float  # m
    leg: int  # index into ``points`` of the point the centre heads for: progress, the highest wins
    points: FloatArray  # (K, 2) NED m: the route's start (the centre when planned), then its points

    def key(self) -> tuple[int, int]:
        """Order of the plans: the latest version, then the lowest owner."""
        return self.version, -self.owner

    def to_block(self) -> PlanBlock:
        """The plan as the NavState carries it."""
        return PlanBlock(self.owner, self.version, self.item, self.status.value, _SHAPES.index(self.shape),
                         self.spacing, self.leg, tuple((n, e) for n, e in self.points.tolist()))

    @classmethod
    def from_block(cls, b: PlanBlock) -> Plan:
        """The plan a neighbour's NavState carried (the wire checked its ranges)."""
        return cls(b.owner, b.version, b.item, RouteStatus(b.status), _SHAPES[b.shape], b.spacing, b.leg,
                   np.array(b.points, dtype=np.float64).reshape(-1, 2))


@dataclass(frozen=True)
class RouteTarget:
    """What the law flies for one row this tick when a route is active.

    ``target`` (3,) NED m is the formation centre's target, ``offset`` (3,) the row's slot about it:
    the row flies to their sum."""

    target: FloatArray
    offset: FloatArray


def stand_off(gamma2: float, repulsion_k: float, attraction: float, radius: float) -> float:
    """Distance (m) from a surface within which one reference point's repulsion
    ``gamma2 K d exp(-K d^2 / 2)`` outweighs the far-field ``attraction`` (m/s^2); 0 if never."""
    d = np.linspace(0.0, radius, 2001)
    above = np.nonzero(gamma2 * repulsion_k * d * np.exp(-0.5 * repulsion_k * d * d) >= attraction)[0]
    return float(d[above[-1]]) if above.size else 0.0


def planned_stand_off(c: Controller) -> float:
    """One vehicle's clearance on a route (m): the planned field's stand-off plus a margin."""
    return stand_off(c.gamma**2 * c.repulsion_scale, PLANNED_REPULSION_K, c.kappa / c.lam**2,
                     c.influence_radius) + STAND_OFF_MARGIN_M


def _segment_clear(cells: FloatArray, a: FloatArray, b: FloatArray, clearance: float,
                   relaxed: bool = True) -> bool:
    """Whether the segment ``a``-``b`` (2,) NED m keeps ``clearance`` m from every cell centre of
    ``cells`` (M, 2) NED m -- or, ``relaxed``, from a start already closer (the formation alongside
    an obstacle), comes no closer than that start."""
    if cells.shape[0] == 0:
        return True
    d = b - a
    ll = float(d @ d)
    rel = cells - a
    s = np.clip(rel @ d / ll, 0.0, 1.0) if ll > 0.0 else np.zeros(cells.shape[0])
    gap = rel - s[:, None] * d[None, :]
    nearest = float(np.min(np.einsum("ij,ij->i", gap, gap)))
    at_start = float(np.min(np.einsum("ij,ij->i", rel, rel)))
    need = min(clearance, math.sqrt(at_start) - _CHECK_TOLERANCE) if relaxed else clearance
    return nearest >= need * abs(need)


def _arc(points: FloatArray) -> FloatArray:
    """Cumulative length (K,) m along the polyline ``points`` (K, 2)."""
    seg = np.hypot(*np.diff(points, axis=0).T) if points.shape[0] > 1 else np.zeros(0)
    return np.concatenate([[0.0], np.cumsum(seg)])


def _along_route(points: FloatArray, arc: FloatArray, q: FloatArray) -> float:
    """Arc length (m) of the point of the polyline ``points`` (K, 2) nearest to ``q`` (2,)."""
    best, best_s = math.inf, 0.0
    for k in range(points.shape[0] - 1):
        d = points[k + 1] - points[k]
        ll = float(d @ d)
        u = float(np.clip((q - points[k]) @ d / ll, 0.0, 1.0)) if ll > 0.0 else 0.0
        gap = float(np.hypot(*(points[k] + u * d - q)))
        if gap < best:
            best, best_s = gap, float(arc[k]) + u * math.sqrt(ll)
    return best_s


def _point_at(points: FloatArray, arc: FloatArray, s: float) -> tuple[FloatArray, FloatArray]:
    """The point (2,) at arc length ``s`` along ``points`` (straight on past either end) and the unit
    direction (2,) of travel there."""
    k = int(np.clip(np.searchsorted(arc, s, side="right") - 1, 0, points.shape[0] - 2))
    d = points[k + 1] - points[k]
    length = max(float(arc[k + 1] - arc[k]), 1e-9)
    u = d / length
    return points[k] + (s - arc[k]) * u, u


class RouteGuide:
    """The route behaviour of fleet row ``row``.

    Parameters
    ----------
    row : the row guided
    n : fleet size
    shape, spacing : the scenario's formation (restored after a gap)
    stand_off_m : one vehicle's clearance from a surface, m (the field's stand-off plus a margin)
    acceptance : m, the mission's acceptance radius (a route ends there)
    """

    def __init__(self, row: int, n: int, shape: FormationShape, spacing: float, stand_off_m: float,
                 acceptance: float) -> None:
        self.row, self.n = row, n
        self.shape, self.spacing = shape, spacing
        self.single_clearance = stand_off_m
        slots = formation_offsets(n, shape, spacing, 0.0)
        self.wide_clearance = float(np.max(np.hypot(slots[:, 0], slots[:, 1]))) + stand_off_m
        self.acceptance = acceptance
        self.plan: Plan | None = None  # the plan flown (and repeated to the neighbours)
        self._next_check = 0.0
        self._progress = (math.inf, 0.0)  # (best distance to the target, m; sim time of it, s)
        self._now = 0.0  # sim time of the tick, s
        self._aim = np.full(2, np.nan)  # the point the centre headed for last tick
        self._stalls: dict[int, int] = {}  # item -> re-plans for want of progress to it
        self._state: RouteState | None = None
        self._item = -1
        self.last_plan_ms = 0.0  # CPU time of the latest planner call, ms
        self.plan_ms_max = 0.0

    # ---- agreement --------------------------------------------------------------------------------

    def _adopt(self, heard: list[Plan | None], item: int) -> None:
        """Fly the best plan heard for ``item`` (or drop the plan of an item left behind)."""
        best = self.plan if self.plan is not None and self.plan.item == item else None
        for p in heard:
            if p is None or p.item != item:
                continue
            if best is None or p.key() > best.key():
                best = p
            elif p.key() == best.key() and p.leg > best.leg:
                best = Plan(best.owner, best.version, best.item, best.status, best.shape, best.spacing,
                            p.leg, best.points)
        if best is not self.plan:
            self.plan = best
            self._progress = (math.inf, self._now)

    def _latest_version(self, heard: list[Plan | None]) -> int:
        return max([p.version for p in heard if p is not None] + [self.plan.version if self.plan else 0])

    # ---- planning (leader only) ------------------------------------------------------------------

    def new_plan(self, sonar_map: SonarMap, centre: FloatArray, goal: FloatArray, item: int,
                 version: int) -> Plan:
        """Plan from ``centre`` to ``goal`` (2,): at the formation's clearance and in a column; the
        formation keeps its shape unless only the column gets through, or its route is
        ``DETOUR_RATIO`` times (plus ``DETOUR_SLACK_M``) longer -- a gate ahead, not round the world."""
        routes = []
        for shape, clearance in ((self.shape, self.wide_clearance),
                                 (FormationShape.COLUMN, self.single_clearance)):
            res = plan_route(sonar_map, centre, goal, clearance)
            self.last_plan_ms = res.cpu_ms
            self.plan_ms_max = max(self.plan_ms_max, res.cpu_ms)
            if res.route is not None:
                pts = np.vstack([centre[None, :], res.route[:MAX_ROUTE_POINTS]])
                routes.append((shape, pts, float(_arc(pts)[-1])))
        if not routes:
            return self._plan_of(RouteStatus.NO_ROUTE, version, item, centre)
        shape, pts, length = routes[0]
        if len(routes) == 2 and shape is self.shape and length > DETOUR_RATIO * routes[1][2] + DETOUR_SLACK_M:
            shape, pts, length = routes[1]
        return Plan(self.row, version, item, RouteStatus.DETOUR, shape, self.spacing, 1, pts)

    def _item_blocked(self, sonar_map: SonarMap, goal: FloatArray, centre: FloatArray) -> bool:
        """The item is on an occupied cell, or enclosed by seen cells (no way out even alone)."""
        if sonar_map.is_occupied(float(goal[0]), float(goal[1]), ITEM_MARGIN_M):
            return True
        if len(sonar_map) == 0 or float(np.hypot(*(goal - centre))) > 120.0:
            return False
        res = plan_route(sonar_map, goal, centre, 0.5 * CELL_M)
        self.plan_ms_max = max(self.plan_ms_max, res.cpu_ms)
        return res.route is None

    def _way_clear(self, cells: FloatArray, positions: FloatArray, centre: FloatArray, goal: FloatArray,
                   slots: FloatArray, relaxed: bool) -> bool:
        """Whether the law may fly the formation to ``goal`` (2,) itself: it holds its shape all the
        way (the consensus), so each member (N, 3) (NaN rows: not members) goes to its slot
        ``slots`` (N, 3) about the ``centre`` (2,), then along the centre's straight line to the goal;
        each of those legs must keep one vehicle's clearance on the map."""
        clearance = self.single_clearance - _CHECK_TOLERANCE
        for k in range(positions.shape[0]):
            if not np.isfinite(positions[k, 0]):
                continue
            here = centre + slots[k, :2]
            if not (_segment_clear(cells, positions[k, :2], here, clearance, relaxed)
                    and _segment_clear(cells, here, goal + slots[k, :2], clearance, relaxed)):
                return False
        return True

    def _lead(self, t: float, sonar_map: SonarMap, centre: FloatArray, goal: FloatArray, item: int,
              heard: list[Plan | None], positions: FloatArray, slots: FloatArray) -> None:
        """The leader's look at the map: plan, restore the shape or give the item up, on the module's
        events; a decision is a new plan version, which every vehicle then flies."""
        if t < self._next_check:
            return
        self._next_check = t + CHECK_S
        p = self.plan
        if p is not None and p.status is RouteStatus.ITEM_BLOCKED:
            return
        version = self._latest_version(heard) + 1
        if float(np.hypot(*(goal - centre))) <= self.acceptance:
            return
        # (the enclosure is tested from the leader itself: the formation's centre may lie inside an
        # obstacle the vehicles pass on both sides, a vehicle never does)
        own = positions[self.row, :2]
        if self._item_blocked(sonar_map, goal, own) or self._stalls.get(item, 0) >= MAX_STALLS:
            self.plan = self._plan_of(RouteStatus.ITEM_BLOCKED, version, item, centre)
            return
        cells = (sonar_map.occupied().astype(np.float64) + 0.5) * CELL_M
        stalled = t - self._progress[1] >= STALL_S
        if p is None or p.status is RouteStatus.DIRECT:
            if stalled or not self._way_clear(cells, positions, centre, goal, slots, relaxed=True):
                self._replan(sonar_map, centre, goal, item, version, stalled)
            return
        if p.status is RouteStatus.NO_ROUTE:
            self._replan(sonar_map, centre, goal, item, version, False)
            return
        # DETOUR: back to the straight way (and the formation's own shape) once every vehicle's way to
        # its slot is clear; else a new plan when the rest of the route is blocked or no way is made.
        if self._way_clear(cells, positions, centre, goal, slots, relaxed=False):
            self.plan = self._plan_of(RouteStatus.DIRECT, version, item, centre)
            return
        clearance = self.wide_clearance if p.shape is self.shape else self.single_clearance
        clearance -= _CHECK_TOLERANCE
        route = np.vstack([centre[None, :], p.points[p.leg:]])
        blocked = any(not _segment_clear(cells, route[k], route[k + 1], clearance)
                      for k in range(route.shape[0] - 1))
        if blocked or stalled:
            self._replan(sonar_map, centre, goal, item, version, stalled)

    def _plan_of(self, status: RouteStatus, version: int, item: int, centre: FloatArray) -> Plan:
        """A plan without a route (DIRECT, NO_ROUTE, ITEM_BLOCKED), anchored at ``centre``."""
        return Plan(self.row, version, item, status, self.shape, self.spacing, 0, centre[None, :].copy())

    def _replan(self, sonar_map: SonarMap, centre: FloatArray, goal: FloatArray, item: int,
                version: int, stalled: bool) -> None:
        """A new plan; a failed re-plan while already holding changes nothing (no new version)."""
        if stalled:
            self._stalls[item] = self._stalls.get(item, 0) + 1
        plan = self.new_plan(sonar_map, centre, goal, item, version)
        held = self.plan is not None and self.plan.status is RouteStatus.NO_ROUTE
        if plan.status is RouteStatus.NO_ROUTE and held:
            return
        self.plan = plan
        self._progress = (math.inf, self._now)

    # ---- every tick -----------------------------------------------------------------------------

    def step(self, t: float, sonar_map: SonarMap, positions: FloatArray, goal: FloatArray, item: int,
             last_item: bool, leader: bool, heard: list[Plan | None], slots: FloatArray
             ) -> tuple[RouteState, RouteTarget | None]:
        """One tick of the behaviour.

        Parameters
        ----------
        t : sim time, s
        sonar_map : the row's map (its own returns and its neighbours' digests)
        positions : (N, 3) the formation's members as this row knows them (its own estimate, the
            neighbours' last messages; NaN rows: not in the formation), NED m
        goal : (3,) the user's current item, NED m
        item : its index; ``last_item``: whether it is the mission's last
        leader : whether this row is the lowest alive in the formation
        heard : the neighbours' plans of the last tick (None: none, or not heard)
        slots : (N, 3) the law's own slots at this item, NED m

        Returns
        -------
        The route state, and the row's target when the route overrides the law's (None: the law
        flies the user's item with its own slots).
        """
        self._now = t
        members = np.isfinite(positions[:, 0])
        c2 = positions[members, :2].mean(axis=0)
        g2 = np.asarray(goal[:2], dtype=np.float64)
        if item != self._item:
            self._item, self.plan, self._progress, self._next_check = item, None, (math.inf, t), t
        self._adopt(heard, item)
        if leader:
            self._lead(t, sonar_map, c2, g2, item, heard, positions, slots)
        target: RouteTarget | None = None
        p = self.plan
        status = RouteStatus.DIRECT if p is None else p.status
        shape, spacing = (self.shape, self.spacing) if p is None else (p.shape, p.spacing)
        aim = g2
        if p is not None and p.status is RouteStatus.DETOUR:
            target, aim = self._follow(c2, goal, positions[members, :2], positions[self.row, :2])
        elif p is not None and (p.status is RouteStatus.NO_ROUTE
                                or (p.status is RouteStatus.ITEM_BLOCKED and last_item)):
            hold = np.array([p.points[0, 0], p.points[0, 1], goal[2]])
            target = RouteTarget(hold, np.asarray(slots[self.row], dtype=np.float64).copy())
            aim = p.points[0]
        dist = float(np.hypot(*(aim - c2)))
        if dist < self._progress[0] - PROGRESS_M or not np.array_equal(aim, self._aim):
            self._progress = (dist, t)  # progress, or a new point to head for: the clock restarts
        self._aim = np.array(aim, dtype=np.float64)
        state = RouteState(status, item, np.array([aim[0], aim[1], goal[2]]) if target is None else
                           target.target, shape, spacing, 0 if p is None else p.version,
                           self._events(status, item, shape, p))
        self._state = state
        return state, target

    def _follow(self, c2: FloatArray, goal: FloatArray, members: FloatArray, own: FloatArray
                ) -> tuple[RouteTarget, FloatArray]:
        """The row's target along the plan's route and the route point the centre heads for;
        ``members`` (M, 2) NED m, the formation's positions, ``own`` (2,) the row's."""
        p = self.plan
        assert p is not None
        pts = p.points
        arc = _arc(pts)
        leg = min(max(p.leg, 1), pts.shape[0] - 1)
        # Progress: the centre's projection on the current leg; a leg is done at its end or near it.
        while True:
            d = pts[leg] - pts[leg - 1]
            ll = float(d @ d)
            u = float(np.clip((c2 - pts[leg - 1]) @ d / ll, 0.0, 1.0)) if ll > 0.0 else 1.0
            s_c = arc[leg - 1] + u * math.sqrt(ll)
            if leg == pts.shape[0] - 1 or (u < 1.0 and float(np.hypot(*(pts[leg] - c2))) >= REACHED_M):
                break
            leg += 1
        if leg != p.leg:
            self.plan = Plan(p.owner, p.version, p.item, p.status, p.shape, p.spacing, leg, pts)
        total = float(arc[-1])
        slots = formation_offsets(self.n, p.shape, p.spacing, 0.0)
        along, lateral = float(slots[self.row, 0]), float(slots[self.row, 1])
        if np.any(slots[:, 1] != 0.0):
            # A shape with width turns as one about the carrot: the slots keep their distances (bent
            # along the route, an inner wing would run into the centre's slot at a sharp turn). The
            # carrot stops where the formation's head reaches the route's end.
            carrot_s = min(s_c + LOOKAHEAD_M, total - max(float(slots[:, 0].max()), 0.0))
            carrot, course = _point_at(pts, arc, carrot_s)
            mine = carrot + along * course + lateral * np.array([-course[1], course[0]])
        else:
            # A column follows the route itself, its head the carrot ahead of the most advanced member
            # (the rest in trail behind it, on the way already come): a long column forms up before a
            # gap instead of its head's slot pulling a vehicle into the wall beside it. Its head stops
            # at the route's end.
            head = float(slots[:, 0].max())
            s_front = max([s_c] + [min(_along_route(pts, arc, q), s_c + 2.0 * head + LOOKAHEAD_M)
                                   for q in members])
            carrot_s = min(s_front + LOOKAHEAD_M, total)
            carrot, course = _point_at(pts, arc, carrot_s)
            along -= head
            mine, _ = _point_at(pts, arc, carrot_s + along)
        offset = np.array([mine[0] - carrot[0], mine[1] - carrot[1], 0.0])
        # The law brakes on the distance to its target: the target is moved on past the row's route
        # point, along the row's way to it, by what is left of the route beyond it (at most
        # BRAKE_REACH_M), so that the row keeps its speed on the route and stops at its end.
        way = mine - own
        dist = float(np.hypot(*way))
        extra = min(max(total - carrot_s - along, 0.0), BRAKE_REACH_M)
        centre = carrot + (way / dist * extra if dist > 1e-6 else 0.0)
        return RouteTarget(np.array([centre[0], centre[1], goal[2]]), offset), pts[leg]

    def _events(self, status: RouteStatus, item: int, shape: FormationShape, plan: Plan | None
                ) -> tuple[RouteEvent, ...]:
        """The changes since the last tick, one event each."""
        prev = self._state
        events: list[RouteEvent] = []
        what = f"item {item + 1}"  # the operator's numbering
        version = 0 if plan is None else plan.version
        new_plan = plan is not None and (prev is None or prev.version != version)
        if new_plan and status is RouteStatus.DETOUR:
            events.append(RouteEvent(RouteEventKind.REPLANNED, item, f"Route: leg to {what} re-planned"))
        if new_plan and status is RouteStatus.NO_ROUTE:
            events.append(RouteEvent(RouteEventKind.NO_ROUTE, item, f"Route: no way to {what}, holding"))
        if new_plan and status is RouteStatus.ITEM_BLOCKED:
            events.append(RouteEvent(RouteEventKind.ITEM_BLOCKED, item,
                                     f"Route: item {item + 1} inside an obstacle, skipped"))
        prev_shape = self.shape if prev is None else prev.shape
        if shape is not prev_shape:
            if shape is self.shape:
                events.append(RouteEvent(RouteEventKind.SHAPE_RESTORED, item,
                                         f"Formation: back to {shape.value}"))
            else:
                events.append(RouteEvent(RouteEventKind.SHAPE_CHANGED, item,
                                         f"Formation: {shape.value} for a gap"))
        return tuple(events)
