"""Improved APF (eqs. 17-29): gradients against finite differences, eq. (22), and correction 2."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.scenario import Controller
from vehicle.guidance.potential_field import (
    attractive_gradient,
    attractive_potential,
    auxiliary_direction,
    auxiliary_field,
    auxiliary_gain,
    repulsive_gradient,
    repulsive_potential,
)

KAPPA, LAM = 0.1, 1.0
H = 1e-5  # finite-difference step, m


def _fd(f, x: np.ndarray) -> np.ndarray:  # type: ignore[no-untyped-def]
    """Central finite-difference gradient (N, 3) of a potential f: (N, 3) -> (N,)."""
    g = np.zeros_like(x)
    for k in range(3):
        e = np.zeros(3)
        e[k] = H
        g[:, k] = (f(x + e) - f(x - e)) / (2.0 * H)
    return g


@pytest.mark.parametrize(("kappa", "lam"), [(0.1, 1.0), (0.3, 2.5), (0.05, 0.4)])
def test_attractive_gradient_matches_finite_differences(kappa: float, lam: float) -> None:
    rng = np.random.default_rng(1)
    target = rng.uniform(-50, 50, (200, 3))
    pos = target + rng.normal(0.0, 1.0, (200, 3)) * rng.choice([0.01, 1.0, 30.0, 300.0], (200, 1))
    num = _fd(lambda x: attractive_potential(x, target, kappa, lam), pos)
    ana = attractive_gradient(pos, target, kappa, lam)
    np.testing.assert_allclose(ana, num, rtol=1e-5, atol=1e-9)


def test_attraction_points_at_the_target_and_saturates() -> None:
    rng = np.random.default_rng(2)
    target = np.array([[300.0, 70.0, 5.0]])
    pos = target + rng.normal(size=(100, 3)) * np.logspace(-2, 4, 100)[:, None]
    u = -attractive_gradient(pos, np.broadcast_to(target, pos.shape), KAPPA, LAM)
    to_target = (target - pos) / np.linalg.norm(target - pos, axis=1, keepdims=True)
    cos = np.sum(u * to_target, axis=1) / np.linalg.norm(u, axis=1)
    np.testing.assert_allclose(cos, 1.0, atol=1e-12)
    mag = np.linalg.norm(u, axis=1)
    rho = np.linalg.norm(target - pos, axis=1)
    np.testing.assert_allclose(mag, KAPPA / LAM**2 - KAPPA / (rho + LAM) ** 2, rtol=1e-12)
    assert np.all(np.diff(mag[np.argsort(rho)]) >= -1e-15)  # monotone in distance
    assert mag.max() <= KAPPA / LAM**2
    far = -attractive_gradient(np.array([[1e6, 0.0, 0.0]]), np.zeros((1, 3)), KAPPA, LAM)
    np.testing.assert_allclose(far, [[-KAPPA / LAM**2, 0.0, 0.0]], rtol=1e-10)


def test_attraction_vanishes_at_the_target() -> None:
    p = np.array([[10.0, 20.0, 5.0]])
    g = attractive_gradient(p, p.copy(), KAPPA, LAM)
    assert np.all(np.isfinite(g))
    np.testing.assert_allclose(g, 0.0, atol=1e-15)


def _points(rng: np.random.Generator, pos: np.ndarray, m: int, spread: float) -> tuple[np.ndarray, ...]:
    pts = pos[:, None, :] + rng.normal(0.0, spread, (pos.shape[0], m, 3))
    mask = rng.random((pos.shape[0], m)) < 0.7
    return pts, mask


@pytest.mark.parametrize(("gamma2", "k", "d"), [(1.0, 0.002, 30.0), (10.0, 0.02, 30.0), (3.0, 0.1, 8.0)])
def test_repulsive_gradient_matches_finite_differences(gamma2: float, k: float, d: float) -> None:
    rng = np.random.default_rng(3)
    pos = rng.uniform(-100, 100, (100, 3))
    pts, mask = _points(rng, pos, 6, 0.6 * d)
    # keep every point off the influence circle, where the potential has a kink
    r = np.hypot(*(pos[:, None, :2] - pts[..., :2]).transpose(2, 0, 1))
    mask &= np.abs(r - d) > 1e-3
    num = _fd(lambda x: repulsive_potential(x, pts, mask, gamma2, k, d), pos)
    ana = repulsive_gradient(pos, pts, mask, gamma2, k, d)
    np.testing.assert_allclose(ana, num, rtol=1e-5, atol=1e-10)
    assert np.all(ana[:, 2] == 0.0)  # horizontal only (eq. 20)
    assert np.abs(ana).max() > 1e-3  # the test actually exercised the field


def test_repulsion_pushes_away_and_is_zero_beyond_d() -> None:
    gamma2, k, d = 10.0, 0.02, 30.0
    point = np.zeros((1, 1, 3))
    mask = np.ones((1, 1), dtype=bool)
    for bearing in np.linspace(-math.pi, math.pi, 13):
        direction = np.array([math.cos(bearing), math.sin(bearing), 0.0])
        for r in (0.5, 5.0, 20.0, 29.9):
            pos = (r * direction)[None, :] + np.array([[0.0, 0.0, 3.0]])  # depth does not matter
            push = -repulsive_gradient(pos, point, mask, gamma2, k, d)[0]
            assert np.dot(push, direction) > 0.0
            assert np.linalg.norm(np.cross(push, direction)) < 1e-12 * np.linalg.norm(push)
        outside = (30.1 * direction)[None, :]
        assert np.all(repulsive_gradient(outside, point, mask, gamma2, k, d) == 0.0)
        assert repulsive_potential(outside, point, mask, gamma2, k, d)[0] == 0.0
    # masked-out points contribute nothing
    near = np.array([[1.0, 0.0, 0.0]])
    assert np.all(repulsive_gradient(near, point, ~mask, gamma2, k, d) == 0.0)


def test_repulsive_potential_is_continuous_at_d_and_decreasing() -> None:
    """Correction 1: no jump at the influence radius; the potential falls off with distance."""
    gamma2, k, d = 10.0, 0.02, 30.0
    point = np.zeros((1, 1, 3))
    mask = np.ones((1, 1), dtype=bool)
    r = np.linspace(0.0, 35.0, 701)
    u = np.array([repulsive_potential(np.array([[x, 0.0, 0.0]]), point, mask, gamma2, k, d)[0] for x in r])
    assert np.all(u >= 0.0)
    assert np.all(np.diff(u) <= 0.0)
    inside_edge = repulsive_potential(np.array([[d - 1e-9, 0.0, 0.0]]), point, mask, gamma2, k, d)[0]
    assert abs(inside_edge) < 1e-9
    assert u[0] == pytest.approx(gamma2 * (1.0 - math.exp(-0.5 * k * d * d)))


def test_auxiliary_direction_cases_of_eq_22() -> None:
    rng = np.random.default_rng(4)
    theta1 = rng.uniform(-math.pi, math.pi, 500)
    port = theta1 - rng.uniform(1e-3, math.pi / 2 - 1e-3, 500)  # obstacle bearing to port
    starboard = theta1 + rng.uniform(0.0, math.pi / 2 - 1e-3, 500)  # incl. dead ahead
    astern = theta1 + math.pi + rng.uniform(-math.pi / 2 + 1e-3, math.pi / 2 - 1e-3, 500)

    def wrapped_equal(a: np.ndarray, b: np.ndarray) -> None:
        np.testing.assert_allclose(np.angle(np.exp(1j * (a - b))), 0.0, atol=1e-12)

    beta, active = auxiliary_direction(theta1, port)
    assert active.all()
    wrapped_equal(beta, theta1 + math.pi / 2)
    beta, active = auxiliary_direction(theta1, starboard)
    assert active.all()
    wrapped_equal(beta, theta1 - math.pi / 2)
    _, active = auxiliary_direction(theta1, astern)
    assert not active.any()
    # wrap-around: travelling at +179 deg with the obstacle at -179 deg is 2 deg to starboard
    beta, active = auxiliary_direction(np.radians([179.0]), np.radians([-179.0]))
    assert active[0]
    wrapped_equal(beta, np.radians([89.0]))


def test_auxiliary_field_is_perpendicular_with_magnitude_gv_1_plus_v_squared() -> None:
    rng = np.random.default_rng(5)
    n = 300
    theta1 = rng.uniform(-math.pi, math.pi, n)
    theta2 = theta1 + rng.uniform(-math.pi / 2 + 1e-3, math.pi / 2 - 1e-3, n)
    speed = rng.uniform(0.0, 2.0, n)
    g_v = auxiliary_gain(0.1, rng.uniform(0.0, 1.0, n))
    assert np.all((g_v >= 0.01) & (g_v <= 0.02))
    f = auxiliary_field(theta1, theta2, speed, g_v, np.ones(n, dtype=bool))
    travel = np.column_stack([np.cos(theta1), np.sin(theta1), np.zeros(n)])
    to_obstacle = np.column_stack([np.cos(theta2), np.sin(theta2), np.zeros(n)])
    np.testing.assert_allclose(np.sum(f * travel, axis=1), 0.0, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(f, axis=1), g_v * (1.0 + speed) ** 2, rtol=1e-12)
    assert np.all(f[:, 2] == 0.0)
    # it turns the vehicle away from the obstacle's side (obstacle dead ahead: either side is away)
    side = np.sum(f * to_obstacle, axis=1)
    ahead = np.isclose(theta2, theta1, atol=1e-9)
    assert np.all(side[~ahead] < 0.0)
    # and switches off when inactive
    off = auxiliary_field(theta1, theta2, speed, g_v, np.zeros(n, dtype=bool))
    assert np.all(off == 0.0)


def _peak_repulsion(gamma2: float, k: float, r: np.ndarray, d: float = 30.0) -> np.ndarray:
    """|grad U_req| (len(r),) at distances r from one reference point."""
    pos = np.column_stack([r, np.zeros_like(r), np.zeros_like(r)])
    pts = np.zeros((r.shape[0], 1, 3))
    mask = np.ones((r.shape[0], 1), dtype=bool)
    return np.linalg.norm(repulsive_gradient(pos, pts, mask, gamma2, k, d), axis=1)


def test_correction_2_paper_gains_are_too_weak() -> None:
    """With gamma = 1, K = 0.002 I, no scale, repulsion never beats the far-field attraction."""
    r = np.linspace(0.01, 30.0, 30000)
    rep = _peak_repulsion(1.0**2 * 1.0, 0.002, r)
    attraction = KAPPA / LAM**2
    assert rep.max() < attraction
    assert rep.max() == pytest.approx(0.002 * math.sqrt(1 / 0.002) * math.exp(-0.5), rel=1e-4)
    assert rep.max() < 0.3 * attraction  # "a quarter of the far-field attraction"
    assert r[np.argmax(rep)] == pytest.approx(1.0 / math.sqrt(0.002), abs=0.01)


def test_correction_2_controller_defaults_beat_the_attraction() -> None:
    c = Controller()
    gamma2 = c.gamma**2 * c.repulsion_scale
    attraction = c.kappa / c.lam**2
    near = np.linspace(0.5, 10.0, 2000)
    assert np.all(_peak_repulsion(gamma2, c.repulsion_k, near, c.influence_radius) > attraction)
    # the band is finite: far from the obstacle (and right at it) the attraction wins again, and the
    # band ends inside the influence radius, so the cut-off at d is not what ends it
    r = np.linspace(0.01, c.influence_radius, 30000)
    above = r[_peak_repulsion(gamma2, c.repulsion_k, r, c.influence_radius) > attraction]
    assert 0.01 < above.min() <= 0.5
    assert 10.0 <= above.max() < c.influence_radius - 1.0
    # peak at 1/sqrt(K) and several times the attraction: a vehicle heading in is really stopped
    peak_r = r[np.argmax(_peak_repulsion(gamma2, c.repulsion_k, r))]
    assert peak_r == pytest.approx(1.0 / math.sqrt(c.repulsion_k), abs=0.01)
    assert _peak_repulsion(gamma2, c.repulsion_k, np.array([peak_r]))[0] > 5.0 * attraction
    # the defaults keep the paper's threat intensity and gamma; only the repulsion's own K and scale move
    assert c.threat_k == pytest.approx(0.002) and c.gamma == pytest.approx(1.0)
    assert c.repulsion_k > c.threat_k and c.repulsion_scale > 1.0
