"""The simulation engine: plant, world, sensors and sonar advanced one control tick at a time.

No I/O here. The Zenoh server (:mod:`sim.server`) and the in-process lab runner both drive this
class, so a run through the process stack and a run in the lab share one physics.

Timing: tick ``k`` ends at ``t_k = k / control_rate``. :meth:`SimEngine.tick` applies the commands
answering tick ``k`` over ``(t_k, t_k+1]`` in ``physics_rate / control_rate`` RK4 substeps, sampling
the navigation sensors at every substep (each fires on its own rate grid) and the sonar at its rate,
and returns what each vehicle sensed during the tick.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from common.auv_model import FloatArray, VehicleParams
from common.scenario import Scenario
from common.wire import Sample, SensorBundle, Truth, empty_samples
from sim.dynamics import PlantState, Substeps, integrate, saturate
from sim.sensors import NavigationSensors, SensorRows
from sim.sonar import measured_ranges, true_ranges
from sim.world import CollisionMonitor, Contact, Obstacles, build_obstacles

log = logging.getLogger("shoal.sim")

_NO_SAMPLES = SensorRows(imu=empty_samples(Sample.IMU), dvl=empty_samples(Sample.DVL),
                         depth=empty_samples(Sample.DEPTH), ahrs=empty_samples(Sample.AHRS),
                         gps=empty_samples(Sample.GPS), usbl=empty_samples(Sample.USBL))

#: Seed-sequence stream ids: keep each random source independent of the others.
_SONAR_STREAM = 7


@dataclass(frozen=True)
class TickResult:
    bundles: list[SensorBundle]  # one per vehicle, 1-based ids
    truth: Truth
    contacts: list[Contact]


class SimEngine:
    """Ground truth of a whole scenario, stepped by control ticks."""

    def __init__(self, scenario: Scenario, params: VehicleParams | None = None,
                 seed: int | None = None, *, navigation_sensors: bool = True) -> None:
        """``navigation_sensors=False`` leaves the IMU, DVL, depth, AHRS, GPS and USBL out (their
        records stay empty; the sonar still runs): for lab runs whose vehicles navigate on truth."""
        self.scenario = scenario
        self.params = params or VehicleParams.from_toml()
        self.seed = scenario.sim.seed if seed is None else seed
        self.n = scenario.n_vehicles
        starts = np.array([v.start for v in scenario.vehicles], dtype=float)
        headings = np.array([v.heading for v in scenario.vehicles], dtype=float)
        self.state = PlantState.at_rest(starts, headings)
        keep_out = np.concatenate([starts, np.array(scenario.mission.waypoints)])
        self.obstacles: Obstacles = build_obstacles(scenario.world, keep_out)
        wanted = scenario.world.random_obstacles
        drawn = self.obstacles.count - len(scenario.world.obstacles)
        if wanted is not None and drawn < wanted.count:
            log.warning("world.random_obstacles: only %d of the %d obstacles fit in the region (with their "
                        "clearance, and away from the starts and waypoints)", drawn, wanted.count)
        self.current = np.asarray(scenario.world.current, dtype=float)
        self._current_rows = np.ascontiguousarray(np.broadcast_to(self.current, (self.n, 3)))
        self.tau_max = np.asarray(self.params.tau_max)
        self.substeps = round(scenario.sim.physics_rate / scenario.sim.control_rate)
        self.dt = 1.0 / scenario.sim.physics_rate
        self.step = 0
        self.t = 0.0
        self.tau = np.zeros((self.n, 5))
        self.sensors = (NavigationSensors(scenario.sensors, scenario.world, self.n, self.seed)
                        if navigation_sensors else None)
        self._record = Substeps.allocate(self.substeps, self.n)  # the substeps, for the sensors
        self._substep_index = np.arange(1, self.substeps + 1, dtype=np.float64)
        self.sonar_cfg = scenario.sensors.sonar
        self._sonar_dirs = self.sonar_cfg.directions()
        self._sonar_rng = np.random.default_rng(np.random.SeedSequence([self.seed, _SONAR_STREAM]))
        self._sonar_due = 0  # index on the sonar's own time grid
        self.collisions = CollisionMonitor(self.obstacles, self.n, self.params.hull_radius)
        self._floor = np.zeros(self.n, dtype=bool)
        self._pending = self._collect(self.collisions.update(0.0, self.state.eta[:, :3], self._floor))

    @property
    def spheres(self) -> FloatArray:
        return self.obstacles.spheres

    @property
    def cylinders(self) -> FloatArray:
        return self.obstacles.cylinders

    def initial(self) -> TickResult:
        """What the vehicles sensed at ``t = 0``, before the first command."""
        return self._pending

    def resume(self, step: int, eta: FloatArray, nu: FloatArray) -> TickResult:
        """Carry on from a logged state: the plant at ``eta``, ``nu`` (N, 5) at tick ``step``.

        A restarted simulator continues the run its truth log holds instead of starting it again.
        The sensors keep their seeded biases; their noise streams start afresh, and each fires once
        at its next grid time (no burst of the samples missed while no simulator ran). Returns what
        the vehicles sense at the resumed tick.
        """
        self.state = PlantState(np.array(eta, dtype=float), np.array(nu, dtype=float))
        self.step = int(step)
        self.t = self.step * self.substeps * self.dt
        self._sonar_due = int(np.floor(self.t * self.sonar_cfg.rate + 1e-9))
        self.collisions = CollisionMonitor(self.obstacles, self.n, self.params.hull_radius)
        self._pending = self._collect(self.collisions.update(self.t, self.state.eta[:, :3], self._floor))
        return self._pending

    def scan(self) -> NDArray[np.float32]:
        """One sonar fan for every vehicle (N, layers, beams), m, NaN = no return."""
        eta = self.state.eta
        rng = true_ranges(eta[:, :3], eta[:, 3], eta[:, 4], self._sonar_dirs, self.spheres,
                          self.cylinders, self.scenario.world.seafloor_depth, self.sonar_cfg.max_range)
        return measured_ranges(rng, self.sonar_cfg.range_noise, self.sonar_cfg.miss_probability,
                               self._sonar_rng, max_range=self.sonar_cfg.max_range)

    def tick(self, tau: FloatArray) -> TickResult:
        """Apply ``tau`` (N, 5) over one control period and return what happened during it."""
        self.tau = saturate(np.asarray(tau, dtype=float), self.tau_max)
        world = self.scenario.world
        floor = integrate(self.params, self.state, self.tau, self._current_rows, self.dt, self.substeps,
                          water_column=(world.seafloor_depth, self.params.hull_radius),
                          record=None if self.sensors is None else self._record)
        if self.sensors is not None:
            # Integer step counts keep sample times exact on long runs. The IMU reads the acceleration
            # of the state it is sampled in: after the step and after any surface or seafloor contact.
            times: FloatArray = (self.step * self.substeps + self._substep_index) * self.dt
            self.sensors.sample_steps(times, self._record.eta, self._record.nu, self._record.nu_dot)
        self.step += 1
        self.t = self.step * self.substeps * self.dt
        contacts = self.collisions.update(self.t, self.state.eta[:, :3], floor)
        return self._collect(contacts)

    def _collect(self, contacts: list[Contact]) -> TickResult:
        samples = self.sensors.drain() if self.sensors is not None else [_NO_SAMPLES] * self.n
        sonar = None
        sonar_t = None
        if self.t + 1e-9 >= self._sonar_due / self.sonar_cfg.rate:
            sonar = self.scan()
            sonar_t = self.t
            self._sonar_due = int(np.floor(self.t * self.sonar_cfg.rate + 1e-9)) + 1
        bundles = [
            SensorBundle(
                vehicle=i + 1, step=self.step, t=self.t,
                sonar_t=sonar_t, sonar=None if sonar is None else sonar[i],
                **samples[i],
            )
            for i in range(self.n)
        ]
        truth = Truth(self.step, self.t, self.state.eta.copy(), self.state.nu.copy(), self.tau.copy())
        return TickResult(bundles, truth, contacts)


def warm_up(scenario: Scenario, params: VehicleParams | None = None) -> None:
    """Tick a throwaway engine of ``scenario`` twice, so that numba compiles the simulator's kernels
    (or loads them from its cache) before a process joins a run: a first compile takes seconds,
    longer than the lockstep waits for anyone."""
    engine = SimEngine(scenario, params)
    for _ in range(2):
        engine.tick(np.zeros((engine.n, 5)))
