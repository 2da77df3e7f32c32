"""5-DOF plant: energy, steady states, symmetry, the Coriolis identity, RK4 order, limits, current."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from common.auv_model import (
    VehicleParams,
    accelerations,
    body_to_ned,
    coriolis_force,
    damping_force,
    kinematics,
    mechanical_energy,
    ned_to_body,
    restoring_force,
)
from sim.dynamics import PlantState, apply_water_column, rk4_step, saturate

P = VehicleParams.from_toml()
#: Neutrally buoyant, CG at CB: no restoring forces at all. replace() re-runs __post_init__.
NEUTRAL = replace(P, weight=P.buoyancy, r_g=(0.0, 0.0, 0.0))
NO_CURRENT = np.zeros(3)


def _kinetic(p: VehicleParams, nu: np.ndarray) -> np.ndarray:
    return 0.5 * np.einsum("ni,ij,nj->n", nu, p.M, nu)


def _random_velocities(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.column_stack(
        [rng.uniform(-1.0, 2.5, n), rng.normal(0, 0.5, (n, 2)), rng.normal(0, 0.4, (n, 2))])


def test_params_load_and_derived_matrices() -> None:
    assert P.mass == pytest.approx(30.51)
    assert P.buoyancy - P.weight == pytest.approx(7.0)
    np.testing.assert_allclose(P.M, P.M.T, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(P.M) > 0.0)
    np.testing.assert_allclose(P.M @ P.M_inv, np.eye(5), atol=1e-12)
    assert np.all(P.D_lin > 0.0) and np.all(P.D_quad > 0.0)
    # the neutral copy really has recomputed matrices
    assert NEUTRAL.weight == NEUTRAL.buoyancy and NEUTRAL.r_g == (0.0, 0.0, 0.0)
    assert NEUTRAL.M[0, 3] == 0.0 and P.M[0, 3] != 0.0  # m z_g surge-pitch coupling is gone
    np.testing.assert_allclose(NEUTRAL.M @ NEUTRAL.M_inv, np.eye(5), atol=1e-12)
    np.testing.assert_array_equal(restoring_force(NEUTRAL, np.random.default_rng(0).normal(size=(5, 5))), 0.0)


def test_rotations_are_inverse() -> None:
    rng = np.random.default_rng(1)
    th, psi = rng.uniform(-1.2, 1.2, 50), rng.uniform(-math.pi, math.pi, 50)
    v = rng.normal(size=(50, 3))
    b = ned_to_body(th, psi, v)
    np.testing.assert_allclose(body_to_ned(th, psi, b), v, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(b, axis=1), np.linalg.norm(v, axis=1), rtol=1e-12)
    # nose-up pitch: forward body axis points up (negative down)
    assert body_to_ned(np.array([0.3]), np.array([0.0]), np.array([[1.0, 0.0, 0.0]]))[0, 2] < 0.0


def test_coriolis_does_no_work() -> None:
    rng = np.random.default_rng(2)
    nu = rng.normal(0.0, 1.5, (1000, 5))
    for p in (P, NEUTRAL, P.scaled(1.7)):
        power = np.sum(nu * coriolis_force(p, nu), axis=1)
        scale = np.sum(nu * nu, axis=1) * np.abs(p.M6).max()
        assert np.all(np.abs(power) <= 1e-12 * scale)
        assert np.abs(coriolis_force(p, nu)).max() > 1.0  # not trivially zero


def test_damping_is_dissipative() -> None:
    nu = np.random.default_rng(3).normal(0.0, 1.5, (1000, 5))
    assert np.all(np.sum(nu * damping_force(P, nu), axis=1) > 0.0)


def _run(p: VehicleParams, state: PlantState, tau: np.ndarray, dt: float, steps: int,
         current: np.ndarray = NO_CURRENT) -> list[PlantState]:
    out = [state.copy()]
    for _ in range(steps):
        rk4_step(p, state, tau, current, dt)
        out.append(state.copy())
    return out


def test_mechanical_energy_is_non_increasing_without_thrust() -> None:
    rng = np.random.default_rng(4)
    n = 20
    eta = np.column_stack([np.zeros((n, 2)), np.full(n, 30.0), rng.uniform(-0.3, 0.3, n),
                           rng.uniform(-math.pi, math.pi, n)])
    state = PlantState(eta, _random_velocities(rng, n))
    dt = 0.02
    traj = _run(P, state, np.zeros((n, 5)), dt, 1500)
    energy = np.array([mechanical_energy(P, s.eta, s.nu) for s in traj])  # (steps + 1, n)
    rise = np.diff(energy, axis=0)
    # RK4 local error is O(dt^5); allow a few nano-joules per step on energies of order 10-100 J
    assert rise.max() <= 1e-8
    # and the energy really drops: damping removes most of the kinetic energy, buoyancy lifts
    assert np.all(energy[-1] < energy[0] - 0.5 * _kinetic(P, traj[0].nu))
    # the rate matches E' = -nu^T D(nu) nu (central difference, interior samples)
    # (after the first second: the fast yaw transient makes the central difference inaccurate)
    e_dot = (energy[2:] - energy[:-2]) / (2 * dt)
    diss = -np.array([np.sum(s.nu * damping_force(P, s.nu), axis=1) for s in traj[1:-1]])
    late = slice(round(1.0 / dt), None)
    np.testing.assert_allclose(e_dot[late], diss[late], rtol=1e-3, atol=1e-5)


def test_kinetic_energy_decays_when_neutrally_buoyant() -> None:
    rng = np.random.default_rng(5)
    n = 20
    eta = np.column_stack([np.zeros((n, 2)), np.full(n, 30.0), rng.uniform(-0.3, 0.3, n),
                           rng.uniform(-math.pi, math.pi, n)])
    state = PlantState(eta, _random_velocities(rng, n))
    traj = _run(NEUTRAL, state, np.zeros((n, 5)), 0.05, 1200)
    ke = np.array([_kinetic(NEUTRAL, s.nu) for s in traj])
    # neutral: mechanical energy is the kinetic energy
    np.testing.assert_allclose(ke, np.array([mechanical_energy(NEUTRAL, s.eta, s.nu) for s in traj]),
                               rtol=1e-12, atol=1e-12)
    assert np.diff(ke, axis=0).max() <= 1e-9
    assert np.all(ke[-1] < 0.02 * ke[0])
    # depth is not restored: nothing pulls a neutral vehicle up or down once it stops
    w_end = traj[-1].nu[:, 2]
    assert np.abs(w_end).max() < 0.05


def _surge_balance(p: VehicleParams, x: float) -> float:
    """u with X = D_lin[0] u + D_quad[0] u^2, u > 0."""
    a, b = p.D_quad[0], p.D_lin[0]
    return (-b + math.sqrt(b * b + 4.0 * a * x)) / (2.0 * a)


def test_steady_surge_speed_balances_thrust_and_drag() -> None:
    thrusts = np.array([2.0, 8.0, 15.0])
    n = thrusts.shape[0]
    tau = np.zeros((n, 5))
    tau[:, 0] = thrusts
    state = PlantState.at_rest(np.tile([0.0, 0.0, 10.0], (n, 1)), np.array([0.0, 1.0, -2.0]))
    _run(NEUTRAL, state, tau, 0.1, 2000)  # 200 s, ten times the surge time constant
    expected = np.array([_surge_balance(NEUTRAL, x) for x in thrusts])
    np.testing.assert_allclose(state.nu[:, 0], expected, rtol=0.005)
    # the balance itself, and straight-line motion: nothing else moved
    np.testing.assert_allclose(NEUTRAL.D_lin[0] * expected + NEUTRAL.D_quad[0] * expected**2, thrusts)
    np.testing.assert_allclose(state.nu[:, 1:], 0.0, atol=1e-9)
    np.testing.assert_allclose(state.eta[:, 2], 10.0, atol=1e-9)
    assert expected[-1] == pytest.approx(2.55, abs=0.1)  # REMUS top speed at full thrust [P01]


def test_mirror_inputs_give_mirror_motion() -> None:
    tau = np.array([[10.0, 6.0, 2.0, 0.5, 1.5], [10.0, -6.0, 2.0, 0.5, -1.5]])
    state = PlantState.at_rest(np.array([[0.0, 0.0, 20.0], [0.0, 0.0, 20.0]]), np.zeros(2))
    state.nu[:, 0] = 0.5
    traj = _run(P, state, tau, 0.05, 600)
    mirror = np.array([1.0, -1.0, 1.0, 1.0, -1.0])  # y, psi; v, r flip sign
    for s in traj[:: 50]:
        np.testing.assert_allclose(s.eta[1], mirror * s.eta[0], atol=1e-9)
        np.testing.assert_allclose(s.nu[1], mirror * s.nu[0], atol=1e-9)
    # it really manoeuvred: sideways and round (not a trivially symmetric straight run)
    assert max(abs(s.eta[0, 1]) for s in traj) > 5.0
    assert max(abs(s.eta[0, 4]) for s in traj) > 0.5


#: A steady-ish 5-DOF manoeuvre with thrust in every DOF: (eta0, nu0, tau). Every velocity component keeps
#: its sign over the run: the quadratic damping |v| v is only C^1 at v = 0, and each zero crossing costs
#: RK4 a local error of lower order (observed orders drop towards 3), which would mask the dt^4 rate.
MANOEUVRE_TAU = np.array([[12.0, 4.0, 6.0, 0.5, 1.0]])
MANOEUVRE_NU0 = np.array([[1.36, 0.388, 0.28, 0.18, -0.4]]) * np.array([0.8, 1.2, 0.8, 0.8, 1.2])


def _final_state(dt: float, t_end: float) -> tuple[np.ndarray, np.ndarray]:
    state = PlantState(np.array([[0.0, 0.0, 20.0, 0.0, 0.3]]), MANOEUVRE_NU0.copy())
    nus = []
    for _ in range(round(t_end / dt)):
        rk4_step(P, state, MANOEUVRE_TAU, NO_CURRENT, dt)
        nus.append(state.nu[0].copy())
    return np.concatenate([state.eta, state.nu], axis=1)[0], np.array(nus)


def test_rk4_global_error_is_fourth_order() -> None:
    t_end, dt = 6.0, 0.05
    ref, nus = _final_state(dt / 16, t_end)
    assert np.all(np.sign(nus) == np.sign(MANOEUVRE_NU0))  # premise: no velocity crosses zero
    assert np.linalg.norm(ref[:2]) > 5.0 and abs(ref[4] - 0.3) > 1.0  # it went somewhere, and turned
    e1 = np.abs(_final_state(dt, t_end)[0] - ref).max()
    e2 = np.abs(_final_state(dt / 2, t_end)[0] - ref).max()
    order = math.log2(e1 / e2)
    assert e2 > 1e-10  # well above round-off, so the ratio means something
    assert 3.5 <= order <= 4.5


def test_saturation_clips_each_dof() -> None:
    tau_max = np.asarray(P.tau_max)
    tau = np.array([[100.0, -100.0, 5.0, -0.1, 10.0], [-15.0, 20.0, -50.0, 11.0, -1e9]])
    out = saturate(tau, tau_max)
    np.testing.assert_array_equal(out, [[15.0, -20.0, 5.0, -0.1, 10.0], [-15.0, 20.0, -20.0, 10.0, -10.0]])
    inside = np.random.default_rng(7).uniform(-1, 1, (50, 5)) * tau_max
    np.testing.assert_array_equal(saturate(inside, tau_max), inside)


def test_positively_buoyant_vehicle_rises_and_stops_at_the_surface() -> None:
    state = PlantState.at_rest(np.array([[0.0, 0.0, 4.0]]), np.zeros(1))
    dt, floor_depth = 0.02, 60.0
    zs, contacts = [], []
    for _ in range(round(60.0 / dt)):
        rk4_step(P, state, np.zeros((1, 5)), NO_CURRENT, dt)
        contacts.append(bool(apply_water_column(state, floor_depth, P.hull_radius)[0]))
        zs.append(state.eta[0, 2])
    z = np.array(zs)
    assert z.min() >= 0.0  # never above the surface
    assert np.all(np.diff(z) <= 1e-12)  # rises monotonically
    assert z[-1] == 0.0
    reached = int(np.argmax(z == 0.0))
    assert 0 < reached < len(z) - 100
    assert np.all(z[reached:] == 0.0)  # and stays there
    zdot = kinematics(state.eta, state.nu)[0, 2]
    assert abs(zdot) < 1e-12
    assert not any(contacts)  # the surface is not a seafloor contact


def test_vehicle_driven_down_stops_on_the_seafloor_and_reports_contact() -> None:
    floor_depth = 30.0
    floor = floor_depth - P.hull_radius
    state = PlantState.at_rest(np.array([[0.0, 0.0, 25.0], [0.0, 10.0, 5.0]]), np.zeros(2))
    # pure heave push (with surge way on, the Munk moment pitches the vehicle over instead)
    tau = np.array([[0.0, 0.0, 20.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, 0.0]])
    tau[1, 2] = P.buoyancy - P.weight  # vehicle 1 hovers: never in contact
    dt = 0.02
    zs, contacts = [], []
    for _ in range(round(25.0 / dt)):
        rk4_step(P, state, tau, NO_CURRENT, dt)
        contacts.append(apply_water_column(state, floor_depth, P.hull_radius))
        zs.append(state.eta[:, 2].copy())
    z, c = np.array(zs), np.array(contacts)
    assert z[:, 0].max() <= floor
    assert z[-1, 0] == floor
    first = int(np.argmax(c[:, 0]))
    assert c[first, 0] and z[first, 0] == floor
    assert np.all(z[:first, 0] < floor) and not c[:first, 0].any()  # contact exactly when it lands
    assert c[-1, 0]  # still pressed against the floor: in contact
    assert abs(kinematics(state.eta, state.nu)[0, 2]) < 1e-12
    assert not c[:, 1].any()
    np.testing.assert_allclose(z[:, 1], 5.0, atol=1e-9)


@pytest.mark.parametrize("params", [NEUTRAL, P], ids=["neutral", "remus"])
def test_zero_thrust_vehicle_drifts_with_the_current(params: VehicleParams) -> None:
    current = np.array([0.5, 0.0, 0.0])
    state = PlantState.at_rest(np.array([[0.0, 0.0, 40.0], [0.0, 0.0, 40.0]]), np.radians([30.0, -120.0]))
    _run(params, state, np.zeros((2, 5)), 0.1, 3000, current)
    ground = body_to_ned(state.eta[:, 3], state.eta[:, 4], state.nu[:, :3])
    if params is P:  # positively buoyant: it also rises at its terminal heave speed
        ground[:, 2] = 0.0
    np.testing.assert_allclose(ground, np.tile(current, (2, 1)), atol=2e-3)
    # relative velocity -> 0 (horizontally): the water carries the vehicle
    rel = ground - current
    assert np.linalg.norm(rel, axis=1).max() < 2e-3
    assert state.eta[:, 0].min() > 100.0  # drifted north


def test_accelerations_with_current_equal_relative_dynamics() -> None:
    """With nu_r = nu - nu_c and nu_c' = -omega x nu_c, a uniform current only shifts the velocity."""
    rng = np.random.default_rng(8)
    n = 50
    eta = np.column_stack([np.zeros((n, 3)), rng.uniform(-0.5, 0.5, n), rng.uniform(-3, 3, n)])
    nu = _random_velocities(rng, n)
    tau = rng.normal(0, 5, (n, 5))
    current = np.array([0.3, -0.4, 0.05])
    nu_c = np.zeros((n, 5))
    nu_c[:, :3] = ned_to_body(eta[:, 3], eta[:, 4], np.tile(current, (n, 1)))
    with_current = accelerations(P, eta, nu, tau, current)
    relative = accelerations(P, eta, nu - nu_c, tau, NO_CURRENT)
    omega = np.column_stack([np.zeros(n), nu[:, 3], nu[:, 4]])
    nu_c_dot = -np.cross(omega, nu_c[:, :3])
    np.testing.assert_allclose(with_current[:, :3], relative[:, :3] + nu_c_dot, atol=1e-12)
    np.testing.assert_allclose(with_current[:, 3:], relative[:, 3:], atol=1e-12)
