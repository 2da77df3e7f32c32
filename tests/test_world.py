"""World: seeded obstacle generator, clearance geometry, edge-triggered collisions, threat map."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.scenario import ObstacleKind, RandomObstacles, World, load_scenario
from sim.world import (
    CollisionMonitor,
    ContactKind,
    Obstacles,
    build_obstacles,
    generate_obstacles,
    obstacle_clearance,
    separations,
    threat_map,
)

SPEC = RandomObstacles(count=12, seed=3, region=((0.0, 0.0), (200.0, 150.0)), radius=(2.0, 6.0),
                       kind=ObstacleKind.CYLINDER, clearance=8.0)
KEEP = np.array([[0.0, 5.0, 5.0], [35.0, 50.0, 5.0], [100.0, 75.0, 5.0], [300.0, 70.0, 5.0]])


def _gen(spec: RandomObstacles = SPEC, keep: np.ndarray = KEEP, radius: float = 15.0) -> Obstacles:
    return generate_obstacles(spec, 60.0, keep, radius)


def test_generator_is_seeded() -> None:
    a, b = _gen(), _gen()
    np.testing.assert_array_equal(a.cylinders, b.cylinders)
    assert a.count == SPEC.count
    c = _gen(RandomObstacles(**{**SPEC.__dict__, "seed": SPEC.seed + 1}))
    assert c.count == SPEC.count
    assert not np.allclose(a.cylinders, c.cylinders)


def test_generator_respects_region_radius_clearance_and_keep_out() -> None:
    for seed in range(5):
        spec = RandomObstacles(**{**SPEC.__dict__, "seed": seed})
        obs = _gen(spec)
        assert obs.count == spec.count
        c, r = obs.cylinders[:, :2], obs.cylinders[:, 2]
        assert np.all((c >= 0.0) & (c <= (200.0, 150.0)))
        assert np.all((r >= 2.0) & (r <= 6.0))
        gap = np.hypot(*(c[:, None, :] - c[None, :, :]).transpose(2, 0, 1)) - r[:, None] - r[None, :]
        np.fill_diagonal(gap, np.inf)
        assert gap.min() >= spec.clearance
        keep_gap = np.hypot(*(c[:, None, :] - KEEP[None, :, :2]).transpose(2, 0, 1)) - r[:, None]
        assert keep_gap.min() >= 15.0


def test_generator_spheres_sit_at_depth() -> None:
    spec = RandomObstacles(**{**SPEC.__dict__, "kind": ObstacleKind.SPHERE})
    obs = generate_obstacles(spec, 60.0, KEEP, 15.0, depth=7.0)
    assert obs.cylinders.shape == (0, 3)
    assert obs.spheres.shape == (spec.count, 4)
    np.testing.assert_array_equal(obs.spheres[:, 2], 7.0)


def test_crowded_region_yields_fewer_obstacles_and_terminates() -> None:
    spec = RandomObstacles(count=50, seed=1, region=((0.0, 0.0), (30.0, 30.0)), radius=(4.0, 5.0),
                           clearance=5.0)
    obs = generate_obstacles(spec, 60.0, np.zeros((0, 2)), 0.0)
    assert 1 <= obs.count < 50


def test_build_obstacles_keeps_random_ones_clear_of_fixed_ones() -> None:
    s = load_scenario("paper")
    starts = np.array([v.start for v in s.vehicles])
    keep = np.vstack([starts, np.array(s.mission.waypoints)])
    obs = build_obstacles(s.world, keep)
    assert obs.spheres.shape[0] >= 1 and obs.cylinders.shape[0] >= 1
    assert obs.count >= len(s.world.obstacles)
    centres, radii = obs.centres_horizontal(), obs.radii()
    gap = np.linalg.norm(centres[:, None] - centres[None], axis=-1) - radii[:, None] - radii[None]
    np.fill_diagonal(gap, np.inf)
    assert s.world.random_obstacles is not None
    assert gap.min() >= s.world.random_obstacles.clearance - 1e-9
    np.testing.assert_array_equal(obs.cylinders, build_obstacles(s.world, keep).cylinders)


def test_build_obstacles_without_random_field() -> None:
    obs = build_obstacles(World(), np.zeros((1, 3)))
    assert obs.count == 0


def test_clearance_for_known_geometry() -> None:
    obs = Obstacles(spheres=np.array([[10.0, 0.0, 5.0, 2.0]]), cylinders=np.array([[0.0, 20.0, 3.0]]))
    pos = np.array([
        [0.0, 0.0, 5.0],    # 10 m from the sphere centre, 20 m from the cylinder axis
        [10.0, 0.0, 10.0],  # straight below the sphere centre
        [10.0, 0.0, 5.0],   # at the sphere centre: inside
        [0.0, 20.0, 55.0],  # on the cylinder axis, deep: cylinders span the water column
        [3.0, 24.0, 0.0],   # 5 m from the cylinder axis
    ])
    expected = np.array([
        [8.0, 17.0],
        [3.0, math.hypot(10.0, 20.0) - 3.0],
        [-2.0, math.hypot(10.0, 20.0) - 3.0],
        [math.hypot(10.0, 20.0, 50.0) - 2.0, -3.0],
        [math.hypot(7.0, 24.0, 5.0) - 2.0, 2.0],
    ])
    np.testing.assert_allclose(obstacle_clearance(obs, pos), expected, atol=1e-12)


def test_separations_diagonal_is_infinite() -> None:
    d = separations(np.array([[0.0, 0.0, 0.0], [3.0, 4.0, 0.0]]))
    assert d[0, 1] == d[1, 0] == pytest.approx(5.0)
    assert np.all(np.isinf(np.diag(d)))


def test_collision_monitor_is_edge_triggered() -> None:
    obs = Obstacles(spheres=np.array([[20.0, 0.0, 5.0, 2.0]]))
    hull = 0.8
    mon = CollisionMonitor(obs, 2, hull)
    far = np.array([50.0, 0.0, 5.0])  # vehicle 1 parked away from everything
    no_floor = np.zeros(2, dtype=bool)
    events = []
    # vehicle 0 sails north through the sphere and out the other side
    for k, north in enumerate(np.arange(0.0, 40.0, 0.5)):
        events += mon.update(0.1 * k, np.array([[north, 0.0, 5.0], far]), no_floor)
    assert [(e.kind, e.vehicle, e.other) for e in events] == [(ContactKind.OBSTACLE, 0, 0)]
    ev = events[0]
    assert ev.distance < hull
    assert ev.t == pytest.approx(0.1 * 35)  # first sample with clearance < 0.8 m: north = 17.5

    # a second approach is a new contact
    again = mon.update(10.0, np.array([[18.0, 0.0, 5.0], far]), no_floor)
    assert len(again) == 1 and again[0].kind is ContactKind.OBSTACLE


def test_collision_monitor_vehicle_and_seafloor_contacts() -> None:
    mon = CollisionMonitor(Obstacles(), 3, 0.8)
    pos = np.array([[0.0, 0.0, 5.0], [0.0, 10.0, 5.0], [0.0, 20.0, 5.0]])
    floor = np.array([False, False, False])
    assert mon.update(0.0, pos, floor) == []
    pos[1, 1] = 1.0  # vehicles 0 and 1 within 1.6 m
    ev = mon.update(1.0, pos, floor)
    assert [(e.kind, e.vehicle, e.other) for e in ev] == [(ContactKind.VEHICLE, 0, 1)]
    assert ev[0].distance == pytest.approx(1.0)
    assert mon.update(2.0, pos, floor) == []  # still touching: no new event
    floor = np.array([False, False, True])
    ev = mon.update(3.0, pos, floor)
    assert [(e.kind, e.vehicle, e.other) for e in ev] == [(ContactKind.SEAFLOOR, 2, -1)]
    assert mon.update(4.0, pos, floor) == []
    pos[1, 1] = 10.0
    assert mon.update(5.0, pos, np.array([False, False, False])) == []  # endings are not events
    pos[1, 1] = 1.5
    ev = mon.update(6.0, pos, np.array([False, False, True]))  # fresh mask, as SimEngine.tick passes
    assert sorted(e.kind.value for e in ev) == ["seafloor", "vehicle"]


def test_collision_monitor_does_not_alias_the_floor_mask() -> None:
    mon = CollisionMonitor(Obstacles(), 2, 0.8)
    pos = np.array([[0.0, 0.0, 5.0], [0.0, 10.0, 5.0]])
    floor = np.zeros(2, dtype=bool)
    assert mon.update(0.0, pos, floor) == []
    floor[1] = True  # same buffer, updated in place
    ev = mon.update(1.0, pos, floor)
    assert [(e.kind, e.vehicle) for e in ev] == [(ContactKind.SEAFLOOR, 1)]


def test_threat_map_peak_at_a_source() -> None:
    k = 0.002
    centre = np.array([[100.0, 50.0]])
    assert threat_map(centre, centre, k)[0] == pytest.approx(1.0 / (2.0 * math.pi), rel=1e-12)
    # it is the maximum, and falls off as the Gaussian exp(-k r^2 / 2)
    grid = np.stack(np.meshgrid(np.linspace(0, 200, 41), np.linspace(0, 100, 21)), axis=-1)
    values = threat_map(grid, centre, k)
    assert values.shape == (21, 41)
    assert values.max() == pytest.approx(1.0 / (2.0 * math.pi), rel=1e-12)
    r = 30.0
    off = centre + np.array([[r, 0.0]])
    assert threat_map(off, centre, k)[0] == pytest.approx(math.exp(-0.5 * k * r * r) / (2 * math.pi))
    # 3-D points work the same way; two sources add
    c3 = np.array([[0.0, 0.0, 5.0], [0.0, 0.0, 5.0]])
    assert threat_map(np.array([[0.0, 0.0, 5.0]]), c3, k)[0] == pytest.approx(1.0 / math.pi)
