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

import math

import numpy as np

from common.auv_model import FloatArray, ModelCoefficients, VehicleParams, hydrodynamic_1, ned_to_body_1
from common.kernel import kernel


@kernel
def output_rate_bias_1(eta: FloatArray, nu: FloatArray, out: FloatArray) -> None:
    """``J'(eta) nu`` (5,) of one vehicle into ``out``: the part of ``y''`` not coming from ``nu'``."""
    th, psi = eta[3], eta[4]
    u, v, w, q, r = nu[0], nu[1], nu[2], nu[3], nu[4]
    cth, sth = math.cos(th), math.sin(th)
    theta_dot = q
    psi_dot = r / cth
    # w = R_y(theta) [u, v, w]; d/dt R_z R_y v = psi' R_z [-w_y, w_x, 0] + theta' R_z [R_y' v]
    wx = cth * u + sth * w
    wy = v
    x = psi_dot * -wy + theta_dot * (-sth * u + cth * w)
    y = psi_dot * wx
    z = theta_dot * (-cth * u - sth * w)
    cps, sps = math.cos(psi), math.sin(psi)
    out[0] = cps * x - sps * y
    out[1] = sps * x + cps * y
    out[2] = z
    out[3] = 0.0
    out[4] = r * math.tan(th) * theta_dot / cth


@kernel
def desired_body_acceleration_1(eta: FloatArray, nu: FloatArray, y_ddot: FloatArray, out: FloatArray) -> None:
    """``nu'_des = J^-1 (y''_des - J' nu)`` (5,) of one vehicle into ``out``."""
    output_rate_bias_1(eta, nu, out)
    n, e, d = y_ddot[0] - out[0], y_ddot[1] - out[1], y_ddot[2] - out[2]
    cth, sth = math.cos(eta[3]), math.sin(eta[3])
    cps, sps = math.cos(eta[4]), math.sin(eta[4])
    out[0], out[1], out[2] = ned_to_body_1(cth, sth, cps, sps, n, e, d)
    out[3] = y_ddot[3] - out[3]
    out[4] = (y_ddot[4] - out[4]) * cth


@kernel
def linearising_thrust_1(c: ModelCoefficients, eta: FloatArray, nu: FloatArray, y_ddot: FloatArray,
                         sway_decay: float, heave_rate: float, heave_weight: float,
                         current_ned: FloatArray, out: FloatArray) -> None:
    """Eq. (15) of one vehicle into ``out`` (5,); ``sway_decay`` / ``heave_rate`` NaN leave the channel
    linearised. See :func:`linearising_thrust`."""
    nu_dot = np.empty(5)
    desired_body_acceleration_1(eta, nu, y_ddot, nu_dot)
    cth, sth = math.cos(eta[3]), math.sin(eta[3])
    cps, sps = math.cos(eta[4]), math.sin(eta[4])
    cu, cv, cw = ned_to_body_1(cth, sth, cps, sps, current_ned[0], current_ned[1], current_ned[2])
    nu_r = np.empty(5)
    nu_r[0], nu_r[1], nu_r[2], nu_r[3], nu_r[4] = nu[0] - cu, nu[1] - cv, nu[2] - cw, nu[3], nu[4]
    q, r = nu[3], nu[4]
    nu_c_dot = np.zeros(5)  # -omega x nu_c, omega = (0, q, r)
    nu_c_dot[0] = -(q * cw - r * cv)
    nu_c_dot[1] = -r * cu
    nu_c_dot[2] = q * cu
    if not math.isnan(sway_decay):
        nu_dot[1] = -sway_decay * nu_r[1] + nu_c_dot[1]
    if not math.isnan(heave_rate):
        nu_dot[2] = (1.0 - heave_weight) * nu_dot[2] + heave_weight * (-heave_rate * nu_r[2] + nu_c_dot[2])
    hydrodynamic_1(c, cth, sth, nu_r, out)
    for j in range(5):
        acc = 0.0
        for k in range(5):
            acc += c.M[j, k] * (nu_dot[k] - nu_c_dot[k])
        out[j] += acc


@kernel
def attitude_acceleration_1(theta: float, psi: float, q: float, r: float, theta_des: float, psi_des: float,
                            omega_n: float, zeta: float) -> tuple[float, float]:
    """``(theta'', psi'')`` rad/s^2 of one vehicle; see :func:`attitude_acceleration`."""
    kp, kd = omega_n**2, 2.0 * zeta * omega_n
    d = psi_des - psi
    e_psi = math.atan2(math.sin(d), math.cos(d))  # wrapped to [-pi, pi], the angle of exp(i d)
    return kp * (theta_des - theta) - kd * q, kp * e_psi - kd * r / math.cos(theta)


@kernel
def output_rate_bias(eta: FloatArray, nu: FloatArray) -> FloatArray:
    """``J'(eta) nu`` (N, 5): the part of ``y''`` that does not come from ``nu'``."""
    out = np.empty((eta.shape[0], 5))
    for i in range(eta.shape[0]):
        output_rate_bias_1(eta[i], nu[i], out[i])
    return out


@kernel
def desired_body_acceleration(eta: FloatArray, nu: FloatArray, y_ddot: FloatArray) -> FloatArray:
    """``nu'_des = J^-1 (y''_des - J' nu)`` (N, 5) for desired output accelerations ``y_ddot`` (N, 5).

    ``y_ddot = [x'', y'', z'' (NED m/s^2), theta'', psi'' (rad/s^2)]``.
    """
    out = np.empty((eta.shape[0], 5))
    for i in range(eta.shape[0]):
        desired_body_acceleration_1(eta[i], nu[i], y_ddot[i], out[i])
    return out


@kernel
def _linearising_thrust(c: ModelCoefficients, eta: FloatArray, nu: FloatArray, y_ddot: FloatArray,
                        sway_decay: float, heave_rate: float, heave_weight: FloatArray,
                        current_ned: FloatArray) -> FloatArray:
    out = np.empty((eta.shape[0], 5))
    for i in range(eta.shape[0]):
        linearising_thrust_1(c, eta[i], nu[i], y_ddot[i], sway_decay, heave_rate, heave_weight[i],
                             current_ned[i], out[i])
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
    n = eta.shape[0]
    rate, weight = (math.nan, np.zeros(n)) if heave_decay is None else heave_decay
    cur = np.zeros(3) if current_ned is None else np.asarray(current_ned, dtype=np.float64)
    def rows(a: FloatArray, shape: tuple[int, ...]) -> FloatArray:
        return np.ascontiguousarray(np.broadcast_to(a, shape), dtype=np.float64)

    return _linearising_thrust(  # type: ignore[no-any-return]
        p.coefficients, rows(eta, (n, 5)), rows(nu, (n, 5)), rows(y_ddot, (n, 5)),
        math.nan if sway_decay is None else sway_decay, rate, rows(weight, (n,)), rows(cur, (n, 3)))


def attitude_acceleration(
    eta: FloatArray, nu: FloatArray, psi_des: FloatArray, theta_des: FloatArray,
    omega_n: float = 0.8, zeta: float = 1.0,
) -> tuple[FloatArray, FloatArray]:
    """PD laws on the pitch and yaw double integrators: ``(theta'', psi'')`` (N,) each, rad/s^2.

    Critically damped second-order response with natural frequency ``omega_n`` rad/s; the yaw error
    is wrapped so the vehicle turns the short way.
    """
    out = np.array([attitude_acceleration_1(e[3], e[4], v[3], v[4], td, pd, omega_n, zeta)
                    for e, v, td, pd in zip(eta, nu, theta_des, psi_des, strict=True)]).reshape(-1, 2)
    return out[:, 0], out[:, 1]
