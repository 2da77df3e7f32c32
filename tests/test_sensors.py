"""Navigation sensors: record layout, rates, noise and bias statistics, validity rules, determinism."""

from __future__ import annotations

from dataclasses import replace
from typing import Literal

import numpy as np
import pymap3d
import pytest

from common.auv_model import FloatArray, body_to_ned, kinematics, ned_to_body
from common.scenario import SensorNoise, Sensors, World
from common.wire import Sample, SensorBundle, decode, empty_samples, encode
from sim.sensors import NavigationSensors, SensorRows, specific_force, wrap_angle

G = 9.81
SensorKey = Literal["imu", "dvl", "depth", "ahrs", "gps", "usbl"]
KEYS: tuple[SensorKey, ...] = ("imu", "dvl", "depth", "ahrs", "gps", "usbl")
WORLD = World(origin_lat=59.9, origin_lon=10.7, seafloor_depth=60.0)

OFF = SensorNoise(rate=0.0, noise=0.0)
#: Every sensor disabled; a test switches on what it looks at.
SILENT = Sensors(imu_accel=OFF, imu_gyro=OFF, dvl=OFF, dvl_dropout=0.0, depth=OFF, ahrs=OFF, gps=OFF,
                 usbl=OFF)
#: Every sensor at its default rate, without noise, bias or dropout.
EXACT = Sensors(
    imu_accel=SensorNoise(50.0, 0.0), imu_gyro=SensorNoise(50.0, 0.0), dvl=SensorNoise(5.0, 0.0),
    dvl_dropout=0.0, depth=SensorNoise(10.0, 0.0), ahrs=SensorNoise(10.0, 0.0),
    gps=SensorNoise(1.0, 0.0), usbl=SensorNoise(0.1, 0.0),
)


def state(n: int, down: float | FloatArray = 5.0) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``eta, nu, nu_dot`` of ``n`` vehicles at rest, level, heading north, spread 10 m apart in east."""
    eta = np.zeros((n, 5))
    eta[:, 1] = 10.0 * np.arange(n)
    eta[:, 2] = down
    return eta, np.zeros((n, 5)), np.zeros((n, 5))


def record(
    sensors: NavigationSensors,
    eta: FloatArray,
    nu: FloatArray,
    nu_dot: FloatArray,
    *,
    duration: float = 10.0,
    physics_rate: float = 50.0,
    steps_per_drain: int = 5,
    accumulate_time: bool = False,
) -> list[dict[str, FloatArray]]:
    """Run the physics loop on a frozen state, drain every control tick; all rows per vehicle."""
    drained: list[list[SensorRows]] = []
    dt = 1.0 / physics_rate
    t = 0.0
    n_steps = round(duration * physics_rate)
    for step in range(1, n_steps + 1):
        t = t + dt if accumulate_time else step * dt
        sensors.sample(t, eta, nu, nu_dot)
        if step % steps_per_drain == 0:
            drained.append(sensors.drain())
    drained.append(sensors.drain())
    return [{k: np.concatenate([d[i][k] for d in drained]) for k in KEYS} for i in range(sensors.n_vehicles)]


def fleet_errors(readings: list[dict[str, FloatArray]], key: str, truth: FloatArray) -> FloatArray:
    """(N, k, d): measured minus true value of columns ``1 : 1 + d`` of every vehicle's ``key`` rows."""
    d = truth.shape[1]
    return np.stack([r[key][:, 1 : 1 + d] - truth[i] for i, r in enumerate(readings)])


def assert_noise_and_bias(errors: FloatArray, noise: float, bias: float) -> None:
    """Errors (N, k, d) whose per-vehicle mean is the bias and whose spread about it is the noise."""
    n, k, _ = errors.shape
    per_vehicle_bias = errors.mean(axis=1)  # (N, d)
    white = errors - per_vehicle_bias[:, None, :]
    # Pooled over N k d samples the std is good to a few per cent; N d biases to ~1/sqrt(2 N d).
    assert white.std() == pytest.approx(noise, rel=0.05)
    assert per_vehicle_bias.std() == pytest.approx(bias, rel=0.2)
    tolerance = 4.0 * bias / np.sqrt(n) + 4.0 * noise / np.sqrt(n * k)
    assert np.abs(per_vehicle_bias.mean(axis=0)).max() < tolerance


# ------------------------------------------------------------------------------------------ layout


def test_drain_gives_wire_layout_and_clears_buffers() -> None:
    sensors = NavigationSensors(Sensors(), WORLD, n_vehicles=2, seed=1)
    eta, nu, nu_dot = state(2, down=0.0)
    empty = sensors.drain()
    assert len(empty) == 2
    for per_vehicle in empty:
        assert set(per_vehicle) == set(KEYS)
        for key in KEYS:
            assert per_vehicle[key].shape == empty_samples(Sample[key.upper()]).shape
    for step in range(1, 501):
        sensors.sample(step / 50.0, eta, nu, nu_dot)
    full = sensors.drain()
    for key in KEYS:
        assert full[0][key].shape[0] > 0
        assert full[0][key].shape[1] == empty_samples(Sample[key.upper()]).shape[1]
    again = sensors.drain()[1]
    assert all(again[key].shape[0] == 0 for key in KEYS)
    # The dicts are SensorBundle fields and survive the codec unchanged.
    bundle = decode(encode(SensorBundle(vehicle=2, step=500, t=10.0, **full[1])))
    assert isinstance(bundle, SensorBundle)
    for key in KEYS:
        np.testing.assert_array_equal(getattr(bundle, key), full[1][key])


# ------------------------------------------------------------------------------------------- rates


@pytest.mark.parametrize("accumulate_time", [False, True], ids=["t=k*dt", "t+=dt"])
def test_every_sensor_gives_rate_times_duration_samples(accumulate_time: bool) -> None:
    cfg = Sensors()
    sensors = NavigationSensors(cfg, WORLD, n_vehicles=3, seed=2)
    eta, nu, nu_dot = state(3, down=0.0)  # at the surface, so GPS fires too
    readings = record(sensors, eta, nu, nu_dot, duration=10.0, accumulate_time=accumulate_time)
    expected = {"imu": cfg.imu_accel.rate, "dvl": cfg.dvl.rate, "depth": cfg.depth.rate,
                "ahrs": cfg.ahrs.rate, "gps": cfg.gps.rate, "usbl": cfg.usbl.rate}
    for r in readings:
        for key, rate in expected.items():
            assert r[key].shape[0] == round(rate * 10.0), key
    imu_t = readings[0]["imu"][:, 0]
    np.testing.assert_allclose(np.diff(imu_t), 1.0 / cfg.imu_accel.rate, atol=1e-9)
    np.testing.assert_allclose(readings[0]["usbl"][:, 0], [10.0], atol=1e-9)


def test_rate_off_the_physics_grid_keeps_its_own_grid() -> None:
    """3 Hz over 50 Hz physics: 30 fixes in 10 s, each at the first step at or after k / 3 s."""
    cfg = replace(SILENT, depth=SensorNoise(rate=3.0, noise=0.0))
    readings = record(NavigationSensors(cfg, WORLD, 1, seed=0), *state(1), duration=10.0)
    t = readings[0]["depth"][:, 0]
    assert t.shape == (30,)
    due = np.arange(1, 31) / 3.0
    assert np.all(t >= due - 1e-9)
    assert np.all(t < due + 1.0 / 50.0)


def test_rate_zero_disables_a_sensor() -> None:
    cfg = replace(Sensors(), usbl=SensorNoise(rate=0.0, noise=1.0))
    readings = record(NavigationSensors(cfg, WORLD, 2, seed=0), *state(2), duration=30.0)
    assert all(r["usbl"].shape == (0, 5) for r in readings)
    assert all(r["imu"].shape[0] == 1500 for r in readings)


# --------------------------------------------------------------------------------------------- IMU


def test_imu_at_rest_reads_minus_gravity_plus_bias() -> None:
    n = 200
    accel = SensorNoise(rate=50.0, noise=0.05, bias=0.2)
    gyro = SensorNoise(rate=50.0, noise=0.01, bias=0.03)
    cfg = replace(SILENT, imu_accel=accel, imu_gyro=gyro)
    readings = record(NavigationSensors(cfg, WORLD, n, seed=3), *state(n), duration=4.0)
    imu = np.stack([r["imu"] for r in readings])  # (N, 200, 7)
    assert imu.shape == (n, 200, 7)
    # Level and at rest: f_z is -g on average over the fleet, biases average out.
    assert imu[:, :, 3].mean() == pytest.approx(-G, abs=4.0 * accel.bias / np.sqrt(n))
    assert_noise_and_bias(fleet_errors(readings, "imu", np.tile([0.0, 0.0, -G], (n, 1))), 0.05, 0.2)
    assert_noise_and_bias(fleet_errors(readings, "imu", np.zeros((n, 6)))[:, :, 3:], 0.01, 0.03)


def test_imu_pitched_at_rest_sees_gravity_along_the_nose() -> None:
    eta, nu, nu_dot = state(2)
    eta[:, 3] = [0.3, -0.2]
    eta[:, 4] = [1.0, -2.5]
    f = specific_force(eta, nu, nu_dot)
    np.testing.assert_allclose(f[:, 0], G * np.sin(eta[:, 3]), atol=1e-12)
    np.testing.assert_allclose(f[:, 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(f[:, 2], -G * np.cos(eta[:, 3]), atol=1e-12)


def test_imu_in_steady_turn_shows_centripetal_acceleration() -> None:
    u, r = 1.5, 0.1
    eta, nu, nu_dot = state(1)
    eta[0, 4] = 0.7
    nu[0] = [u, 0.0, 0.0, 0.0, r]  # nu_dot = 0: a steady turn is steady in the body frame
    imu = record(NavigationSensors(replace(SILENT, imu_accel=EXACT.imu_accel), WORLD, 1, seed=0),
                 eta, nu, nu_dot, duration=1.0)[0]["imu"]
    np.testing.assert_allclose(imu[:, 1:4], np.tile([0.0, u * r, -G], (50, 1)), atol=1e-12)
    np.testing.assert_allclose(imu[:, 4:7], np.tile([0.0, 0.0, r], (50, 1)), atol=1e-12)


def test_specific_force_matches_finite_difference_of_ned_velocity() -> None:
    """a_b = R^T d/dt (R nu_lin) for accelerating vehicles pitched, pitching and turning at once.

    The frame rotates at ``(p, q, r)`` with ``p = -r tan(theta)``: with ``p = 0`` the pitched, turning
    rows would miss ``-p w`` in f_y and ``p v`` in f_z.
    """
    rng = np.random.default_rng(7)
    n, h = 8, 1e-5
    eta = np.column_stack([rng.normal(size=(n, 3)), rng.uniform(-0.8, 0.8, n), rng.uniform(-3, 3, n)])
    nu = rng.normal(size=(n, 5))
    nu_dot = rng.normal(size=(n, 5))
    theta, psi = eta[:, 3], eta[:, 4]

    def v_ned(dt: float) -> FloatArray:
        # theta' = q + q' t, psi' = r / cos(theta): first order in dt is enough for a central difference.
        return body_to_ned(theta + nu[:, 3] * dt, psi + nu[:, 4] / np.cos(theta) * dt,
                           nu[:, :3] + nu_dot[:, :3] * dt)

    a_ned = (v_ned(h) - v_ned(-h)) / (2.0 * h)
    f_ned = body_to_ned(theta, psi, specific_force(eta, nu, nu_dot))
    np.testing.assert_allclose(f_ned, a_ned - [0.0, 0.0, G], atol=1e-6)


def test_specific_force_along_a_pitched_turning_trajectory() -> None:
    """Constant body velocity, pitched and turning (q, r != 0): along the attitude integrated with the
    plant's own kinematics, f_b = R^T (d/dt (R nu[:3]) - g_n), the derivative by central differences."""
    nu = np.array([
        [1.5, 0.0, 0.0, 0.0, 0.1],  # steady pitched turn, v = w = 0: p drops out of omega x nu
        [1.5, 0.2, -0.3, 0.0, 0.15],  # steady pitched turn with sway and heave
        [1.2, -0.1, 0.25, 0.05, -0.2],  # pitching up through the turn
        [2.0, 0.3, 0.1, -0.08, 0.12],
    ])
    n = nu.shape[0]
    eta = np.zeros((n, 5))
    eta[:, 3] = [0.4, 0.5, -0.3, 0.6]
    eta[:, 4] = [0.0, 1.0, -2.0, 3.0]
    h, steps = 1e-3, 2000  # 2 s of RK4 on the kinematics; theta stays within [-0.3, 0.6]
    etas = [eta]
    for _ in range(steps):
        k1 = kinematics(eta, nu)
        k2 = kinematics(eta + 0.5 * h * k1, nu)
        k3 = kinematics(eta + 0.5 * h * k2, nu)
        k4 = kinematics(eta + h * k3, nu)
        eta = eta + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        etas.append(eta)
    traj = np.stack(etas)  # (steps + 1, N, 5)
    v_ned = np.stack([body_to_ned(e[:, 3], e[:, 4], nu[:, :3]) for e in traj])
    a_ned = (v_ned[2:] - v_ned[:-2]) / (2.0 * h)
    for e, a in zip(traj[1:-1:50], a_ned[::50], strict=True):
        expected = ned_to_body(e[:, 3], e[:, 4], a - [0.0, 0.0, G])
        np.testing.assert_allclose(specific_force(e, nu, np.zeros_like(nu)), expected, atol=1e-7)
    # The transport term with p = 0 would be off by (0, -p w, p v), p = -r tan(theta): far above 1e-7.
    p = -nu[:, 4] * np.tan(traj[-1, :, 3])
    assert np.abs(p * nu[:, 2])[1:].min() > 1e-3


def test_gyro_reads_the_roll_rate_that_holds_roll_at_zero() -> None:
    """A pitched, turning vehicle's gyro reads p = -r tan(theta), not the 5-DOF state's absent p = 0."""
    eta, nu, nu_dot = state(3)
    eta[:, 3] = [0.0, 0.4, -0.6]
    eta[:, 4] = [0.7, -1.0, 2.0]
    nu[:] = [[1.5, 0.0, 0.0, 0.02, 0.1], [1.5, 0.2, -0.3, -0.05, 0.15], [1.0, -0.1, 0.2, 0.0, -0.12]]
    cfg = replace(SILENT, imu_accel=EXACT.imu_accel, imu_gyro=EXACT.imu_gyro)
    readings = record(NavigationSensors(cfg, WORLD, 3, seed=0), eta, nu, nu_dot, duration=1.0)
    p = -nu[:, 4] * np.tan(eta[:, 3])
    assert p[0] == 0.0 and np.abs(p[1:]).min() > 0.05
    f = specific_force(eta, nu, nu_dot)
    for i, r in enumerate(readings):
        imu = r["imu"]
        assert imu.shape == (50, 7)
        np.testing.assert_allclose(imu[:, 4:7], np.tile([p[i], nu[i, 3], nu[i, 4]], (50, 1)), atol=1e-12)
        np.testing.assert_allclose(imu[:, 1:4], np.tile(f[i], (50, 1)), atol=1e-12)


# --------------------------------------------------------------------------------- other noise models


def test_depth_ahrs_usbl_dvl_noise_and_bias() -> None:
    n, noise, bias = 200, 0.1, 0.3
    spec = SensorNoise(rate=10.0, noise=noise, bias=bias)
    cfg = replace(SILENT, dvl=spec, depth=spec, ahrs=spec, usbl=spec)
    eta, nu, nu_dot = state(n, down=20.0)
    eta[:, 3] = 0.1
    eta[:, 4] = -1.0  # far from the yaw wrap
    nu[:, :3] = [1.2, 0.1, -0.05]
    readings = record(NavigationSensors(cfg, WORLD, n, seed=4), eta, nu, nu_dot, duration=20.0)
    assert_noise_and_bias(fleet_errors(readings, "depth", eta[:, 2:3]), noise, bias)
    assert_noise_and_bias(fleet_errors(readings, "ahrs", eta[:, 3:5]), noise, bias)
    assert_noise_and_bias(fleet_errors(readings, "usbl", eta[:, :3]), noise, bias)
    dvl = fleet_errors(readings, "dvl", np.column_stack([np.ones(n), nu[:, :3]]))
    assert np.all(dvl[:, :, 0] == 0.0)  # all valid
    assert_noise_and_bias(dvl[:, :, 1:], noise, bias)
    assert all(np.all(r["usbl"][:, 4] == noise) for r in readings)


def test_ahrs_yaw_is_wrapped() -> None:
    n = 50
    cfg = replace(SILENT, ahrs=SensorNoise(rate=10.0, noise=0.01))
    eta, nu, nu_dot = state(n)
    eta[:, 4] = np.pi - 0.005  # noise pushes some readings past +pi
    yaw = np.concatenate([r["ahrs"][:, 2] for r in record(NavigationSensors(cfg, WORLD, n, seed=5),
                                                          eta, nu, nu_dot, duration=2.0)])
    assert np.all((yaw > -np.pi) & (yaw <= np.pi))
    assert np.any(yaw < 0.0)
    assert np.abs(wrap_angle(yaw - eta[0, 4])).max() < 0.06
    angles = np.array([np.pi, -np.pi, 3 * np.pi, 0.5])
    np.testing.assert_allclose(wrap_angle(angles), [np.pi, np.pi, np.pi, 0.5])


# --------------------------------------------------------------------------------------------- DVL


def test_dvl_dropout_fraction() -> None:
    n, p = 100, 0.2
    cfg = replace(SILENT, dvl=SensorNoise(rate=10.0, noise=0.01), dvl_dropout=p)
    readings = record(NavigationSensors(cfg, WORLD, n, seed=6), *state(n, down=20.0), duration=20.0)
    dvl = np.concatenate([r["dvl"] for r in readings])
    assert dvl.shape == (n * 200, 6)
    lost = dvl[:, 1] == 0.0
    assert lost.mean() == pytest.approx(p, abs=4.0 * np.sqrt(p * (1 - p) / lost.size))
    assert np.all(np.isnan(dvl[lost, 2:]))
    assert np.all(np.isfinite(dvl[~lost, 2:]))
    assert np.all(dvl[:, 1] <= 1.0) and set(np.unique(dvl[:, 1])) == {0.0, 1.0}


def test_dvl_loses_bottom_lock_above_max_altitude() -> None:
    world = replace(WORLD, seafloor_depth=200.0)
    cfg = replace(SILENT, dvl=SensorNoise(rate=5.0, noise=0.01), dvl_max_altitude=80.0)
    down = np.array([10.0, 119.9, 120.0, 150.0])  # altitudes 190, 80.1, 80, 50 m
    readings = record(NavigationSensors(cfg, world, 4, seed=7), *state(4, down=down), duration=2.0)
    for r, locked, altitude in zip(readings, [False, False, True, True], 200.0 - down, strict=True):
        dvl = r["dvl"]
        assert dvl.shape == (10, 6)
        assert np.all(dvl[:, 1] == float(locked))
        if locked:
            np.testing.assert_allclose(dvl[:, 5], altitude, atol=0.05)
            np.testing.assert_allclose(dvl[:, 2:5], 0.0, atol=0.05)
        else:
            assert np.all(np.isnan(dvl[:, 2:]))


# --------------------------------------------------------------------------------------------- GPS


def test_gps_only_at_the_surface_and_round_trips_through_geodetic() -> None:
    noise = 1.5
    cfg = replace(SILENT, gps=SensorNoise(rate=5.0, noise=noise), gps_max_depth=0.5)
    down = np.array([0.0, 0.4, 0.6, 10.0])
    eta, nu, nu_dot = state(4, down=down)
    eta[:, 0] = 2000.0
    eta[:, 1] += -1500.0
    readings = record(NavigationSensors(cfg, WORLD, 4, seed=8), eta, nu, nu_dot, duration=100.0)
    assert [r["gps"].shape[0] for r in readings] == [500, 500, 0, 0]
    for i in (0, 1):
        gps = readings[i]["gps"]
        assert np.all(gps[:, 3] == noise)
        n, e, _ = pymap3d.geodetic2ned(gps[:, 1], gps[:, 2], 0.0, WORLD.origin_lat, WORLD.origin_lon, 0.0)
        err = np.column_stack([n, e]) - eta[i, :2]
        assert np.abs(err).max() < 5.0 * noise
        assert err.std(axis=0) == pytest.approx([noise, noise], rel=0.15)
        np.testing.assert_allclose(err.mean(axis=0), 0.0, atol=4.0 * noise / np.sqrt(500))


def test_gps_follows_the_vehicle_to_the_surface() -> None:
    cfg = replace(SILENT, gps=SensorNoise(rate=1.0, noise=1.0))
    sensors = NavigationSensors(cfg, WORLD, 1, seed=9)
    eta, nu, nu_dot = state(1, down=3.0)
    for step in range(1, 501):
        eta[0, 2] = 3.0 if step <= 250 else 0.0  # surfaces at t = 5 s
        sensors.sample(step / 50.0, eta, nu, nu_dot)
    np.testing.assert_allclose(sensors.drain()[0]["gps"][:, 0], np.arange(6.0, 11.0), atol=1e-9)


# ------------------------------------------------------------------------------------- determinism


def run_default(seed: int, n: int = 3, cfg: Sensors | None = None) -> list[dict[str, FloatArray]]:
    cfg = replace(Sensors(), dvl_dropout=0.3) if cfg is None else cfg
    eta, nu, nu_dot = state(n, down=0.0)
    nu[:, 0], nu[:, 4] = 1.0, 0.05
    return record(NavigationSensors(cfg, WORLD, n, seed=seed), eta, nu, nu_dot, duration=20.0)


def test_same_seed_same_readings_other_seed_other_readings() -> None:
    a, b, c = run_default(11), run_default(11), run_default(12)
    for ra, rb, rc in zip(a, b, c, strict=True):
        for key in KEYS:
            np.testing.assert_array_equal(ra[key], rb[key])  # NaN == NaN here
            assert not np.array_equal(ra[key], rc[key], equal_nan=True), key


def test_streams_are_independent_of_other_sensors_and_fleet_size() -> None:
    base = run_default(13)
    louder_gps = run_default(13, cfg=replace(Sensors(), dvl_dropout=0.3, gps=SensorNoise(1.0, 5.0, 1.0)))
    for key in ("imu", "dvl", "depth", "ahrs", "usbl"):
        np.testing.assert_array_equal(base[0][key], louder_gps[0][key])
    assert not np.array_equal(base[0]["gps"], louder_gps[0]["gps"])
    # Vehicle 0 reads the same alone as in a fleet of three.
    alone = run_default(13, n=1)
    for key in KEYS:
        np.testing.assert_array_equal(base[0][key], alone[0][key])


def test_vehicles_draw_different_noise() -> None:
    r = run_default(14, n=2)
    assert not np.allclose(r[0]["depth"][:, 1], r[1]["depth"][:, 1])


# -------------------------------------------------------------------------------------- arguments


def test_bad_arguments_are_rejected() -> None:
    with pytest.raises(ValueError, match="n_vehicles"):
        NavigationSensors(Sensors(), WORLD, n_vehicles=0, seed=0)
    sensors = NavigationSensors(Sensors(), WORLD, n_vehicles=2, seed=0)
    eta, nu, nu_dot = state(3)
    with pytest.raises(ValueError, match="eta"):
        sensors.sample(0.02, eta, nu[:2], nu_dot[:2])
