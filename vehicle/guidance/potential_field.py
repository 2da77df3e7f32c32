"""Improved artificial potential field of the paper's section 3 (eqs. 17-29), vectorised.

Every function takes N vehicles at once; positions are NED metres, forces are accelerations in
m/s^2 (the double-integrator input of eq. 32). A "gradient" is the gradient of a potential with
respect to the vehicle position; the control input is its negative (eqs. 24 and 29).

Repulsion (eqs. 19-20)::

    U_req(Delta) = gamma^2 exp(-1/2 Delta^T K Delta)          for |Delta| <= d,   Delta = p_l - p_t
    grad U_req   = -gamma^2 K Delta exp(-1/2 Delta^T K Delta)

evaluated in the horizontal plane (eq. 20 differentiates only in Delta x, Delta y: the reference points
lie "in the same plane as the AUV"), summed over the obstacle reference points within ``d``.

*Correction 1 -- continuity.* The paper's potential jumps by ``gamma^2 exp(-K d^2 / 2)`` at ``|Delta|
= d``; we subtract that constant inside ``d`` (the gradient is unchanged), so the potential used in
the energy function of section 4 is continuous.

*Correction 2 -- strength.* With the paper's ``gamma = 1`` and ``K_i = 0.002 I`` the repulsive
gradient peaks at ``|Delta| = 1/sqrt(0.002) = 22 m`` with ``0.027 m/s^2``, a quarter of the far-field
attraction ``kappa / lambda^2 = 0.1 m/s^2``: a vehicle heading for an obstacle is never stopped (the
issue predicted it; ``tests/test_potential_field.py`` and the README show the collisions). Shoal keeps
the Gaussian form and the paper's ``K = 0.002 I`` for the threat map (eq. 17), but gives the repulsion
its own intensity ``repulsion_k`` (default ``0.05``, peak at 4.5 m from the obstacle surface) and gain
``repulsion_scale`` (multiplies ``gamma^2``, default 6), so that the repulsion exceeds the attraction
everywhere between 0.35 m and 12 m from an obstacle.

Auxiliary field (eqs. 21-23): a force perpendicular to the direction of travel ``theta_1``, of
magnitude ``g_v (1 + v)^2`` with the random gain ``g_v = k_o^2 (1 + r_n)``, pointing away from the
side of the obstacle reference point (bearing ``theta_2``), eq. (22)::

    beta = theta_1 + pi/2   if 0 < theta_1 - theta_2 <= pi/2
           theta_1 - pi/2   if -pi/2 < theta_1 - theta_2 <= 0
           (no field)       otherwise: the obstacle is astern

The force direction is the unit vector at angle ``beta``. (Eq. 23 writes ``R(beta) n_v``; applying a
rotation by the absolute angle ``theta_1 + pi/2`` to ``n_v``, itself at angle ``theta_1``, would turn it
by ``2 theta_1 + pi/2``, so we read ``n_v`` there as the reference axis and ``R(beta) n_v`` as the unit
vector at ``beta``.) Angles are measured in the horizontal NED plane, ``atan2(east, north)``.

Attraction (eqs. 25-29)::

    U_att(rho) = kappa / lambda^2 rho + kappa / (rho + lambda),      rho = |p_l - x_tar|
    dU_att/drho = kappa / lambda^2 - kappa / (rho + lambda)^2

The gradient is zero at the target and tends to ``kappa / lambda^2`` far from it.

Every law has a compiled one-vehicle form (``*_1``, :mod:`common.kernel`) that the autopilot's
control kernel calls, and an array form over N vehicles built on it; the potentials, used offline
by the energy check, are plain numpy.
"""

from __future__ import annotations

import math

import numpy as np

from common.auv_model import BoolArray, FloatArray, IntArray
from common.kernel import kernel

_EPS = 1e-9
_HALF_PI = 0.5 * math.pi


@kernel
def wrap_angle(angle: float) -> float:
    """``angle`` (rad) wrapped to [-pi, pi], as the argument of ``exp(i angle)``: exact for tiny angles,
    where a modulo would round them away."""
    return math.atan2(math.sin(angle), math.cos(angle))


def attractive_potential(position: FloatArray, target: FloatArray, kappa: float, lam: float) -> FloatArray:
    """``U_att`` of eq. (25) (N,) for positions and targets (N, 3)."""
    rho = np.linalg.norm(position - target, axis=-1)
    return kappa / lam**2 * rho + kappa / (rho + lam)


@kernel
def attractive_gradient_1(position: FloatArray, target: FloatArray, kappa: float,
                          lam: float) -> tuple[float, float, float]:
    """``grad U_att`` of eqs. (26)-(28) of one vehicle: position, target (3,) NED m."""
    dx, dy, dz = position[0] - target[0], position[1] - target[1], position[2] - target[2]
    rho = math.sqrt(dx * dx + dy * dy + dz * dz)
    g = (kappa / lam**2 - kappa / (rho + lam) ** 2) / max(rho, _EPS)
    return g * dx, g * dy, g * dz


@kernel
def attractive_gradient(position: FloatArray, target: FloatArray, kappa: float, lam: float) -> FloatArray:
    """``grad U_att`` of eqs. (26)-(28) (N, 3); ``u_t = -grad U_att`` points at the target."""
    out = np.empty((position.shape[0], 3))
    for i in range(position.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = attractive_gradient_1(position[i], target[i], kappa, lam)
    return out


def repulsive_potential(
    position: FloatArray, points: FloatArray, mask: BoolArray, gamma2: float, k: float, d: float
) -> FloatArray:
    """``U_req`` of eq. (19), made continuous at ``d`` (correction 1), summed over reference points.

    Parameters
    ----------
    position : (N, 3) vehicle positions, NED m
    points : (N, M, 3) obstacle reference points per vehicle, NED m (only north, east are used)
    mask : (N, M) bool, which reference points exist
    gamma2 : gain ``gamma^2`` (times ``repulsion_scale``)
    k : threat intensity, ``K = k I``, 1/m^2
    d : influence radius, m

    Returns
    -------
    (N,) potential, (m/s)^2
    """
    delta = position[:, None, :2] - points[..., :2]
    r2 = np.sum(delta * delta, axis=-1)
    inside = mask & (r2 <= d * d)
    u = gamma2 * (np.exp(-0.5 * k * r2) - np.exp(-0.5 * k * d * d))
    return np.sum(np.where(inside, u, 0.0), axis=-1)


@kernel
def repulsive_gradient_1(position: FloatArray, points: FloatArray, mask: BoolArray, gamma2: float,
                         k: float, d: float) -> tuple[float, float]:
    """Horizontal ``grad U_req1`` of eq. (20) of one vehicle: position (3,), points (M, 3), mask (M,)."""
    gx = gy = 0.0
    for m in range(points.shape[0]):
        if not mask[m]:
            continue
        dx, dy = position[0] - points[m, 0], position[1] - points[m, 1]
        r2 = dx * dx + dy * dy
        if r2 <= d * d:
            w = -gamma2 * k * math.exp(-0.5 * k * r2)
            gx += w * dx
            gy += w * dy
    return gx, gy


@kernel
def repulsive_gradient(
    position: FloatArray, points: FloatArray, mask: BoolArray, gamma2: float, k: float, d: float
) -> FloatArray:
    """``grad U_req1`` of eq. (20) (N, 3), horizontal; ``-grad`` pushes away from the points.

    Same parameters as :func:`repulsive_potential`. The vertical component is zero.
    """
    out = np.zeros((position.shape[0], 3))
    for i in range(position.shape[0]):
        out[i, 0], out[i, 1] = repulsive_gradient_1(position[i], points[i], mask[i], gamma2, k, d)
    return out


@kernel
def auxiliary_side_1(theta1: float, theta2: float) -> int:
    """The turn of eq. (22) as a sign: +1 for ``beta = theta1 + pi/2`` (obstacle on the port side,
    NED), -1 for ``theta1 - pi/2``, 0 where the field is off (obstacle astern).

    ``theta1`` is the direction of travel, ``theta2`` the bearing of the obstacle reference point,
    rad, ``atan2(east, north)``; their difference is wrapped to (-pi, pi] first.
    """
    diff = wrap_angle(theta1 - theta2)
    if 0.0 < diff <= _HALF_PI:
        return 1
    if -_HALF_PI < diff <= 0.0:
        return -1
    return 0


@kernel
def auxiliary_side(theta1: FloatArray, theta2: FloatArray) -> IntArray:
    """:func:`auxiliary_side_1` of N vehicles (N,)."""
    out = np.empty(theta1.shape[0], dtype=np.int64)
    for i in range(theta1.shape[0]):
        out[i] = auxiliary_side_1(theta1[i], theta2[i])
    return out


@kernel
def auxiliary_direction(theta1: FloatArray, theta2: FloatArray) -> tuple[FloatArray, BoolArray]:
    """Rotation angle ``beta`` of eq. (22) and whether the field is active, both (N,); ``beta`` is 0
    where it is not."""
    beta = np.zeros(theta1.shape[0])
    active = np.zeros(theta1.shape[0], dtype=np.bool_)
    for i in range(theta1.shape[0]):
        side = auxiliary_side_1(theta1[i], theta2[i])
        if side != 0:
            beta[i] = theta1[i] + side * _HALF_PI
            active[i] = True
    return beta, active


@kernel
def auxiliary_gain(k_o: float, r_n: FloatArray) -> FloatArray:
    """Random adjustment gain ``g_v = k_o^2 (1 + r_n)`` of eq. (21), ``r_n`` in [0, 1]."""
    return k_o**2 * (1.0 + r_n)


@kernel
def auxiliary_field_1(theta1: float, theta2: float, speed: float, g_v: float, active: bool,
                      side: int) -> tuple[float, float]:
    """``-grad U_req2`` of eqs. (21)-(23) of one vehicle (north, east): magnitude ``g_v (1 + v)^2``
    at angle ``beta``, while ``active`` (an obstacle reference point within ``d``).

    ``side``, where non-zero, replaces the turn eq. (22) would choose now by a turn committed earlier
    (see :func:`vehicle.guidance.law_field.auxiliary_push_1`: *correction 3*).
    """
    turn = side if side != 0 else auxiliary_side_1(theta1, theta2)
    if not active or turn == 0:
        return 0.0, 0.0
    beta = theta1 + turn * _HALF_PI
    mag = g_v * (1.0 + speed) ** 2
    return mag * math.cos(beta), mag * math.sin(beta)


@kernel
def _auxiliary_field(theta1: FloatArray, theta2: FloatArray, speed: FloatArray, g_v: FloatArray,
                     active: BoolArray, side: IntArray) -> FloatArray:
    out = np.zeros((theta1.shape[0], 3))
    for i in range(theta1.shape[0]):
        out[i, 0], out[i, 1] = auxiliary_field_1(theta1[i], theta2[i], speed[i], g_v[i], active[i], side[i])
    return out


def auxiliary_field(theta1: FloatArray, theta2: FloatArray, speed: FloatArray, g_v: FloatArray,
                    active: BoolArray, side: IntArray | None = None) -> FloatArray:
    """:func:`auxiliary_field_1` of N vehicles (N, 3), all arguments (N,); vertical component zero."""
    turn = np.zeros(theta1.shape[0], dtype=np.int64) if side is None else np.asarray(side, dtype=np.int64)
    return _auxiliary_field(theta1, theta2, speed, g_v, active, turn)  # type: ignore[no-any-return]
