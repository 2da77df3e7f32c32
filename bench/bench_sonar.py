"""Sonar ray-casting cost: one vehicle's full fan (default ``Sonar()``) against 200 obstacles, and the
control loop's case.

* ``sonar_ms_per_scan_200_obstacles``: a realistic field, 100 spheres and 100 cylinders uniformly over
  600 m x 600 m around the vehicle, so culling leaves a handful.
* ``sonar_ms_per_scan_200_obstacles_all_in_range``: the worst case, all 200 inside the fan within
  range, so culling keeps them all.
* ``..._no_cull`` variants of both: the same scans with culling disabled, for reference.
* ``sonar_ms_per_scan_paper_4_vehicles``: one :func:`sim.sonar.true_ranges` call for the paper
  scenario's 4 vehicles at their starts among its 8 obstacles (what ``SimEngine.scan`` casts).

Each figure is the median over batches of the mean time per call, ms (``time.perf_counter``).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from functools import partial

import numpy as np

from common.auv_model import FloatArray
from common.scenario import Sonar, load_scenario
from sim.engine import SimEngine
from sim.sonar import true_ranges

_N_OBSTACLES = 200
_SEAFLOOR = 60.0
_POSITION = np.array([[0.0, 0.0, 30.0]])  # mid water column
_THETA = np.array([0.05])  # rad, slightly nose up: a generic, not axis-aligned attitude
_PSI = np.array([0.3])  # rad


def _field(rng: np.random.Generator, all_in_range: bool, max_range: float,
           half_fov: float) -> tuple[FloatArray, FloatArray]:
    """(spheres (100, 4), cylinders (100, 3)) NED m, seeded."""
    m = _N_OBSTACLES // 2
    if all_in_range:
        # Polar in the fan's horizontal sector, within range, depths within the vertical fan's reach.
        dist = rng.uniform(10.0, 0.9 * max_range, 2 * m)
        bearing = _PSI[0] + rng.uniform(-half_fov, half_fov, 2 * m)
        north, east = dist * np.cos(bearing), dist * np.sin(bearing)
    else:
        north, east = rng.uniform(-300.0, 300.0, (2, 2 * m))
    down = rng.uniform(20.0, 40.0, m)
    radius = rng.uniform(1.0, 5.0, 2 * m)
    spheres = np.column_stack([north[:m], east[:m], down, radius[:m]])
    cylinders = np.column_stack([north[m:], east[m:], radius[m:]])
    return spheres, cylinders


def _ms_per_call(fn: Callable[[], object], batches: int = 7, min_batch_s: float = 0.05) -> float:
    """Median over ``batches`` of the mean wall time per call, ms; each batch runs >= min_batch_s."""
    fn()  # warm-up
    t0 = time.perf_counter()
    fn()
    reps = max(1, int(min_batch_s / max(time.perf_counter() - t0, 1e-7)))
    per_call = []
    for _ in range(batches):
        t0 = time.perf_counter()
        for _ in range(reps):
            fn()
        per_call.append((time.perf_counter() - t0) / reps)
    return 1e3 * statistics.median(per_call)


def bench_sonar() -> dict[str, float]:
    """Timings of :func:`sim.sonar.true_ranges`, ms per call (one vehicle, or the paper's four)."""
    sonar = Sonar()
    dirs = sonar.directions()
    out: dict[str, float] = {}
    for name, all_in_range in (("", False), ("_all_in_range", True)):
        spheres, cylinders = _field(np.random.default_rng(2024), all_in_range, sonar.max_range,
                                    0.5 * sonar.fov_horizontal)
        for suffix, cull in (("", True), ("_no_cull", False)):
            scan = partial(true_ranges, _POSITION, _THETA, _PSI, dirs, spheres, cylinders, _SEAFLOOR,
                           sonar.max_range, cull=cull)
            out[f"sonar_ms_per_scan_200_obstacles{name}{suffix}"] = _ms_per_call(scan)
    engine = SimEngine(load_scenario("paper"), navigation_sensors=False)
    eta = engine.state.eta
    paper = partial(true_ranges, eta[:, :3], eta[:, 3], eta[:, 4], engine.sonar_cfg.directions(),
                    engine.spheres, engine.cylinders, engine.scenario.world.seafloor_depth,
                    engine.sonar_cfg.max_range)
    out["sonar_ms_per_scan_paper_4_vehicles"] = _ms_per_call(paper)
    return out


if __name__ == "__main__":
    print(bench_sonar())
