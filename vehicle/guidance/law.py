"""The APF-consensus formation law, tick by tick: the paper's eqs. (15)-(33) in stages, compiled.

:func:`control_law` runs, for each controlled row ``i`` (one row in a vehicle process, every row
in the lab; each sees the others only through :class:`~vehicle.guidance.law_state.LawFleet`), these
stages in this order. [S] marks Shoal's steps, which the paper does not have; the rest is the paper's
law with the corrections named in the stage modules.

0. [S] observer -- the water current estimate (:mod:`~vehicle.guidance.law_observer`);
1. [S] waypoint and route -- follow the neighbours' waypoint, acceptance, hold, leg advance
   (:mod:`~vehicle.guidance.law_route`);
2. [S] PLANNER HAND-OFF -- the target of route guidance replaces the route's waypoint, its slot table
   the route's (:class:`~vehicle.guidance.law_state.Handoff`; ``planned`` controller only);
3. attractive field ``u_t = -grad U_att`` to the vehicle's slot at the target (eqs. 25-29);
4. repulsive and auxiliary field ``u_o`` (eqs. 19-24, 21-23) on the sonar's reference points and
   [S] the virtual obstacles of the stall escape (:mod:`~vehicle.guidance.law_field`);
5. formation: the neighbours' repulsion ``F_in`` (section 3.1), the field force
   ``F_i = u_t + u_o + u_in`` (eq. 31), the corrected offset ``H = D + F`` (section 3.3) and the
   consensus term ``u_in`` (eqs. 30, 33) (:mod:`~vehicle.guidance.law_formation`);
6. double-integrator input ``u_tilde`` (eq. 32) through the capped velocity command;
7. attitude: pitch level (or steering depth), yaw into the commanded course, by PD laws on the
   angular double integrators (eq. 16);
8. feedback linearisation ``tau = Gamma^-1 (u_tilde - B)`` (eq. 15) with the controller's model,
   saturated (:mod:`~vehicle.guidance.law_actuation`).

The law's memory is one :class:`~vehicle.guidance.law_state.LawMemory`, updated in place. Callers
enter through :func:`control_law_flat`, which takes the records' arrays one by one: numba types a
``NamedTuple`` argument in Python, at about four times the cost of its arrays passed one by one,
and the law runs every tick.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from common.auv_model import BoolArray, FloatArray, IntArray, ModelCoefficients
from common.kernel import kernel
from vehicle.guidance.consensus import consensus_input_1
from vehicle.guidance.law_actuation import (
    attitude_input_1,
    saturated_thrust_1,
    translational_input_1,
    velocity_command_1,
)
from vehicle.guidance.law_field import (
    auxiliary_push_1,
    nearest_reference_1,
    obstacle_references_1,
    stall_escape_1,
)
from vehicle.guidance.law_formation import (
    corrected_offset_1,
    fleet_as_seen_1,
    fleet_offsets_1,
    neighbour_repulsion_1,
)
from vehicle.guidance.law_observer import observe_current_1
from vehicle.guidance.law_route import (
    advance_leg_1,
    flown_target_1,
    follow_neighbours_1,
    leg_gain_1,
    leg_slots_1,
)
from vehicle.guidance.law_state import Handoff, LawFleet, LawGains, LawMemory, LawPerception, LawRoute
from vehicle.guidance.potential_field import attractive_gradient_1, repulsive_gradient_1

# Where each record's fields start in control_law_flat's parts.
_FLEET = len(LawFleet._fields)
_ROUTE = _FLEET + len(LawRoute._fields)
_SEEN = _ROUTE + len(LawPerception._fields)
_HANDOFF = _SEEN + len(Handoff._fields)
_MEMORY = _HANDOFF + len(LawMemory._fields)


@kernel
def control_law(
    g: LawGains, model: ModelCoefficients, tau_max: FloatArray, rows: IntArray,
    eta: FloatArray, nu: FloatArray, velocity_ned: FloatArray,
    fleet: LawFleet, route: LawRoute, seen: LawPerception, handoff: Handoff, mem: LawMemory,
) -> tuple[FloatArray, FloatArray, BoolArray, BoolArray, FloatArray]:
    """Stages 0-8 of the module docstring for each controlled row; updates ``mem`` in place.

    Parameters
    ----------
    g, model, tau_max : the law's scalars, the controller's model copy, the thrust limits (5,)
    rows : (R,) fleet rows of the controlled vehicles
    eta, nu : (R, 5) their estimated state; velocity_ned : (R, 3) NED m/s
    fleet, route, seen, handoff, mem : see :mod:`vehicle.guidance.law_state`

    Returns
    -------
    tau : (R, 5) saturated body forces and moments
    offset : (R, 3) NED m, the corrected desired offsets ``h_i``
    arrived : (R,) at the last waypoint, within its acceptance radius and slow (never while holding)
    in_view : (R,) an obstacle reference point within the influence radius
    force : (R, 3) m/s^2, the field force ``F_i`` (for logs and plots)
    """
    n_rows = rows.shape[0]
    last = route.waypoints.shape[0] - 1
    tau = np.empty((n_rows, 5))
    offset_out = np.empty((n_rows, 3))
    arrived = np.zeros(n_rows, dtype=np.bool_)
    in_view = np.zeros(n_rows, dtype=np.bool_)
    force = np.zeros((n_rows, 3))
    # Scratch of the stages, allocated once a tick: the observer's model evaluations, the
    # double-integrator input y'' (5,) and the current as a NED vector.
    work = np.empty((3, 5))
    y_ddot = np.empty(5)
    cur3 = np.zeros(3)
    for i in range(n_rows):
        row = rows[i]
        pos = eta[i, :3]
        vel = velocity_ned[i]

        # 0. [S] observer: the current estimate from the last tick's prediction error.
        if mem.has_prev[i]:
            observe_current_1(model, g.dt, eta[i], nu[i], mem.prev_eta[i], mem.prev_nu[i], mem.prev_tau[i],
                              mem.current[i], cur3, work)
        else:
            mem.psi_hold[i] = eta[i, 4]  # the first tick: hold the heading the vehicle has

        # 1. [S] waypoint and route: the user's route advances on reaching one's slot.
        mem.wp[i] = follow_neighbours_1(mem.wp[i], fleet.waypoint, fleet.known, last)
        w = mem.wp[i]
        slot = leg_slots_1(route.slots, handoff.active, handoff.slots, i, w)[row]  # delta_i
        route_target = route.waypoints[w] + slot
        if advance_leg_1(pos, route_target, route.acceptance[w], route.hold[w], w < last, handoff.hold[i],
                         g.dt, mem.wp, mem.held, i):
            w = mem.wp[i]
            slot = leg_slots_1(route.slots, handoff.active, handoff.slots, i, w)[row]
            route_target = route.waypoints[w] + slot

        # 2. [S] ---- PLANNER HAND-OFF ---- route guidance's target, if it leads this row.
        target = flown_target_1(handoff.active[i], handoff.target[i], route_target, slot)
        cruise, gain = leg_gain_1(route.speed[w], g.cruise_speed, g.gain)

        # 3. attraction u_t = -grad U_att, eqs. (25)-(29).
        ax, ay, az = attractive_gradient_1(pos, target, g.kappa, g.lam)

        # 4. obstacle field u_o: repulsion, eqs. (19)-(20), (24), on the sonar's reference points and
        # the virtual obstacles; [S] the stall escape (correction 4); auxiliary field, eqs. (21)-(23)
        # with correction 3 (iapf).
        refs, ref_mask = obstacle_references_1(seen.points[i], seen.mask[i], mem.virtual[i],
                                               mem.virtual_count[i])
        rx, ry = repulsive_gradient_1(pos, refs, ref_mask, g.gamma2, g.repulsion_k, g.influence_radius)
        obs_x, obs_y = -rx, -ry
        nearest_d, nearest = nearest_reference_1(pos, refs, ref_mask)
        view = nearest >= 0 and nearest_d <= g.influence_radius
        in_view[i] = view
        if g.iapf and g.stall_escape_time > 0.0:
            stall_escape_1(g, pos, target, route.acceptance[w], view, fleet.position, fleet.known, row, i,
                           mem.stalled_for, mem.stall_anchor, mem.virtual, mem.virtual_count)
        if g.iapf:
            fx, fy = auxiliary_push_1(g, pos, vel, target, refs, nearest, view, seen.r_n[i], mem.aux_side, i)
            obs_x += fx
            obs_y += fy

        # 5. formation: F_in, F_i = u_t + u_o + u_in (eq. 31), H = D + F, consensus u_in (eq. 33).
        position, velocity, known, neighbours = fleet_as_seen_1(fleet.position, fleet.velocity,
                                                                fleet.known, row, pos, vel)
        nx, ny = neighbour_repulsion_1(pos, position, neighbours, g.separation_radius)
        force[i, 0], force[i, 1], force[i, 2] = -ax + obs_x - nx, -ay + obs_y - ny, -az
        corrected_offset_1(g, slot, obs_x, obs_y, offset_out[i])
        offsets = fleet_offsets_1(fleet.offset, row, offset_out[i])
        ux, uy, uz = consensus_input_1(row, position, velocity, offsets, known, fleet.adjacency, g.k_p, g.k_v)

        # 6. double-integrator input u_tilde, eq. (32), through the capped velocity command.
        vx, vy, vz = velocity_command_1(g, cruise, gain, ax, ay, obs_x, obs_y, nx, ny, ux, uy, pos, target)
        translational_input_1(g, vx, vy, vz, uz, vel, y_ddot)

        # 7. attitude.
        blend = attitude_input_1(eta[i], nu[i], vx, vy, vz, mem.current[i], mem.psi_hold, i, y_ddot)

        # 8. feedback linearisation, eq. (15), and saturation.
        saturated_thrust_1(model, eta[i], nu[i], y_ddot, blend, mem.current[i], tau_max, cur3, tau[i])
        arrived[i] = (w == last and not handoff.hold[i]
                      and np.linalg.norm(pos - route_target) < route.acceptance[last]
                      and np.linalg.norm(vel) < 0.5)
        mem.prev_eta[i], mem.prev_nu[i], mem.prev_tau[i] = eta[i], nu[i], tau[i]
        mem.has_prev[i] = True
    return tau, offset_out, arrived, in_view, force


@kernel
def control_law_flat(
    g: LawGains, model: ModelCoefficients, tau_max: FloatArray, rows: IntArray,
    eta: FloatArray, nu: FloatArray, velocity_ned: FloatArray, *parts: npt.NDArray[Any],
) -> tuple[FloatArray, FloatArray, BoolArray, BoolArray, FloatArray]:
    """:func:`control_law` with its records given as their fields in order, ``*fleet, *route, *seen,
    *handoff, *mem``: the records are rebuilt here, in compiled code."""
    return control_law(g, model, tau_max, rows, eta, nu, velocity_ned,
                       LawFleet(*parts[:_FLEET]), LawRoute(*parts[_FLEET:_ROUTE]),
                       LawPerception(*parts[_ROUTE:_SEEN]), Handoff(*parts[_SEEN:_HANDOFF]),
                       LawMemory(*parts[_HANDOFF:_MEMORY]))
