"""The APF-consensus formation autopilot: eqs. (31)-(33) closed through feedback linearisation.

Per control tick, for each controlled vehicle ``i`` (one compiled loop over the rows this instance
flies, each seeing the others only through the fleet view):

1. field force ``F_i = u_t + u_o + u_in`` (eq. 31): attraction to the vehicle's own slot at the
   current waypoint (eq. 29), repulsion from its sonar reference points (eq. 24, corrected as in
   :mod:`vehicle.guidance.potential_field`), the auxiliary field (``iapf`` only) and a short-range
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

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from common.auv_model import BoolArray, FloatArray, IntArray, ModelCoefficients, VehicleParams, derivative_1
from common.kernel import kernel
from common.scenario import Controller, ControllerKind, Scenario
from vehicle.guidance.consensus import adjacency, consensus_input_1, formation_offsets
from vehicle.guidance.feedback_linearisation import attitude_acceleration_1, linearising_thrust_1
from vehicle.guidance.potential_field import (
    attractive_gradient_1,
    auxiliary_field_1,
    auxiliary_side_1,
    repulsive_gradient_1,
)
from vehicle.guidance.route_guide import PLANNED_REPULSION_K, Plan, RouteGuide, planned_stand_off
from vehicle.guidance.route_state import RouteState, RouteStatus
from vehicle.navigation.sonar_map import Cells, SonarMap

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
_MAX_PITCH = math.radians(20.0)  # rad, largest commanded pitch
_CURRENT_GAIN = 0.5  # s, gain of the current observer (error time constant ~ M / (D _CURRENT_GAIN))
_CURRENT_MAX = 1.5  # m/s, bound of the current estimate
_R_N_BLOCK = 256  # draws of r_n per refill
_STALL_RADIUS = 3.0  # m: a vehicle that stays this close to one spot is making no way
_VIRTUAL_AHEAD = 3.0  # m: a virtual obstacle goes this far from the vehicle towards its target
_VIRTUAL_CAPACITY = 32  # virtual obstacles a vehicle remembers (the oldest is replaced)
_FORMATION_SPEED_FRACTION = 0.6  # cap of the formation term's velocity, as a fraction of cruise speed


@dataclass(frozen=True)
class FleetView:
    """What one vehicle knows of the whole fleet at a tick, indexed by fleet row (N,)."""

    position: FloatArray  # (N, 3) NED m
    velocity: FloatArray  # (N, 3) NED m/s
    offset: FloatArray  # (N, 3) corrected desired offsets h_j, NED m
    waypoint: IntArray  # (N,) index of the waypoint each vehicle is heading for
    known: BoolArray  # (N,)
    # (N,) who flies the formation (armed, in a formation mode); None: every known vehicle. The
    # others are still kept clear of (F_in), but their slots do not pull (consensus).
    in_formation: BoolArray | None = None
    # What the ``planned`` controller hears besides (N,): each neighbour's plan and sonar-map digest
    # of its last message (None: none, or not heard), and the sim time of the tick, s.
    plans: tuple[Plan | None, ...] | None = None
    digests: tuple[Cells | None, ...] | None = None
    t: float = 0.0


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


@dataclass(frozen=True)
class Route:
    """The route of the formation centre (W waypoints) and how each leg is flown.

    A scenario's ``[mission]`` gives one (:meth:`from_scenario`); a MAVLink mission replaces it at
    run time. ``start`` fixes the course of the first leg, and so the orientation of the formation's
    slots on it: every vehicle must be given the same route to compute the same slots.
    """

    start: FloatArray  # (3,) NED m, where the formation centre starts from
    waypoints: FloatArray  # (W, 3) NED m
    acceptance: FloatArray  # (W,) m: a vehicle within it of its slot at waypoint w has reached it
    hold: FloatArray  # (W,) s to stay there before the formation moves on
    speed: FloatArray  # (W,) m/s, cruise speed on the leg that ends at waypoint w; NaN: the controller's

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> Route:
        """The scenario's mission, started from the centroid of the vehicles' starts."""
        starts = np.array([v.start for v in scenario.vehicles], dtype=float)
        waypoints = np.array(scenario.mission.waypoints, dtype=float)
        w = waypoints.shape[0]
        return cls(starts.mean(axis=0), waypoints, np.full(w, float(scenario.mission.acceptance_radius)),
                   np.zeros(w), np.full(w, np.nan))


def formation_slots(route: Route, scenario: Scenario) -> FloatArray:
    """The formation's nominal slots per leg of ``route`` (W, N, 3), NED m."""
    f = scenario.formation
    return np.stack([formation_offsets(scenario.n_vehicles, f.shape, f.spacing, crs)
                     for crs in leg_courses(route.start[None, :], route.waypoints)])


def route_slots(scenario: Scenario) -> tuple[FloatArray, FloatArray]:
    """The formation's nominal slots per route leg (W, N, 3) and the waypoints (W, 3), NED m."""
    route = Route.from_scenario(scenario)
    return formation_slots(route, scenario), route.waypoints


def leg_courses(starts: FloatArray, waypoints: FloatArray) -> FloatArray:
    """Course (rad) of each route leg (W,): from the start centroid to waypoint 0, then between waypoints."""
    pts = np.vstack([starts.mean(axis=0, keepdims=True), waypoints])
    d = np.diff(pts, axis=0)
    return np.arctan2(d[:, 1], d[:, 0])


class LawGains(NamedTuple):
    """The scalars of the control law, from :class:`~common.scenario.Controller` (units there)."""

    iapf: bool
    kappa: float
    lam: float
    gamma2: float  # gamma^2 times repulsion_scale
    repulsion_k: float
    influence_radius: float
    k_o: float
    k_p: float
    k_v: float
    omega: float
    gain: float  # G of field_gain()
    cruise_speed: float
    max_speed: float
    accel_max: float
    brake_accel: float
    formation_correction: float
    max_offset_shift: float
    separation_radius: float
    dt: float
    stall_escape_time: float


@kernel
def _control_law(
    g: LawGains, model: ModelCoefficients, tau_max: FloatArray, rows: IntArray,
    eta: FloatArray, nu: FloatArray, velocity_ned: FloatArray,
    fleet_position: FloatArray, fleet_velocity: FloatArray, fleet_offset: FloatArray,
    fleet_waypoint: IntArray, fleet_known: BoolArray, adjacency: FloatArray,
    waypoints: FloatArray, slots: FloatArray, acceptance: FloatArray, hold: FloatArray,
    leg_speed: FloatArray,
    points: FloatArray, point_mask: BoolArray, r_n: FloatArray,
    wp: IntArray, held: FloatArray, aux_side: IntArray, psi_hold: FloatArray, current: FloatArray,
    prev_eta: FloatArray, prev_nu: FloatArray, prev_tau: FloatArray, has_prev: bool,
    virtual: FloatArray, virtual_count: IntArray, stalled_for: FloatArray, stall_anchor: FloatArray,
    route_on: BoolArray, route_hold: BoolArray, route_target: FloatArray, route_brake: FloatArray,
) -> tuple[FloatArray, FloatArray, BoolArray, BoolArray, FloatArray]:
    """Steps 1-5 of the module docstring for each controlled row; updates the law's state in place.

    ``acceptance``, ``hold`` and ``leg_speed`` (W,) are the route's per-waypoint radius (m), hold time (s)
    and leg cruise speed (m/s). ``wp``, ``held`` (s within the acceptance radius of the current
    waypoint), ``aux_side``, ``psi_hold`` (R,) and ``current`` (R, 2) are the autopilot's memory;
    ``prev_*`` (R, 5) the state and thrust of the last tick; ``virtual`` (R, V, 3) the virtual
    obstacles (NED m) of which ``virtual_count`` (R,) are set, ``stalled_for`` (R,) s the time each
    vehicle has stayed within ``_STALL_RADIUS`` of ``stall_anchor`` (R, 2) NED m. Returns ``tau``
    (R, 5), the corrected offsets (R, 3), ``arrived`` and ``obstacle_in_view`` (R,) and the field
    force (R, 3).

    The planner's hand-off (``planned``): where ``route_on`` (R,), row ``i`` flies
    ``route_target[i, :3] + route_target[i, 3:]`` (the formation centre's carrot and the row's slot
    about it, NED m) instead of its slot at the waypoint, brakes over ``route_brake`` (R,) m, and flies
    no auxiliary field (the route already goes round what was seen); where ``route_hold`` too, it holds
    there and the waypoint does not advance.
    """
    n_rows, n = rows.shape[0], fleet_position.shape[0]
    last = waypoints.shape[0] - 1
    tau = np.empty((n_rows, 5))
    offset_out = np.empty((n_rows, 3))
    arrived = np.zeros(n_rows, dtype=np.bool_)
    in_view = np.zeros(n_rows, dtype=np.bool_)
    force = np.zeros((n_rows, 3))
    eta_dot, acc0, acc1 = np.empty(5), np.empty(5), np.empty(5)  # scratch
    y_ddot = np.empty(5)
    cur3 = np.zeros(3)
    for i in range(n_rows):
        row = rows[i]
        pos = eta[i, :3]
        vel = velocity_ned[i]

        # Current observer: with the right current the model predicts the last tick's acceleration
        # exactly; the mismatch, rotated to NED, steers the estimate (see current_estimate).
        if has_prev:
            cur3[0], cur3[1], cur3[2] = current[i, 0], current[i, 1], 0.0
            # The prediction averages the model at both ends of the tick, with the thrust applied.
            derivative_1(model, prev_eta[i], prev_nu[i], prev_tau[i], cur3, eta_dot, acc0)
            derivative_1(model, eta[i], nu[i], prev_tau[i], cur3, eta_dot, acc1)
            ex = (nu[i, 0] - prev_nu[i, 0]) / g.dt - 0.5 * (acc0[0] + acc1[0])
            ey = (nu[i, 1] - prev_nu[i, 1]) / g.dt - 0.5 * (acc0[1] + acc1[1])
            ez = (nu[i, 2] - prev_nu[i, 2]) / g.dt - 0.5 * (acc0[2] + acc1[2])
            cth, sth = math.cos(eta[i, 3]), math.sin(eta[i, 3])
            cps, sps = math.cos(eta[i, 4]), math.sin(eta[i, 4])
            h = cth * ex + sth * ez
            current[i, 0] += _CURRENT_GAIN * g.dt * (cps * h - sps * ey)
            current[i, 1] += _CURRENT_GAIN * g.dt * (sps * h + cps * ey)
            norm = math.hypot(current[i, 0], current[i, 1])
            scale = min(1.0, _CURRENT_MAX / max(norm, 1e-9))
            current[i, 0] *= scale
            current[i, 1] *= scale

        # Waypoints: follow the most advanced one of the known neighbours (the route is shared, so
        # one vehicle reaching a waypoint moves everyone on), then advance on reaching one's slot.
        nb_wp = 0
        for j in range(n):
            if fleet_known[j]:
                nb_wp = max(nb_wp, fleet_waypoint[j])
        wp[i] = max(wp[i], min(nb_wp, last))
        routed = route_on[i]
        target = route_target[i, :3] + route_target[i, 3:] if routed else waypoints[wp[i]] + slots[wp[i], row]
        if np.linalg.norm(pos - target) < acceptance[wp[i]] and not route_hold[i]:
            if held[i] >= hold[wp[i]] - 1e-9 and wp[i] < last:
                wp[i] += 1
                held[i] = 0.0
                if not routed:
                    target = waypoints[wp[i]] + slots[wp[i], row]
            else:
                held[i] += g.dt
        else:
            held[i] = 0.0
        # The leg's cruise speed scales the field gain (V in G = omega V lambda^2 / kappa).
        cruise = leg_speed[wp[i]] if leg_speed[wp[i]] > 0.0 else g.cruise_speed
        gain = g.gain * (cruise / g.cruise_speed)

        # 1. field forces: attraction, obstacle repulsion, auxiliary field (iapf). The obstacle
        # reference points are the sonar's and the vehicle's virtual obstacles (correction 4 below).
        ax, ay, az = attractive_gradient_1(pos, target, g.kappa, g.lam)
        n_virtual = min(virtual_count[i], virtual.shape[1])
        n_sonar = points.shape[1]
        refs = np.empty((n_sonar + n_virtual, 3))
        refs[:n_sonar] = points[i]
        refs[n_sonar:] = virtual[i, :n_virtual]
        ref_mask = np.ones(n_sonar + n_virtual, dtype=np.bool_)
        ref_mask[:n_sonar] = point_mask[i]
        rx, ry = repulsive_gradient_1(pos, refs, ref_mask, g.gamma2, g.repulsion_k, g.influence_radius)
        obs_x, obs_y = -rx, -ry
        nearest_d, nearest = math.inf, -1
        for m in range(refs.shape[0]):
            if ref_mask[m]:
                dm = math.hypot(refs[m, 0] - pos[0], refs[m, 1] - pos[1])
                if dm < nearest_d:
                    nearest_d, nearest = dm, m
        view = nearest >= 0 and nearest_d <= g.influence_radius
        in_view[i] = view
        # Correction 4 (Shoal's, not the paper's): a vehicle that has sat still with an obstacle in
        # view, away from its target, for stall_escape_time marks the spot with a virtual obstacle
        # just ahead of it. The auxiliary field breaks the saddle points of a convex obstacle, but in
        # a concave one (a cup facing the vehicle) the field has a true minimum: the attraction holds
        # the vehicle at its bottom and the auxiliary push only slides it into a corner. A virtual
        # obstacle is an obstacle reference point like the sonar's, kept for the rest of the run; it
        # pushes the vehicle ~12 m back, and they fill the cup until its mouth is the way on.
        if g.iapf and g.stall_escape_time > 0.0:
            to_x, to_y = target[0] - pos[0], target[1] - pos[1]
            dist = math.hypot(to_x, to_y)
            # Stalled: within _STALL_RADIUS of one spot (moving or not), with an obstacle in view.
            moved = not math.hypot(pos[0] - stall_anchor[i, 0], pos[1] - stall_anchor[i, 1]) <= _STALL_RADIUS
            # A vehicle held up by its neighbours (a squeeze through a gap, the formation bunching)
            # is not in a trap of the field: marking the spot would only block the way for the others.
            crowded = False
            for j in range(n):
                if j != row and fleet_known[j]:
                    crowded |= math.hypot(fleet_position[j, 0] - pos[0],
                                          fleet_position[j, 1] - pos[1]) < 2.0 * g.separation_radius
            if not moved and view and dist > acceptance[wp[i]] and not crowded:
                stalled_for[i] += g.dt
            else:
                stalled_for[i] = 0.0
                stall_anchor[i, 0], stall_anchor[i, 1] = pos[0], pos[1]
            if stalled_for[i] >= g.stall_escape_time:
                slot = virtual_count[i] % virtual.shape[1]
                virtual[i, slot, 0] = pos[0] + _VIRTUAL_AHEAD * to_x / dist
                virtual[i, slot, 1] = pos[1] + _VIRTUAL_AHEAD * to_y / dist
                virtual[i, slot, 2] = pos[2]
                virtual_count[i] += 1
                stalled_for[i] = 0.0
        if g.iapf and not routed:
            speed = math.hypot(vel[0], vel[1])
            if speed > _MIN_TRAVEL_SPEED:
                theta1 = math.atan2(vel[1], vel[0])
            else:
                theta1 = math.atan2(target[1] - pos[1], target[0] - pos[0])
            k = max(nearest, 0)
            theta2 = math.atan2(refs[k, 1] - pos[1], refs[k, 0] - pos[0])
            # Correction 3: commit to the side eq. (22) picks when the field switches on, until no
            # obstacle is within d. Re-deciding every tick flips the push between two obstacles of
            # a pocket -- their nearest points alternate -- and the vehicle stays in it.
            if not view:
                aux_side[i] = 0
            elif aux_side[i] == 0:
                aux_side[i] = auxiliary_side_1(theta1, theta2)
            fx, fy = auxiliary_field_1(theta1, theta2, speed, g.k_o**2 * (1.0 + r_n[i]), view, aux_side[i])
            obs_x += fx
            obs_y += fy

        # The vehicle's view of the fleet: neighbours' last messages, its own estimate for itself.
        position = fleet_position.copy()
        velocity = fleet_velocity.copy()
        known = fleet_known.copy()
        position[row], velocity[row], known[row] = pos, vel, True
        neighbours = known.copy()
        neighbours[row] = False
        nx, ny = repulsive_gradient_1(pos, position, neighbours, _VEHICLE_REPULSION_GAIN,
                                      _VEHICLE_REPULSION_K, g.separation_radius)
        force[i, 0], force[i, 1], force[i, 2] = -ax + obs_x - nx, -ay + obs_y - ny, -az

        # 2. corrected desired offset H = D + F
        sx, sy = g.formation_correction * obs_x, g.formation_correction * obs_y
        scale = min(1.0, g.max_offset_shift / max(math.hypot(sx, sy), 1e-9))
        offset_out[i] = route_target[i, 3:] if routed else slots[wp[i], row]
        offset_out[i, 0] += scale * sx
        offset_out[i, 1] += scale * sy
        offsets = fleet_offset.copy()
        offsets[row] = offset_out[i]

        # 3. double-integrator input. The formation term enters the velocity command (u_in / omega),
        # so that the caps, and the heading, apply to the vehicle's whole intended motion: a sideways
        # correction is flown by turning and surging, not by the weak, heavily damped sway. It is
        # capped below the cruise speed: keeping the shape may slow a vehicle or bend its path, never
        # cancel its goal -- else a vehicle held behind an obstacle pins the ones that got past (and
        # itself, pulled into the obstacle by them): a formation deadlock.
        ux, uy, uz = consensus_input_1(row, position, velocity, offsets, known, adjacency, g.k_p, g.k_v)
        fvx, fvy = ux / g.omega, uy / g.omega
        scale = min(1.0, _FORMATION_SPEED_FRACTION * cruise / max(math.hypot(fvx, fvy), 1e-9))
        vx = gain / g.omega * (-ax + obs_x) + scale * fvx
        vy = gain / g.omega * (-ay + obs_y) + scale * fvy
        rho = math.hypot(target[0] - pos[0], target[1] - pos[1])
        if routed and not route_hold[i]:
            rho = max(rho, route_brake[i])
        cap = min(g.max_speed, math.sqrt(2.0 * g.brake_accel * rho) + 0.05)
        scale = min(1.0, cap / max(math.hypot(vx, vy), 1e-9))
        # The neighbours' repulsion is added after the braking cap: two vehicles closing on their
        # slots must still be able to get out of each other's way.
        vx = scale * vx - gain / g.omega * nx
        vy = scale * vy - gain / g.omega * ny
        scale = min(1.0, g.max_speed / max(math.hypot(vx, vy), 1e-9))
        vx, vy = scale * vx, scale * vy
        vz = min(max(_DEPTH_GAIN * (target[2] - pos[2]), -_MAX_DEPTH_RATE), _MAX_DEPTH_RATE)
        hx, hy = g.omega * (vx - vel[0]), g.omega * (vy - vel[1])
        scale = min(1.0, g.accel_max / max(math.hypot(hx, hy), 1e-9))
        y_ddot[0], y_ddot[1] = scale * hx, scale * hy
        y_ddot[2] = min(max(g.omega * (vz - vel[2]) + uz, -g.accel_max), g.accel_max)

        # 4. attitude: level, the bow along the commanded velocity through the water (into the
        # current when it must), held when nearly stopped. Depth by pitch at speed, by heave thrust
        # when slow: the flight-path angle that gives the commanded depth rate, blended in with surge.
        wx, wy = vx - current[i, 0], vy - current[i, 1]
        if math.hypot(wx, wy) > 0.3:
            psi_hold[i] = math.atan2(wy, wx)
        surge = max(nu[i, 0], 0.0)
        blend = min(max(surge / _PITCH_STEER_SPEED, 0.0), 1.0)
        climb = -math.asin(min(max(vz / max(surge, _PITCH_STEER_SPEED), -1.0), 1.0))
        theta_des = blend * min(max(climb, -_MAX_PITCH), _MAX_PITCH)
        y_ddot[3], y_ddot[4] = attitude_acceleration_1(eta[i, 3], eta[i, 4], nu[i, 3], nu[i, 4],
                                                       theta_des, psi_hold[i], 0.8, 1.0)

        # 5. feedback linearisation with the controller's model, and saturation
        cur3[0], cur3[1], cur3[2] = current[i, 0], current[i, 1], 0.0
        linearising_thrust_1(model, eta[i], nu[i], y_ddot, _SWAY_DECAY, _SWAY_DECAY, blend, cur3, tau[i])
        for j in range(5):
            tau[i, j] = min(max(tau[i, j], -tau_max[j]), tau_max[j])
        arrived[i] = (wp[i] == last and np.linalg.norm(pos - target) < acceptance[last]
                      and np.linalg.norm(vel) < 0.5)
    return tau, offset_out, arrived, in_view, force


def law_gains(scenario: Scenario) -> LawGains:
    """The scalars of the control law of ``scenario``."""
    c, f = scenario.controller, scenario.formation
    planned = c.kind is ControllerKind.PLANNED
    return LawGains(
        iapf=c.kind is not ControllerKind.APF, kappa=float(c.kappa), lam=float(c.lam),
        gamma2=float(c.gamma**2 * c.repulsion_scale),
        # The planned route keeps the formation clear of what was seen: the repulsion is the last
        # resort only, short-ranged, so that gaps the route goes through stay open to the field.
        repulsion_k=PLANNED_REPULSION_K if planned else float(c.repulsion_k),
        influence_radius=float(c.influence_radius), k_o=float(c.k_o), k_p=float(c.k_p),
        k_v=float(c.k_v), omega=float(c.omega), gain=float(field_gain(c)),
        cruise_speed=float(c.cruise_speed), max_speed=float(c.max_speed),
        accel_max=float(c.accel_max), brake_accel=float(c.brake_accel),
        formation_correction=float(c.formation_correction), max_offset_shift=2.0 * f.spacing,
        separation_radius=float(c.separation_radius), dt=1.0 / scenario.sim.control_rate,
        stall_escape_time=float(c.stall_escape_time))


def _c(a: FloatArray) -> FloatArray:
    """``a`` as a C-contiguous float64 array: one compiled specialisation of the law for all callers."""
    return np.ascontiguousarray(a, dtype=np.float64)


class FormationAutopilot:
    """The control law for the fleet rows ``rows``: one row in a vehicle process, all in the lab.

    Each row is controlled as its own vehicle would be: with its own estimate for itself and the
    neighbours' last messages (:class:`FleetView`) for the others.
    """

    def __init__(self, scenario: Scenario, rows: IntArray, params: VehicleParams) -> None:
        c = scenario.controller
        self.rows = np.asarray(rows, dtype=np.int64)
        self.params = params.scaled(c.model_mismatch) if c.model_mismatch != 1.0 else params
        self.tau_max = np.asarray(self.params.tau_max, dtype=np.float64)
        n = scenario.n_vehicles
        f = scenario.formation
        r = self.rows.shape[0]
        self._scenario = scenario
        self.graph = adjacency(n, f.graph, shape=f.shape, degree=f.degree)
        self._no_graph = np.zeros_like(self.graph)
        self.formation = True  # consensus on: the formation flies together (off: each on its own)
        self.wp = np.zeros(r, dtype=np.int64)
        self._held = np.zeros(r)
        self.set_route(Route.from_scenario(scenario))
        self.gains = law_gains(scenario)
        self._rng = [np.random.default_rng(np.random.SeedSequence([c.seed, int(row), 22]))
                     for row in self.rows]
        # r_n of eq. (21), one per row and tick, drawn in blocks (a block is the same stream as the
        # draws one by one).
        self._r_n = np.empty((0, r))  # (block, R)
        self._r_n_next = 0
        self._psi_hold: FloatArray | None = None
        self._aux_side = np.zeros(r, dtype=np.int64)
        self._current = np.zeros((r, 2))  # estimated horizontal current, NED m/s
        self._prev = (np.zeros((r, 5)), np.zeros((r, 5)), np.zeros((r, 5)))
        self._has_prev = False
        self._virtual = np.zeros((r, _VIRTUAL_CAPACITY, 3))
        self._virtual_count = np.zeros(r, dtype=np.int64)
        self._stalled_for = np.zeros(r)
        self._stall_anchor = np.full((r, 2), np.nan)  # NaN: the first tick sets it
        # The planned controller's route guidance (attach_maps), one guide per row, and its hand-off.
        self.guides: list[RouteGuide] | None = None
        self.maps: list[SonarMap] = []
        self.route_states: list[RouteState | None] = [None] * r
        self._route_on = np.zeros(r, dtype=np.bool_)
        self._route_hold = np.zeros(r, dtype=np.bool_)
        self._route_target = np.zeros((r, 6))
        self._route_brake = np.zeros(r)

    def attach_maps(self, maps: list[SonarMap]) -> None:
        """Give each row its sonar map (R maps): the ``planned`` controller then guides the formation
        along routes round what the maps hold (:mod:`vehicle.guidance.route_guide`); any other
        controller ignores them."""
        sc = self._scenario
        if sc.controller.kind is not ControllerKind.PLANNED:
            return
        self.maps = list(maps)
        f = sc.formation
        clearance = planned_stand_off(sc.controller)
        self.guides = [RouteGuide(int(row), sc.n_vehicles, f.shape, f.spacing, clearance,
                                  float(sc.mission.acceptance_radius)) for row in self.rows]

    def _guide(self, eta: FloatArray, fleet: FleetView) -> None:
        """Each row's route guide for this tick: the law's hand-off arrays and ``route_states``."""
        assert self.guides is not None
        n = fleet.position.shape[0]
        member = fleet.known.copy() if fleet.in_formation is None else fleet.known & fleet.in_formation
        last = self.waypoints.shape[0] - 1
        for i, (guide, row) in enumerate(zip(self.guides, self.rows, strict=True)):
            smap = self.maps[i]
            if fleet.digests is not None:
                for j in range(n):
                    d = fleet.digests[j]
                    if j != row and fleet.known[j] and d is not None:
                        smap.merge(d)
            pos = fleet.position.copy()
            pos[row] = eta[i, :3]
            inside = member.copy()
            inside[row] = True
            pos[~inside] = np.nan
            leader = int(np.flatnonzero(inside)[0]) == row
            heard: list[Plan | None] = []
            if fleet.plans is not None:
                heard = [fleet.plans[j] for j in range(n) if j != row and fleet.known[j]]
            item = int(self.wp[i])
            state, target = guide.step(fleet.t, smap, pos, self.waypoints[item], item, item == last,
                                       leader, heard, self.slots[item])
            if state.status is RouteStatus.ITEM_BLOCKED and item < last:
                self.wp[i] = item + 1  # given up: on to the next item (its guide starts afresh)
                target = None
            self.route_states[i] = state
            self._route_on[i] = target is not None
            self._route_hold[i] = state.status in (RouteStatus.NO_ROUTE, RouteStatus.ITEM_BLOCKED)
            if target is not None:
                self._route_target[i, :3], self._route_target[i, 3:] = target.target, target.offset
                self._route_brake[i] = target.brake_m

    def set_route(self, route: Route, waypoint: int = 0) -> None:
        """Fly ``route`` from its waypoint ``waypoint`` on (a new mission, a go-to, a hold point)."""
        self.route = route
        # slots[w] (N, 3): the nominal formation at leg w
        self.slots = formation_slots(route, self._scenario)
        self.waypoints = np.ascontiguousarray(route.waypoints, dtype=np.float64)
        self._acceptance = np.ascontiguousarray(route.acceptance, dtype=np.float64)
        self._hold = np.ascontiguousarray(route.hold, dtype=np.float64)
        self._speed = np.ascontiguousarray(route.speed, dtype=np.float64)
        self.wp[:] = min(max(waypoint, 0), route.waypoints.shape[0] - 1)
        self._held[:] = 0.0

    def retune(self, scenario: Scenario) -> None:
        """Gains and formation of ``scenario`` (parameters changed at run time); the route, the
        waypoint and the law's memory stay."""
        f = scenario.formation
        self._scenario = scenario
        self.gains = law_gains(scenario)
        self.graph = adjacency(scenario.n_vehicles, f.graph, shape=f.shape, degree=f.degree)
        self._no_graph = np.zeros_like(self.graph)
        self.slots = formation_slots(self.route, scenario)

    def _graph_for(self, fleet: FleetView) -> FloatArray:
        """The consensus graph of this tick: none when not flying the formation; links to vehicles
        that do not fly it cut."""
        if not self.formation:
            return self._no_graph
        member = fleet.in_formation
        if member is None or bool(np.all(member)):
            return self.graph
        m = np.asarray(member, dtype=np.float64).copy()
        m[self.rows] = 1.0
        return np.ascontiguousarray(self.graph * np.outer(m, m))

    @property
    def current_estimate(self) -> FloatArray:
        """The estimated horizontal current (R, 2), NED m/s.

        The vehicle measures its velocity over ground, never the water's. With the right current
        the model predicts the last tick's acceleration exactly; a wrong one changes the drag
        through the water and so the acceleration: the mismatch, rotated to NED, steers the estimate
        (a disturbance observer) with gain ``_CURRENT_GAIN``, bounded by ``_CURRENT_MAX``.
        """
        return self._current.copy()

    def step(self, eta: FloatArray, nu: FloatArray, velocity_ned: FloatArray, fleet: FleetView,
             obstacle_points: list[FloatArray]) -> AutopilotOutput:
        """One control tick.

        Parameters
        ----------
        eta, nu : (R, 5) estimated state of the controlled vehicles (see :mod:`common.auv_model`)
        velocity_ned : (R, 3) their estimated NED velocity, m/s
        fleet : neighbours' last known states (N rows; of a controlled row's own entry only the
            waypoint and ``known`` are used)
        obstacle_points : R arrays (K_i, 3) of obstacle reference points, NED m
        """
        r = self.rows.shape[0]
        kmax = max(max((p.shape[0] for p in obstacle_points), default=0), 1)
        pts = np.zeros((r, kmax, 3))
        mask = np.zeros((r, kmax), dtype=bool)
        for i, p in enumerate(obstacle_points):
            pts[i, : p.shape[0]] = p
            mask[i, : p.shape[0]] = True
        eta = np.array(eta, dtype=np.float64, order="C")  # copies: kept as the last tick's state
        nu = np.array(nu, dtype=np.float64, order="C")
        if self._psi_hold is None:
            self._psi_hold = eta[:, 4].copy()
        if self._r_n_next == self._r_n.shape[0]:
            self._r_n = np.ascontiguousarray(np.reshape([g.random(_R_N_BLOCK) for g in self._rng], (r, -1)).T)
            self._r_n_next = 0
        r_n = self._r_n[self._r_n_next]
        self._r_n_next += 1
        if self.guides is not None:
            self._guide(eta, fleet)
        tau, offset, arrived, in_view, force = _control_law(
            self.gains, self.params.coefficients, self.tau_max, self.rows, eta, nu,
            _c(velocity_ned), _c(fleet.position), _c(fleet.velocity), _c(fleet.offset),
            np.asarray(fleet.waypoint, dtype=np.int64), np.asarray(fleet.known, dtype=np.bool_),
            self._graph_for(fleet), self.waypoints, self.slots,
            self._acceptance, self._hold, self._speed, pts, mask, r_n,
            self.wp, self._held, self._aux_side, self._psi_hold, self._current, *self._prev, self._has_prev,
            self._virtual, self._virtual_count, self._stalled_for, self._stall_anchor,
            self._route_on, self._route_hold, self._route_target, self._route_brake)
        self._prev = (eta, nu, tau.copy())  # the caller may modify what it is given
        self._has_prev = True
        return AutopilotOutput(tau, offset, self.wp.copy(), arrived, in_view, force)
