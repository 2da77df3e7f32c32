"""Feedback linearisation (eqs. 11-16): exact inversion of the plant, and closed-loop tracking."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.auv_model import VehicleParams, accelerations, kinematics
from sim.dynamics import PlantState, rk4_step, saturate
from vehicle.guidance.feedback_linearisation import (
    attitude_acceleration,
    desired_body_acceleration,
    linearising_thrust,
    output_rate_bias,
)

P = VehicleParams.from_toml()
NO_CURRENT = np.zeros(3)


def _random_states(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    eta = np.column_stack([
        rng.uniform(-100, 100, (n, 2)),
        rng.uniform(0.0, 50.0, n),
        rng.uniform(-1.0, 1.0, n),  # pitch up to 57 deg
        rng.uniform(-math.pi, math.pi, n),
    ])
    nu = np.column_stack([rng.uniform(-0.5, 2.5, n), rng.normal(0, 0.3, (n, 2)), rng.normal(0, 0.3, (n, 2))])
    return eta, nu


def _output_acceleration(eta: np.ndarray, nu: np.ndarray, nu_dot: np.ndarray) -> np.ndarray:
    """y'' = J(eta) nu' + J'(eta) nu; J nu' is the kinematics map applied to nu'."""
    return kinematics(eta, nu_dot) + output_rate_bias(eta, nu)


def test_output_rate_bias_matches_the_derivative_of_the_kinematics() -> None:
    """Independent check of J' nu: differentiate eta' = J(eta) nu numerically along a trajectory."""
    rng = np.random.default_rng(1)
    eta, nu = _random_states(rng, 200)
    nu_dot = rng.normal(0.0, 0.3, nu.shape)
    eta_dot = kinematics(eta, nu)
    h = 1e-6
    ahead = kinematics(eta + h * eta_dot, nu + h * nu_dot)
    behind = kinematics(eta - h * eta_dot, nu - h * nu_dot)
    num = (ahead - behind) / (2 * h)
    np.testing.assert_allclose(_output_acceleration(eta, nu, nu_dot), num, rtol=1e-6, atol=1e-8)


def test_linearising_thrust_makes_the_plant_a_double_integrator() -> None:
    rng = np.random.default_rng(2)
    eta, nu = _random_states(rng, 500)
    y_ddot = rng.normal(0.0, 0.5, (500, 5))
    tau = linearising_thrust(P, eta, nu, y_ddot)
    nu_dot = accelerations(P, eta, nu, tau, NO_CURRENT)
    np.testing.assert_allclose(_output_acceleration(eta, nu, nu_dot), y_ddot, rtol=0, atol=1e-9)
    # and nu'_des is exactly what the plant produces
    np.testing.assert_allclose(nu_dot, desired_body_acceleration(eta, nu, y_ddot), rtol=0, atol=1e-9)


@pytest.mark.parametrize("sway_decay", [0.0, 0.5, 2.0])
def test_sway_decay_only_changes_the_sway_channel(sway_decay: float) -> None:
    rng = np.random.default_rng(3)
    eta, nu = _random_states(rng, 200)
    y_ddot = rng.normal(0.0, 0.5, (200, 5))
    tau = linearising_thrust(P, eta, nu, y_ddot, sway_decay=sway_decay)
    nu_dot = accelerations(P, eta, nu, tau, NO_CURRENT)
    want = desired_body_acceleration(eta, nu, y_ddot)
    want[:, 1] = -sway_decay * nu[:, 1]
    np.testing.assert_allclose(nu_dot, want, rtol=0, atol=1e-9)
    # surge, heave, pitch and yaw body accelerations are exactly the linearised ones
    exact = desired_body_acceleration(eta, nu, y_ddot)
    np.testing.assert_allclose(nu_dot[:, [0, 2, 3, 4]], exact[:, [0, 2, 3, 4]], rtol=0, atol=1e-9)


def test_zero_command_at_rest_is_the_restoring_force() -> None:
    eta = np.array([[0.0, 0.0, 5.0, 0.0, 0.3]])
    tau = linearising_thrust(P, eta, np.zeros((1, 5)), np.zeros((1, 5)))
    # holding station level: cancel the 7 N net buoyancy with a downward force, nothing else
    np.testing.assert_allclose(tau, [[0.0, 0.0, P.buoyancy - P.weight, 0.0, 0.0]], atol=1e-12)


def test_attitude_pd_wraps_yaw_the_short_way() -> None:
    eta = np.array([[0.0, 0.0, 5.0, 0.0, math.radians(170.0)]])
    theta_dd, psi_dd = attitude_acceleration(eta, np.zeros((1, 5)), np.radians([-170.0]), np.zeros(1))
    assert psi_dd[0] > 0.0  # +20 deg, not -340 deg
    assert psi_dd[0] == pytest.approx(0.8**2 * math.radians(20.0))
    assert theta_dd[0] == 0.0


def _circle(t: float, radius: float, speed: float, depth: float) -> tuple[np.ndarray, ...]:
    """Reference position, velocity and acceleration (3,) on a horizontal circle, and the course."""
    w = speed / radius
    c, s = math.cos(w * t), math.sin(w * t)
    p = np.array([radius * s, radius * (1.0 - c), depth])
    v = np.array([speed * c, speed * s, 0.0])
    a = np.array([-speed * w * s, speed * w * c, 0.0])
    return p, v, a, np.array([w * t])


def test_closed_loop_tracks_a_slow_circle_within_tau_max() -> None:
    radius, speed, depth = 25.0, 1.0, 5.0
    omega_n, zeta = 0.5, 1.0
    kp, kd = omega_n**2, 2.0 * zeta * omega_n
    tau_max = np.asarray(P.tau_max)
    control_dt, substeps = 0.1, 5
    # start at rest, 1 m off the reference and 10 deg off the course
    state = PlantState.at_rest(np.array([[1.0, -1.0, depth - 0.5]]), np.radians([10.0]))
    t = 0.0
    errors, taus, raw = [], [], []
    for _ in range(round(120.0 / control_dt)):
        p_ref, v_ref, a_ref, course = _circle(t, radius, speed, depth)
        eta, nu = state.eta, state.nu
        pos, vel = eta[0, :3], kinematics(eta, nu)[0, :3]
        u = a_ref + kp * (p_ref - pos) + kd * (v_ref - vel)
        theta_dd, psi_dd = attitude_acceleration(eta, nu, np.angle(np.exp(1j * course)), np.zeros(1))
        y_ddot = np.concatenate([u, theta_dd, psi_dd])[None, :]
        tau_cmd = linearising_thrust(P, eta, nu, y_ddot)
        tau = saturate(tau_cmd, tau_max)
        for _ in range(substeps):
            rk4_step(P, state, tau, NO_CURRENT, control_dt / substeps)
        t += control_dt
        p_now, _, _, _ = _circle(t, radius, speed, depth)
        errors.append(float(np.linalg.norm(state.eta[0, :3] - p_now)))
        taus.append(tau[0])
        raw.append(tau_cmd[0])
    errors_a, raw_a = np.array(errors), np.array(raw)
    after = np.arange(len(errors)) * control_dt > 40.0  # transients over
    assert errors_a[0] > 0.5  # it did start off the reference
    assert errors_a[after].max() < 0.2
    assert errors_a[-100:].max() < 1e-3  # and converges further: the ZOH is the only mismatch
    # no saturation once settled: the commanded thrust itself lies inside the limits
    assert np.all(np.abs(raw_a[after]) < tau_max)
    # the vehicle actually turned round the circle: the heading follows the course with the ramp lag
    # of a PD law without rate feed-forward, 2 zeta w / omega_n (attitude_acceleration defaults)
    final_course = _circle(t, radius, speed, depth)[3][0]
    lag = -np.angle(np.exp(1j * (state.eta[0, 4] - final_course)))
    assert lag == pytest.approx(2.0 * 1.0 * (speed / radius) / 0.8, rel=0.05)
    assert abs(state.eta[0, 3]) < math.radians(2.0)
