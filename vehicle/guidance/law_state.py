"""What the compiled control law (:mod:`vehicle.guidance.law`) is given and what it remembers.

Each is a ``NamedTuple`` of numpy arrays (numba passes them to a kernel as one argument and their
arrays by reference), so the stages read their inputs by name and update the memory in place:

* :class:`LawGains` -- the scalars of the law (from the scenario's ``[controller]``);
* :class:`LawFleet` -- what a vehicle knows of the fleet this tick (the neighbours' last messages);
* :class:`LawRoute` -- the user's route: waypoints, slots per leg, acceptance, hold and speed;
* :class:`LawPerception` -- the obstacle reference points of the sonar and the draws ``r_n``;
* :class:`Handoff` -- the planner hand-off: where route guidance leads a row instead of the route;
* :class:`LawMemory` -- the law's state from tick to tick.

Arrays are indexed by controlled row ``i`` (R rows, ``rows[i]`` their fleet rows), by fleet row
``j`` (N) or by route waypoint ``w`` (W).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from common.auv_model import BoolArray, FloatArray, IntArray

VIRTUAL_CAPACITY = 32  # virtual obstacles a vehicle remembers (the oldest is replaced)


class LawGains(NamedTuple):
    """The scalars of the control law, from :class:`~common.scenario.Controller` (units there)."""

    iapf: bool  # the improved field: auxiliary field and stall escape on
    kappa: float
    lam: float
    gamma2: float  # gamma^2 times repulsion_scale
    repulsion_k: float
    influence_radius: float
    k_o: float
    k_p: float
    k_v: float
    omega: float
    gain: float  # G of autopilot.field_gain()
    cruise_speed: float
    max_speed: float
    accel_max: float
    brake_accel: float
    formation_correction: float
    max_offset_shift: float
    separation_radius: float
    dt: float
    stall_escape_time: float


class LawFleet(NamedTuple):
    """The fleet as one vehicle knows it this tick, by fleet row (N)."""

    position: FloatArray  # (N, 3) NED m, last messages
    velocity: FloatArray  # (N, 3) NED m/s
    offset: FloatArray  # (N, 3) corrected desired offsets h_j, NED m
    waypoint: IntArray  # (N,) the route waypoint each vehicle heads for
    known: BoolArray  # (N,) whose message is current
    adjacency: FloatArray  # (N, N) consensus weights a_ij of this tick (links cut: 0)


class LawRoute(NamedTuple):
    """The formation centre's route as the user gave it (W waypoints)."""

    waypoints: FloatArray  # (W, 3) NED m
    slots: FloatArray  # (W, N, 3) NED m, the nominal slots delta_j on the leg ending at w
    acceptance: FloatArray  # (W,) m
    hold: FloatArray  # (W,) s to stay within the acceptance radius before moving on
    speed: FloatArray  # (W,) m/s cruise speed of the leg; NaN (or <= 0): the controller's


class LawPerception(NamedTuple):
    """What each controlled vehicle sensed for the field this tick."""

    points: FloatArray  # (R, K, 3) obstacle reference points of the sonar, NED m
    mask: BoolArray  # (R, K) which of them exist
    r_n: FloatArray  # (R,) the random draw r_n in [0, 1) of eq. (21)


class Handoff(NamedTuple):
    """The planner hand-off: where route guidance leads each controlled row instead of the route.

    Written by the route guidance (:mod:`vehicle.guidance.route_state`) before a tick, read by the law.
    A row with ``active`` False flies the user's route exactly as the paper's law would (the
    ``iapf`` and ``apf`` controllers never set it).

    * ``target`` replaces the current route waypoint as the formation centre's target: the row
      flies to ``target + slot`` (attraction, braking, depth). Reaching the *route* waypoint (with
      the row's slot, within its acceptance radius) still advances the route: the user's items stay
      the route, intermediate targets are the guidance's own.
    * ``hold`` stops the route from advancing (the timer of the waypoint's hold restarts): the row
      flies to its target and stays there, reported never ``arrived``. It holds whether or not
      ``active`` is set.
    * ``slots`` replaces the route's slot table while ``active``: a shape change at run time. Every
      vehicle flying one plan must be given the same table.
    """

    active: BoolArray  # (R,)
    target: FloatArray  # (R, 3) NED m, the formation centre's target
    hold: BoolArray  # (R,)
    slots: FloatArray  # (R, N, 3) NED m, the slot table flown while active


class LawMemory(NamedTuple):
    """The law's state, carried from tick to tick (R controlled rows)."""

    wp: IntArray  # (R,) route waypoint each row heads for
    held: FloatArray  # (R,) s within the acceptance radius of the current waypoint
    aux_side: IntArray  # (R,) committed turn of the auxiliary field (+1, -1; 0: none), correction 3
    psi_hold: FloatArray  # (R,) rad, the heading held when nearly stopped
    current: FloatArray  # (R, 2) NED m/s, the observer's current estimate
    prev_eta: FloatArray  # (R, 5) the state of the last tick
    prev_nu: FloatArray  # (R, 5)
    prev_tau: FloatArray  # (R, 5) the saturated thrust of the last tick
    has_prev: BoolArray  # (R,) a last tick exists (the observer runs, psi_hold is set)
    virtual: FloatArray  # (R, VIRTUAL_CAPACITY, 3) NED m, virtual obstacles, correction 4
    virtual_count: IntArray  # (R,) virtual obstacles set (the ring's write count)
    stalled_for: FloatArray  # (R,) s the row has stayed within STALL_RADIUS of stall_anchor
    stall_anchor: FloatArray  # (R, 2) NED m; NaN: the first tick sets it


def new_memory(r: int) -> LawMemory:
    """The memory of ``r`` rows before their first tick."""
    return LawMemory(
        wp=np.zeros(r, dtype=np.int64), held=np.zeros(r), aux_side=np.zeros(r, dtype=np.int64),
        psi_hold=np.zeros(r), current=np.zeros((r, 2)), prev_eta=np.zeros((r, 5)),
        prev_nu=np.zeros((r, 5)), prev_tau=np.zeros((r, 5)), has_prev=np.zeros(r, dtype=np.bool_),
        virtual=np.zeros((r, VIRTUAL_CAPACITY, 3)), virtual_count=np.zeros(r, dtype=np.int64),
        stalled_for=np.zeros(r), stall_anchor=np.full((r, 2), np.nan))


def no_handoff(r: int, n: int) -> Handoff:
    """A hand-off of ``r`` rows in a fleet of ``n`` that leads none of them."""
    return Handoff(active=np.zeros(r, dtype=np.bool_), target=np.zeros((r, 3)),
                   hold=np.zeros(r, dtype=np.bool_), slots=np.zeros((r, n, 3)))
