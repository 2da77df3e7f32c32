"""Navigation filter on synthetic sensor data of a known trajectory (no simulator involved).

The trajectory is analytic: a straight leg at 1.5 m/s and 5 m depth, a constant-rate 90 degree turn,
a second straight leg, flown with a constant nose-up trim so every rotation sees a non-zero pitch.
Sensor samples follow the wire layouts of :class:`common.wire.SensorBundle` and the datasheet of
:class:`common.scenario.Sensors` (white noise plus a constant bias per axis, seeded).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pymap3d
import pytest
from numpy.typing import NDArray

from common.auv_model import ned_to_body
from common.scenario import SensorNoise, Sensors
from common.wire import SensorBundle
from vehicle.estimator import FilterKind, NavEstimate, NavigationEstimator, to_eta_nu

FloatArray = NDArray[np.float64]

ORIGIN = (59.9, 10.7)  # deg
G_NED = np.array([0.0, 0.0, 9.81])
TICK = 0.1  # s, one bundle


@dataclass(frozen=True)
class Trajectory:
    """Straight leg, constant-rate turn, straight leg; constant speed, depth and pitch."""

    speed: float = 1.5  # m/s
    depth: float = 5.0  # m
    pitch: float = 0.05  # rad, trim; the path stays level
    yaw0: float = 0.3  # rad
    turn_start: float = 100.0  # s
    turn_time: float = 60.0  # s
    turn_angle: float = math.pi / 2  # rad

    @property
    def yaw_rate(self) -> float:
        return self.turn_angle / self.turn_time

    def truth(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """Position, velocity, acceleration (k, 3) NED and yaw, yaw rate psi' (k,) at times ``t`` (k,)."""
        V, w, psi0 = self.speed, self.yaw_rate, self.yaw0
        leg1 = np.minimum(t, self.turn_start)
        in_turn = (t > self.turn_start) & (t < self.turn_start + self.turn_time)
        swept = w * np.clip(t - self.turn_start, 0.0, self.turn_time)
        leg3 = np.maximum(t - self.turn_start - self.turn_time, 0.0)
        psi = psi0 + swept
        psi_end = psi0 + self.turn_angle
        rho = V / w
        pos = np.zeros((t.size, 3))
        arc_n, arc_e = rho * (np.sin(psi) - math.sin(psi0)), rho * (math.cos(psi0) - np.cos(psi))
        pos[:, 0] = V * (leg1 * math.cos(psi0) + leg3 * math.cos(psi_end)) + arc_n
        pos[:, 1] = V * (leg1 * math.sin(psi0) + leg3 * math.sin(psi_end)) + arc_e
        pos[:, 2] = self.depth
        vel = np.stack([V * np.cos(psi), V * np.sin(psi), np.zeros_like(t)], axis=1)
        psi_dot = np.where(in_turn, w, 0.0)
        acc = np.stack([-V * psi_dot * np.sin(psi), V * psi_dot * np.cos(psi), np.zeros_like(t)], axis=1)
        return pos, vel, acc, psi, psi_dot

    def distance(self, t: float) -> float:
        return self.speed * t


def _times(rate: float, duration: float, start: float = 0.0) -> FloatArray:
    if rate <= 0:
        return np.zeros(0)
    return start + np.arange(int(np.floor((duration - start) * rate + 1e-9)) + 1) / rate


def _noisy(rng: np.random.Generator, clean: FloatArray, s: SensorNoise) -> FloatArray:
    """Clean samples (k, m) plus one constant bias per column and white noise per sample."""
    bias = rng.normal(0.0, s.bias, clean.shape[1]) if s.bias > 0 else np.zeros(clean.shape[1])
    noise = rng.normal(0.0, s.noise, clean.shape) if s.noise > 0 else 0.0
    return clean + bias + noise


def make_bundles(
    traj: Trajectory,
    sensors: Sensors,
    duration: float,
    seed: int,
    *,
    usbl: bool = False,
    gps: bool = False,
    dvl_dropout: float = 0.0,
    dvl_outage: tuple[float, float] | None = None,
    dvl_phase: float = 0.0,
) -> list[SensorBundle]:
    """Every sample of ``[0, duration]`` s, grouped into 10 Hz bundles ``(t - TICK, t]``.

    ``dvl_phase`` (s) delays the DVL clock against the others, as for an unsynchronised unit.
    """
    rng = np.random.default_rng(seed)
    th = traj.pitch

    t = _times(sensors.imu_accel.rate, duration)
    _, _, acc, psi, psi_dot = traj.truth(t)
    f_b = ned_to_body(np.full(t.size, th), psi, acc - G_NED)
    rates = np.stack([np.zeros_like(t), np.zeros_like(t), psi_dot * math.cos(th)], axis=1)  # p, q, r
    imu = np.column_stack([t, _noisy(rng, f_b, sensors.imu_accel), _noisy(rng, rates, sensors.imu_gyro)])

    t = _times(sensors.dvl.rate, duration, start=dvl_phase)
    _, vel, _, psi, _ = traj.truth(t)
    uvw = _noisy(rng, ned_to_body(np.full(t.size, th), psi, vel), sensors.dvl)
    dvl = np.column_stack([t, np.ones_like(t), uvw, np.full(t.size, 55.0)])
    lost = rng.random(t.size) < dvl_dropout
    if dvl_outage is not None:
        lost |= (t >= dvl_outage[0]) & (t < dvl_outage[1])
    dvl[lost, 1] = 0.0
    dvl[lost, 2:] = np.nan

    t = _times(sensors.depth.rate, duration)
    pos, _, _, _, _ = traj.truth(t)
    depth = np.column_stack([t, _noisy(rng, pos[:, 2:3], sensors.depth)])

    t = _times(sensors.ahrs.rate, duration)
    _, _, _, psi, _ = traj.truth(t)
    ahrs = np.column_stack([t, _noisy(rng, np.stack([np.full(t.size, th), psi], axis=1), sensors.ahrs)])

    t = _times(sensors.gps.rate, duration) if gps else np.zeros(0)
    pos, _, _, _, _ = traj.truth(t)
    ne = _noisy(rng, pos[:, :2], sensors.gps)
    lat, lon, _ = pymap3d.ned2geodetic(ne[:, 0], ne[:, 1], 0.0, *ORIGIN, 0.0)
    gps_rows = np.column_stack([t, lat, lon, np.full(t.size, sensors.gps.noise)]).reshape(-1, 4)

    t = _times(sensors.usbl.rate, duration) if usbl else np.zeros(0)
    pos, _, _, _, _ = traj.truth(t)
    usbl_rows = np.column_stack([t, _noisy(rng, pos, sensors.usbl), np.full(t.size, sensors.usbl.noise)])

    records = {"imu": imu, "dvl": dvl, "depth": depth, "ahrs": ahrs, "gps": gps_rows,
               "usbl": usbl_rows.reshape(-1, 5)}
    n_ticks = round(duration / TICK) + 1
    tick_of = {k: np.ceil(v[:, 0] / TICK - 1e-9).astype(int) for k, v in records.items()}
    return [
        SensorBundle(vehicle=1, step=j, t=j * TICK, **{k: v[tick_of[k] == j] for k, v in records.items()})
        for j in range(n_ticks)
    ]


def run(
    bundles: list[SensorBundle],
    sensors: Sensors,
    traj: Trajectory,
    *,
    kind: FilterKind = FilterKind.EKF,
    start_error: tuple[float, float, float] = (0.0, 0.0, 0.0),
    initial_position_std: float = 0.1,
) -> list[NavEstimate]:
    """The estimate after each bundle, from a start at the true position plus ``start_error``."""
    start = traj.truth(np.zeros(1))[0][0] + np.asarray(start_error)
    nav = NavigationEstimator(sensors, *ORIGIN, start, initial_yaw=traj.yaw0, kind=kind,
                              initial_position_std=initial_position_std)
    out = []
    for b in bundles:
        nav.ingest(b)
        out.append(nav.state)
    return out


def position_errors(states: list[NavEstimate], traj: Trajectory) -> FloatArray:
    """Estimate minus truth (k, 3), m, at the time of each estimate."""
    t = np.array([s.t for s in states])
    return np.array([s.position for s in states]) - traj.truth(t)[0]


def perfect(s: Sensors) -> Sensors:
    """The same sensor suite with zero noise and zero bias everywhere."""

    def zero(n: SensorNoise) -> SensorNoise:
        return SensorNoise(rate=n.rate, noise=0.0)

    return replace(s, imu_accel=zero(s.imu_accel), imu_gyro=zero(s.imu_gyro), dvl=zero(s.dvl),
                   depth=zero(s.depth), ahrs=zero(s.ahrs), gps=zero(s.gps), usbl=zero(s.usbl))


# ---------------------------------------------------------------------------------------------- tests


def test_ekf_and_ukf_agree_on_the_same_samples() -> None:
    sensors, traj = Sensors(), Trajectory(turn_start=30.0)
    bundles = make_bundles(traj, sensors, 100.0, seed=1, usbl=True, dvl_dropout=0.05)
    ekf = run(bundles, sensors, traj, kind=FilterKind.EKF, start_error=(3.0, -2.0, 0.5),
              initial_position_std=5.0)
    ukf = run(bundles, sensors, traj, kind=FilterKind.UKF, start_error=(3.0, -2.0, 0.5),
              initial_position_std=5.0)

    gap = np.array([e.position - u.position for e, u in zip(ekf, ukf, strict=True)])
    assert np.max(np.linalg.norm(gap, axis=1)) < 0.03  # m, over the whole run, turn included
    np.testing.assert_allclose(ukf[-1].velocity_ned, ekf[-1].velocity_ned, atol=1e-3)
    np.testing.assert_allclose(np.diag(ukf[-1].covariance), np.diag(ekf[-1].covariance), rtol=0.1)
    # The filters did real work: the 3 m start error is gone, the estimate is good.
    assert np.linalg.norm(position_errors(ekf, traj)[-1]) < 2.0


@pytest.mark.parametrize("seed", [2, 3, 4])
def test_dead_reckoning_drift_is_small_and_covered_by_the_covariance(seed: int) -> None:
    sensors, traj = Sensors(), Trajectory()
    duration = 300.0 / traj.speed  # 300 m, through the turn
    states = run(make_bundles(traj, sensors, duration, seed=seed), sensors, traj)

    err = position_errors(states, traj)
    horizontal = np.linalg.norm(err[:, :2], axis=1)
    travelled = np.array([traj.distance(s.t) for s in states])
    sigma = np.array([s.position_std for s in states])
    far = travelled >= 20.0  # before that 1 % is below the start uncertainty
    assert np.all(horizontal[far] < 0.01 * travelled[far])
    assert np.all(np.abs(err[:, :2]) <= 3.0 * sigma[:, :2])
    assert np.all(np.abs(err[:, 2]) < 0.2)  # depth is measured directly
    assert states[-1].t == pytest.approx(duration)


@pytest.mark.parametrize("fix", ["usbl", "gps"])
def test_an_absolute_fix_pulls_a_wrong_start_back(fix: str) -> None:
    sensors = Sensors()
    # GPS only works at the surface; the USBL run stays at 5 m.
    traj = Trajectory(depth=0.3, pitch=0.0) if fix == "gps" else Trajectory()
    duration = 25.0
    wrong = (12.0, -16.0, 0.0)  # 20 m off
    fixed = run(make_bundles(traj, sensors, duration, seed=5, usbl=fix == "usbl", gps=fix == "gps"),
                sensors, traj, start_error=wrong, initial_position_std=30.0)
    blind = run(make_bundles(traj, sensors, duration, seed=5), sensors, traj, start_error=wrong,
                initial_position_std=30.0)

    assert np.linalg.norm(position_errors(blind, traj)[-1]) > 19.0  # without fixes it stays wrong
    err = position_errors(fixed, traj)
    # The first fix (t = 0) takes out nearly all of the 20 m at once; later fixes average the noise.
    assert np.all(np.linalg.norm(err, axis=1) < 5.0)
    assert np.linalg.norm(err[-1]) < 1.5
    assert np.all(np.abs(err[-1]) <= 3.0 * fixed[-1].position_std)  # and the filter knows how well


def test_invalid_dvl_rows_are_skipped() -> None:
    sensors, traj = Sensors(), Trajectory(turn_start=20.0)
    bundles = make_bundles(traj, sensors, 60.0, seed=6, dvl_dropout=0.3, dvl_outage=(30.0, 35.0))
    assert sum(int(np.sum(b.dvl[:, 1] == 0.0)) for b in bundles) > 50
    # The wire puts NaN in rows without bottom lock; a DVL that reports a stale 0 instead must be
    # skipped by its valid flag too.
    for b in bundles[::7]:
        b.dvl[b.dvl[:, 1] == 0.0, 2:5] = 0.0
    assert any(np.isnan(b.dvl).any() for b in bundles)
    cleaned = [replace(b, dvl=b.dvl[b.dvl[:, 1] == 1.0]) for b in bundles]

    with_nan = run(bundles, sensors, traj)
    without = run(cleaned, sensors, traj)

    for skipped, removed in zip(with_nan, without, strict=True):
        assert np.all(np.isfinite(skipped.covariance))
        np.testing.assert_array_equal(skipped.position, removed.position)
        np.testing.assert_array_equal(skipped.covariance, removed.covariance)
    assert np.max(np.linalg.norm(position_errors(with_nan, traj), axis=1)) < 0.5
    # During the 5 s outage the filter coasts on the IMU and says so.
    t = np.array([s.t for s in with_nan])
    vel_std = np.array([np.sqrt(np.diag(s.covariance)[3]) for s in with_nan])
    assert vel_std[np.argmin(np.abs(t - 34.9))] > 3.0 * vel_std[np.argmin(np.abs(t - 29.9))]


@pytest.mark.parametrize("kind", [FilterKind.EKF, FilterKind.UKF])
def test_perfect_sensors_track_truth(kind: FilterKind) -> None:
    sensors, traj = perfect(Sensors()), Trajectory(turn_start=20.0)
    duration = 100.0  # straight, the whole turn, straight
    # DVL pings fall between AHRS samples, so they are rotated with the attitude carried by the gyro.
    bundles = make_bundles(traj, sensors, duration, seed=7, dvl_phase=0.05)
    states = run(bundles, sensors, traj, kind=kind)

    assert np.max(np.linalg.norm(position_errors(states, traj), axis=1)) < 0.01

    t = np.array([s.t for s in states])
    _, vel, _, psi, psi_dot = traj.truth(t)
    i = int(np.argmin(np.abs(t - 50.0)))  # mid-turn
    eta, nu = to_eta_nu(states[i])
    assert eta[3] == pytest.approx(traj.pitch, abs=1e-9)
    assert eta[4] == pytest.approx(psi[i], abs=1e-6)
    body = ned_to_body(np.array([traj.pitch]), psi[i:i + 1], vel[i:i + 1])[0]
    np.testing.assert_allclose(nu[:3], body, atol=1e-3)  # u = V cos(theta), w = V sin(theta)
    assert nu[4] == pytest.approx(psi_dot[i] * math.cos(traj.pitch), abs=1e-9)
