"""Stages 6-8 of the law: the double-integrator input (eqs. 32-33), the attitude, and the thrust of
the feedback linearisation (eq. 15), saturated.

The velocity command folds the field force and the formation term into one velocity::

    v_des,i = V F_i / (kappa / lambda^2) + u_in,i / omega,      u_tilde_i = omega (v_des,i - v_i)

i.e. ``u_tilde = G F - omega v + u_in`` with ``G = omega V lambda^2 / kappa`` (see
:func:`vehicle.guidance.autopilot.field_gain`), so that the caps and the heading apply to the
vehicle's whole intended motion: a sideways correction is flown by turning and surging, not by the
weak, heavily damped sway. ``|v_des|`` is capped at ``max_speed`` and, near the target, at the
braking speed ``sqrt(2 a_b rho)``; depth is held by ``v_des,z = k_z (z_tar - z)``. The maths of the
linearisation is :mod:`vehicle.guidance.feedback_linearisation`.
"""

from __future__ import annotations

import math

from common.auv_model import FloatArray, ModelCoefficients
from common.kernel import stage
from vehicle.guidance.feedback_linearisation import attitude_acceleration_1, linearising_thrust_1
from vehicle.guidance.law_state import LawGains

DEPTH_GAIN = 0.2  # 1/s, k_z of the depth-hold velocity
MAX_DEPTH_RATE = 0.5  # m/s
FORMATION_SPEED_FRACTION = 0.6  # cap of the formation term's velocity, as a fraction of cruise speed
# The REMUS hull moves along its axis: flying the formation's lateral corrections with the tunnel
# thrusters saturates them and, through the Munk moment of the sideslip, the yaw moment too. So the
# sway channel only damps the sideslip, and the heading law turns the bow into the commanded velocity.
SWAY_DECAY = 0.5  # 1/s, also the heave decay at speed
PITCH_STEER_SPEED = 0.8  # m/s, surge speed above which depth is held by pitch alone
MAX_PITCH = math.radians(20.0)  # rad, largest commanded pitch
HEADING_HOLD_SPEED = 0.3  # m/s through the water below which the heading is held


@stage
def velocity_command_1(g: LawGains, cruise: float, gain: float, attraction_x: float, attraction_y: float,
                       obs_x: float, obs_y: float, neighbour_x: float, neighbour_y: float,
                       u_in_x: float, u_in_y: float, position: FloatArray,
                       target: FloatArray) -> tuple[float, float, float]:
    """``v_des`` (3,) NED m/s of eq. (32) with Shoal's caps.

    Parameters
    ----------
    cruise, gain : m/s and 1/s, the leg's cruise speed and field gain ``G``
    attraction_x, attraction_y : ``grad U_att`` (north, east), m/s^2 (eqs. 26-29)
    obs_x, obs_y : the obstacle force ``u_o`` (repulsion and auxiliary field), m/s^2
    neighbour_x, neighbour_y : the gradient of ``F_in``, m/s^2
    u_in_x, u_in_y : the consensus term of eq. (33), m/s^2
    position, target : (3,) NED m
    """
    # The formation term is capped below the cruise speed: keeping the shape may slow a vehicle or
    # bend its path, never cancel its goal -- else a vehicle held behind an obstacle pins the ones
    # that got past (and itself, pulled into the obstacle by them): a formation deadlock.
    fvx, fvy = u_in_x / g.omega, u_in_y / g.omega
    scale = min(1.0, FORMATION_SPEED_FRACTION * cruise / max(math.hypot(fvx, fvy), 1e-9))
    vx = gain / g.omega * (-attraction_x + obs_x) + scale * fvx
    vy = gain / g.omega * (-attraction_y + obs_y) + scale * fvy
    rho = math.hypot(target[0] - position[0], target[1] - position[1])
    cap = min(g.max_speed, math.sqrt(2.0 * g.brake_accel * rho) + 0.05)
    scale = min(1.0, cap / max(math.hypot(vx, vy), 1e-9))
    # The neighbours' repulsion is added after the braking cap: two vehicles closing on their slots
    # must still be able to get out of each other's way.
    vx = scale * vx - gain / g.omega * neighbour_x
    vy = scale * vy - gain / g.omega * neighbour_y
    scale = min(1.0, g.max_speed / max(math.hypot(vx, vy), 1e-9))
    vx, vy = scale * vx, scale * vy
    vz = min(max(DEPTH_GAIN * (target[2] - position[2]), -MAX_DEPTH_RATE), MAX_DEPTH_RATE)
    return vx, vy, vz


@stage
def translational_input_1(g: LawGains, vx: float, vy: float, vz: float, u_in_z: float,
                          velocity: FloatArray, y_ddot: FloatArray) -> None:
    """``u_tilde = omega (v_des - v)`` (+ the vertical consensus term), capped at ``accel_max``, into
    ``y_ddot[:3]`` NED m/s^2; ``velocity`` (3,) NED m/s."""
    hx, hy = g.omega * (vx - velocity[0]), g.omega * (vy - velocity[1])
    scale = min(1.0, g.accel_max / max(math.hypot(hx, hy), 1e-9))
    y_ddot[0], y_ddot[1] = scale * hx, scale * hy
    y_ddot[2] = min(max(g.omega * (vz - velocity[2]) + u_in_z, -g.accel_max), g.accel_max)


@stage
def attitude_input_1(eta: FloatArray, nu: FloatArray, vx: float, vy: float, vz: float,
                     current: FloatArray, psi_hold: FloatArray, i: int, y_ddot: FloatArray) -> float:
    """Pitch and yaw inputs into ``y_ddot[3:]`` rad/s^2; returns the heave weight (pitch steering).

    Level, the bow along the commanded velocity through the water (``v_des`` less the ``current``
    (2,) estimate: into the current when it must), ``psi_hold[i]`` held when nearly stopped. Depth
    by pitch at speed, by heave thrust when slow: the flight-path angle that gives the commanded
    depth rate, blended in with surge; the returned blend (0..1) is the share of heave left to decay.
    """
    wx, wy = vx - current[0], vy - current[1]
    if math.hypot(wx, wy) > HEADING_HOLD_SPEED:
        psi_hold[i] = math.atan2(wy, wx)
    surge = max(nu[0], 0.0)
    blend = min(max(surge / PITCH_STEER_SPEED, 0.0), 1.0)
    climb = -math.asin(min(max(vz / max(surge, PITCH_STEER_SPEED), -1.0), 1.0))
    theta_des = blend * min(max(climb, -MAX_PITCH), MAX_PITCH)
    y_ddot[3], y_ddot[4] = attitude_acceleration_1(eta[3], eta[4], nu[3], nu[4], theta_des, psi_hold[i],
                                                   0.8, 1.0)
    return blend


@stage
def saturated_thrust_1(model: ModelCoefficients, eta: FloatArray, nu: FloatArray, y_ddot: FloatArray,
                       blend: float, current: FloatArray, tau_max: FloatArray, current_ned: FloatArray,
                       out: FloatArray) -> None:
    """``tau`` of eq. (15) with the controller's model, saturated at ``tau_max`` (5,), into ``out`` (5,).

    ``y_ddot`` (5,) is the double-integrator input, ``blend`` the heave weight of
    :func:`attitude_input_1`, ``current`` (2,) NED m/s the observer's estimate; ``current_ned`` (3,)
    is scratch.
    """
    cur3 = current_ned
    cur3[0], cur3[1], cur3[2] = current[0], current[1], 0.0
    linearising_thrust_1(model, eta, nu, y_ddot, SWAY_DECAY, SWAY_DECAY, blend, cur3, out)
    for j in range(5):
        out[j] = min(max(out[j], -tau_max[j]), tau_max[j])
