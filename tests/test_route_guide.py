"""The route guide's behaviour on synthetic maps: when it plans, how the formation agrees on one plan
(the latest version, then the lowest owner), the shape change through a gap and back, holding when no
route exists, giving up an item inside an obstacle or one it makes no way to, and one event per change."""

from __future__ import annotations

import numpy as np

from common.scenario import FormationShape
from common.wire import PlanBlock, decode, encode
from vehicle.guidance.route_guide import CHECK_S, MAX_STALLS, STALL_S, Plan, RouteGuide
from vehicle.guidance.route_state import RouteEventKind, RouteStatus
from vehicle.navigation.sonar_map import SonarMap

GOAL = np.array([230.0, 0.0, 5.0])
SLOT = np.array([[0.0, -15.0, 0.0], [0.0, 0.0, 0.0], [0.0, 15.0, 0.0]])  # line abreast, course north


def _guide(row: int = 0, n: int = 3) -> RouteGuide:
    return RouteGuide(row, n, FormationShape.LINE, 15.0, 5.5, 5.0)  # 30 m wide: wide clearance 20.5 m


def _wall(gap: tuple[float, float] | None, north: float = 110.0, half: float = 100.0) -> SonarMap:
    m = SonarMap()
    es = np.arange(-half, half + 0.1, 0.5)
    if gap is not None:
        es = es[(es < gap[0]) | (es > gap[1])]
    m.add_points(np.column_stack([np.full(es.shape, north), es, np.zeros(es.shape)]))
    return m


def _at(north: float, east: float = 0.0, column: bool = False) -> np.ndarray:
    """The three vehicles (3, 3) NED m about the centre (``north``, ``east``): abreast, or in trail."""
    centre = np.array([north, east, 5.0])
    if column:
        return centre + np.array([[15.0, 0.0, 0.0], [0.0, 0.0, 0.0], [-15.0, 0.0, 0.0]])
    return centre + SLOT


def test_nothing_seen_flies_direct_without_events() -> None:
    g = _guide()
    for k in range(30):
        state, target = g.step(0.1 * k, SonarMap(), _at(0.15 * k), GOAL, 0, True, True, [], SLOT)
        assert state.status is RouteStatus.DIRECT and target is None and not state.events


def test_a_gap_narrower_than_the_formation_is_passed_in_a_column_and_the_shape_restored_after() -> None:
    m = _wall(gap=(-9.0, 9.0))  # 18 m: open to one vehicle (2 x 5.5 m), not to the line (2 x 20.5 m)
    g = _guide()
    state, target = g.step(0.0, m, _at(40.0), GOAL, 0, True, True, [], SLOT)
    assert state.status is RouteStatus.DETOUR and state.shape is FormationShape.COLUMN
    kinds = [e.kind for e in state.events]
    assert kinds == [RouteEventKind.REPLANNED, RouteEventKind.SHAPE_CHANGED]
    assert target is not None and g.plan is not None
    crossing = [p for p in g.plan.points if 95.0 <= p[0] <= 125.0]
    assert all(abs(p[1]) < 9.0 for p in crossing)  # through the gap, not round the wall
    assert np.all(np.abs(np.interp(110.0, g.plan.points[:, 0], g.plan.points[:, 1])) < 9.0)
    # The formation flies the route: no new plan, no event, until its tail is clear of the wall.
    t, events, restored_at = 0.0, [], None
    for north in np.arange(41.0, 200.0, 1.0):
        t += 0.7
        state, target = g.step(t, m, _at(north, column=True), GOAL, 0, True, True, [], SLOT)
        events += [e.kind for e in state.events]
        if state.shape is FormationShape.LINE:
            restored_at = north
            break
    assert events == [RouteEventKind.SHAPE_RESTORED]
    # back abreast once the last vehicle's way to its slot is clear of the gate's posts
    assert restored_at is not None and 110.0 < restored_at < 150.0
    assert state.status is RouteStatus.DIRECT and target is None


def test_the_column_slots_follow_the_route_one_behind_the_other() -> None:
    m = _wall(gap=(-9.0, 9.0))
    targets = []
    for row in range(3):
        g = _guide(row)
        _, target = g.step(0.0, m, _at(80.0), GOAL, 0, True, True, [], SLOT)
        assert target is not None
        targets.append(target.offset)
    slots = np.array(targets)  # about the column's head, on the route
    assert np.all(np.abs(slots[:, 1]) < 1.0)  # one behind the other on the (straight) route
    np.testing.assert_allclose(np.diff(slots[:, 0]), [-15.0, -15.0], atol=0.5)  # in trail, 15 m apart


def test_the_formation_flies_the_latest_plan_and_of_equal_versions_the_lowest_owners() -> None:
    m = _wall(gap=(-9.0, 9.0))
    leader, follower = _guide(0), _guide(1)
    follower.step(0.0, m, _at(40.0), GOAL, 0, True, False, [], SLOT)
    assert follower.plan is None  # only the leader plans
    leader.step(0.0, m, _at(40.0), GOAL, 0, True, True, [], SLOT)
    assert leader.plan is not None and leader.plan.version == 1 and leader.plan.owner == 0
    state, _ = follower.step(0.1, m, _at(40.0), GOAL, 0, True, False, [leader.plan], SLOT)
    assert follower.plan is leader.plan and state.version == 1 and state.shape is FormationShape.COLUMN
    pts = leader.plan.points
    older = Plan(2, 1, 0, RouteStatus.DETOUR, FormationShape.LINE, 15.0, 1, pts + np.array([0.0, 50.0]))
    newer = Plan(2, 2, 0, RouteStatus.DETOUR, FormationShape.LINE, 15.0, 1, pts + np.array([0.0, 60.0]))
    follower.step(0.2, m, _at(40.0), GOAL, 0, True, False, [older], SLOT)
    assert follower.plan is leader.plan  # version 1 of owner 0 beats version 1 of owner 2
    follower.step(0.3, m, _at(40.0), GOAL, 0, True, False, [older, newer], SLOT)
    assert follower.plan is newer
    # A new leader (the old one gone) plans on from the fleet's latest version.
    follower.step(0.4 + CHECK_S, m, _at(40.0), GOAL, 0, True, True, [newer], SLOT)
    follower.step(0.5 + STALL_S, m, _at(40.0), GOAL, 0, True, True, [newer], SLOT)  # no way made: re-plan
    assert follower.plan is not None and follower.plan.owner == 1 and follower.plan.version == 3


def test_the_plan_round_trips_the_wire_exactly() -> None:
    g = _guide()
    g.step(0.0, _wall(gap=(-9.0, 9.0)), _at(40.0), GOAL, 0, True, True, [], SLOT)
    assert g.plan is not None
    from common.wire import NavState  # noqa: PLC0415

    msg = NavState(1, 5, 0.5, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0,
                   ((3, -4), (5, 6)), g.plan.to_block())
    out = decode(encode(msg))
    assert isinstance(out, NavState) and isinstance(out.plan, PlanBlock)
    back = Plan.from_block(out.plan)
    assert back.key() == g.plan.key() and back.shape is g.plan.shape and back.status is g.plan.status
    np.testing.assert_array_equal(back.points, g.plan.points)
    assert out == msg and out.digest == ((3, -4), (5, 6))


def test_no_route_holds_and_says_so_once() -> None:
    m = _wall(gap=None, half=400.0)  # closed right across the planning window
    g = _guide()
    state, target = g.step(0.0, m, _at(60.0), GOAL, 0, True, True, [], SLOT)
    assert state.status is RouteStatus.NO_ROUTE
    assert [e.kind for e in state.events] == [RouteEventKind.NO_ROUTE]
    assert target is not None
    np.testing.assert_allclose(target.target[:2], [60.0, 0.0])  # holds where it is
    np.testing.assert_allclose(target.offset, SLOT[0])  # in its own slot
    for k in range(1, 40):
        state, target = g.step(0.5 * k, m, _at(60.0), GOAL, 0, True, True, [], SLOT)
        assert state.status is RouteStatus.NO_ROUTE and not state.events and state.version == 1


def test_an_item_inside_an_obstacle_is_given_up_by_name() -> None:
    m = SonarMap()
    a = np.linspace(0.0, 2 * np.pi, 300)
    m.add_points(np.column_stack([230.0 + 12.0 * np.cos(a), 12.0 * np.sin(a), np.zeros(a.shape)]))
    g = _guide()
    state, _ = g.step(0.0, m, _at(150.0), GOAL, 2, False, True, [], SLOT)
    assert state.status is RouteStatus.ITEM_BLOCKED
    (event,) = state.events
    assert event.kind is RouteEventKind.ITEM_BLOCKED and event.item == 2 and "item 3" in event.text
    # the next item starts afresh
    state, _ = g.step(0.1, m, _at(150.0), np.array([300.0, 100.0, 5.0]), 3, True, True, [], SLOT)
    assert state.status is RouteStatus.DIRECT


def test_an_item_no_way_is_made_to_is_given_up_not_circled_for_ever() -> None:
    m = SonarMap()
    m.add_points(np.array([[100.0, 0.0, 0.0]]))  # one return on the straight line: a plan, then no way made
    g = _guide()
    t, given_up = 0.0, False
    for _ in range(int((MAX_STALLS + 2) * STALL_S / CHECK_S)):
        state, _ = g.step(t, m, _at(60.0), GOAL, 0, True, True, [], SLOT)
        t += CHECK_S
        if state.status is RouteStatus.ITEM_BLOCKED:
            given_up = True
            break
    assert given_up and t <= (MAX_STALLS + 1.5) * STALL_S
