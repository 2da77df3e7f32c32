"""Stages 3-4 of the law: the obstacle field -- repulsion (eqs. 19-20, 24), the auxiliary field
(eqs. 21-23) and Shoal's virtual obstacles (the stall escape).

The attraction (eqs. 25-29) is one call of
:func:`~vehicle.guidance.potential_field.attractive_gradient_1`; the maths of every field is in
:mod:`vehicle.guidance.potential_field`. This module decides what the fields act on:

* the obstacle reference points are the sonar's (:mod:`vehicle.navigation.perception`) and the
  vehicle's virtual obstacles (:func:`obstacle_references_1`);
* an obstacle is in view while a reference point lies within the influence radius ``d``;
* *correction 3* -- the auxiliary field commits to the side eq. (22) picks when it switches on,
  until no obstacle is within ``d`` (:func:`auxiliary_push_1`);
* *correction 4* -- the stall escape: a vehicle that sits still in view of an obstacle marks the
  spot with a virtual obstacle (:func:`stall_escape_1`).
"""

from __future__ import annotations

import math

import numpy as np

from common.auv_model import BoolArray, FloatArray, IntArray
from common.kernel import stage
from vehicle.guidance.law_state import LawGains
from vehicle.guidance.potential_field import auxiliary_field_1, auxiliary_side_1

MIN_TRAVEL_SPEED = 0.2  # m/s: below it the direction of travel is the direction to the target
STALL_RADIUS = 3.0  # m: a vehicle that stays this close to one spot is making no way
VIRTUAL_AHEAD = 3.0  # m: a virtual obstacle goes this far from the vehicle towards its target


@stage
def obstacle_references_1(points: FloatArray, mask: BoolArray, virtual: FloatArray,
                          virtual_count: int) -> tuple[FloatArray, BoolArray]:
    """The reference points the field acts on (M, 3) NED m and which exist (M,): the sonar's
    ``points`` (K, 3) under ``mask`` (K,), then the first ``virtual_count`` of ``virtual`` (V, 3)."""
    n_virtual = min(virtual_count, virtual.shape[0])
    n_sonar = points.shape[0]
    refs = np.empty((n_sonar + n_virtual, 3))
    refs[:n_sonar] = points
    refs[n_sonar:] = virtual[:n_virtual]
    ref_mask = np.ones(n_sonar + n_virtual, dtype=np.bool_)
    ref_mask[:n_sonar] = mask
    return refs, ref_mask


@stage
def nearest_reference_1(position: FloatArray, refs: FloatArray, ref_mask: BoolArray) -> tuple[float, int]:
    """Horizontal distance (m) to the nearest existing reference point and its index (-1: none)."""
    nearest_d, nearest = math.inf, -1
    for m in range(refs.shape[0]):
        if ref_mask[m]:
            dm = math.hypot(refs[m, 0] - position[0], refs[m, 1] - position[1])
            if dm < nearest_d:
                nearest_d, nearest = dm, m
    return nearest_d, nearest


@stage
def stall_escape_1(g: LawGains, position: FloatArray, target: FloatArray, acceptance: float, view: bool,
                   fleet_position: FloatArray, fleet_known: BoolArray, row: int, i: int,
                   stalled_for: FloatArray, stall_anchor: FloatArray, virtual: FloatArray,
                   virtual_count: IntArray) -> None:
    """Correction 4 (Shoal's, not the paper's): mark a stall with a virtual obstacle.

    A vehicle that has sat within ``STALL_RADIUS`` of one spot with an obstacle in view, away from its
    target, for ``stall_escape_time`` marks it with a virtual obstacle ``VIRTUAL_AHEAD`` m towards the
    target. The auxiliary field breaks the saddle points of a convex obstacle, but in a concave one
    (a cup facing the vehicle) the field has a true minimum: the attraction holds the vehicle at its
    bottom and the auxiliary push only slides it into a corner. A virtual obstacle is an obstacle
    reference point like the sonar's, kept for the rest of the run; it pushes the vehicle ~12 m back,
    and they fill the cup until its mouth is the way on. The obstacle set here acts from the next tick.

    Parameters
    ----------
    position, target : (3,) NED m, the row's estimate and the target it flies to
    acceptance : m, the acceptance radius of the current waypoint
    view : an obstacle reference point within the influence radius
    fleet_position, fleet_known : (N, 3) NED m and (N,), the neighbours' last messages
    row, i : the fleet row and the controlled row
    stalled_for, stall_anchor, virtual, virtual_count : the :class:`~vehicle.guidance.law_state.LawMemory`
        arrays (R,), (R, 2), (R, V, 3), (R,), updated in row ``i``
    """
    to_x, to_y = target[0] - position[0], target[1] - position[1]
    dist = math.hypot(to_x, to_y)
    # Stalled: within STALL_RADIUS of one spot (moving or not), with an obstacle in view.
    anchor = stall_anchor[i]
    moved = not math.hypot(position[0] - anchor[0], position[1] - anchor[1]) <= STALL_RADIUS
    # A vehicle held up by its neighbours (a squeeze through a gap, the formation bunching) is not
    # in a trap of the field: marking the spot would only block the way for the others.
    crowded = False
    for j in range(fleet_position.shape[0]):
        if j != row and fleet_known[j]:
            crowded |= math.hypot(fleet_position[j, 0] - position[0],
                                  fleet_position[j, 1] - position[1]) < 2.0 * g.separation_radius
    if not moved and view and dist > acceptance and not crowded:
        stalled_for[i] += g.dt
    else:
        stalled_for[i] = 0.0
        anchor[0], anchor[1] = position[0], position[1]
    if stalled_for[i] >= g.stall_escape_time:
        ring = virtual[i]
        slot = virtual_count[i] % ring.shape[0]
        ring[slot, 0] = position[0] + VIRTUAL_AHEAD * to_x / dist
        ring[slot, 1] = position[1] + VIRTUAL_AHEAD * to_y / dist
        ring[slot, 2] = position[2]
        virtual_count[i] += 1
        stalled_for[i] = 0.0


@stage
def auxiliary_push_1(g: LawGains, position: FloatArray, velocity: FloatArray, target: FloatArray,
                     refs: FloatArray, nearest: int, view: bool, r_n: float, aux_side: IntArray,
                     i: int) -> tuple[float, float]:
    """``-grad U_req2`` of eqs. (21)-(23) (north, east), m/s^2, with the committed side of correction 3.

    ``theta_1`` is the direction of travel (to the target when slower than ``MIN_TRAVEL_SPEED``),
    ``theta_2`` the bearing of the nearest reference point ``refs[nearest]``; the gain is
    ``g_v = k_o^2 (1 + r_n)``. Correction 3: commit to the side eq. (22) picks when the field switches
    on, until no obstacle is within ``d``. Re-deciding every tick flips the push between two
    obstacles of a pocket -- their nearest points alternate -- and the vehicle stays in it.
    ``aux_side[i]`` (of :class:`~vehicle.guidance.law_state.LawMemory`) keeps the side.
    """
    speed = math.hypot(velocity[0], velocity[1])
    if speed > MIN_TRAVEL_SPEED:
        theta1 = math.atan2(velocity[1], velocity[0])
    else:
        theta1 = math.atan2(target[1] - position[1], target[0] - position[0])
    k = max(nearest, 0)
    theta2 = math.atan2(refs[k, 1] - position[1], refs[k, 0] - position[0])
    if not view:
        aux_side[i] = 0
    elif aux_side[i] == 0:
        aux_side[i] = auxiliary_side_1(theta1, theta2)
    return auxiliary_field_1(theta1, theta2, speed, g.k_o**2 * (1.0 + r_n), view, aux_side[i])
