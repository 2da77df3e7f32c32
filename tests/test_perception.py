"""Sonar obstacle memory: kernels against a brute-force numpy model, expiry, capacity, geometry, ties."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.auv_model import body_to_ned
from common.scenario import Sonar
from vehicle.navigation.perception import (
    _ATAN_POLY_ERROR,
    _NEAR_BOUNDARY,
    ObstacleMemory,
    _atan_unit,
    _nearest_per_sector,
    _sector_exact,
    _sector_fast,
)

SONAR = Sonar()
N_BEAMS = SONAR.layers * SONAR.beams
BAND = 4.0


def _brute_nearest(pts: np.ndarray, position: np.ndarray, radius: float, band: float = BAND,
                   sectors: int = 36) -> np.ndarray:
    """Nearest point per bearing sector (K, 3), ascending sectors, ties to the lower row: numpy sort."""
    rel = pts - position
    dist = np.hypot(rel[:, 0], rel[:, 1])
    keep = (dist <= radius) & (np.abs(rel[:, 2]) <= band)
    pts, rel, dist = pts[keep], rel[keep], dist[keep]
    sector = ((np.arctan2(rel[:, 1], rel[:, 0]) + np.pi) / (2 * np.pi) * sectors).astype(int)
    sector = np.minimum(sector, sectors - 1)
    order = np.lexsort((dist, sector))
    first = np.ones(order.shape[0], dtype=bool)
    first[1:] = sector[order][1:] != sector[order][:-1]
    return pts[order[first]]


class _BruteMemory:
    """The memory as plain numpy: a ring of every scan's nearest in-plane return per sector."""

    def __init__(self, capacity: int, memory_s: float = 30.0) -> None:
        self.directions = SONAR.directions().reshape(-1, 3)
        self.memory_s = memory_s
        self.points = np.full((capacity, 3), np.nan)
        self.times = np.full(capacity, -np.inf)
        self.written = 0

    def add_scan(self, t: float, ranges: np.ndarray, position: np.ndarray, theta: float, psi: float) -> None:
        flat = ranges.reshape(-1)
        hit = np.isfinite(flat)
        body = self.directions[hit] * flat[hit, None]
        n = body.shape[0]
        ned = position + body_to_ned(np.full(n, theta), np.full(n, psi), body)
        for p in _brute_nearest(ned, position, np.inf):
            slot = self.written % self.points.shape[0]
            self.points[slot], self.times[slot] = p, t
            self.written += 1

    def reference_points(self, t: float, position: np.ndarray, radius: float) -> np.ndarray:
        return _brute_nearest(self.points[self.times >= t - self.memory_s], position, radius)


def _random_scan(rng: np.random.Generator, seafloor: bool = True) -> np.ndarray:
    """(layers, beams) ranges: NaN for most beams, runs of returns off an obstacle, some off the floor."""
    ranges = np.full((SONAR.layers, SONAR.beams), np.nan)
    for _ in range(rng.integers(0, 4)):
        b0 = rng.integers(0, SONAR.beams)
        run = rng.uniform(2.0, 60.0) + rng.normal(0, 0.3, (SONAR.layers, 1))
        ranges[:, b0:b0 + rng.integers(1, 20)] = run
    if seafloor:
        ranges[-1, rng.random(SONAR.beams) < 0.3] = rng.uniform(20.0, 80.0)
    return ranges


@pytest.mark.parametrize(("capacity", "in_order"), [(2048, True), (64, True), (64, False), (7, True)])
def test_memory_matches_brute_force_model(capacity: int, in_order: bool) -> None:
    """add_scan and reference_points reproduce the numpy model bit for bit along a random track."""
    rng = np.random.default_rng(capacity + in_order)
    mem, ref = ObstacleMemory(SONAR, capacity=capacity), _BruteMemory(capacity)
    pos, psi, t = np.array([0.0, 0.0, 5.0]), 0.3, 0.0
    compared = 0
    for k in range(400):
        t += 0.1
        pos = pos + np.array([0.15 * math.cos(psi), 0.15 * math.sin(psi), rng.normal(0, 0.05)])
        psi += rng.normal(0, 0.05)
        theta = rng.normal(0, 0.05)
        if k % 2 == 0:
            scan = _random_scan(rng)
            # Out of order: scans stamped up to 40 s late, so the expiry cuts through the ring anywhere.
            t_scan = t if in_order else t - rng.uniform(0.0, 40.0)
            mem.add_scan(t_scan, scan, pos, theta, psi)
            ref.add_scan(t_scan, scan, pos, theta, psi)
            np.testing.assert_array_equal(mem.points, ref.points)
            np.testing.assert_array_equal(mem.times, ref.times)
        radius = float(rng.choice([8.0, 25.0, 60.0]))
        got = mem.reference_points(t, pos, radius)
        want = ref.reference_points(t, pos, radius)
        assert got.shape == want.shape and got.dtype == np.float64
        np.testing.assert_array_equal(got, want)
        compared += want.shape[0]
    assert compared > 200  # the track did see obstacles


@pytest.mark.parametrize("seed", range(5))
def test_selection_matches_brute_force(seed: int) -> None:
    """The nearest-per-sector kernel against the numpy sort, on clustered clouds with duplicate points."""
    rng = np.random.default_rng(seed)
    n = 600
    centres = rng.uniform(-30, 30, (6, 3)) * [1, 1, 0.2]
    pts = centres[rng.integers(0, 6, n)] + rng.normal(0, 3, (n, 3))
    dup = rng.integers(0, n, 60)
    pts[rng.integers(0, n, 60)] = pts[dup]  # exact ties: the lower index must win
    times = rng.uniform(0, 10, n)
    position = rng.normal(0, 2, 3)
    for radius in (0.0, 5.0, 20.0, 100.0, np.inf):
        best = _nearest_per_sector(pts, times, 4.0, (0, n, n, n), position, radius, BAND, 36)
        sectors_hit = best[best >= 0]
        np.testing.assert_array_equal(pts[sectors_hit], _brute_nearest(pts[times >= 4.0], position, radius))
        # The lowest index among exact duplicates: no earlier live point sits at the same place.
        for i in sectors_hit:
            same = np.flatnonzero((pts == pts[i]).all(axis=1) & (times >= 4.0))
            assert same[0] == i


def test_returns_expire_after_the_memory_time() -> None:
    mem = ObstacleMemory(SONAR, memory_s=30.0)
    ranges = np.full((SONAR.layers, SONAR.beams), np.nan)
    ranges[1, SONAR.beams // 2] = 10.0
    mem.add_scan(5.0, ranges, np.zeros(3), 0.0, 0.0)
    assert mem.reference_points(5.0, np.zeros(3), 25.0).shape == (1, 3)
    assert mem.reference_points(35.0, np.zeros(3), 25.0).shape == (1, 3)  # age == memory_s: kept
    assert mem.reference_points(np.nextafter(35.0, np.inf), np.zeros(3), 25.0).shape == (0, 3)
    # A later scan elsewhere does not revive it.
    mem.add_scan(36.0, np.full((SONAR.layers, SONAR.beams), np.nan), np.zeros(3), 0.0, 0.0)
    assert mem.reference_points(36.0, np.zeros(3), 25.0).shape == (0, 3)


def test_capacity_keeps_the_newest_points() -> None:
    """Past the capacity each scan's points overwrite the oldest ones, whatever their age."""
    capacity = 5
    mem = ObstacleMemory(SONAR, capacity=capacity)
    ranges = np.full((SONAR.layers, SONAR.beams), np.nan)
    centre = SONAR.beams // 2
    ranges[1, centre] = 10.0  # dead ahead: one point per scan
    stored = []
    for k in range(12):
        pos = np.array([0.0, 100.0 * k, 5.0])  # far apart: only the query's own point is in range
        mem.add_scan(float(k), ranges, pos, 0.0, 0.0)
        stored.append(pos + 10.0 * SONAR.directions()[1, centre])
    np.testing.assert_array_equal(np.sort(mem.times), np.arange(12 - capacity, 12, dtype=float))
    for k in range(12):
        got = mem.reference_points(11.0, np.array([0.0, 100.0 * k, 5.0]), 25.0)
        if k < 12 - capacity:
            assert got.shape == (0, 3), k
        else:
            np.testing.assert_array_equal(got, stored[k][None])


def test_scan_points_in_ned_and_the_vertical_band() -> None:
    """A return at range r lies at p + r R(theta, psi) b; returns outside the band are dropped."""
    mem = ObstacleMemory(SONAR)
    ranges = np.full((SONAR.layers, SONAR.beams), np.nan)
    ranges[0, 3] = 12.0  # layer 0 points up (negative elevation)
    ranges[SONAR.layers - 1, SONAR.beams - 2] = 70.0  # steep down and far: > 4 m below
    pos, theta, psi = np.array([10.0, -4.0, 20.0]), 0.1, 2.0
    mem.add_scan(1.0, ranges, pos, theta, psi)
    d = SONAR.directions()
    want = pos + body_to_ned(np.array([theta]), np.array([psi]), 12.0 * d[0, 3][None])
    np.testing.assert_allclose(mem.reference_points(1.0, pos, 80.0), want, rtol=0, atol=1e-12)
    deep = pos + body_to_ned(np.array([theta]), np.array([psi]), 70.0 * d[-1, -2][None])[0]
    assert deep[2] - pos[2] > BAND  # the test means what it says


def test_vertical_band_edge_is_inclusive() -> None:
    pts = np.array([[5.0, 1.0, BAND], [1.0, 5.0, np.nextafter(BAND, np.inf)], [-5.0, 1.0, -BAND]])
    best = _nearest_per_sector(pts, np.zeros(3), 0.0, (0, 3, 3, 3), np.zeros(3), 25.0, BAND, 36)
    assert sorted(best[best >= 0].tolist()) == [0, 2]


def test_sectors_are_ordered_by_bearing_from_south_clockwise() -> None:
    """One point in each of four directions comes back S, W, N, E; due north sits in sector 18."""
    pts = np.array([[10.0, 0.0, 0.0], [0.0, 10.0, 0.0], [-10.0, 0.0, 0.0], [0.0, -10.0, 0.0],
                    [-10.0, -0.0, 0.0]])
    best = _nearest_per_sector(pts, np.zeros(5), 0.0, (0, 5, 5, 5), np.zeros(3), 25.0, BAND, 36)
    # atan2(+0, -10) = pi goes into the last sector, atan2(-0, -10) = -pi into the first.
    assert [int(i) for i in np.flatnonzero(best >= 0)] == [0, 9, 18, 27, 35]
    assert [int(best[s]) for s in (0, 9, 18, 27, 35)] == [4, 3, 0, 1, 2]


def test_radius_edge_and_near_ties_are_decided_on_hypot() -> None:
    """The squared-distance shortcut never changes a decision on ``np.hypot``, even by one ulp."""
    r = 25.0
    edge = np.array([[r, 0.0, 0.0], [np.nextafter(r, np.inf), 0.0, 0.0]])
    best = _nearest_per_sector(edge[1:], np.zeros(1), 0.0, (0, 1, 1, 1), np.zeros(3), r, BAND, 36)
    assert (best < 0).all()
    best = _nearest_per_sector(edge[:1], np.zeros(1), 0.0, (0, 1, 1, 1), np.zeros(3), r, BAND, 36)
    assert (best >= 0).sum() == 1
    # Two points in one sector whose distances differ by one ulp: the nearer wins whatever the order.
    a = np.array([7.0, 3.0, 0.0])
    b = a.copy()
    b[0] = np.nextafter(a[0], np.inf)
    assert np.hypot(b[0], b[1]) > np.hypot(a[0], a[1])
    for pts, winner in ((np.array([b, a]), 1), (np.array([a, b]), 0), (np.array([a, a]), 0)):
        best = _nearest_per_sector(pts, np.zeros(2), 0.0, (0, 2, 2, 2), np.zeros(3), r, BAND, 36)
        assert best[best >= 0].tolist() == [winner]


def test_sector_shortcut_equals_the_atan2_formula_at_the_boundaries() -> None:
    """The polynomial bins like libm's atan2 or defers, on boundary directions and their neighbours."""
    rng = np.random.default_rng(7)
    for sectors in (1, 7, 36, 360):
        random = [(float(x), float(y)) for x, y in rng.normal(0, 20, (2000, 2))]
        deferred = sum(_sector_fast(x, y, sectors) == _NEAR_BOUNDARY for x, y in random)
        share = 2 * 10 * _ATAN_POLY_ERROR * sectors / (2 * math.pi)  # both sides of each boundary
        assert deferred <= 2 * share * len(random) + 5  # the shortcut does decide almost everything
        cases = list(random)
        for k in range(sectors + 1):
            beta = -math.pi + 2 * math.pi * k / sectors
            for scale in (1e-3, 1.0, 37.0):
                x, y = scale * math.cos(beta), scale * math.sin(beta)
                for dx in (-2, -1, 0, 1, 2):
                    xx = x if dx == 0 else float(np.nextafter(x, math.copysign(np.inf, dx)))
                    cases += [(xx, y), (x, float(np.nextafter(y, np.inf))),
                              (x, float(np.nextafter(y, -np.inf)))]
        cases += [(1.0, 0.0), (1.0, -0.0), (-1.0, 0.0), (-1.0, -0.0), (0.0, 1.0), (-0.0, -1.0), (0.0, 0.0),
                  (-0.0, -0.0), (np.inf, 1.0), (-np.inf, -1.0), (np.nan, 1.0), (1e-300, 1e-300)]
        for x, y in cases:
            v = (math.atan2(y, x) + math.pi) / (2 * math.pi) * sectors
            want = min(int(v), sectors - 1) if v >= 0 else -1
            assert _sector_exact(x, y, sectors) == want, (x, y, sectors)
            assert _sector_fast(x, y, sectors) in (want, _NEAR_BOUNDARY), (x, y, sectors)


def test_arctangent_polynomial_error_bound() -> None:
    a = np.linspace(0.0, 1.0, 50_001)
    err = np.array([_atan_unit(float(x)) for x in a]) - np.arctan(a)
    assert np.abs(err).max() < 0.6 * _ATAN_POLY_ERROR


def test_rejects_bad_shapes_and_sizes() -> None:
    with pytest.raises(ValueError, match="ranges"):
        ObstacleMemory(SONAR).add_scan(0.0, np.zeros((2, 3)), np.zeros(3), 0.0, 0.0)
    with pytest.raises(ValueError, match="positive"):
        ObstacleMemory(SONAR, capacity=0)
