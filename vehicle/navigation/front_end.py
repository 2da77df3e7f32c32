"""A vehicle's navigation and perception front end: the estimator, the sonar obstacle memory and map.

Both the vehicle process (:mod:`vehicle.process.node`) and the lab runner feed each sensor bundle through
:meth:`VehicleNav.update`; the lab may pass the true state instead of estimating ("ideal
navigation"), a vehicle process never can.

A vehicle that starts a run starts its estimator at its planned launch point. One that joins a run
under way -- restarted after a crash, or after the simulator came back -- cannot know where the
plant has taken it: :meth:`VehicleNav.from_sensors` waits for the first absolute position fix in its
own samples (USBL, or GPS at the surface) and starts the estimator there, with the fix's own sigma.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymap3d

from common.auv_model import FloatArray
from common.scenario import ControllerKind, Scenario
from common.wire import SensorBundle
from vehicle.navigation.estimator import NavigationEstimator, to_eta_nu
from vehicle.navigation.perception import ObstacleMemory
from vehicle.navigation.sonar_map import SonarMap

#: m, 1-sigma of a vehicle's planned launch point, where its estimator starts a run
LAUNCH_POSITION_STD = 1.0


@dataclass(frozen=True)
class NavOutput:
    eta: FloatArray  # (5,) [n, e, d, theta, psi], m and rad
    nu: FloatArray  # (5,) [u, v, w, q, r], body m/s and rad/s
    velocity_ned: FloatArray  # (3,) m/s
    reference_points: FloatArray  # (K, 3) obstacle reference points within the influence radius, NED m


class VehicleNav:
    """Estimator plus obstacle memory of one vehicle.

    By default the estimator starts at the vehicle's planned launch point; see :meth:`from_sensors`
    for a vehicle that joins a run under way.
    """

    def __init__(self, scenario: Scenario, row: int, *, ideal: bool = False) -> None:
        start = scenario.vehicles[row]
        self._scenario = scenario
        self.estimator = None if ideal else NavigationEstimator(
            scenario.sensors, scenario.world.origin_lat, scenario.world.origin_lon,
            np.asarray(start.start, dtype=float), start.heading, initial_position_std=LAUNCH_POSITION_STD)
        self._ideal = ideal
        self.memory = ObstacleMemory(scenario.sensors.sonar)
        # What the vehicle has seen for good (the memory forgets after memory_s): the route planner's map,
        # kept only where a route planner reads it (it costs as much as the rest of a lab tick).
        self.map = SonarMap()
        self._mapping = scenario.controller.kind is ControllerKind.PLANNED
        self.radius = scenario.controller.influence_radius

    @classmethod
    def from_sensors(cls, scenario: Scenario, row: int) -> VehicleNav:
        """A front end whose estimator starts at the first position fix of the bundles it is fed."""
        nav = cls(scenario, row)
        nav.estimator = None
        return nav

    @property
    def has_fix(self) -> bool:
        """Whether the estimator runs (false until the first fix of a :meth:`from_sensors` front end)."""
        return self._ideal or self.estimator is not None

    def seek_fix(self, bundle: SensorBundle) -> bool:
        """Start the estimator at ``bundle``'s latest position fix if it has none yet; whether it runs."""
        if not self.has_fix:
            self.estimator = self._estimator_at_fix(bundle)
        return self.has_fix

    def update(self, bundle: SensorBundle,
               truth: tuple[FloatArray, FloatArray, FloatArray] | None = None) -> NavOutput:
        """Ingest one bundle. ``truth = (eta, nu, velocity_ned)`` (5,), (5,), (3,) is used instead of
        the estimate in ideal mode only. A :meth:`from_sensors` front end needs :meth:`seek_fix` first."""
        if self._ideal:
            if truth is None:
                raise ValueError("ideal navigation needs the true state")
            eta, nu, vel = truth
        else:
            if self.estimator is None:
                raise ValueError("no position fix yet: call seek_fix until it returns True")
            self.estimator.ingest(bundle)
            est = self.estimator.state
            eta, nu = to_eta_nu(est)
            vel = est.velocity_ned
        if bundle.sonar is not None and bundle.sonar_t is not None:
            self.memory.add_scan(bundle.sonar_t, bundle.sonar.astype(np.float64), eta[:3], eta[3], eta[4])
            if self._mapping:
                self.map.add_scan(bundle.sonar, self.memory.directions, eta[:3], eta[3], eta[4],
                                  self.memory.vertical_band)
        return NavOutput(eta, nu, vel, self.memory.reference_points(bundle.t, eta[:3], self.radius))

    def _estimator_at_fix(self, bundle: SensorBundle) -> NavigationEstimator | None:
        """An estimator started at the bundle's latest position fix, or None if it holds none.

        Down comes from the depth sensor when it reported (finer than a USBL fix), the heading from
        the AHRS; the horizontal sigma is the fix's own.
        """
        sc = self._scenario
        w = sc.world
        fixes = [(row[0], row[1:4], row[4]) for row in bundle.usbl if np.all(np.isfinite(row))]
        for row in bundle.gps:
            if np.all(np.isfinite(row)):
                n, e, _ = pymap3d.geodetic2ned(row[1], row[2], 0.0, w.origin_lat, w.origin_lon, 0.0)
                fixes.append((row[0], np.array([n, e, 0.0]), row[3]))
        if not fixes:
            return None
        _, position, sigma = max(fixes, key=lambda f: f[0])
        position = np.array(position, dtype=float)
        depth = [row for row in bundle.depth if np.all(np.isfinite(row))]
        if depth:
            position[2] = depth[-1][1]
        ahrs = [row for row in bundle.ahrs if np.all(np.isfinite(row))]
        yaw = float(ahrs[-1][2]) if ahrs else 0.0
        return NavigationEstimator(sc.sensors, w.origin_lat, w.origin_lon, position, yaw,
                                   initial_position_std=max(float(sigma), 0.1))
