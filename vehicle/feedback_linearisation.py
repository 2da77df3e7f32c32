"""Feedback linearisation of the 5-DOF model (the paper's eqs. 11-16), vectorised.

With outputs ``y = h(x) = [x, y, z, theta, psi]`` (eq. 6) the model has relative degree two in every
output, so ``y'' = B(x) + Gamma(x) tau`` (eq. 14) and the control (eq. 15)::

    tau = Gamma^-1 (u_tilde - B)

turns the plant into five double integrators ``y'' = u_tilde`` (eq. 16). We compute it in the
equivalent body-frame form instead of inverting ``Gamma`` numerically: from ``eta' = J(eta) nu``,
``y'' = J nu' + J' nu``, so

    nu'_des = J^-1 (u_tilde - J' nu),         tau = M nu'_des + C(nu) nu + D(nu) nu + g(eta)

which is eq. (15) with ``Gamma = J M^-1`` and ``B = J' nu - J M^-1 (C nu + D nu + g)``. ``J'`` for
zero roll (``J = diag(R_z(psi) R_y(theta), [1, 1/cos theta])``)::

    R' v = psi' R_z [-w_y, w_x, 0] + theta' R_z [-s_th u + c_th w, 0, -c_th u - s_th w],  w = R_y v
    d/dt (r / cos theta) = r'/cos theta + r tan(theta) theta' / cos theta

The controller uses its own :class:`~common.auv_model.VehicleParams` copy, which may differ from the
plant's (``[controller] model_mismatch``); it does not know the current, so it linearises about the
velocity over ground and leaves the current to the outer loop.
"""

from __future__ import annotations

import numpy as np

from common.auv_model import (
    FloatArray,
    VehicleParams,
    body_to_ned,
    current_in_body,
    hydrodynamic_forces,
    ned_to_body,
)


def output_rate_bias(eta: FloatArray, nu: FloatArray) -> FloatArray:
    """``J'(eta) nu`` (N, 5): the part of ``y''`` that does not come from ``nu'``."""
    th, psi = eta[:, 3], eta[:, 4]
    u, v, w, q, r = nu.T
    cth, sth = np.cos(th), np.sin(th)
    theta_dot = q
    psi_dot = r / cth
    # w = R_y(theta) [u, v, w]
    wx = cth * u + sth * w
    wy = v
    zero = np.zeros_like(u)
    d_psi = np.column_stack([-wy, wx, zero])
    d_th = np.column_stack([-sth * u + cth * w, zero, -cth * u - sth * w])
    # R_z only: body_to_ned with theta = 0 applies R_z(psi).
    lin = body_to_ned(zero, psi, psi_dot[:, None] * d_psi + theta_dot[:, None] * d_th)
    out = np.empty_like(nu)
    out[:, :3] = lin
    out[:, 3] = 0.0
    out[:, 4] = r * np.tan(th) * theta_dot / cth
    return out


def desired_body_acceleration(eta: FloatArray, nu: FloatArray, y_ddot: FloatArray) -> FloatArray:
    """``nu'_des = J^-1 (y''_des - J' nu)`` (N, 5) for desired output accelerations ``y_ddot`` (N, 5).

    ``y_ddot = [x'', y'', z'' (NED m/s^2), theta'', psi'' (rad/s^2)]``.
    """
    rhs = y_ddot - output_rate_bias(eta, nu)
    out = np.empty_like(nu)
    out[:, :3] = ned_to_body(eta[:, 3], eta[:, 4], rhs[:, :3])
    out[:, 3] = rhs[:, 3]
    out[:, 4] = rhs[:, 4] * np.cos(eta[:, 3])
    return out


def linearising_thrust(p: VehicleParams, eta: FloatArray, nu: FloatArray, y_ddot: FloatArray,
                       sway_decay: float | None = None,
                       heave_decay: tuple[float, FloatArray] | None = None,
                       current_ned: FloatArray | None = None) -> FloatArray:
    """Eq. (15): body forces and moments ``tau`` (N, 5) that give ``y'' = y_ddot``, before saturation.

    With ``sway_decay`` (1/s) the sway channel is not linearised towards ``y_ddot`` but asked to let
    the sideslip decay, ``v' = -sway_decay v``: the vehicle then moves along its bow and steers by
    yaw, as a torpedo-shaped AUV must (its sway thrusters and sway damping cannot carry the
    formation's lateral corrections). ``heave_decay = (rate, weight)`` does the same for heave in the
    proportion ``weight`` (N,) in [0, 1]: at speed an AUV changes depth by pitching, since the Munk
    moment of a heave velocity (``(Z_wdot - X_udot) u w``) soon exceeds what its actuators can hold.
    The remaining channels stay exactly linearised.

    ``current_ned`` (N, 3) or (3,), NED m/s, is the controller's estimate of the current: the model
    terms then use the velocity through the water ``nu_r = nu - nu_c`` (as the plant does), the
    sideslip that decays is the one through the water, and ``nu' = nu_r' - omega x nu_c``.
    """
    nu_dot = desired_body_acceleration(eta, nu, y_ddot)
    nu_c = np.zeros_like(nu) if current_ned is None else current_in_body(eta, current_ned)
    nu_r = nu - nu_c
    q, r = nu[:, 3], nu[:, 4]
    nu_c_dot = np.zeros_like(nu)  # -omega x nu_c, omega = (0, q, r)
    nu_c_dot[:, 0] = -(q * nu_c[:, 2] - r * nu_c[:, 1])
    nu_c_dot[:, 1] = -r * nu_c[:, 0]
    nu_c_dot[:, 2] = q * nu_c[:, 0]
    if sway_decay is not None:
        nu_dot[:, 1] = -sway_decay * nu_r[:, 1] + nu_c_dot[:, 1]
    if heave_decay is not None:
        rate, weight = heave_decay
        nu_dot[:, 2] = (1.0 - weight) * nu_dot[:, 2] + weight * (-rate * nu_r[:, 2] + nu_c_dot[:, 2])
    return (nu_dot - nu_c_dot) @ p.M.T + hydrodynamic_forces(p, eta, nu_r)


def attitude_acceleration(
    eta: FloatArray, nu: FloatArray, psi_des: FloatArray, theta_des: FloatArray,
    omega_n: float = 0.8, zeta: float = 1.0,
) -> tuple[FloatArray, FloatArray]:
    """PD laws on the pitch and yaw double integrators: ``(theta'', psi'')`` (N,) each, rad/s^2.

    Critically damped second-order response with natural frequency ``omega_n`` rad/s; the yaw error
    is wrapped so the vehicle turns the short way.
    """
    th, psi = eta[:, 3], eta[:, 4]
    theta_dot = nu[:, 3]
    psi_dot = nu[:, 4] / np.cos(th)
    kp, kd = omega_n**2, 2.0 * zeta * omega_n
    e_psi = np.angle(np.exp(1j * (psi_des - psi)))
    return kp * (theta_des - th) - kd * theta_dot, kp * e_psi - kd * psi_dot
