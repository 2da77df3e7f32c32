"""Stage 5 of the law: the formation -- the neighbours' repulsion ``F_in`` (section 3.1), the
corrected desired offset ``H = D + F`` (section 3.3) and the consensus term of eqs. (30), (33).

The maths of the consensus is :mod:`vehicle.guidance.consensus`; this module builds the vehicle's
view of the fleet it acts on: the neighbours' last messages, its own estimate for itself.
"""

from __future__ import annotations

import math

from common.auv_model import BoolArray, FloatArray
from common.kernel import stage
from vehicle.guidance.law_state import LawGains
from vehicle.guidance.potential_field import repulsive_gradient_1

VEHICLE_REPULSION_K = 0.1  # 1/m^2, intensity of F_in (peak at 3 m)
VEHICLE_REPULSION_GAIN = 2.0  # (m/s)^2


@stage
def fleet_as_seen_1(fleet_position: FloatArray, fleet_velocity: FloatArray, fleet_known: BoolArray,
                    row: int, position: FloatArray,
                    velocity: FloatArray) -> tuple[FloatArray, FloatArray, BoolArray, BoolArray]:
    """Positions (N, 3) NED m, velocities (N, 3) NED m/s, who is known (N,) and who is a known
    neighbour (N,): the neighbours' messages (``fleet_*``, (N, 3), (N, 3), (N,)) with the vehicle's
    own estimate (``position``, ``velocity`` (3,)) in its row."""
    pos = fleet_position.copy()
    vel = fleet_velocity.copy()
    known = fleet_known.copy()
    pos[row], vel[row], known[row] = position, velocity, True
    neighbours = known.copy()
    neighbours[row] = False
    return pos, vel, known, neighbours


@stage
def neighbour_repulsion_1(position: FloatArray, fleet_position: FloatArray, neighbours: BoolArray,
                          separation_radius: float) -> tuple[float, float]:
    """Horizontal gradient (north, east) of the neighbours' repulsion ``F_in = -grad``, m/s^2: the
    Gaussian of eq. (20) about each neighbour within ``separation_radius`` m."""
    return repulsive_gradient_1(position, fleet_position, neighbours, VEHICLE_REPULSION_GAIN,
                                VEHICLE_REPULSION_K, separation_radius)


@stage
def corrected_offset_1(g: LawGains, slot: FloatArray, obs_x: float, obs_y: float, out: FloatArray) -> None:
    """``h_i = delta_i + c_F F_obstacle,i`` (``H = D + F``, section 3.3) into ``out`` (3,) NED m.

    ``slot`` (3,) is the nominal slot ``delta_i``, ``obs_x, obs_y`` the obstacle part of the field
    force (m/s^2); the shift is capped at ``max_offset_shift`` m.
    """
    sx, sy = g.formation_correction * obs_x, g.formation_correction * obs_y
    scale = min(1.0, g.max_offset_shift / max(math.hypot(sx, sy), 1e-9))
    out[:] = slot
    out[0] += scale * sx
    out[1] += scale * sy


@stage
def fleet_offsets_1(fleet_offset: FloatArray, row: int, offset: FloatArray) -> FloatArray:
    """The corrected offsets ``h_j`` (N, 3) NED m of the neighbours' messages (``fleet_offset``), with
    the vehicle's own ``offset`` (3,) in its row."""
    offsets = fleet_offset.copy()
    offsets[row] = offset
    return offsets

