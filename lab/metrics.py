"""Run metrics from ground truth, shared by the lab runner and the process stack (``summary.json``).

Everything here is computed from the truth arrays of :func:`sim.truthlog.read_truth` (or the lab's
in-memory equivalent) and the world of the run: the evaluation sees what the vehicles do not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.auv_model import FloatArray
from common.scenario import Scenario
from sim.world import Obstacles, obstacle_clearance
from vehicle.guidance.autopilot import route_slots

#: A vehicle slower than this, away from its target, for ``STUCK_TIME_S``, is stuck in a local minimum.
STUCK_SPEED = 0.1  # m/s
STUCK_TIME_S = 20.0


@dataclass(frozen=True)
class TimeSeries:
    """Per-tick metric series (T,) derived from truth."""

    t: FloatArray
    formation_error: FloatArray  # m
    min_separation: FloatArray  # m, centre to centre
    min_clearance: FloatArray  # m, hull surface to obstacle surface


def final_slots(scenario: Scenario) -> FloatArray:
    """Each vehicle's target at the last waypoint (N, 3): the formation centre plus its slot."""
    slots, waypoints = route_slots(scenario)
    return waypoints[-1] + slots[-1]


def formation_errors(scenario: Scenario, positions: FloatArray) -> FloatArray:
    """RMS deviation (T,) m of the relative positions (T, N, 3) from the final leg's shape."""
    slots = final_slots(scenario) - scenario.mission.waypoints[-1]
    dev = positions - slots
    dev = dev - dev.mean(axis=1, keepdims=True)
    return np.sqrt(np.mean(np.sum(dev * dev, axis=-1), axis=-1))


def time_series(scenario: Scenario, obstacles: Obstacles, hull_radius: float, t: FloatArray,
                eta: FloatArray) -> TimeSeries:
    pos = eta[:, :, :3]
    n = pos.shape[1]
    if n > 1:
        d = np.linalg.norm(pos[:, :, None, :] - pos[:, None, :, :], axis=-1)
        iu = np.triu_indices(n, 1)
        min_sep = d[:, iu[0], iu[1]].min(axis=1)
    else:
        min_sep = np.full(t.shape, np.inf)
    if obstacles.count:
        clear = obstacle_clearance(obstacles, pos.reshape(-1, 3)).reshape(t.shape[0], -1)
        min_clear = clear.min(axis=1) - hull_radius
    else:
        min_clear = np.full(t.shape, np.inf)
    return TimeSeries(t, formation_errors(scenario, pos), min_sep, min_clear)


def arrival(scenario: Scenario, t: FloatArray, eta: FloatArray) -> tuple[list[bool], float | None]:
    """Whether each vehicle ended within the acceptance radius of its slot, and when all first were."""
    dist = np.linalg.norm(eta[:, :, :3] - final_slots(scenario), axis=-1)  # (T, N)
    inside = dist < scenario.mission.acceptance_radius
    all_in = np.nonzero(inside.all(axis=1))[0]
    return inside[-1].tolist(), (float(t[all_in[0]]) if all_in.size else None)


def stuck(scenario: Scenario, t: FloatArray, eta: FloatArray, nu: FloatArray) -> list[bool]:
    """Vehicles that sat still (< STUCK_SPEED) away from their slot for STUCK_TIME_S at a stretch."""
    speed = np.linalg.norm(nu[:, :, :3], axis=-1)
    far = (np.linalg.norm(eta[:, :, :3] - final_slots(scenario), axis=-1)
           > 2 * scenario.mission.acceptance_radius)
    slow = (speed < STUCK_SPEED) & far & (t[:, None] > STUCK_TIME_S)  # not the start from rest
    dt = float(np.median(np.diff(t))) if t.shape[0] > 1 else 0.0
    out = []
    for col in slow.T:
        run = longest = 0
        for s in col:
            run = run + 1 if s else 0
            longest = max(longest, run)
        out.append(longest * dt >= STUCK_TIME_S)
    return out


def summarize(scenario: Scenario, obstacles: Obstacles, hull_radius: float, t: FloatArray, eta: FloatArray,
              nu: FloatArray, collisions: int, wall_time_s: float,
              nav_error_rms_m: float | None) -> dict[str, object]:
    """The ``summary.json`` of a run (keys documented in the README)."""
    ts = time_series(scenario, obstacles, hull_radius, t, eta)
    arrived, t_all = arrival(scenario, t, eta)
    sim_time = float(t[-1]) if t.size else 0.0
    return {
        "success": bool(all(arrived) and collisions == 0),
        "collisions": int(collisions),
        "min_separation_m": _finite(ts.min_separation.min()) if t.size else None,
        "min_obstacle_clearance_m": _finite(ts.min_clearance.min()) if t.size else None,
        "final_formation_error_m": float(ts.formation_error[-1]) if t.size else None,
        "arrived": arrived,
        "stuck": stuck(scenario, t, eta, nu),
        "time_to_target_s": t_all,
        "sim_time_s": sim_time,
        "wall_time_s": wall_time_s,
        "real_time_factor": sim_time / wall_time_s if wall_time_s > 0 else None,
        "nav_error_rms_m": nav_error_rms_m,
    }


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def nav_error_rms(truth_t: FloatArray, truth_pos: FloatArray, navs: dict[int, FloatArray],
                  control_rate: float) -> float | None:
    """RMS 3-D distance (m) between every vehicle's estimate and truth at the same ticks.

    Parameters
    ----------
    truth_t : (T,) truth times, s
    truth_pos : (T, N, 3) truth positions, NED m
    navs : vehicle id -> (K, 4) rows of :func:`read_nav`
    control_rate : Hz, to turn times into tick indices (exact integers, unlike float times)
    """
    steps = np.rint(truth_t * control_rate).astype(np.int64)
    errors = []
    for vid, rows in navs.items():
        if not 1 <= vid <= truth_pos.shape[1] or not rows.size:
            continue
        i = np.searchsorted(steps, np.rint(rows[:, 0] * control_rate).astype(np.int64))
        ok = (i < steps.shape[0]) & (steps[np.minimum(i, steps.shape[0] - 1)] ==
                                     np.rint(rows[:, 0] * control_rate))
        errors.append(rows[ok, 1:4] - truth_pos[i[ok], vid - 1])
    return rms_distance(errors)


def rms_distance(errors: list[FloatArray]) -> float | None:
    """RMS length (m) of 3-D error vectors, one (K_j, 3) array per vehicle, summed vehicle by vehicle:
    the one summation order of the lab runner and of the process stack's evaluation, so that the two
    agree to the last bit. None if there is no vector."""
    total, count = 0.0, 0
    for e in errors:
        d = np.ascontiguousarray(e)
        total += float(np.sum(d * d))
        count += d.shape[0]
    return float(np.sqrt(total / count)) if count else None
