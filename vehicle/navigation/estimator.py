"""The AUV's navigation filter: IMU-driven strapdown prediction corrected by DVL, depth, GPS and USBL.

The filter sees sensor samples only (the :class:`~common.wire.SensorBundle` of each tick), never truth.

State (9,), NED frame of the scenario origin::

    x = [n, e, d, vn, ve, vd, b_ax, b_ay, b_az]
         position m, velocity over ground m/s, body-frame accelerometer bias m/s^2

Attitude is not estimated: pitch and yaw are the latest AHRS sample, carried forward between AHRS
samples with the gyro rates ``q``, ``r`` (zero-roll kinematics of :mod:`common.auv_model`). Given the
attitude, both the motion model and every measurement are linear in ``x``, so the EKF and the UKF
(:class:`FilterKind`) are two implementations of the same estimator and must agree.

Model, per sub-step ``k`` of ``dt`` between consecutive sample times (zero-order hold of the newest IMU
sample)::

    a_ned = R(theta, psi) (f_b - b) + g_ned,        g_ned = (0, 0, g)
    p' = p + v dt + a_ned dt^2 / 2,    v' = v + a_ned dt,    b' = b
    i.e.  x_k = F_k x_{k-1} + u_k + w_k,    w_k ~ N(0, Q_k)

Measurements: DVL ``R^T v`` (body velocity over ground), depth ``d``, GPS ``(n, e)`` after
``pymap3d.geodetic2ned`` about the scenario origin, USBL ``(n, e, d)``.

Processing. Samples are taken in timestamp order; within one timestamp the IMU first (it carries the
filter to ``t``), then the AHRS (so a measurement at ``t`` is rotated with the attitude of ``t``), then the
aiding sensors. The sub-steps from one update to the next (timestamps without a usable measurement
included) change nothing but the model inputs, so filterpy runs them as one predict of the composed step::

    F = F_K ... F_1,    u = sum_k Phi_k u_k,    Q = sum_k Phi_k Q_k Phi_k^T,    Phi_k = F_K ... F_{k+1}

which equals the sequence of sub-step predicts (up to rounding). A compiled kernel composes it, carrying
the attitude through the AHRS samples and the gyro, and the mean ``x_k = F_k x_{k-1} + u_k`` whose speed
sets the drift term of ``Q_{k+1}``. The measurements of one timestamp are linear with independent noise,
so they are one update with stacked ``z``, ``H`` and block-diagonal ``R``, which equals the sequential
updates.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import Enum

import numpy as np
import pymap3d
from filterpy.kalman import ExtendedKalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter
from numpy.typing import NDArray

from common.auv_model import body_to_ned_1, ned_to_body
from common.kernel import kernel
from common.scenario import SensorNoise, Sensors
from common.wire import SensorBundle

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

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

#: Sample kinds, in their processing order within one timestamp (see the module docstring).
_IMU, _AHRS, _DVL, _DEPTH, _GPS, _USBL = range(6)

#: Width of a row of the event table: the widest wire record (IMU: t and six values).
_ROW = 7

#: Layout of the dead-reckoning carry (9,), the estimator's state outside the filter, advanced in place by
#: :func:`_advance`: filter time s (NaN before the first sample), time of the last absolute horizontal fix
#: (or of the first sample) s, pitch and yaw rad, gyro rates q, r rad/s and body specific force f_b
#: (3 from ``_F_B``) m/s^2 of the held IMU sample.
_T, _T_FIX, _THETA, _PSI, _Q_RATE, _R_RATE, _F_B = range(7)

#: Layout of the noise constants (8,): white-acceleration and bias-wander spectral densities
#: (m^2/s^3, m^2/s^5), DVL bias and AHRS yaw bias variances of the correlated drift (m^2/s^2, rad^2), the
#: DVL and depth measurement variances (m^2/s^2, m^2), and the GPS and USBL variance floors (m^2; a worse
#: reported sigma wins).
_ACCEL_PSD, _BIAS_PSD, _DVL_BIAS_VAR, _YAW_BIAS_VAR, _VAR_DVL, _VAR_DEPTH, _VAR_GPS, _VAR_USBL = range(8)


#: The innovation gate of ESTIMATOR_STATUS's test ratios, in standard deviations (PX4's EKF2 default
#: for position and velocity: a ratio above 1 is an innovation beyond 5 sigma).
INNOVATION_GATE = 5.0


@dataclass(frozen=True)
class EstimatorHealth:
    """What ESTIMATOR_STATUS reports of the filter (values only; the flags are MAVLink's
    ESTIMATOR_STATUS_FLAGS).

    Attributes
    ----------
    flags : int
        ATTITUDE, VELOCITY_HORIZ/VERT, POS_HORIZ_REL/ABS, POS_VERT_ABS and the predicted position
        bits while the filter runs; GPS_GLITCH when the last horizontal fix failed its gate.
    vel_ratio, pos_horiz_ratio, pos_vert_ratio : float
        Innovation test ratio of the velocity (DVL), horizontal position (GPS,
        USBL) and vertical position (depth, USBL) measurements in the latest update that fused one:
        ``y^2 / (gate^2 S)`` with ``y`` the innovation, ``S`` its variance and ``gate``
        :data:`INNOVATION_GATE`; 0 without one.
    pos_horiz_accuracy, pos_vert_accuracy : float
        1-sigma of the horizontal (larger axis) and vertical position, m.
    vel_variance : float
        Largest variance of the NED velocity, (m/s)^2.
    """

    flags: int
    vel_ratio: float
    pos_horiz_ratio: float
    pos_vert_ratio: float
    pos_horiz_accuracy: float
    pos_vert_accuracy: float
    vel_variance: float


_KEPT_UPDATES = 16  # updates kept for the test ratios (a few seconds of DVL, depth and fixes)
_FLAGS_RUNNING = 1 | 2 | 4 | 8 | 16 | 32 | 256 | 512  # ESTIMATOR_STATUS_FLAGS: see EstimatorHealth
_GPS_GLITCH = 1024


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


def _variance(s: SensorNoise) -> float:
    """What the filter honestly knows of one sensor: white noise plus an unknown constant bias, m^2 etc."""
    return max(s.noise**2 + s.bias**2, SIGMA_FLOOR**2)


# ----------------------------------------------------------------------------------------- kernels


@kernel
def _rotation(theta: float, psi: float) -> FloatArray:
    """Body-to-NED rotation ``R = Rz(psi) Ry(theta)`` (3, 3) of a zero-roll vehicle, rad in: the body
    axes rotated by :func:`common.auv_model.body_to_ned_1`, the plant's own convention."""
    cth, sth, cps, sps = np.cos(theta), np.sin(theta), np.cos(psi), np.sin(psi)
    R = np.empty((3, 3))
    R[0, 0], R[1, 0], R[2, 0] = body_to_ned_1(cth, sth, cps, sps, 1.0, 0.0, 0.0)
    R[0, 1], R[1, 1], R[2, 1] = body_to_ned_1(cth, sth, cps, sps, 0.0, 1.0, 0.0)
    R[0, 2], R[1, 2], R[2, 2] = body_to_ned_1(cth, sth, cps, sps, 0.0, 0.0, 1.0)
    return R


@kernel
def _apply_transition(M: FloatArray, dt: float, R: FloatArray) -> None:
    """``M <- F_k M`` in place for ``M`` (9, c), without forming ``F_k`` (9, 9).

    ``F_k = I + [[0, dt I, -dt^2/2 R], [0, 0, -dt R], [0, 0, 0]]`` (blocks position, velocity, bias) for a
    sub-step of ``dt`` s with body-to-NED rotation ``R`` (3, 3).
    """
    half_dt2 = 0.5 * dt**2
    for c in range(M.shape[1]):
        for i in range(3):
            rb = R[i, 0] * M[6, c] + R[i, 1] * M[7, c] + R[i, 2] * M[8, c]  # (R b)_i; b is unchanged
            M[i, c] += dt * M[3 + i, c] - half_dt2 * rb
            M[3 + i, c] -= dt * rb


@kernel
def _compose_substep(F: FloatArray, u: FloatArray, Q: FloatArray, mean: FloatArray, carry: FloatArray,
                     t: float, noise: FloatArray) -> None:
    """Append the sub-step from the filter time ``carry[_T]`` to ``t`` s to the composed predict, in place.

    ``F <- F_k F`` (9, 9), ``u <- F_k u + u_k`` (9,), ``Q <- F_k Q F_k^T + Q_k`` (9, 9) and the mean
    ``mean <- F_k mean + u_k`` (9,), whose speed enters ``Q_k``; then the attitude in ``carry`` is carried
    with the gyro and the filter time set to ``t``. ``noise`` (8,) holds the noise constants.
    """
    dt = t - carry[_T]
    R = _rotation(carry[_THETA], carry[_PSI])
    # Correlated drift of Q_k: the variance (rate * tau)^2 of a linear growth, tau = time since the last
    # horizontal fix, added step by step, at the speed of the mean before the step. Depth is measured
    # absolutely, so only n and e drift.
    speed = math.hypot(mean[3], mean[4])
    rate2 = noise[_DVL_BIAS_VAR] + noise[_YAW_BIAS_VAR] * speed**2
    tau = t - carry[_T_FIX]
    drift = rate2 * (tau**2 - max(tau - dt, 0.0) ** 2)

    _apply_transition(F, dt, R)
    _apply_transition(Q, dt, R)
    _apply_transition(Q.T, dt, R)  # (F_k (F_k Q)^T)^T = F_k Q F_k^T
    _apply_transition(u.reshape((9, 1)), dt, R)
    _apply_transition(mean.reshape((9, 1)), dt, R)
    q = noise[_ACCEL_PSD]
    for i in range(3):
        a_known = GRAVITY if i == 2 else 0.0  # NED acceleration without the bias: R f_b + g_ned
        for j in range(3):
            a_known += R[i, j] * carry[_F_B + j]
        for v in (u, mean):
            v[i] += 0.5 * dt**2 * a_known
            v[3 + i] += dt * a_known
        # Q_k: discretised white acceleration, isotropic in NED (R q I R^T = q I), bias wander, drift.
        Q[i, i] += q * dt**3 / 3.0 + (drift if i < 2 else 0.0)
        Q[i, 3 + i] += q * dt**2 / 2.0
        Q[3 + i, i] += q * dt**2 / 2.0
        Q[3 + i, 3 + i] += q * dt
        Q[6 + i, 6 + i] += noise[_BIAS_PSD] * dt

    # Carry the AHRS attitude with the gyro (zero-roll kinematics, theta' = q, psi' = r / cos theta), so a
    # measurement between AHRS samples is rotated with the attitude of its own time.
    carry[_PSI] += carry[_R_RATE] / math.cos(carry[_THETA]) * dt
    carry[_THETA] += carry[_Q_RATE] * dt
    carry[_T] = t


@kernel
def _put(events: FloatArray, kinds: IntArray, m: int, record: FloatArray, kind: int) -> int:
    """Append the rows of ``record`` with a finite timestamp at row ``m``; the new row count."""
    for r in range(record.shape[0]):
        if math.isfinite(record[r, 0]):
            events[m, :record.shape[1]] = record[r]
            kinds[m] = kind
            m += 1
    return m


@kernel
def _events(imu: FloatArray, ahrs: FloatArray, dvl: FloatArray, depth: FloatArray, gps_ned: FloatArray,
            usbl: FloatArray) -> tuple[FloatArray, IntArray]:
    """A bundle's samples in processing order: by time, then by kind (``_IMU`` ... ``_USBL``), then as given.

    Parameters
    ----------
    imu, ahrs, dvl, depth, usbl : (k, w) arrays
        Records in the wire layouts of :class:`~common.wire.SensorBundle` (timestamp s first).
    gps_ned : (k, 4) array
        GPS rows ``t, n, e, sigma`` (s, NED m about the origin, m).

    Returns
    -------
    events : (m, 7) array
        The rows with a finite timestamp, NaN-padded to the IMU width.
    kinds : (m,) int array
        The kind of each row.
    """
    total = imu.shape[0] + ahrs.shape[0] + dvl.shape[0] + depth.shape[0] + gps_ned.shape[0] + usbl.shape[0]
    events = np.full((total, _ROW), np.nan)
    kinds = np.empty(total, dtype=np.int64)
    m = _put(events, kinds, 0, imu, _IMU)
    m = _put(events, kinds, m, ahrs, _AHRS)
    m = _put(events, kinds, m, dvl, _DVL)
    m = _put(events, kinds, m, depth, _DEPTH)
    m = _put(events, kinds, m, gps_ned, _GPS)
    m = _put(events, kinds, m, usbl, _USBL)
    order = np.argsort(events[:m, 0], kind="mergesort")  # stable: the kinds were appended in order
    return events[order], kinds[order]


@kernel
def _advance(
    events: FloatArray, kinds: IntArray, start: int, x: FloatArray, carry: FloatArray, noise: FloatArray
) -> tuple[int, int, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Run the events from ``start`` up to and including the first timestamp with a usable measurement.

    Every timestamp carries the filter to its time (a sub-step, composed into one predict; a timestamp
    not after the filter time is applied at the filter time), then its IMU and AHRS samples set the held
    inputs in ``carry``, then its measurements are stacked. A DVL row is usable if flagged valid with
    finite velocities, any other measurement if its values are finite. An IMU or AHRS sample with a
    non-finite value is ignored (its time still counts).

    Parameters
    ----------
    events : (m, 7) array
        Rows in processing order, see :func:`_events`.
    kinds : (m,) int array
        Kind of each row.
    start : int
        First row to run.
    x : (9,) array
        The filter mean at the filter time ``carry[_T]``; read only.
    carry : (9,) array
        Dead-reckoning carry (layout ``_T`` ...), advanced in place; a GPS or USBL fix sets ``_T_FIX``.
    noise : (8,) array
        Noise constants (layout ``_ACCEL_PSD`` ...).

    Returns
    -------
    stop : int
        First row not run.
    steps : int
        Sub-steps composed; 0 if the filter time did not move (then skip the predict).
    F : (9, 9) array
        Composed transition.
    u : (9,) array
        Composed known input, NED m, m/s.
    Q : (9, 9) array
        Composed process noise.
    z : (k,) array
        Stacked measurements (DVL u, v, w m/s; depth m; GPS n, e m; USBL n, e, d m), ``k = 0`` if the
        events ran out first.
    H : (k, 9) array
        Their measurement matrix, ``z = H x + noise``.
    R : (k, k) array
        Their block-diagonal noise covariance.
    """
    F = np.eye(9)
    u = np.zeros(9)
    Q = np.zeros((9, 9))
    mean = x.copy()
    steps = 0
    m = kinds.shape[0]
    # Room for the stacked measurements of one timestamp (at most 3 values per row).
    z = np.empty(3 * (m - start))
    H = np.zeros((3 * (m - start), 9))
    var = np.empty(3 * (m - start))
    i = start
    while i < m:
        t = events[i, 0]
        if math.isnan(carry[_T]):
            carry[_T] = carry[_T_FIX] = t
        elif t > carry[_T]:
            _compose_substep(F, u, Q, mean, carry, t, noise)
            steps += 1
        stop = i
        while stop < m and events[stop, 0] == t:
            stop += 1
        k = 0
        for r in range(i, stop):
            row, kind = events[r], kinds[r]
            if kind == _IMU:
                if np.all(np.isfinite(row[1:7])):
                    carry[_F_B:_F_B + 3] = row[1:4]
                    carry[_Q_RATE], carry[_R_RATE] = row[5], row[6]
            elif kind == _AHRS:
                if np.all(np.isfinite(row[1:3])):
                    # The AHRS is the attitude reference; the gyro only carries it between AHRS samples.
                    carry[_THETA], carry[_PSI] = row[1], row[2]
            elif kind == _DVL:
                if row[1] > 0.5 and np.all(np.isfinite(row[2:5])):  # valid flag (NaN compares false)
                    Rt = _rotation(carry[_THETA], carry[_PSI]).T  # h = R^T v_ned
                    for j in range(3):
                        z[k] = row[2 + j]
                        H[k, 3:6] = Rt[j]
                        var[k] = noise[_VAR_DVL]
                        k += 1
            elif kind == _DEPTH:
                if math.isfinite(row[1]):
                    z[k], H[k, 2], var[k] = row[1], 1.0, noise[_VAR_DEPTH]
                    k += 1
            else:
                # GPS (n, e) or USBL (n, e, d), sigma next. Never believe a fix more than the datasheet,
                # but honour a sensor that reports a worse one (a NaN or negative sigma reports nothing).
                n = 2 if kind == _GPS else 3
                if np.all(np.isfinite(row[1:1 + n])):
                    sigma = row[1 + n] if row[1 + n] > 0.0 else 0.0
                    floor = noise[_VAR_GPS] if kind == _GPS else noise[_VAR_USBL]
                    for j in range(n):
                        z[k], H[k, j], var[k] = row[1 + j], 1.0, max(floor, sigma**2)
                        k += 1
                    carry[_T_FIX] = carry[_T]
        i = stop
        if k > 0:
            return i, steps, F, u, Q, z[:k], H[:k], np.diag(var[:k])
    return i, steps, F, u, Q, np.empty(0), np.empty((0, 9)), np.empty((0, 0))


# ------------------------------------------------------------------------------------ filterpy glue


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
        # filterpy's update() reuses the sigma points drawn at the end of predict(). Several updates can
        # follow one predict (samples older than the filter time), so redraw them from the current
        # estimate.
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
        self._origin = (origin_lat, origin_lon)
        x0 = np.zeros(DIM_X)
        x0[_POS] = np.asarray(initial_position, dtype=float)
        # The pitch part of the AHRS bias tilts the gravity vector in the body frame by g * bias; it is a
        # constant body-frame specific-force error, indistinguishable from (and so absorbed by) b.
        bias_var = max(sensors.imu_accel.bias**2 + (GRAVITY * sensors.ahrs.bias) ** 2, SIGMA_FLOOR**2)
        P0 = np.diag([initial_position_std**2] * 3 + [INITIAL_VELOCITY_STD**2] * 3 + [bias_var] * 3)
        self._kf: _Ekf | _Ukf = _Ekf(x0, P0) if kind is FilterKind.EKF else _Ukf(x0, P0)

        self._noise = np.empty(8)
        # Process noise. A sample-and-hold error of sigma s held for 1/rate seconds spreads the velocity
        # like white acceleration of spectral density s^2 / rate. Two such errors drive the prediction:
        # accelerometer noise, and AHRS pitch noise, which leaks g * sigma of gravity into the horizontal.
        self._noise[_ACCEL_PSD] = (
            max(sensors.imu_accel.noise, SIGMA_FLOOR) ** 2 / sensors.imu_accel.rate
            + (GRAVITY * sensors.ahrs.noise) ** 2 / sensors.ahrs.rate
        )
        self._noise[_BIAS_PSD] = bias_var / BIAS_WANDER_TIME
        # The DVL bias and the AHRS yaw bias are constant, so the velocity error they cause does not
        # average out the way the white noise in R does: horizontal position error grows linearly, at
        # sqrt(dvl_bias^2 + (speed * yaw_bias)^2) m/s, until an absolute fix. Without this term the
        # covariance grows like a random walk and the filter is overconfident after a few minutes.
        self._noise[_DVL_BIAS_VAR] = sensors.dvl.bias**2
        self._noise[_YAW_BIAS_VAR] = sensors.ahrs.bias**2
        self._noise[_VAR_DVL] = _variance(sensors.dvl)
        self._noise[_VAR_DEPTH] = _variance(sensors.depth)
        self._noise[_VAR_GPS] = _variance(sensors.gps)
        self._noise[_VAR_USBL] = _variance(sensors.usbl)

        #: (z, H, R, prior mean, prior covariance) of each update of the last ingest (EstimatorHealth)
        self._health: EstimatorHealth | None = None  # health() of the state since the last ingest
        self._fused: deque[tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]] = \
            deque(maxlen=_KEPT_UPDATES)
        self._carry = np.zeros(9)
        self._carry[_T] = self._carry[_T_FIX] = math.nan
        self._carry[_PSI] = initial_yaw
        # Specific force of an unaccelerated vehicle until the first IMU sample is held.
        self._carry[_F_B:_F_B + 3] = -ned_to_body(np.zeros(1), np.array([initial_yaw]),
                                                  np.array([[0.0, 0.0, GRAVITY]]))[0]

    # ---------------------------------------------------------------------------------- public API

    @property
    def state(self) -> NavEstimate:
        """The current estimate (copies: the caller may keep or modify it)."""
        x, P, c = self._kf.x, self._kf.P, self._carry
        psi = float(c[_PSI])
        return NavEstimate(
            t=float(c[_T]),
            position=x[_POS].copy(),
            velocity_ned=x[_VEL].copy(),
            accel_bias=x[_BIAS].copy(),
            pitch=float(c[_THETA]),
            yaw=math.pi - (math.pi - psi) % (2.0 * math.pi),  # (-pi, pi], as the AHRS reports
            q=float(c[_Q_RATE]),
            r=float(c[_R_RATE]),
            covariance=P.copy(),
        )

    def ingest(self, bundle: SensorBundle) -> None:
        """Process every sample of one tick, in timestamp order.

        Parameters
        ----------
        bundle : SensorBundle
            The tick's samples; the timestamps inside the records are used, not ``bundle.t``. Rows with
            a non-finite timestamp, DVL rows flagged invalid and rows with non-finite values in the fields
            used are skipped. A sample older than the filter time is applied at the filter time (the
            filter never runs backwards).
        """
        events, kinds = _events(bundle.imu, bundle.ahrs, bundle.dvl, bundle.depth,
                                self._gps_ned(bundle.gps), bundle.usbl)
        self._health = None
        i = 0
        while i < kinds.shape[0]:
            i, steps, F, u, Q, z, H, R = _advance(events, kinds, i, self._kf.x, self._carry, self._noise)
            if steps > 0:
                self._kf.predict(F, u, Q)
            if z.shape[0] > 0:
                # What the update is about to fuse, against the prior: ESTIMATOR_STATUS's test ratios,
                # worked out only when asked (health()), so the lab pays two copies per update.
                # The last few are kept: a group (a slower sensor's) keeps its last ratio.
                self._fused.append((z, H, R, self._kf.x.copy(), self._kf.P.copy()))
                self._kf.update(z, H, R)

    def _test_ratios(self) -> tuple[float, float, float]:
        """The innovation test ratio of each group (velocity, horizontal and vertical position) in
        the latest update that fused one of its measurements (the largest of its rows); 0 if none of
        the last :data:`_KEPT_UPDATES` did."""
        out: list[float | None] = [None, None, None]
        for z, H, R, x, P in reversed(self._fused):
            y = z - H @ x
            s = np.einsum("ij,jk,ik->i", H, P, H) + np.diag(R)
            ratio = y * y / (INNOVATION_GATE**2 * s)
            groups = (np.any(H[:, _VEL] != 0.0, axis=1), np.any(H[:, 0:2] != 0.0, axis=1), H[:, 2] != 0.0)
            for g, rows in enumerate(groups):
                if out[g] is None and rows.any():
                    out[g] = float(ratio[rows].max())
            if all(r is not None for r in out):
                break
        v, h, d = (0.0 if r is None else r for r in out)
        return v, h, d

    def health(self) -> EstimatorHealth:
        """The filter's health now (:class:`EstimatorHealth`; worked out once per ingest)."""
        if self._health is not None:
            return self._health
        P = self._kf.P
        v, h, d = self._test_ratios()
        flags = _FLAGS_RUNNING | (_GPS_GLITCH if h > 1.0 else 0)
        self._health = EstimatorHealth(flags, v, h, d, float(np.sqrt(max(P[0, 0], P[1, 1]))),
                                       float(np.sqrt(P[2, 2])), float(np.max(np.diag(P)[_VEL])))
        return self._health

    def _gps_ned(self, gps: FloatArray) -> FloatArray:
        """GPS rows (k, 4) ``t, lat, lon, sigma`` (s, deg, deg, m) as ``t, n, e, sigma`` (NED m)."""
        if gps.shape[0] == 0:
            return gps
        n, e, _ = pymap3d.geodetic2ned(gps[:, 1], gps[:, 2], 0.0, self._origin[0], self._origin[1], 0.0)
        return np.column_stack([gps[:, 0], n, e, gps[:, 3]])
