"""The AUV's navigation filter: IMU-driven strapdown prediction corrected by DVL, depth, GPS and USBL.

The filter sees sensor samples only (the :class:`~common.wire.SensorBundle` of each tick), never truth.

State (9,), NED frame of the scenario origin::

    x = [n, e, d, vn, ve, vd, b_ax, b_ay, b_az]
         position m, velocity over ground m/s, body-frame accelerometer bias m/s^2

Attitude is not estimated: pitch and yaw are the latest AHRS sample, carried forward between AHRS
samples with the gyro rates ``q``, ``r`` (zero-roll kinematics of :mod:`common.auv_model`). Given the
attitude, both the motion model and every measurement are linear in ``x``, so the EKF and the UKF
(:class:`FilterKind`) are two implementations of the same estimator and must agree.

Model, per IMU sample (zero-order hold of the newest sample, sub-step ``dt`` from the timestamps)::

    a_ned = R(theta, psi) (f_b - b) + g_ned,        g_ned = (0, 0, g)
    p' = p + v dt + a_ned dt^2 / 2,    v' = v + a_ned dt,    b' = b

Measurements: DVL ``R^T v`` (body velocity over ground), depth ``d``, GPS ``(n, e)`` after
``pymap3d.geodetic2ned`` about the scenario origin, USBL ``(n, e, d)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np
import pymap3d
from filterpy.kalman import ExtendedKalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter
from numpy.typing import NDArray

from common.auv_model import body_to_ned, ned_to_body
from common.scenario import SensorNoise, Sensors
from common.wire import SensorBundle

FloatArray = NDArray[np.float64]

DIM_X = 9
GRAVITY = 9.81  # m/s^2, the plant's value (VehicleParams.g)

#: Smallest 1-sigma the filter will believe of any sensor, in the sensor's own unit. A datasheet may say
#: "perfect" (zero noise); a zero variance would make the innovation covariance singular and the UKF's
#: Cholesky factor of P fail, and no real instrument is better than this.
SIGMA_FLOOR = 1e-4

#: Default 1-sigma of the initial velocity, m/s: the start speed is not given, so cover cruise speeds.
INITIAL_VELOCITY_STD = 2.0

#: Time over which the accelerometer bias may wander by one datasheet sigma, s. The datasheet bias is a
#: constant, but a slow random walk keeps the bias states responsive and their covariance positive.
BIAS_WANDER_TIME = 3600.0

_POS = slice(0, 3)
_VEL = slice(3, 6)
_BIAS = slice(6, 9)

# Processing order of samples with equal timestamps: the IMU first (it carries the filter to ``t``),
# then the AHRS (so a measurement at ``t`` is rotated with the attitude of ``t``), then the aiding sensors.
_IMU, _AHRS, _DVL, _DEPTH, _GPS, _USBL = range(6)


class FilterKind(Enum):
    """Which filterpy filter runs the (identical) model."""

    EKF = "ekf"
    UKF = "ukf"


@dataclass(frozen=True)
class NavEstimate:
    """The filter's estimate after the last processed sample.

    Attributes
    ----------
    t : float
        Time of the last processed sample, s (NaN before the first sample).
    position : (3,) array
        NED position, m.
    velocity_ned : (3,) array
        NED velocity over ground, m/s.
    accel_bias : (3,) array
        Body-frame accelerometer bias, m/s^2.
    pitch, yaw : float
        Attitude, rad (AHRS carried forward with the gyro); yaw wrapped to (-pi, pi].
    q, r : float
        Pitch and yaw rates of the latest gyro sample, rad/s.
    covariance : (9, 9) array
        Covariance of ``[position, velocity_ned, accel_bias]``.
    """

    t: float
    position: FloatArray
    velocity_ned: FloatArray
    accel_bias: FloatArray
    pitch: float
    yaw: float
    q: float
    r: float
    covariance: FloatArray

    @property
    def position_std(self) -> FloatArray:
        """1-sigma of the NED position (3,), m."""
        return np.sqrt(np.diag(self.covariance)[_POS])


def to_eta_nu(est: NavEstimate) -> tuple[FloatArray, FloatArray]:
    """The controller's state from an estimate.

    Parameters
    ----------
    est : NavEstimate

    Returns
    -------
    eta : (5,) array
        ``[n, e, d, theta, psi]``, m and rad.
    nu : (5,) array
        ``[u, v, w, q, r]``: body velocity over ground ``R^T v_ned`` (m/s) and rates (rad/s).
    """
    uvw = ned_to_body(np.array([est.pitch]), np.array([est.yaw]), est.velocity_ned[None, :])[0]
    eta = np.array([*est.position, est.pitch, est.yaw])
    nu = np.array([*uvw, est.q, est.r])
    return eta, nu


def _rotation(theta: float, psi: float) -> FloatArray:
    """Body-to-NED rotation ``R = Rz(psi) Ry(theta)`` (3, 3) of a zero-roll vehicle.

    Built by rotating the body axes with :func:`common.auv_model.body_to_ned`, so the filter cannot
    drift from the plant's frame convention.
    """
    axes = body_to_ned(np.full(3, theta), np.full(3, psi), np.eye(3))  # rows are R e_x, R e_y, R e_z
    return axes.T


def _variance(s: SensorNoise) -> float:
    """What the filter honestly knows of one sensor: white noise plus an unknown constant bias, m^2 etc."""
    return max(s.noise**2 + s.bias**2, SIGMA_FLOOR**2)


def _measure(x: FloatArray, H: FloatArray) -> FloatArray:
    """Linear measurement ``H x``: used as the EKF's ``Hx`` and the UKF's ``hx``."""
    return H @ x


def _jacobian(_x: FloatArray, H: FloatArray) -> FloatArray:
    """The EKF's ``HJacobian``: the measurement is linear, so it is ``H`` itself."""
    return H


def _step(x: FloatArray, _dt: float, F: FloatArray, u: FloatArray) -> FloatArray:
    """The UKF's ``fx``: ``F x + u`` (``dt`` is already folded into ``F`` and ``u``)."""
    return F @ x + u


class _Ekf:
    """filterpy's EKF behind the small interface the estimator needs (1-D state in and out)."""

    def __init__(self, x0: FloatArray, P0: FloatArray) -> None:
        self._kf = ExtendedKalmanFilter(dim_x=DIM_X, dim_z=3)
        self._kf.x = x0.reshape(-1, 1).copy()
        self._kf.P = P0.copy()
        # predict() computes F x + B u; with B = I the control input u is the known part of the step.
        self._kf.B = np.eye(DIM_X)

    @property
    def x(self) -> FloatArray:
        return np.asarray(self._kf.x[:, 0])

    @property
    def P(self) -> FloatArray:
        return np.asarray(self._kf.P)

    def predict(self, F: FloatArray, u: FloatArray, Q: FloatArray) -> None:
        self._kf.F = F
        self._kf.Q = Q
        self._kf.predict(u=u.reshape(-1, 1))

    def update(self, z: FloatArray, H: FloatArray, R: FloatArray) -> None:
        self._kf.update(z.reshape(-1, 1), _jacobian, _measure, R=R, args=(H,), hx_args=(H,))
        # Joseph form keeps P symmetric only up to rounding; the UKF gets the same treatment.
        self._kf.P = 0.5 * (self._kf.P + self._kf.P.T)


class _Ukf:
    """filterpy's UKF behind the same interface as :class:`_Ekf`."""

    def __init__(self, x0: FloatArray, P0: FloatArray) -> None:
        # The model is linear given the attitude, so the sigma-point spread does not change the result;
        # alpha = 1, kappa = 0 gives non-negative mean weights and avoids the large cancelling weights of
        # a small alpha, which would cost precision next to the tiny bias variances.
        points = MerweScaledSigmaPoints(n=DIM_X, alpha=1.0, beta=2.0, kappa=0.0)
        self._kf = UnscentedKalmanFilter(dim_x=DIM_X, dim_z=3, dt=0.0, hx=_measure, fx=_step,
                                         points=points)
        self._kf.x = x0.copy()
        self._kf.P = P0.copy()

    @property
    def x(self) -> FloatArray:
        return np.asarray(self._kf.x)

    @property
    def P(self) -> FloatArray:
        return np.asarray(self._kf.P)

    def predict(self, F: FloatArray, u: FloatArray, Q: FloatArray) -> None:
        self._kf.Q = Q
        self._kf.predict(dt=0.0, F=F, u=u)
        self._kf.P = 0.5 * (self._kf.P + self._kf.P.T)

    def update(self, z: FloatArray, H: FloatArray, R: FloatArray) -> None:
        # filterpy's update() reuses the sigma points drawn at the end of predict(). Several measurements
        # share one cycle (DVL and depth at the same t), so redraw them from the current posterior.
        self._kf.sigmas_f = self._kf.points_fn.sigma_points(self._kf.x, self._kf.P)
        self._kf.update(z, R=R, H=H)
        # P - K S K^T is symmetric only up to rounding; an asymmetric P breaks the next Cholesky.
        self._kf.P = 0.5 * (self._kf.P + self._kf.P.T)


class NavigationEstimator:
    """Navigation filter of one AUV, fed with the sensor bundles of successive ticks.

    Parameters
    ----------
    sensors : Sensors
        The datasheet (noise sigmas, biases, rates); the filter's only knowledge of its instruments.
    origin_lat, origin_lon : float
        Geodetic origin of the NED frame, deg (``World.origin_lat/origin_lon``).
    initial_position : (3,) array_like
        Start position, NED m.
    initial_yaw : float
        Heading used until the first AHRS sample, rad.
    kind : FilterKind
        EKF or UKF implementation of the same model.
    initial_position_std : float
        1-sigma of ``initial_position`` per axis, m. Make it honest: a fix far outside it is believed
        only slowly.
    """

    def __init__(
        self,
        sensors: Sensors,
        origin_lat: float,
        origin_lon: float,
        initial_position: FloatArray | tuple[float, float, float],
        initial_yaw: float = 0.0,
        *,
        kind: FilterKind = FilterKind.EKF,
        initial_position_std: float = 1.0,
    ) -> None:
        if sensors.imu_accel.rate <= 0 or sensors.ahrs.rate <= 0:
            raise ValueError("the navigation filter needs an IMU and an AHRS (rates > 0)")
        self._sensors = sensors
        self._origin = (origin_lat, origin_lon)
        x0 = np.zeros(DIM_X)
        x0[_POS] = np.asarray(initial_position, dtype=float)
        # The pitch part of the AHRS bias tilts the gravity vector in the body frame by g * bias; it is a
        # constant body-frame specific-force error, indistinguishable from (and so absorbed by) b.
        bias_var = max(sensors.imu_accel.bias**2 + (GRAVITY * sensors.ahrs.bias) ** 2, SIGMA_FLOOR**2)
        P0 = np.diag([initial_position_std**2] * 3 + [INITIAL_VELOCITY_STD**2] * 3 + [bias_var] * 3)
        self._kf: _Ekf | _Ukf = _Ekf(x0, P0) if kind is FilterKind.EKF else _Ukf(x0, P0)

        # Process noise. A sample-and-hold error of sigma s held for 1/rate seconds spreads the velocity
        # like white acceleration of spectral density s^2 / rate. Two such errors drive the prediction:
        # accelerometer noise, and AHRS pitch noise, which leaks g * sigma of gravity into the horizontal.
        self._accel_psd = (
            max(sensors.imu_accel.noise, SIGMA_FLOOR) ** 2 / sensors.imu_accel.rate
            + (GRAVITY * sensors.ahrs.noise) ** 2 / sensors.ahrs.rate
        )
        self._bias_psd = bias_var / BIAS_WANDER_TIME
        # The DVL bias and the AHRS yaw bias are constant, so the velocity error they cause does not
        # average out the way the white noise in R does: horizontal position error grows linearly, at
        # sqrt(dvl_bias^2 + (speed * yaw_bias)^2) m/s, until an absolute fix. Without this term the
        # covariance grows like a random walk and the filter is overconfident after a few minutes.
        self._dvl_bias_var = sensors.dvl.bias**2
        self._yaw_bias_var = sensors.ahrs.bias**2

        self._R_dvl = _variance(sensors.dvl) * np.eye(3)
        self._R_depth = np.array([[_variance(sensors.depth)]])

        self._t = math.nan  # filter time, s; NaN until the first sample
        self._t_fix = math.nan  # time of the last absolute horizontal fix (or of the first sample), s
        self._theta = 0.0
        self._psi = initial_yaw
        self._q = 0.0
        self._r = 0.0
        # Specific force of an unaccelerated vehicle until the first IMU sample is held.
        self._f_b = -ned_to_body(np.zeros(1), np.array([initial_yaw]), np.array([[0.0, 0.0, GRAVITY]]))[0]

    # ---------------------------------------------------------------------------------- public API

    @property
    def state(self) -> NavEstimate:
        """The current estimate (copies: the caller may keep or modify it)."""
        x, P = self._kf.x, self._kf.P
        return NavEstimate(
            t=self._t,
            position=x[_POS].copy(),
            velocity_ned=x[_VEL].copy(),
            accel_bias=x[_BIAS].copy(),
            pitch=self._theta,
            yaw=math.pi - (math.pi - self._psi) % (2.0 * math.pi),  # (-pi, pi], as the AHRS reports
            q=self._q,
            r=self._r,
            covariance=P.copy(),
        )

    def ingest(self, bundle: SensorBundle) -> None:
        """Process every sample of one tick, in timestamp order.

        Parameters
        ----------
        bundle : SensorBundle
            The tick's samples; the timestamps inside the records are used, not ``bundle.t``. DVL rows
            flagged invalid and rows with non-finite values in the fields used are skipped. A sample
            older than the filter time is applied at the filter time (the filter never runs backwards).
        """
        events: list[tuple[float, int, FloatArray]] = []
        for kind, rows in ((_IMU, bundle.imu), (_AHRS, bundle.ahrs), (_DVL, bundle.dvl),
                           (_DEPTH, bundle.depth), (_GPS, bundle.gps), (_USBL, bundle.usbl)):
            events += [(float(row[0]), kind, row) for row in rows]
        events.sort(key=lambda ev: (ev[0], ev[1]))  # stable: same-kind samples keep their order
        for t, kind, row in events:
            if not math.isfinite(t):
                continue
            self._advance(t)
            if kind == _IMU:
                self._on_imu(row)
            elif kind == _AHRS:
                self._on_ahrs(row)
            elif kind == _DVL:
                self._on_dvl(row)
            elif kind == _DEPTH:
                self._update(row[1:2], _selector(2, 1), self._R_depth)
            elif kind == _GPS:
                self._on_gps(row)
            else:
                self._on_usbl(row)

    # ----------------------------------------------------------------------------------- prediction

    def _advance(self, t: float) -> None:
        """Propagate state and attitude from the filter time to ``t`` with the held IMU sample."""
        if math.isnan(self._t):
            self._t = self._t_fix = t
            return
        dt = t - self._t
        if dt <= 0.0:
            return
        R = _rotation(self._theta, self._psi)
        a_known = R @ self._f_b + np.array([0.0, 0.0, GRAVITY])  # NED acceleration without the bias

        F = np.eye(DIM_X)
        F[_POS, _VEL] = dt * np.eye(3)
        F[_POS, _BIAS] = -0.5 * dt**2 * R
        F[_VEL, _BIAS] = -dt * R
        u = np.concatenate([0.5 * dt**2 * a_known, dt * a_known, np.zeros(3)])
        self._kf.predict(F, u, self._process_noise(t, dt))

        # Carry the AHRS attitude with the gyro (zero-roll kinematics, theta' = q, psi' = r / cos theta),
        # so a measurement between AHRS samples is rotated with the attitude of its own time.
        self._psi += self._r / math.cos(self._theta) * dt
        self._theta += self._q * dt
        self._t = t

    def _process_noise(self, t: float, dt: float) -> FloatArray:
        """Q (9, 9) of one step of ``dt`` s ending at ``t``."""
        q = self._accel_psd
        Q = np.zeros((DIM_X, DIM_X))
        # Discretised white acceleration, isotropic in NED (R q I R^T = q I).
        Q[_POS, _POS] = q * dt**3 / 3.0 * np.eye(3)
        Q[_POS, _VEL] = Q[_VEL, _POS] = q * dt**2 / 2.0 * np.eye(3)
        Q[_VEL, _VEL] = q * dt * np.eye(3)
        Q[_BIAS, _BIAS] = self._bias_psd * dt * np.eye(3)
        # Correlated drift: the variance (rate * tau)^2 of a linear growth, tau = time since the last
        # horizontal fix, added step by step. Depth is measured absolutely, so only n and e drift.
        speed = float(np.hypot(*self._kf.x[3:5]))
        rate2 = self._dvl_bias_var + self._yaw_bias_var * speed**2
        tau = t - self._t_fix
        drift = rate2 * (tau**2 - max(tau - dt, 0.0) ** 2)
        Q[0, 0] += drift
        Q[1, 1] += drift
        return Q

    def _on_imu(self, row: FloatArray) -> None:
        if np.all(np.isfinite(row[1:7])):
            self._f_b = row[1:4].copy()
            self._q, self._r = float(row[5]), float(row[6])

    def _on_ahrs(self, row: FloatArray) -> None:
        if np.all(np.isfinite(row[1:3])):
            # The AHRS is the attitude reference; the gyro only carries it between AHRS samples.
            self._theta, self._psi = float(row[1]), float(row[2])

    # -------------------------------------------------------------------------------------- updates

    def _update(self, z: FloatArray, H: FloatArray, R: FloatArray) -> bool:
        """Apply one linear measurement ``z = H x + noise(R)``; skipped (False) if ``z`` is not finite."""
        if not np.all(np.isfinite(z)):
            return False
        self._kf.update(np.asarray(z, dtype=float), H, R)
        return True

    def _on_dvl(self, row: FloatArray) -> None:
        if row[1] > 0.5:  # valid flag (NaN compares false); the velocities are NaN when not valid
            H = np.zeros((3, DIM_X))
            H[:, _VEL] = _rotation(self._theta, self._psi).T  # h = R^T v_ned
            self._update(row[2:5], H, self._R_dvl)

    def _on_gps(self, row: FloatArray) -> None:
        n, e, _ = pymap3d.geodetic2ned(row[1], row[2], 0.0, self._origin[0], self._origin[1], 0.0)
        # Never believe a fix more than the datasheet, but honour a sensor that reports a worse one.
        var = max(_variance(self._sensors.gps), float(np.fmax(row[3], 0.0)) ** 2)
        if self._update(np.array([n, e], dtype=float), _selector(0, 2), var * np.eye(2)):
            self._t_fix = self._t

    def _on_usbl(self, row: FloatArray) -> None:
        var = max(_variance(self._sensors.usbl), float(np.fmax(row[4], 0.0)) ** 2)
        if self._update(row[1:4], _selector(0, 3), var * np.eye(3)):
            self._t_fix = self._t


def _selector(first: int, count: int) -> FloatArray:
    """H (count, 9) picking ``count`` consecutive state components starting at ``first``."""
    H = np.zeros((count, DIM_X))
    H[np.arange(count), first + np.arange(count)] = 1.0
    return H
