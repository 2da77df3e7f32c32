"""A simulated battery, drained by the power the thrusters deliver plus a constant hotel load.

The vehicle knows the thrust it commands and its estimated velocity; the mechanical power of the
actuators is ``tau . nu`` (force times velocity through each degree of freedom, W), and the
battery delivers it through a propulsive efficiency ``eta_p``::

    P = sum_i |tau_i nu_i| / eta_p + P_hotel,        E' = -P

The REMUS 100 carries about 1 kWh of lithium-ion cells (Prestero 2001, sec. 2.1) at about 30 V;
the terminal voltage is taken linear in the state of charge between ``V_EMPTY`` and ``V_FULL``.
"""

from __future__ import annotations

from dataclasses import dataclass

from common.auv_model import FloatArray

PROPULSIVE_EFFICIENCY = 0.4  # eta_p: shaft-to-thrust efficiency of a small AUV propeller, -
V_FULL = 33.6  # V, 8 lithium-ion cells in series at 4.2 V
V_EMPTY = 25.6  # V, at 3.2 V a cell


@dataclass
class Battery:
    """State of charge of one vehicle's battery (``capacity_wh`` in Wh, ``hotel_w`` in W)."""

    capacity_wh: float
    hotel_w: float
    energy_wh: float = -1.0  # -1: full
    power_w: float = 0.0  # last drain, W

    def __post_init__(self) -> None:
        if self.energy_wh < 0.0:
            self.energy_wh = self.capacity_wh

    @property
    def remaining(self) -> float:
        """State of charge, 0..1."""
        return max(0.0, min(1.0, self.energy_wh / self.capacity_wh)) if self.capacity_wh > 0 else 0.0

    @property
    def voltage(self) -> float:
        """Terminal voltage, V."""
        return V_EMPTY + (V_FULL - V_EMPTY) * self.remaining

    @property
    def current(self) -> float:
        """Current drawn, A."""
        return self.power_w / self.voltage

    def drain(self, tau: FloatArray, nu: FloatArray, dt: float) -> None:
        """Spend ``dt`` s at thrust ``tau`` (5,) [X, Y, Z, M, N] N / N m and velocity ``nu`` (5,)
        [u, v, w, q, r] m/s / rad/s."""
        mechanical = float(sum(abs(float(t) * float(v)) for t, v in zip(tau, nu, strict=True)))
        self.power_w = mechanical / PROPULSIVE_EFFICIENCY + self.hotel_w
        self.energy_wh = max(0.0, self.energy_wh - self.power_w * dt / 3600.0)
