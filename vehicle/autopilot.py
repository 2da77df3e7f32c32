"""The APF-consensus formation autopilot: eqs. (31)-(33) closed through feedback linearisation.

Per control tick, for each controlled vehicle ``i`` (vectorised over the rows this instance flies):

1. field force ``F_i = u_t + u_o + u_in`` (eq. 31): attraction to the vehicle's own slot at the
   current waypoint (eq. 29), repulsion from its sonar reference points (eq. 24, corrected as in
   :mod:`vehicle.potential_field`), the auxiliary field (``iapf`` only) and a short-range
   repulsion from neighbours (the ``F_in`` of section 3.1);
2. corrected desired offset ``h_i = delta_i + c_F F_obstacle,i`` (``H = D + F``, section 3.3);
3. double-integrator input (eq. 32/33)::

       u_tilde_i = omega (v_des,i - v_i) + u_in,i,       v_des,i = V F_i / (kappa / lambda^2)

   i.e. ``u_tilde = G F - omega v + u_in`` (the formation term is folded into ``v_des`` so the caps
   and the heading see it) with ``G = omega V lambda^2 / kappa``: the paper's law with
   the field force scaled so that the free-field attraction yields the cruise speed ``V`` and the
   ``omega`` damping of eq. (30) read as acting on the velocity (on the position, as printed, it
   would pull every vehicle to the origin). ``|v_des|`` is capped at ``max_speed`` and, near the
   target, at the braking speed ``sqrt(2 a_b rho)``; depth is held by ``v_des,z = k_z (z_tar - z)``.
4. pitch held level and yaw turned to the commanded course by PD laws on their double integrators;
5. ``tau`` from the feedback linearisation (eq. 15) with the controller's model copy, saturated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.auv_model import BoolArray, FloatArray, IntArray, VehicleParams, accelerations, body_to_ned
from common.scenario import Controller, ControllerKind, Scenario
from vehicle.consensus import adjacency, consensus_input, formation_offsets
from vehicle.feedback_linearisation import attitude_acceleration, linearising_thrust
from vehicle.potential_field import (
    attractive_gradient,
    auxiliary_field,
    auxiliary_gain,
    auxiliary_side,
    repulsive_gradient,
)

_DEPTH_GAIN = 0.2  # 1/s, k_z of the depth-hold velocity
_MAX_DEPTH_RATE = 0.5  # m/s
_MIN_TRAVEL_SPEED = 0.2  # m/s: below it the direction of travel is the direction to the target
_VEHICLE_REPULSION_K = 0.1  # 1/m^2, intensity of F_in (peak at 3 m)
_VEHICLE_REPULSION_GAIN = 2.0  # (m/s)^2
# The REMUS hull moves along its axis: flying the formation's lateral corrections with the tunnel
# thrusters saturates them and, through the Munk moment of the sideslip, the yaw moment too. So the
# sway channel only damps the sideslip, and the heading law turns the bow into the commanded velocity.
_SWAY_DECAY = 0.5  # 1/s, also the heave decay at speed
_PITCH_STEER_SPEED = 0.8  # m/s, surge speed above which depth is held by pitch alone
_MAX_PITCH = np.radians(20.0)  # rad, largest commanded pitch
_CURRENT_GAIN = 0.5  # s, gain of the current observer (error time constant ~ M / (D _CURRENT_GAIN))
_CURRENT_MAX = 1.5  # m/s, bound of the current estimate
_FORMATION_SPEED_FRACTION = 0.6  # cap of the formation term's velocity, as a fraction of cruise speed


@dataclass(frozen=True)
class FleetView:
    """What one vehicle knows of the whole fleet at a tick, indexed by fleet row (N,)."""

    position: FloatArray  # (N, 3) NED m
    velocity: FloatArray  # (N, 3) NED m/s
    offset: FloatArray  # (N, 3) corrected desired offsets h_j, NED m
    waypoint: IntArray  # (N,) index of the waypoint each vehicle is heading for
    known: BoolArray  # (N,)


@dataclass(frozen=True)
class AutopilotOutput:
    tau: FloatArray  # (R, 5) saturated body forces and moments
    offset: FloatArray  # (R, 3) corrected desired offset h_i, NED m
    waypoint: IntArray  # (R,)
    arrived: BoolArray  # (R,)
    obstacle_in_view: BoolArray  # (R,)
    force: FloatArray  # (R, 3) field force F_i, m/s^2 (for logs and plots)


def field_gain(c: Controller) -> float:
    """``G = omega V lambda^2 / kappa``: the acceleration the law applies per unit field force.

    ``v_des = V F / (kappa / lambda^2)`` and ``u_tilde = omega (v_des - v)`` give
    ``u_tilde = G F - omega v``; the free-field attraction ``kappa / lambda^2`` then yields ``V``.
    """
    return c.omega * c.cruise_speed * c.lam**2 / c.kappa


def route_slots(scenario: Scenario) -> tuple[FloatArray, FloatArray]:
    """The formation's nominal slots per route leg (W, N, 3) and the waypoints (W, 3), NED m."""
    starts = np.array([v.start for v in scenario.vehicles], dtype=float)
    waypoints = np.array(scenario.mission.waypoints, dtype=float)
    f = scenario.formation
    slots = np.stack([formation_offsets(scenario.n_vehicles, f.shape, f.spacing, crs)
                      for crs in leg_courses(starts, waypoints)])
    return slots, waypoints


def leg_courses(starts: FloatArray, waypoints: FloatArray) -> FloatArray:
    """Course (rad) of each route leg (W,): from the start centroid to waypoint 0, then between waypoints."""
    pts = np.vstack([starts.mean(axis=0, keepdims=True), waypoints])
    d = np.diff(pts, axis=0)
    return np.arctan2(d[:, 1], d[:, 0])


class FormationAutopilot:
    """The control law for the fleet rows ``rows``: one row in a vehicle process, all in the lab."""

    def __init__(self, scenario: Scenario, rows: IntArray, params: VehicleParams) -> None:
        c = scenario.controller
        self.c = c
        self.rows = np.asarray(rows, dtype=int)
        self.params = params.scaled(c.model_mismatch) if c.model_mismatch != 1.0 else params
        self.tau_max = np.asarray(self.params.tau_max)
        n = scenario.n_vehicles
        f = scenario.formation
        # slots[w] (N, 3): the nominal formation at leg w
        self.slots, self.waypoints = route_slots(scenario)
        self.adjacency = adjacency(n, f.graph)
        self.acceptance = scenario.mission.acceptance_radius
        self.max_offset_shift = 2.0 * f.spacing
        self.wp = np.zeros(self.rows.shape[0], dtype=int)
        self.gain = field_gain(c)
        self._rng = [np.random.default_rng(np.random.SeedSequence([c.seed, int(r), 22]))
                     for r in self.rows]
        self._psi_hold: FloatArray | None = None
        self._aux_side = np.zeros(self.rows.shape[0], dtype=int)
        self.dt = 1.0 / scenario.sim.control_rate
        self._current = np.zeros((self.rows.shape[0], 2))  # estimated horizontal current, NED m/s
        self._prev: tuple[FloatArray, FloatArray, FloatArray] | None = None


    @property
    def current_estimate(self) -> FloatArray:
        """The estimated horizontal current (R, 2), NED m/s."""
        return self._current.copy()

    def _observe_current(self, eta: FloatArray, nu: FloatArray) -> None:
        """Update the current estimate from how the vehicle actually moved over the last tick.

        The vehicle measures its velocity over ground, never the water's. With the right current
        the model predicts the last tick's acceleration exactly; a wrong one changes the drag
        through the water and so the acceleration: the mismatch, rotated to NED, steers the estimate
        (a disturbance observer). The prediction averages the model at both ends of the tick, with
        the thrust that was applied.
        """
        if self._prev is None:
            return
        eta0, nu0, tau0 = self._prev
        current = np.column_stack([self._current, np.zeros(eta.shape[0])])
        predicted = 0.5 * (accelerations(self.params, eta0, nu0, tau0, current)
                           + accelerations(self.params, eta, nu, tau0, current))
        error = body_to_ned(eta[:, 3], eta[:, 4], ((nu - nu0) / self.dt - predicted)[:, :3])
        self._current += _CURRENT_GAIN * self.dt * error[:, :2]
        norm = np.hypot(self._current[:, 0], self._current[:, 1])[:, None]
        self._current *= np.minimum(1.0, _CURRENT_MAX / np.maximum(norm, 1e-9))

    def targets(self) -> FloatArray:
        """Each controlled vehicle's target (R, 3): its slot at its current waypoint."""
        return self.waypoints[self.wp] + self.slots[self.wp, self.rows]

    def step(self, eta: FloatArray, nu: FloatArray, velocity_ned: FloatArray, fleet: FleetView,
             obstacle_points: list[FloatArray]) -> AutopilotOutput:
        """One control tick.

        Parameters
        ----------
        eta, nu : (R, 5) estimated state of the controlled vehicles (see :mod:`common.auv_model`)
        velocity_ned : (R, 3) their estimated NED velocity, m/s
        fleet : neighbours' last known states (own rows are overwritten with the estimates)
        obstacle_points : R arrays (K_i, 3) of obstacle reference points, NED m
        """
        c = self.c
        rows = self.rows
        pos = eta[:, :3]
        self._observe_current(eta, nu)
        last = self.waypoints.shape[0] - 1
        # A vehicle follows the most advanced waypoint of its known neighbours: the formation's
        # route is shared, so one vehicle reaching a waypoint moves everyone on.
        nb_wp = np.where(fleet.known, fleet.waypoint, 0).max(initial=0)
        self.wp = np.maximum(self.wp, min(int(nb_wp), last))
        reached = np.linalg.norm(pos - self.targets(), axis=1) < self.acceptance
        self.wp = np.where(reached & (self.wp < last), self.wp + 1, self.wp)
        target = self.targets()

        # 1. field forces
        u_t = -attractive_gradient(pos, target, c.kappa, c.lam)
        kmax = max((p.shape[0] for p in obstacle_points), default=0)
        pts = np.zeros((rows.shape[0], max(kmax, 1), 3))
        mask = np.zeros((rows.shape[0], max(kmax, 1)), dtype=bool)
        for i, p in enumerate(obstacle_points):
            pts[i, : p.shape[0]] = p
            mask[i, : p.shape[0]] = True
        gamma2 = c.gamma**2 * c.repulsion_scale
        u_rep = -repulsive_gradient(pos, pts, mask, gamma2, c.repulsion_k, c.influence_radius)
        rel = pts[..., :2] - pos[:, None, :2]
        dist = np.where(mask, np.hypot(rel[..., 0], rel[..., 1]), np.inf)
        in_view = np.isfinite(dist).any(axis=1) & (dist.min(axis=1, initial=np.inf) <= c.influence_radius)
        u_obs = u_rep
        if c.kind is ControllerKind.IAPF:
            speed = np.hypot(velocity_ned[:, 0], velocity_ned[:, 1])
            to_target = target - pos
            theta1 = np.where(speed > _MIN_TRAVEL_SPEED,
                              np.arctan2(velocity_ned[:, 1], velocity_ned[:, 0]),
                              np.arctan2(to_target[:, 1], to_target[:, 0]))
            nearest = np.argmin(dist, axis=1)
            near_rel = rel[np.arange(rows.shape[0]), nearest]
            theta2 = np.arctan2(near_rel[:, 1], near_rel[:, 0])
            r_n = np.array([g.random() for g in self._rng])
            # Correction 3: commit to the side eq. (22) picks when the field switches on, until no
            # obstacle is within d. Re-deciding every tick flips the push between two obstacles of
            # a pocket -- their nearest points alternate -- and the vehicle stays in it.
            fresh = auxiliary_side(theta1, theta2)
            self._aux_side = np.where(in_view, np.where(self._aux_side != 0, self._aux_side, fresh), 0)
            u_obs = u_obs + auxiliary_field(theta1, theta2, speed, auxiliary_gain(c.k_o, r_n), in_view,
                                            side=self._aux_side)

        position = fleet.position.copy()
        velocity = fleet.velocity.copy()
        known = fleet.known.copy()
        position[rows], velocity[rows], known[rows] = pos, velocity_ned, True
        others = known.copy()
        nb = np.broadcast_to(position, (rows.shape[0], *position.shape)).copy()
        nb_mask = np.broadcast_to(others, (rows.shape[0], others.shape[0])).copy()
        nb_mask[np.arange(rows.shape[0]), rows] = False
        u_in_rep = -repulsive_gradient(pos, nb, nb_mask, _VEHICLE_REPULSION_GAIN, _VEHICLE_REPULSION_K,
                                       c.separation_radius)
        force = u_t + u_obs + u_in_rep

        # 2. corrected desired offsets H = D + F
        shift = c.formation_correction * u_obs
        shift_norm = np.linalg.norm(shift, axis=1, keepdims=True)
        shift *= np.minimum(1.0, self.max_offset_shift / np.maximum(shift_norm, 1e-9))
        offset = self.slots[self.wp, rows] + shift
        offsets = fleet.offset.copy()
        offsets[rows] = offset

        # 3. double-integrator input
        u_in = consensus_input(rows, position, velocity, offsets, known, self.adjacency, c.k_p, c.k_v)
        # The formation term enters the velocity command (u_in / omega), so that the caps, and the
        # heading, apply to the vehicle's whole intended motion: a sideways correction is then flown
        # by turning and surging, not by the weak, heavily damped sway.
        # The formation term is capped below the cruise speed: keeping the shape may slow a vehicle
        # or bend its path, never cancel its goal -- else a vehicle held behind an obstacle pins the
        # ones that got past (and itself, pulled into the obstacle by them): a formation deadlock.
        v_form = u_in[:, :2] / c.omega
        v_form_norm = np.linalg.norm(v_form, axis=1, keepdims=True)
        v_form *= np.minimum(1.0, _FORMATION_SPEED_FRACTION * c.cruise_speed / np.maximum(v_form_norm, 1e-9))
        v_des = np.zeros((rows.shape[0], 3))
        v_des[:, :2] = self.gain / c.omega * (u_t + u_obs)[:, :2] + v_form
        rho = np.hypot(*(target - pos)[:, :2].T)
        cap = np.minimum(c.max_speed, np.sqrt(2.0 * c.brake_accel * rho) + 0.05)
        norm = np.linalg.norm(v_des[:, :2], axis=1)
        v_des[:, :2] *= np.minimum(1.0, cap / np.maximum(norm, 1e-9))[:, None]
        # The neighbours' repulsion is added after the braking cap: two vehicles closing on their
        # slots must still be able to get out of each other's way.
        v_des[:, :2] += self.gain / c.omega * u_in_rep[:, :2]
        norm = np.linalg.norm(v_des[:, :2], axis=1)
        v_des[:, :2] *= np.minimum(1.0, c.max_speed / np.maximum(norm, 1e-9))[:, None]
        v_des[:, 2] = np.clip(_DEPTH_GAIN * (target[:, 2] - pos[:, 2]), -_MAX_DEPTH_RATE, _MAX_DEPTH_RATE)
        u = c.omega * (v_des - velocity_ned)
        u[:, 2] += u_in[:, 2]
        u_h = np.linalg.norm(u[:, :2], axis=1)
        u[:, :2] *= np.minimum(1.0, c.accel_max / np.maximum(u_h, 1e-9))[:, None]
        u[:, 2] = np.clip(u[:, 2], -c.accel_max, c.accel_max)

        # 4. attitude: level, nose along the commanded velocity (held when nearly stopped)
        if self._psi_hold is None:
            self._psi_hold = eta[:, 4].copy()
        # The bow follows the commanded velocity through the water: into the current when it must.
        v_water = v_des[:, :2] - self._current
        moving = np.hypot(v_water[:, 0], v_water[:, 1]) > 0.3
        self._psi_hold = np.where(moving, np.arctan2(v_water[:, 1], v_water[:, 0]), self._psi_hold)
        # Depth by pitch at speed, by heave thrust when slow: the flight-path angle that gives the
        # commanded depth rate, blended in with the surge speed.
        surge = np.maximum(nu[:, 0], 0.0)
        blend = np.clip(surge / _PITCH_STEER_SPEED, 0.0, 1.0)
        gamma = -np.arcsin(np.clip(v_des[:, 2] / np.maximum(surge, _PITCH_STEER_SPEED), -1.0, 1.0))
        theta_des = blend * np.clip(gamma, -_MAX_PITCH, _MAX_PITCH)
        theta_dd, psi_dd = attitude_acceleration(eta, nu, self._psi_hold, theta_des)

        # 5. feedback linearisation and saturation
        y_ddot = np.column_stack([u, theta_dd, psi_dd])
        current = np.column_stack([self._current, np.zeros(rows.shape[0])])
        tau = linearising_thrust(self.params, eta, nu, y_ddot, sway_decay=_SWAY_DECAY,
                                 heave_decay=(_SWAY_DECAY, blend), current_ned=current)
        tau = np.clip(tau, -self.tau_max, self.tau_max)
        self._prev = (eta.copy(), nu.copy(), tau.copy())
        speed3 = np.linalg.norm(velocity_ned, axis=1)
        arrived = (self.wp == last) & (np.linalg.norm(pos - target, axis=1) < self.acceptance) & (
            speed3 < 0.5)
        return AutopilotOutput(tau, offset, self.wp.copy(), arrived, in_view, force)
