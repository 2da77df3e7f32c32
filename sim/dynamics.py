"""The plant: fixed-step RK4 integration of eq. (1) for every vehicle at once.

:func:`integrate` advances all N vehicles over one control period in ``substeps`` RK4 steps of ``dt``;
the thrust ``tau`` is held constant (zero-order hold, as a digital controller delivers it) after
actuator saturation. The water column bounds the state after every step: a vehicle cannot rise above
the surface (``z >= 0``) or sink through the seafloor (``z <= seafloor - hull radius``); touching the
seafloor is reported as a contact.

The whole period runs in one compiled kernel (:mod:`common.kernel`): per step it costs a few hundred
nanoseconds per vehicle, where a numpy RK4 step spends ~150 us in call overhead on 4-row arrays.

RK4 has a global error of order ``dt^4``; ``tests/test_dynamics.py`` checks that rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from common.auv_model import FloatArray, ModelCoefficients, VehicleParams, derivative_1
from common.kernel import kernel

BoolArray = NDArray[np.bool_]


@dataclass
class PlantState:
    """Ground truth of N vehicles: ``eta``, ``nu`` (N, 5) as in :mod:`common.auv_model`."""

    eta: FloatArray
    nu: FloatArray

    @classmethod
    def at_rest(cls, starts: FloatArray, headings: FloatArray) -> PlantState:
        """Vehicles at rest at NED ``starts`` (N, 3) m with yaw ``headings`` (N,) rad, level."""
        n = starts.shape[0]
        eta = np.zeros((n, 5))
        eta[:, :3] = starts
        eta[:, 4] = headings
        return cls(eta, np.zeros((n, 5)))

    def copy(self) -> PlantState:
        return PlantState(self.eta.copy(), self.nu.copy())


@dataclass(frozen=True)
class Substeps:
    """The state after every physics step of a period, for the sensors: (substeps, N, 5) each."""

    eta: FloatArray
    nu: FloatArray
    nu_dot: FloatArray  # acceleration of that state (after any water-column contact), as an IMU reads

    @classmethod
    def allocate(cls, substeps: int, n: int) -> Substeps:
        return cls(np.empty((substeps, n, 5)), np.empty((substeps, n, 5)), np.empty((substeps, n, 5)))


def saturate(tau: FloatArray, tau_max: FloatArray) -> FloatArray:
    """Clip each DOF of ``tau`` (N, 5) to ``[-tau_max, tau_max]`` (5,)."""
    return np.minimum(np.maximum(tau, -tau_max), tau_max)  # np.clip costs twice as much on 4 rows


@kernel
def _water_column_1(eta: FloatArray, nu: FloatArray, z_min: float, z_max: float) -> bool:
    """Put one vehicle back inside ``[z_min, z_max]`` (inelastic); True if it was below ``z_max``.

    With ``z' = -u sin(theta) + w cos(theta)`` a vehicle pushed through a boundary loses the crossing
    part of its velocity: ``w`` is set so that ``z' = 0``.
    """
    above = eta[2] < z_min
    below = eta[2] > z_max
    if above or below:
        sth, cth = np.sin(eta[3]), np.cos(eta[3])
        zdot = -nu[0] * sth + nu[2] * cth
        if (above and zdot < 0.0) or (below and zdot > 0.0):
            nu[2] = nu[0] * sth / cth
        eta[2] = z_min if above else z_max
    return below


@kernel
def _integrate(c: ModelCoefficients, eta: FloatArray, nu: FloatArray, tau: FloatArray,
               current_ned: FloatArray, dt: float, substeps: int, z_min: float, z_max: float,
               record: bool, eta_seq: FloatArray, nu_seq: FloatArray, nu_dot_seq: FloatArray,
               contact: NDArray[np.bool_]) -> None:
    """RK4 over ``substeps`` steps of ``dt`` s, in place on ``eta``, ``nu`` (N, 5); see :func:`integrate`."""
    k1e, k1n, k2e, k2n = np.empty(5), np.empty(5), np.empty(5), np.empty(5)
    k3e, k3n, k4e, k4n = np.empty(5), np.empty(5), np.empty(5), np.empty(5)
    ye, yn = np.empty(5), np.empty(5)
    h, s = 0.5 * dt, dt / 6.0
    for i in range(eta.shape[0]):
        e, v, t, cur = eta[i], nu[i], tau[i], current_ned[i]
        for step in range(substeps):
            derivative_1(c, e, v, t, cur, k1e, k1n)
            for j in range(5):
                ye[j], yn[j] = e[j] + h * k1e[j], v[j] + h * k1n[j]
            derivative_1(c, ye, yn, t, cur, k2e, k2n)
            for j in range(5):
                ye[j], yn[j] = e[j] + h * k2e[j], v[j] + h * k2n[j]
            derivative_1(c, ye, yn, t, cur, k3e, k3n)
            for j in range(5):
                ye[j], yn[j] = e[j] + dt * k3e[j], v[j] + dt * k3n[j]
            derivative_1(c, ye, yn, t, cur, k4e, k4n)
            for j in range(5):
                e[j] += s * (k1e[j] + 2.0 * (k2e[j] + k3e[j]) + k4e[j])
                v[j] += s * (k1n[j] + 2.0 * (k2n[j] + k3n[j]) + k4n[j])
            e[4] = (e[4] + np.pi) % (2.0 * np.pi) - np.pi  # yaw in [-pi, pi)
            if _water_column_1(e, v, z_min, z_max):
                contact[i] = True
            if record:
                eta_seq[step, i] = e
                nu_seq[step, i] = v
                derivative_1(c, e, v, t, cur, ye, nu_dot_seq[step, i])


def integrate(
    p: VehicleParams,
    state: PlantState,
    tau: FloatArray,
    current_ned: FloatArray,
    dt: float,
    substeps: int = 1,
    *,
    water_column: tuple[float, float] | None = None,
    record: Substeps | None = None,
) -> BoolArray:
    """Advance ``state`` in place by ``substeps`` RK4 steps of ``dt`` s with thrust ``tau`` held.

    Parameters
    ----------
    p : VehicleParams
        The plant's (true) parameters.
    state : PlantState
        N vehicles; updated in place.
    tau : (N, 5) array
        Body forces and moments, N and N m, already saturated.
    current_ned : (3,) or (N, 3) array
        Constant NED current, m/s.
    dt : float
        Physics step, s.
    substeps : int
        Number of steps.
    water_column : (seafloor_depth, hull_radius), optional
        m; without it the state is unbounded.
    record : Substeps, optional
        Filled with the state and its acceleration after every step.

    Returns
    -------
    (N,) bool array
        Vehicles that touched the seafloor during the period.
    """
    n = state.eta.shape[0]
    z_min, z_max = (-math.inf, math.inf) if water_column is None else (0.0, water_column[0] - water_column[1])
    cur = np.asarray(current_ned, dtype=np.float64)
    if cur.shape != (n, 3):
        cur = np.broadcast_to(cur, (n, 3))
    contact = np.zeros(n, dtype=bool)
    seq = record or _NO_RECORD
    _integrate(p.coefficients, state.eta, state.nu, np.ascontiguousarray(tau, dtype=np.float64),
               np.ascontiguousarray(cur, dtype=np.float64),
               dt, substeps, z_min, z_max, record is not None, seq.eta, seq.nu, seq.nu_dot, contact)
    return contact


_NO_RECORD = Substeps.allocate(0, 0)


def rk4_step(p: VehicleParams, state: PlantState, tau: FloatArray, current_ned: FloatArray,
             dt: float) -> None:
    """One unbounded RK4 step of ``dt`` s, in place: :func:`integrate` with one step, no water column."""
    integrate(p, state, tau, current_ned, dt)


def apply_water_column(state: PlantState, seafloor_depth: float, hull_radius: float) -> BoolArray:
    """Keep vehicles between the surface and the seafloor; return a (N,) bool mask of seafloor contacts.

    A vehicle pushed through a boundary is put back on it and loses the velocity component that
    crosses it (an inelastic contact): with ``z' = -u sin(theta) + w cos(theta)`` we set ``w`` so
    that ``z' = 0``.
    """
    floor = seafloor_depth - hull_radius
    return np.array([_water_column_1(state.eta[i], state.nu[i], 0.0, floor)
                     for i in range(state.eta.shape[0])], dtype=bool)
