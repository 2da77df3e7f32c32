"""Navigation filter on synthetic sensor data of a known trajectory (no simulator involved).

The trajectory is analytic: a straight leg at 1.5 m/s and 5 m depth, a constant-rate 90 degree turn,
a second straight leg, flown with a constant nose-up trim so every rotation sees a non-zero pitch.
Sensor samples follow the wire layouts of :class:`common.wire.SensorBundle` and the datasheet of
:class:`common.scenario.Sensors` (white noise plus a constant bias per axis, seeded). The estimator's
composed predicts and stacked updates are checked against a sample-by-sample reference filter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pymap3d
import pytest
from numpy.typing import NDArray

from common.auv_model import body_to_ned, ned_to_body
from common.scenario import SensorNoise, Sensors
from common.wire import SensorBundle
from vehicle.navigation.estimator import (
    BIAS_WANDER_TIME,
    GRAVITY,
    INITIAL_VELOCITY_STD,
    SIGMA_FLOOR,
    FilterKind,
    NavEstimate,
    NavigationEstimator,
    _advance,
    _Ekf,
    _events,
    _rotation,
    _Ukf,
    to_eta_nu,
)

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


# --------------------------------------------------------- equivalence with the sample-by-sample filter


class SequentialReference:
    """The estimator's model the straightforward way: a plain numpy Kalman filter with one predict per
    IMU sub-step and one update per measurement, sample by sample in ``(t, kind)`` order.

    The estimator composes the sub-steps between measurement times into one predict and stacks the
    measurements of one timestamp into one update; both are exact, so the two must agree to rounding.
    """

    def __init__(self, sensors: Sensors, start: FloatArray, yaw: float, position_std: float) -> None:
        def var(s: SensorNoise) -> float:
            return max(s.noise**2 + s.bias**2, SIGMA_FLOOR**2)

        self.sensors = sensors
        bias_var = max(sensors.imu_accel.bias**2 + (GRAVITY * sensors.ahrs.bias) ** 2, SIGMA_FLOOR**2)
        self.x = np.concatenate([start, np.zeros(6)])
        self.P = np.diag([position_std**2] * 3 + [INITIAL_VELOCITY_STD**2] * 3 + [bias_var] * 3)
        self.accel_psd = (max(sensors.imu_accel.noise, SIGMA_FLOOR) ** 2 / sensors.imu_accel.rate
                          + (GRAVITY * sensors.ahrs.noise) ** 2 / sensors.ahrs.rate)
        self.bias_psd = bias_var / BIAS_WANDER_TIME
        self.var = {"dvl": var(sensors.dvl), "depth": var(sensors.depth), "gps": var(sensors.gps),
                    "usbl": var(sensors.usbl)}
        self.t = self.t_fix = math.nan
        self.theta, self.psi, self.q, self.r = 0.0, yaw, 0.0, 0.0
        self.f_b = -ned_to_body(np.zeros(1), np.array([yaw]), G_NED[None, :])[0]

    def rotation(self) -> FloatArray:
        return body_to_ned(np.full(3, self.theta), np.full(3, self.psi), np.eye(3)).T

    def ingest(self, b: SensorBundle) -> None:
        records = (b.imu, b.ahrs, b.dvl, b.depth, b.gps, b.usbl)
        events = [(row[0], kind, row) for kind, rows in enumerate(records) for row in rows
                  if math.isfinite(row[0])]
        for t, kind, row in sorted(events, key=lambda ev: (ev[0], ev[1])):
            self.advance(t)
            if kind == 0 and np.all(np.isfinite(row[1:7])):
                self.f_b, self.q, self.r = row[1:4].copy(), row[5], row[6]
            elif kind == 1 and np.all(np.isfinite(row[1:3])):
                self.theta, self.psi = row[1], row[2]
            elif kind == 2 and row[1] > 0.5:
                H = np.zeros((3, 9))
                H[:, 3:6] = self.rotation().T
                self.update(row[2:5], H, self.var["dvl"])
            elif kind == 3:
                self.update(row[1:2], np.eye(9)[2:3], self.var["depth"])
            elif kind == 4:
                n, e, _ = pymap3d.geodetic2ned(row[1], row[2], 0.0, *ORIGIN, 0.0)
                var = max(self.var["gps"], float(np.fmax(row[3], 0.0)) ** 2)
                if self.update(np.array([n, e]), np.eye(9)[:2], var):
                    self.t_fix = self.t
            elif kind == 5:
                var = max(self.var["usbl"], float(np.fmax(row[4], 0.0)) ** 2)
                if self.update(row[1:4], np.eye(9)[:3], var):
                    self.t_fix = self.t

    def advance(self, t: float) -> None:
        if math.isnan(self.t):
            self.t = self.t_fix = t
            return
        dt = t - self.t
        if dt <= 0.0:
            return
        R, I3 = self.rotation(), np.eye(3)
        F = np.eye(9)
        F[:3, 3:6], F[:3, 6:], F[3:6, 6:] = dt * I3, -0.5 * dt**2 * R, -dt * R
        a = R @ self.f_b + G_NED
        u = np.concatenate([0.5 * dt**2 * a, dt * a, np.zeros(3)])
        q = self.accel_psd
        Q = np.zeros((9, 9))
        Q[:3, :3], Q[:3, 3:6], Q[3:6, :3] = q * dt**3 / 3 * I3, q * dt**2 / 2 * I3, q * dt**2 / 2 * I3
        Q[3:6, 3:6], Q[6:, 6:] = q * dt * I3, self.bias_psd * dt * I3
        speed2 = self.x[3] ** 2 + self.x[4] ** 2
        rate2 = self.sensors.dvl.bias**2 + self.sensors.ahrs.bias**2 * speed2
        tau = t - self.t_fix
        Q[0, 0] += rate2 * (tau**2 - max(tau - dt, 0.0) ** 2)
        Q[1, 1] += rate2 * (tau**2 - max(tau - dt, 0.0) ** 2)
        self.x = F @ self.x + u
        self.P = F @ self.P @ F.T + Q
        self.psi += self.r / math.cos(self.theta) * dt
        self.theta += self.q * dt
        self.t = t

    def update(self, z: FloatArray, H: FloatArray, var: float) -> bool:
        if not np.all(np.isfinite(z)):
            return False
        R = var * np.eye(len(z))
        K = self.P @ H.T @ np.linalg.inv(H @ self.P @ H.T + R)
        self.x = self.x + K @ (z - H @ self.x)
        I_KH = np.eye(9) - K @ H
        P = I_KH @ self.P @ I_KH.T + K @ R @ K.T
        self.P = 0.5 * (P + P.T)
        return True


def odd_sensors() -> Sensors:
    """Rates off the IMU grid and off the tick ends, so samples fall between IMU samples."""
    s = Sensors()
    return replace(s, dvl=replace(s.dvl, rate=3.0), depth=replace(s.depth, rate=7.0),
                   ahrs=replace(s.ahrs, rate=4.0), usbl=replace(s.usbl, rate=1.0),
                   gps=replace(s.gps, rate=1.5))


def with_faults(bundles: list[SensorBundle]) -> list[SensorBundle]:
    """NaN values, invalid DVL rows, stale samples, repeated timestamps and empty bundles."""
    out = []
    for k, b in enumerate(bundles):
        rec = {name: getattr(b, name).copy() for name in ("imu", "ahrs", "dvl", "depth", "gps", "usbl")}
        if k % 7 == 1 and len(rec["imu"]) > 2:
            rec["imu"][2, 5] = np.nan
        if k % 11 == 2 and len(rec["ahrs"]):
            rec["ahrs"][0, 1] = np.nan
        if k % 5 == 3 and len(rec["dvl"]):
            rec["dvl"][0, 1], rec["dvl"][0, 2:5] = 0.0, 0.0  # invalid flag, stale zeros
        if k % 13 == 4 and len(rec["dvl"]):
            rec["dvl"][0, 3] = np.nan  # valid flag but a NaN velocity
        if k % 9 == 5 and len(rec["depth"]):
            rec["depth"][0, 1] = np.nan
        if k % 3 == 0 and len(rec["gps"]):
            rec["gps"][0, 3] = np.nan if k % 2 else -5.0  # no (usable) reported sigma: the datasheet one
        if k % 4 == 0 and len(rec["usbl"]):
            rec["usbl"][0, 1] = np.nan
        if k % 17 == 6 and k > 0:  # samples older than the filter time, and one timestamp twice
            rec["depth"] = np.vstack([bundles[k - 1].depth, rec["depth"], bundles[k - 1].depth])
            rec["ahrs"] = np.vstack([bundles[k - 1].ahrs, rec["ahrs"]])
        if k % 10 == 1:  # a USBL fix from within the last tick, late
            rec["usbl"] = np.vstack([bundles[k - 1].usbl - [0.05, 0.0, 0.0, 0.0, 0.0], rec["usbl"]])
        if k % 41 == 20:
            rec = {name: v[:0] for name, v in rec.items()}
        out.append(replace(b, **rec))
    return out


def assert_same_estimate(ref: SequentialReference, est: NavEstimate, *, tol: float) -> None:
    assert est.t == ref.t
    np.testing.assert_allclose(est.position, ref.x[:3], rtol=0.0, atol=tol)  # m
    np.testing.assert_allclose(est.velocity_ned, ref.x[3:6], rtol=0.0, atol=tol)  # m/s
    np.testing.assert_allclose(est.accel_bias, ref.x[6:], rtol=0.0, atol=tol)  # m/s^2
    assert est.pitch == pytest.approx(ref.theta, abs=1e-12)
    assert est.yaw == pytest.approx(math.remainder(ref.psi, 2 * math.pi), abs=1e-12)
    scale = np.sqrt(np.outer(np.diag(ref.P), np.diag(ref.P)))
    assert np.max(np.abs(est.covariance - ref.P) / scale) < tol


@pytest.mark.parametrize("kind", [FilterKind.EKF, FilterKind.UKF])
def test_matches_the_sample_by_sample_filter(kind: FilterKind) -> None:
    sensors = odd_sensors()
    traj = Trajectory(depth=0.3, turn_start=15.0, turn_time=30.0)  # at the surface: GPS and USBL fixes
    bundles = with_faults(make_bundles(traj, sensors, 60.0, seed=8, usbl=True, gps=True, dvl_dropout=0.1,
                                       dvl_phase=0.05))
    start = traj.truth(np.zeros(1))[0][0] + np.array([2.0, -1.0, 0.3])
    nav = NavigationEstimator(sensors, *ORIGIN, start, traj.yaw0, kind=kind, initial_position_std=3.0)
    ref = SequentialReference(sensors, start, traj.yaw0, position_std=3.0)
    for b in bundles:
        nav.ingest(b)
        ref.ingest(b)
        assert_same_estimate(ref, nav.state, tol=1e-9)
    # The run exercised what it should: fixes pulled the 2 m start error in, the filter tracks.
    assert np.linalg.norm(position_errors([nav.state], traj)[-1]) < 1.0


def test_one_composed_predict_equals_the_sub_step_predicts() -> None:
    sensors = Sensors()
    traj = Trajectory(turn_start=5.0)
    bundles = make_bundles(traj, sensors, 12.0, seed=9, usbl=True)
    start = traj.truth(np.zeros(1))[0][0]
    nav = NavigationEstimator(sensors, *ORIGIN, start, traj.yaw0)
    ref = SequentialReference(sensors, start, traj.yaw0, position_std=1.0)
    for b in bundles[:-1]:  # a realistic state: moving, turning, 2 s after a USBL fix
        nav.ingest(b)
        ref.ingest(b)
    last = bundles[-1]
    # Irregular IMU sub-steps, an AHRS sample between them, IMU and AHRS samples with NaN values.
    t0 = nav.state.t
    imu = np.repeat(last.imu[-1:], 8, axis=0)
    imu[:, 0] = t0 + np.array([0.013, 0.031, 0.05, 0.07, 0.071, 0.09, 0.11, 0.13])
    imu[:, 1:] += np.random.default_rng(3).normal(0.0, 0.05, (8, 6))
    imu[4, 2] = np.nan
    ahrs = np.array([[t0 + 0.06, 0.08, traj.yaw0 + 0.9], [t0 + 0.1, np.nan, 0.0]])
    bundle = replace(last, imu=imu, ahrs=ahrs, dvl=last.dvl[:0], depth=last.depth[:0], usbl=last.usbl[:0])

    events, kinds = _events(bundle.imu, bundle.ahrs, bundle.dvl, bundle.depth, bundle.gps, bundle.usbl)
    est = nav.state
    x0, P0 = np.concatenate([est.position, est.velocity_ned, est.accel_bias]), est.covariance
    carry = nav._carry.copy()
    stop, steps, F, u, Q, z, _, _ = _advance(events, kinds, 0, x0, carry, nav._noise)
    assert (stop, steps, z.size) == (10, 10, 0)  # one predict for all ten sub-steps, no update

    ref.x, ref.P = x0.copy(), P0.copy()
    ref.ingest(bundle)
    np.testing.assert_allclose(F @ x0 + u, ref.x, rtol=1e-12, atol=1e-12)
    scale = np.sqrt(np.outer(np.diag(ref.P), np.diag(ref.P)))
    assert np.max(np.abs(F @ P0 @ F.T + Q - ref.P) / scale) < 1e-12
    assert (carry[0], carry[2]) == pytest.approx((ref.t, ref.theta), abs=1e-12)
    assert carry[3] == pytest.approx(ref.psi, abs=1e-12)


# The UKF's sigma points cost it a few digits (a Cholesky factor per update).
@pytest.mark.parametrize(("filter_cls", "tol"), [(_Ekf, 1e-12), (_Ukf, 1e-10)])
def test_one_stacked_update_equals_sequential_updates(filter_cls: type[_Ekf | _Ukf], tol: float) -> None:
    rng = np.random.default_rng(10)
    A = rng.normal(size=(9, 9))
    sigma = np.diag([2.0, 2.0, 1.0, 0.3, 0.3, 0.3, 0.01, 0.01, 0.01])
    P0 = sigma @ (A @ A.T / 9 + np.eye(9)) @ sigma  # correlated, with the estimator's spread of scales
    x0 = rng.normal(size=9)
    R = body_to_ned(np.full(3, 0.1), np.full(3, 1.2), np.eye(3)).T
    blocks = [(np.hstack([np.zeros((3, 3)), R.T, np.zeros((3, 3))]), 1e-4),  # DVL
              (np.eye(9)[2:3], 0.0025), (np.eye(9)[:2], 2.25), (np.eye(9)[:3], 1.0)]  # depth, GPS, USBL
    zs = [H @ x0 + rng.normal(0.0, 0.5, H.shape[0]) for H, _ in blocks]

    one, seq = filter_cls(x0, P0), filter_cls(x0, P0)
    H_all = np.vstack([H for H, _ in blocks])
    R_all = np.diag(np.concatenate([np.full(H.shape[0], v) for H, v in blocks]))
    one.update(np.concatenate(zs), H_all, R_all)
    for (H, v), z in zip(blocks, zs, strict=True):
        seq.update(z, H, v * np.eye(H.shape[0]))

    np.testing.assert_allclose(one.x, seq.x, rtol=tol, atol=tol)
    scale = np.sqrt(np.outer(np.diag(seq.P), np.diag(seq.P)))
    assert np.max(np.abs(one.P - seq.P) / scale) < tol
    assert np.max(np.abs(one.P - P0) / scale) > 0.1  # the update did something


def test_rows_without_a_finite_timestamp_are_skipped() -> None:
    sensors, traj = Sensors(), Trajectory(turn_start=5.0)
    # DVL pings fall between IMU samples; a NaN timestamp must not let one jump the IMU samples after it.
    bundles = make_bundles(traj, sensors, 20.0, seed=12, dvl_phase=0.05)
    broken = []
    for b in bundles:
        imu = b.imu.copy()
        if len(imu) == 5:
            imu[3, 0] = np.nan
        broken.append(replace(b, imu=imu))
    cleaned = [replace(b, imu=b.imu[np.isfinite(b.imu[:, 0])]) for b in broken]
    for skipped, removed in zip(run(broken, sensors, traj), run(cleaned, sensors, traj), strict=True):
        np.testing.assert_array_equal(skipped.position, removed.position)
        np.testing.assert_array_equal(skipped.covariance, removed.covariance)


@pytest.mark.parametrize("theta", [-1.2, -0.3, 0.0, 0.05, 0.9])
def test_the_filter_rotation_is_the_plants(theta: float) -> None:
    for psi in np.linspace(-math.pi, math.pi, 9):
        R = body_to_ned(np.full(3, theta), np.full(3, psi), np.eye(3)).T
        np.testing.assert_allclose(_rotation(theta, psi), R, rtol=0.0, atol=1e-15)
