"""The fleet autopilot: one instance flying every row (the lab) is N vehicle processes' autopilots
(one row each), tick for tick -- each row sees the others only through the fleet view."""

from __future__ import annotations

import numpy as np

from common.auv_model import VehicleParams, kinematics
from common.scenario import load_scenario
from sim.dynamics import PlantState, integrate, saturate
from vehicle.autopilot import FleetView, FormationAutopilot

P = VehicleParams.from_toml()


def _obstacle_points(rng: np.random.Generator, pos: np.ndarray) -> list[np.ndarray]:
    """A few reference points near each vehicle, some within the influence radius, some not."""
    return [p + rng.uniform(-30.0, 30.0, (rng.integers(0, 6), 3)) * [1.0, 1.0, 0.0] for p in pos]


def test_fleet_autopilot_equals_one_autopilot_per_vehicle() -> None:
    scenario = load_scenario("paper")
    n = scenario.n_vehicles
    fleet_pilot = FormationAutopilot(scenario, np.arange(n), P)
    single = [FormationAutopilot(scenario, np.array([i]), P) for i in range(n)]
    starts = np.array([v.start for v in scenario.vehicles], dtype=float)
    state = PlantState.at_rest(starts, np.zeros(n))
    rng = np.random.default_rng(11)
    # Neighbour messages as the vehicles would receive them: last tick's, some lost.
    msg_pos, msg_vel = starts.copy(), np.zeros((n, 3))
    msg_off, msg_wp = fleet_pilot.slots[0].copy(), np.zeros(n, dtype=int)
    known = np.zeros(n, dtype=bool)
    saw_obstacle = False
    for _ in range(300):
        eta, nu = state.eta.copy(), state.nu.copy()
        vel = kinematics(eta, nu)[:, :3]
        points = _obstacle_points(rng, eta[:, :3])
        fleet = FleetView(msg_pos, msg_vel, msg_off, msg_wp, known & (rng.random(n) > 0.3))
        out = fleet_pilot.step(eta, nu, vel, fleet, points)
        for i, pilot in enumerate(single):
            one = pilot.step(eta[i:i + 1], nu[i:i + 1], vel[i:i + 1], fleet, points[i:i + 1])
            np.testing.assert_array_equal(one.tau[0], out.tau[i])
            np.testing.assert_array_equal(one.offset[0], out.offset[i])
            assert one.waypoint[0] == out.waypoint[i]
        saw_obstacle |= bool(out.obstacle_in_view.any())
        integrate(P, state, saturate(out.tau, np.asarray(P.tau_max)), np.zeros(3), 0.02, 5)
        msg_pos, msg_vel, msg_off, msg_wp = eta[:, :3], vel, out.offset, out.waypoint
        known = np.ones(n, dtype=bool)
    assert saw_obstacle  # the repulsion and the auxiliary field were exercised


def test_a_lost_neighbour_does_not_enter_the_formation_term() -> None:
    scenario = load_scenario("paper")
    n = scenario.n_vehicles
    starts = np.array([v.start for v in scenario.vehicles], dtype=float)
    eta = np.zeros((1, 5))
    eta[0, :3] = starts[0]
    args = (eta, np.zeros((1, 5)), np.zeros((1, 3)))
    no_points = [np.zeros((0, 3))]
    offsets = FormationAutopilot(scenario, np.array([0]), P).slots[0]

    def tau(known: np.ndarray, far: float) -> np.ndarray:
        pos = starts.copy()
        pos[1:, 0] += far  # where the neighbours say they are
        pilot = FormationAutopilot(scenario, np.array([0]), P)
        view = FleetView(pos, np.zeros((n, 3)), offsets, np.zeros(n, dtype=int), known)
        return pilot.step(*args, view, no_points).tau[0]

    alone = tau(np.zeros(n, dtype=bool), 0.0)
    # unknown neighbours: wherever their stale states put them, the command is the lone vehicle's
    np.testing.assert_array_equal(tau(np.array([False, False, False, False]), 500.0), alone)
    # known neighbours far ahead pull the vehicle: the command changes
    assert not np.allclose(tau(np.ones(n, dtype=bool), 500.0), alone)
