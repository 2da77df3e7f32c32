"""Stage 1 of the law (Shoal's; the paper flies one target): waypoint and route, and the planner
hand-off.

The formation shares one route of W waypoints (:class:`~vehicle.guidance.law_state.LawRoute`).
A vehicle heads for the most advanced waypoint of its known neighbours (one vehicle reaching a
waypoint moves everyone on), and moves on itself once it has stayed within the waypoint's
acceptance radius of its slot there for the waypoint's hold time. Each leg may fly its own cruise
speed, which scales the field gain ``G`` (its ``V``).

The planner hand-off (:func:`flown_target_1`) is where a target from route guidance replaces the
route's waypoint (:class:`~vehicle.guidance.law_state.Handoff`): the stages after it see only the
target and the slot, never which of the two led.

The stages take the records' arrays, not the records: a record passed on costs a reference count
for each of its arrays at every call.
"""

from __future__ import annotations

import numpy as np

from common.auv_model import BoolArray, FloatArray, IntArray
from common.kernel import stage


@stage
def follow_neighbours_1(wp: int, fleet_waypoint: IntArray, fleet_known: BoolArray, last: int) -> int:
    """The waypoint to head for: ``wp``, or the most advanced of the known neighbours' (N,) if
    further on, at most ``last``."""
    nb_wp = 0
    for j in range(fleet_waypoint.shape[0]):
        if fleet_known[j]:
            nb_wp = max(nb_wp, fleet_waypoint[j])
    return max(wp, min(nb_wp, last))


@stage
def leg_slots_1(route_slots: FloatArray, active: BoolArray, handoff_slots: FloatArray, i: int,
                w: int) -> FloatArray:
    """The slot table (N, 3) NED m row ``i`` flies at route waypoint ``w``: the hand-off's
    (``handoff_slots[i]``) while it leads the row (``active[i]``), else the route's for the leg
    (``route_slots[w]``)."""
    if active[i]:
        return handoff_slots[i]
    return route_slots[w]


@stage
def advance_leg_1(position: FloatArray, route_target: FloatArray, acceptance: float, hold_time: float,
                  more: bool, holding: bool, dt: float, wp: IntArray, held: FloatArray, i: int) -> bool:
    """Advance ``wp[i]`` once row ``i`` has stayed ``hold_time`` s within ``acceptance`` m of its
    ``route_target`` (3,) NED m (its slot at the waypoint), if there are ``more`` waypoints; ``held[i]``
    counts the time. Nothing advances while ``holding`` (the hand-off's hold). Whether it advanced.
    """
    if holding:
        held[i] = 0.0
        return False
    if np.linalg.norm(position - route_target) < acceptance:
        if held[i] >= hold_time - 1e-9 and more:
            wp[i] += 1
            held[i] = 0.0
            return True
        held[i] += dt
    else:
        held[i] = 0.0
    return False


@stage
def flown_target_1(active: bool, centre_target: FloatArray, route_target: FloatArray,
                   slot: FloatArray) -> FloatArray:
    """THE PLANNER HAND-OFF: the target (3,) NED m a row flies to.

    ``route_target`` (3,) is the row's slot at its route waypoint; while route guidance leads the
    row (``active``), its formation-centre target ``centre_target`` (3,) plus the row's ``slot`` (3,)
    replaces it.
    """
    if active:
        return centre_target + slot
    return route_target


@stage
def leg_gain_1(leg_speed: float, cruise_speed: float, gain: float) -> tuple[float, float]:
    """The leg's cruise speed (m/s; NaN or <= 0: ``cruise_speed``) and the field gain ``G`` scaled
    to it (``V`` in ``G = omega V lambda^2 / kappa``)."""
    cruise = leg_speed if leg_speed > 0.0 else cruise_speed
    return cruise, gain * (cruise / cruise_speed)
