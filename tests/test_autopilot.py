"""The fleet autopilot: one instance flying every row (the lab) is N vehicle processes' autopilots
(one row each), tick for tick -- each row sees the others only through the fleet view."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from common.auv_model import VehicleParams, kinematics
from common.scenario import load_scenario
from sim.dynamics import PlantState, integrate, saturate
from vehicle.guidance.autopilot import FleetView, FormationAutopilot, Route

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


def _fly_alone(route_changes: dict[str, object], seconds: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One vehicle of the paper's fleet flying alone on truth along a two-waypoint route; returns the
    times (K,), speeds over ground (K,) and waypoint indices (K,) of each tick."""
    scenario = load_scenario("paper")
    n = scenario.n_vehicles
    pilot = FormationAutopilot(scenario, np.array([0]), P)
    start = np.array(scenario.vehicles[0].start, dtype=float)
    wps = start + np.array([[60.0, 0.0, 0.0], [160.0, 0.0, 0.0]])
    route = Route(start, wps, np.full(2, 5.0), np.zeros(2), np.full(2, np.nan))
    pilot.set_route(replace(route, **route_changes))  # type: ignore[arg-type]
    pilot.slots[:] = 0.0  # alone: its slot is the centre
    state = PlantState.at_rest(start[None, :], np.zeros(1))
    view = FleetView(np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n, dtype=int),
                     np.zeros(n, dtype=bool))
    k = round(seconds * 10)
    t, speed, wp = np.arange(k) * 0.1, np.zeros(k), np.zeros(k, dtype=int)
    for i in range(k):
        vel = kinematics(state.eta, state.nu)[:, :3]
        out = pilot.step(state.eta.copy(), state.nu.copy(), vel, view, [np.zeros((0, 3))])
        speed[i], wp[i] = np.hypot(vel[0, 0], vel[0, 1]), out.waypoint[0]
        integrate(P, state, saturate(out.tau, np.asarray(P.tau_max)), np.zeros(3), 0.02, 5)
    return t, speed, wp


def test_route_hold_time_keeps_the_vehicle_at_the_waypoint() -> None:
    t, _, wp = _fly_alone({}, 150.0)
    t_h, _, wp_h = _fly_alone({"hold": np.array([30.0, 0.0])}, 150.0)
    moved_on = t[np.argmax(wp == 1)]
    moved_on_held = t_h[np.argmax(wp_h == 1)]
    assert wp[-1] == 1 and wp_h[-1] == 1
    assert moved_on_held - moved_on >= 30.0  # it held at least 30 s within the acceptance radius


def test_route_leg_speed_sets_the_cruise_speed() -> None:
    _, fast, _ = _fly_alone({}, 60.0)
    _, slow, _ = _fly_alone({"speed": np.array([0.8, 0.8])}, 60.0)
    # cruising, between the start-up and the approach to the first waypoint
    assert 1.3 < np.median(fast[150:350]) < 1.7
    assert 0.65 < np.median(slow[150:350]) < 0.95


def test_a_neighbour_out_of_the_formation_does_not_pull() -> None:
    scenario = load_scenario("paper")
    n = scenario.n_vehicles
    starts = np.array([v.start for v in scenario.vehicles], dtype=float)
    eta = np.zeros((1, 5))
    eta[0, :3] = starts[0]
    offsets = FormationAutopilot(scenario, np.array([0]), P).slots[0]
    pos = starts.copy()
    pos[1:, 0] += 500.0  # far ahead: out of repulsion range, but a strong consensus pull

    def tau(known: np.ndarray, member: np.ndarray | None) -> np.ndarray:
        pilot = FormationAutopilot(scenario, np.array([0]), P)
        view = FleetView(pos, np.zeros((n, 3)), offsets, np.zeros(n, dtype=int), known, member)
        return pilot.step(eta, np.zeros((1, 5)), np.zeros((1, 3)), view, [np.zeros((0, 3))]).tau[0]

    alone = tau(np.zeros(n, dtype=bool), None)
    everyone = np.ones(n, dtype=bool)
    assert not np.allclose(tau(everyone, None), alone)
    np.testing.assert_array_equal(tau(everyone, everyone), tau(everyone, None))
    # disarmed (or holding) neighbours: known, kept clear of, but their slots do not pull
    np.testing.assert_array_equal(tau(everyone, np.array([True, False, False, False])), alone)
