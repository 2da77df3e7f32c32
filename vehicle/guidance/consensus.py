"""Consensus ("consistency") protocol of eqs. (30) and (33), and the desired formation.

For vehicle ``i`` with neighbours ``N_i`` and weights ``w_ij``, the formation term of eq. (33) is::

    u_in,i = sum_j w_ij [ k_p ((x_j - h_j) - (x_i - h_i)) + k_v (v_j - v_i) ]

where ``h_i`` is the corrected desired offset ``H = D + F``: the nominal slot ``delta_i`` of the shape
plus ``c_F`` times the obstacle part of the field force of vehicle ``i``. When every ``x_i - h_i`` is
the same vector ``C(t)`` (the central function of section 3.3) the term vanishes: the formation holds.
Shifting ``h_i`` with the obstacle force lets a vehicle that an obstacle pushes aside keep its new
place without the protocol pulling it back into the obstacle -- the formation splits, and re-forms
as the force decays.

*Correction.* Eq. (33) writes ``+K_1 (D_i - H_i)``; a positive gain on the deviation from the desired
state is unstable, and an absolute desired state contradicts the central function ``C(t)``. Shoal's
``K_1`` term is the velocity damping ``-omega v`` (see :mod:`vehicle.guidance.autopilot`), and the position
agreement is the neighbour sum above, the form of eq. (30) that section 4's Laplacian argument uses.
Weights are row-normalised (``w_ij = a_ij / sum_j a_ij``) so the gains do not depend on fleet size.
"""

from __future__ import annotations

import numpy as np

from common.auv_model import BoolArray, FloatArray, IntArray
from common.kernel import kernel
from common.scenario import CommGraph, Formation, FormationShape


def adjacency(n: int, graph: CommGraph, *, shape: FormationShape = FormationShape.LINE,
              degree: int = Formation.degree) -> FloatArray:
    """Adjacency matrix ``a_ij`` (n, n) of the communication graph, zero diagonal.

    ``graph`` ``auto`` is resolved by fleet size (:meth:`CommGraph.resolve`); ``shape`` and
    ``degree`` matter only to the nearest graph (:func:`nearest_adjacency`). ``complete`` costs
    ``N (N - 1)`` received messages a tick, ``nearest`` at most ``2 degree N``.
    """
    graph = graph.resolve(n, degree)
    if graph is CommGraph.NEAREST:
        return nearest_adjacency(formation_offsets(n, shape, 1.0, 0.0), degree)
    a = np.zeros((n, n))
    if graph is CommGraph.COMPLETE:
        a[:] = 1.0
    else:
        idx = np.arange(n - 1)
        a[idx, idx + 1] = a[idx + 1, idx] = 1.0
        if graph is CommGraph.RING and n > 2:
            a[0, n - 1] = a[n - 1, 0] = 1.0
    np.fill_diagonal(a, 0.0)
    return a


def nearest_adjacency(slots: FloatArray, degree: int) -> FloatArray:
    """Adjacency (N, N) linking each vehicle to the ``degree`` vehicles of the nearest slots (N, 3).

    Symmetrised (``a_ij = 1`` if either is among the other's nearest), so a vehicle has at least
    ``min(degree, N - 1)`` links and, for the shapes of :func:`formation_offsets`, at most
    ``2 degree`` (the slots that count it among their nearest lie within ``degree`` places of it
    along the shape). Equal distances go to the lower index. Connected for ``degree >= 2``: a slot's
    neighbours along the shape (``i - 1``, ``i + 1``) are at most ``sqrt(2)`` spacings away (one in
    a line or a column and between the middle two slots of an even wedge, ``sqrt(2)`` along a
    wedge's wing) and every other slot at least 2, so they are its two nearest and the chain
    ``1-2-...-N`` is in the graph. The slots' scale and rotation do not change the graph.
    """
    n = slots.shape[0]
    # Rounded: the centred slots carry round-off, which must not decide between equal distances.
    dist = np.round(np.linalg.norm(slots[:, None, :] - slots[None, :, :], axis=-1), 9)
    np.fill_diagonal(dist, np.inf)
    nearest = np.argsort(dist, axis=1, kind="stable")[:, :min(degree, n - 1)]
    a = np.zeros((n, n))
    a[np.arange(n)[:, None], nearest] = 1.0
    return np.maximum(a, a.T)


def laplacian(a: FloatArray) -> FloatArray:
    """Graph Laplacian ``L = diag(a 1) - a`` (n, n)."""
    return np.diag(a.sum(axis=1)) - a


def formation_offsets(n: int, shape: FormationShape, spacing: float, course: float) -> FloatArray:
    """Nominal slots ``delta_i`` (n, 3) NED m about the formation centre, for travel along ``course``.

    ``line``: abreast, across the course, vehicle 1 on the port wing; ``column``: in trail;
    ``wedge``: a V opening astern. Centred so that the slots sum to zero.
    """
    along = np.array([np.cos(course), np.sin(course), 0.0])
    across = np.array([-np.sin(course), np.cos(course), 0.0])  # starboard of the course
    k = np.arange(n) - 0.5 * (n - 1)
    if shape is FormationShape.LINE:
        slots = k[:, None] * spacing * across
    elif shape is FormationShape.COLUMN:
        slots = -k[:, None] * spacing * along
    else:
        slots = k[:, None] * spacing * across - np.abs(k)[:, None] * spacing * along
    return slots - slots.mean(axis=0)


@kernel
def consensus_input_1(row: int, position: FloatArray, velocity: FloatArray, offset: FloatArray,
                      known: BoolArray, a: FloatArray, k_p: float, k_v: float) -> tuple[float, float, float]:
    """Formation term ``u_in`` of eq. (33) of fleet vehicle ``row``, NED m/s^2; see
    :func:`consensus_input`."""
    deg = 0.0
    for j in range(position.shape[0]):
        if known[j] and j != row:
            deg += a[row, j]
    if deg <= 0.0:
        return 0.0, 0.0, 0.0
    out = np.zeros(3)
    for j in range(position.shape[0]):
        if not known[j] or j == row:
            continue
        w = a[row, j] / deg
        for c in range(3):
            # (x_j - h_j) - (x_i - h_i): the neighbours' and the vehicle's estimates of the centre C(t)
            out[c] += w * (k_p * ((position[j, c] - offset[j, c]) - (position[row, c] - offset[row, c]))
                           + k_v * (velocity[j, c] - velocity[row, c]))
    return out[0], out[1], out[2]


@kernel
def consensus_input(
    rows: IntArray,
    position: FloatArray,
    velocity: FloatArray,
    offset: FloatArray,
    known: BoolArray,
    a: FloatArray,
    k_p: float,
    k_v: float,
) -> FloatArray:
    """Formation term ``u_in`` of eq. (33) (R, 3) for the vehicles ``rows`` (R,) of the fleet.

    Parameters
    ----------
    rows : (R,) int, fleet indices of the vehicles being controlled
    position, velocity : (N, 3) NED m, m/s -- own estimates and the neighbours' last messages
    offset : (N, 3) corrected desired offsets ``h_j``, NED m
    known : (N,) bool, whose state is known now (lost or silent neighbours are left out)
    a : (N, N) adjacency
    """
    out = np.empty((rows.shape[0], 3))
    for i in range(rows.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = consensus_input_1(rows[i], position, velocity, offset, known, a,
                                                            k_p, k_v)
    return out


def formation_error(position: FloatArray, slots: FloatArray) -> float:
    """RMS deviation (m) of the relative positions (N, 3) from the desired shape ``slots`` (N, 3).

    The common offset (the centre) is removed first: a formation that holds its shape anywhere has
    zero error.
    """
    dev = position - slots
    dev = dev - dev.mean(axis=0)
    return float(np.sqrt(np.mean(np.sum(dev * dev, axis=-1))))
