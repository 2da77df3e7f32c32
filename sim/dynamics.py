"""The plant: fixed-step RK4 integration of eq. (1) for every vehicle at once.

One call to :func:`rk4_step` advances all N vehicles by ``dt``; the thrust ``tau`` is held constant
over the step (zero-order hold, as a digital controller delivers it) after actuator saturation. The
water column bounds the state: a vehicle cannot rise above the surface (``z >= 0``) or sink through
the seafloor (``z <= seafloor - hull radius``); touching the seafloor is reported as a contact.

RK4 has a global error of order ``dt^4``; ``tests/test_dynamics.py`` checks that rate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from common.auv_model import FloatArray, VehicleParams, state_derivative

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


def saturate(tau: FloatArray, tau_max: FloatArray) -> FloatArray:
    """Clip each DOF of ``tau`` (N, 5) to ``[-tau_max, tau_max]`` (5,)."""
    return np.clip(tau, -tau_max, tau_max)


def rk4_step(
    p: VehicleParams,
    state: PlantState,
    tau: FloatArray,
    current_ned: FloatArray,
    dt: float,
) -> None:
    """Advance ``state`` in place by ``dt`` seconds with thrust ``tau`` (already saturated)."""
    eta, nu = state.eta, state.nu
    k1e, k1n = state_derivative(p, eta, nu, tau, current_ned)
    h = 0.5 * dt
    k2e, k2n = state_derivative(p, eta + h * k1e, nu + h * k1n, tau, current_ned)
    k3e, k3n = state_derivative(p, eta + h * k2e, nu + h * k2n, tau, current_ned)
    k4e, k4n = state_derivative(p, eta + dt * k3e, nu + dt * k3n, tau, current_ned)
    s = dt / 6.0
    state.eta = eta + s * (k1e + 2.0 * (k2e + k3e) + k4e)
    state.nu = nu + s * (k1n + 2.0 * (k2n + k3n) + k4n)
    state.eta[:, 4] = (state.eta[:, 4] + np.pi) % (2.0 * np.pi) - np.pi  # yaw in [-pi, pi)


def apply_water_column(state: PlantState, seafloor_depth: float, hull_radius: float) -> BoolArray:
    """Keep vehicles between the surface and the seafloor; return a (N,) bool mask of seafloor contacts.

    A vehicle pushed through a boundary is put back on it and loses the velocity component that
    crosses it (an inelastic contact): with ``z' = -u sin(theta) + w cos(theta)`` we set ``w`` so
    that ``z' = 0``.
    """
    eta, nu = state.eta, state.nu
    z = eta[:, 2]
    floor = seafloor_depth - hull_radius
    above = z < 0.0
    below = z > floor
    if above.any() or below.any():
        sth, cth = np.sin(eta[:, 3]), np.cos(eta[:, 3])
        zdot = -nu[:, 0] * sth + nu[:, 2] * cth
        stop = (above & (zdot < 0)) | (below & (zdot > 0))
        nu[stop, 2] = nu[stop, 0] * sth[stop] / cth[stop]
        eta[above, 2] = 0.0
        eta[below, 2] = floor
    return below
