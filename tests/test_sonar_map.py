"""The sonar map: cells from returns, the bounded digest (new cells first, then a rotation), merging a
neighbour's digest, the dense window the planner cuts, and the front end filling it from its scans."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from common.auv_model import VehicleParams, kinematics
from common.scenario import VehicleStart, load_scenario
from sim.engine import SimEngine
from vehicle.navigation.front_end import VehicleNav
from vehicle.navigation.sonar_map import CELL_M, DIGEST_CELLS, SonarMap, cell_of


def test_points_fill_their_cells_once() -> None:
    m = SonarMap()
    assert m.add_points(np.array([[10.1, -3.9, 5.0], [10.9, -2.1, 5.0], [-0.1, 0.0, 5.0]])) == 2
    assert m.add_points(np.array([[10.5, -3.0, 5.0], [np.nan, 0.0, 0.0]])) == 0
    assert len(m) == 2
    assert {tuple(c) for c in m.occupied().tolist()} == {cell_of(10.1, -3.9), (-1, 0)}
    assert m.is_occupied(10.0, -3.0) and m.is_occupied(13.0, -3.0, 2.0) and not m.is_occupied(30.0, 0.0, 5.0)


def test_digest_sends_new_cells_first_then_rotates_so_a_lost_one_comes_again() -> None:
    m = SonarMap()
    pts = np.array([[CELL_M * k + 0.5, 0.5, 0.0] for k in range(DIGEST_CELLS + 5)])
    m.add_points(pts)
    first, second = m.digest(), m.digest()
    assert first.dtype == np.int16 and first.shape == (DIGEST_CELLS, 2)
    assert second.shape == (5, 2)  # the rest of the new ones, before any repeat
    sent = {tuple(c) for c in np.vstack([first, second]).tolist()}
    assert len(sent) == DIGEST_CELLS + 5
    again = {tuple(c) for k in range(3) for c in m.digest().tolist()}
    assert again == sent  # every cell is sent again in turn


def test_a_neighbours_digest_merges_and_is_not_sent_on() -> None:
    a, b = SonarMap(), SonarMap()
    a.add_points(np.array([[50.0, 20.0, 0.0], [52.0, 20.0, 0.0]]))
    assert b.merge(a.digest()) == 2 and b.merge(a.digest()) == 0
    np.testing.assert_array_equal(np.sort(a.occupied(), axis=0), np.sort(b.occupied(), axis=0))
    assert b.digest().shape == (0, 2)  # b saw nothing itself


def test_window_is_the_occupancy_of_its_cells() -> None:
    m = SonarMap()
    m.add_points(np.array([[4.5, 6.5, 0.0], [100.0, 100.0, 0.0]]))
    grid = m.window((0, 0), (10, 10))
    assert grid.shape == (10, 10) and grid.sum() == 1 and grid[2, 3]


def test_front_end_maps_the_returns_of_its_scans() -> None:
    # traps/line's cylinder (centre 100 m north, radius 10 m), seen from 40 m north by the simulated sonar
    sc = load_scenario("traps/line")
    sc = replace(sc, vehicles=(VehicleStart((40.0, 0.0, 5.0)),))
    engine = SimEngine(sc, VehicleParams.from_toml(), navigation_sensors=False)
    nav = VehicleNav(sc, 0, ideal=True)
    result = engine.initial()
    for _ in range(5):
        tr = result.truth
        vel = kinematics(tr.eta, tr.nu)[:, :3]
        nav.update(result.bundles[0], (tr.eta[0], tr.nu[0], vel[0]))
        result = engine.tick(np.zeros((1, 5)))
    cells = (nav.map.occupied() + 0.5) * CELL_M
    assert cells.shape[0] >= 3
    dist = np.hypot(cells[:, 0] - 100.0, cells[:, 1])
    assert np.all(np.abs(dist - 10.0) < 2.0)  # on the cylinder's surface, to a cell
