"""Flying in a current the vehicle cannot measure: the linearisation about the velocity through the
water is exact when it knows the current, and the autopilot's observer learns the current from its
own motion."""

from __future__ import annotations

import numpy as np

from common.auv_model import VehicleParams, accelerations, kinematics
from common.scenario import parse_scenario
from sim.dynamics import PlantState, rk4_step, saturate
from vehicle.guidance.autopilot import FleetView, FormationAutopilot
from vehicle.guidance.feedback_linearisation import linearising_thrust, output_rate_bias

P = VehicleParams.from_toml()


def test_linearisation_with_the_true_current_is_exact() -> None:
    rng = np.random.default_rng(5)
    n = 200
    eta = np.column_stack([rng.uniform(-50, 50, (n, 3)), rng.uniform(-0.5, 0.5, n), rng.uniform(-3, 3, n)])
    nu = np.column_stack([rng.uniform(0.0, 2.0, n), rng.normal(0, 0.2, (n, 4))])
    current = np.column_stack([rng.uniform(-0.6, 0.6, (n, 2)), np.zeros(n)])
    y_ddot = rng.normal(0, 0.3, (n, 5))
    tau = linearising_thrust(P, eta, nu, y_ddot, current_ned=current)
    nu_dot = accelerations(P, eta, nu, tau, current)
    got = kinematics(eta, nu_dot) + output_rate_bias(eta, nu)
    np.testing.assert_allclose(got, y_ddot, atol=1e-9)


def test_observer_learns_a_cross_current_and_the_vehicle_reaches_its_goal() -> None:
    scenario = parse_scenario({
        "world": {"seafloor_depth": 60.0, "current": [0.0, 0.4, 0.0]},
        "vehicles": [{"start": [0.0, 0.0, 5.0]}],
        "mission": {"waypoints": [[200.0, 0.0, 5.0]]},
    })
    current = np.array(scenario.world.current)
    pilot = FormationAutopilot(scenario, np.array([0]), P)
    state = PlantState.at_rest(np.array([[0.0, 0.0, 5.0]]), np.zeros(1))
    fleet = FleetView(np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1, dtype=int),
                      np.zeros(1, dtype=bool))
    estimates, cross_track = [], []
    for _ in range(2400):  # 240 s at 10 Hz
        eta, nu = state.eta.copy(), state.nu.copy()
        vel = kinematics(eta, nu)[:, :3]
        out = pilot.step(eta, nu, vel, fleet, [np.zeros((0, 3))])
        tau = saturate(out.tau, np.asarray(P.tau_max))
        for _ in range(5):  # 50 Hz physics
            rk4_step(P, state, tau, current, 0.02)
        estimates.append(pilot.current_estimate[0])
        cross_track.append(state.eta[0, 1])
    est = np.array(estimates)
    # learnt within a few cm/s after the first minute, and held
    assert np.all(np.abs(est[600:] - current[:2]) < 0.05)
    # the vehicle crabs into the current instead of being swept away: once the current is learnt the
    # attraction brings it back towards the line to its goal (an APF steers at the goal, not along
    # a track, so slowly) ...
    track = np.abs(cross_track)
    assert track.max() < 20.0
    assert track[1200:].max() < 4.0
    assert np.all(np.diff(track[1200:]) < 0.01)
    # ... and holds station on the goal against the current at the end
    assert np.linalg.norm(state.eta[0, :2] - [200.0, 0.0]) < scenario.mission.acceptance_radius
    assert out.arrived[0]
