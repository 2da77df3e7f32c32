"""The route planner on synthetic maps: routes found round what was seen, the clearance kept, none
when the way is closed, the expansions bounded, and the worst case inside one control tick."""

from __future__ import annotations

from itertools import pairwise

import numpy as np

from vehicle.guidance.route_planner import MAX_EXPANSIONS, astar, inflate, line_free, plan_route, warm_up
from vehicle.navigation.sonar_map import CELL_M, SonarMap


def _wall(north: float, east: tuple[float, float], gap: tuple[float, float] | None = None) -> SonarMap:
    """A map holding a wall of returns across north ``north`` from ``east[0]`` to ``east[1]`` m, open
    between ``gap`` (m east) if given."""
    m = SonarMap()
    es = np.arange(east[0], east[1] + 0.1, 0.5)
    if gap is not None:
        es = es[(es < gap[0]) | (es > gap[1])]
    m.add_points(np.column_stack([np.full(es.shape, north), es, np.zeros(es.shape)]))
    return m


def _min_clearance(m: SonarMap, start: np.ndarray, route: np.ndarray) -> float:
    """Least distance (m) from the route's legs, sampled every 0.25 m, to a map cell's centre."""
    cells = (m.occupied() + 0.5) * CELL_M
    pts = np.vstack([start[None, :], route])
    best = np.inf
    for a, b in pairwise(pts):
        for s in np.linspace(0.0, 1.0, max(int(np.hypot(*(b - a)) / 0.25), 2)):
            p = a + s * (b - a)
            best = min(best, float(np.min(np.hypot(*(cells - p).T))))
    return best


def test_empty_map_goes_straight() -> None:
    res = plan_route(SonarMap(), np.zeros(2), np.array([150.0, 40.0]), 10.0)
    assert res.route is not None
    np.testing.assert_allclose(res.route, [[150.0, 40.0]])


def test_route_round_a_wall_through_its_opening_keeps_the_clearance() -> None:
    m = _wall(100.0, (-150.0, 150.0), gap=(20.0, 60.0))  # 40 m opening, off the straight line
    start, goal = np.zeros(2), np.array([200.0, 0.0])
    for clearance in (5.0, 12.0):
        res = plan_route(m, start, goal, clearance)
        assert res.route is not None
        np.testing.assert_allclose(res.route[-1], goal)
        assert _min_clearance(m, start, res.route) >= clearance - 0.75 * CELL_M  # to the cells' grid
        crossing = [p for p in res.route if 90.0 <= p[0] <= 110.0]
        assert all(20.0 < p[1] < 60.0 for p in crossing)
        assert res.route.shape[0] <= 6  # pulled tight: a few corners, not a staircase of cells


def test_width_counts_a_gap_open_to_one_vehicle_is_closed_to_a_wide_formation() -> None:
    m = _wall(100.0, (-200.0, 200.0), gap=(-8.0, 8.0))  # 16 m between the returns
    assert plan_route(m, np.zeros(2), np.array([200.0, 0.0]), 6.0).route is not None
    assert plan_route(m, np.zeros(2), np.array([200.0, 0.0]), 20.0).route is None


def test_no_route_when_the_goal_is_enclosed() -> None:
    m = SonarMap()
    a = np.linspace(0.0, 2 * np.pi, 400)
    m.add_points(np.column_stack([150.0 + 20.0 * np.cos(a), 20.0 * np.sin(a), np.zeros(a.shape)]))
    res = plan_route(m, np.zeros(2), np.array([150.0, 0.0]), 4.0)
    assert res.route is None and res.expansions > 0


def test_a_start_inside_the_clearance_leaves_by_the_nearest_free_cell() -> None:
    m = _wall(10.0, (-100.0, 100.0), gap=(-40.0, -20.0))
    res = plan_route(m, np.array([5.0, 0.0]), np.array([60.0, 0.0]), 8.0)
    assert res.route is not None and _min_clearance(m, res.route[0], res.route[1:]) >= 8.0 - CELL_M


def test_expansions_are_bounded() -> None:
    grid = np.zeros((200, 200), dtype=np.bool_)
    grid[100, :199] = True  # a wall with one hole at the far end: a long search
    path, expansions = astar(grid, 0, 0, 199, 0, 500)
    assert path.shape[0] == 0 and expansions == 501
    path, expansions = astar(grid, 0, 0, 199, 0, MAX_EXPANSIONS)
    assert path.shape[0] > 0 and tuple(path[0]) == (0, 0) and tuple(path[-1]) == (199, 0)


def test_kernels_agree_with_their_definitions() -> None:
    grid = np.zeros((21, 21), dtype=np.bool_)
    grid[10, 10] = True
    fat = inflate(grid, 3.0)
    ii, jj = np.nonzero(fat)
    assert np.all((ii - 10) ** 2 + (jj - 10) ** 2 <= 9) and fat.sum() == 29
    assert not line_free(fat, 0.5, 10.5, 20.5, 10.5) and line_free(fat, 0.5, 0.5, 0.5, 20.5)


def test_worst_case_stays_inside_a_control_tick() -> None:
    warm_up()
    # A maze of walls across the whole window, each open at alternate ends: the search fills it.
    m = SonarMap()
    for k, north in enumerate(range(20, 200, 16)):
        es = np.arange(-230.0, 230.0, 1.0)
        es = es[es > -200.0] if k % 2 else es[es < 200.0]
        m.add_points(np.column_stack([np.full(es.shape, float(north)), es, np.zeros(es.shape)]))
    worst = max(plan_route(m, np.zeros(2), np.array([220.0, 0.0]), c).cpu_ms for c in (3.0, 5.0, 3.0))
    assert worst < 50.0  # ms CPU; the bench's planner_replan_ms_max tracks the figure (goal 20 ms)
