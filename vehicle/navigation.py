"""A vehicle's navigation and perception front end: the estimator and the sonar obstacle memory.

Both the vehicle process (:mod:`vehicle.node`) and the lab runner feed each sensor bundle through
:meth:`VehicleNav.update`; the lab may pass the true state instead of estimating ("ideal
navigation"), a vehicle process never can.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.auv_model import FloatArray
from common.scenario import Scenario
from common.wire import SensorBundle
from vehicle.estimator import NavigationEstimator, to_eta_nu
from vehicle.perception import ObstacleMemory


@dataclass(frozen=True)
class NavOutput:
    eta: FloatArray  # (5,) [n, e, d, theta, psi], m and rad
    nu: FloatArray  # (5,) [u, v, w, q, r], body m/s and rad/s
    velocity_ned: FloatArray  # (3,) m/s
    reference_points: FloatArray  # (K, 3) obstacle reference points within the influence radius, NED m


class VehicleNav:
    """Estimator (started at the vehicle's planned launch point) plus obstacle memory of one vehicle."""

    def __init__(self, scenario: Scenario, row: int, *, ideal: bool = False) -> None:
        start = scenario.vehicles[row]
        self.estimator = None if ideal else NavigationEstimator(
            scenario.sensors, scenario.world.origin_lat, scenario.world.origin_lon,
            np.asarray(start.start, dtype=float), start.heading)
        self.memory = ObstacleMemory(scenario.sensors.sonar)
        self.radius = scenario.controller.influence_radius

    def update(self, bundle: SensorBundle,
               truth: tuple[FloatArray, FloatArray, FloatArray] | None = None) -> NavOutput:
        """Ingest one bundle. ``truth = (eta, nu, velocity_ned)`` (5,), (5,), (3,) is used instead of
        the estimate in ideal mode only."""
        if self.estimator is None:
            if truth is None:
                raise ValueError("ideal navigation needs the true state")
            eta, nu, vel = truth
        else:
            self.estimator.ingest(bundle)
            est = self.estimator.state
            eta, nu = to_eta_nu(est)
            vel = est.velocity_ned
        if bundle.sonar is not None and bundle.sonar_t is not None:
            self.memory.add_scan(bundle.sonar_t, bundle.sonar.astype(np.float64), eta[:3], eta[3], eta[4])
        return NavOutput(eta, nu, vel, self.memory.reference_points(bundle.t, eta[:3], self.radius))
