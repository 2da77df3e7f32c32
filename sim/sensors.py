"""Navigation sensors of every vehicle -- IMU, DVL, depth, AHRS, GPS, USBL -- vectorised over N vehicles.

Measurement models, per vehicle::

    IMU    f_b = a_b - R^T g_n,  a_b = nu_dot[:3] + omega x nu[:3],  omega = (p, q, r);  rates (p, q, r)
           with p = -r tan(theta), the roll rate that holds roll at zero (see :func:`specific_force`)
    DVL    nu[:3] (velocity over ground, body frame) and altitude = seafloor - down, only with bottom
           lock (altitude <= dvl_max_altitude) and no dropout; otherwise valid = 0 and NaN
    depth  down
    AHRS   pitch, yaw (yaw wrapped to (-pi, pi])
    GPS    lat, lon of the north/east position, only near the surface (down <= gps_max_depth)
    USBL   NED position

each plus a constant bias, drawn once per vehicle from ``N(0, bias)``, and white noise ``N(0, noise)``
with the datasheet values of :class:`common.scenario.Sensors`. GPS noise and bias are metres in north
and east, applied before the conversion to latitude and longitude.

Timing: a sensor of rate ``f`` fires at the first physics step with ``t >= k / f`` for k = 1, 2, ...
(tick 0 is the initial state at t = 0). Ticks are counted as integers, ``floor(t f)``, so the grid never
drifts however ``t`` is accumulated; a sensor faster than the physics fires once per step. Rate 0
disables a sensor. Every row is stamped with the time ``t`` of the state it measures.

Random streams: every (sensor, vehicle) pair owns a generator seeded by
``SeedSequence(seed, spawn_key=(_STREAM_DOMAIN, sensor, vehicle))`` and draws the same numbers at every
fire whatever the state (a submerged vehicle still draws its GPS noise). So a vehicle's readings depend
only on the seed, its id and its own trajectory: not on the other sensors' settings, nor on how many
vehicles there are.
"""

from __future__ import annotations

import math
from typing import TypedDict

import numpy as np
import pymap3d
from numpy.typing import NDArray

from common.auv_model import FloatArray, ned_to_body_1
from common.kernel import kernel
from common.scenario import Sensors, World
from common.wire import Sample, empty_samples

BoolArray = NDArray[np.bool_]


class SensorRows(TypedDict):
    """One vehicle's readings of one control tick: the sample fields of :class:`common.wire.SensorBundle`."""

    imu: FloatArray  # (k, 7): t, fx, fy, fz, p, q, r
    dvl: FloatArray  # (k, 6): t, valid, u, v, w, altitude
    depth: FloatArray  # (k, 2): t, depth
    ahrs: FloatArray  # (k, 3): t, pitch, yaw
    gps: FloatArray  # (k, 4): t, lat, lon, sigma
    usbl: FloatArray  # (k, 5): t, n, e, d, sigma

#: Gravity in NED, m/s^2.
GRAVITY_NED = np.array([0.0, 0.0, 9.81])

#: First spawn-key entry of every sensor stream: keeps them apart from any other user of the scenario
#: seed that spawns children of ``SeedSequence(seed)`` with small integer keys.
_STREAM_DOMAIN = 0x5E45

#: Ticks of slack when counting. ``t`` arrives as a float sum of physics steps and can land a few ulps
#: short of a tick boundary it reaches in exact arithmetic; a millionth of a tick absorbs that and is
#: far smaller than any physics step.
_TICK_TOLERANCE = 1e-6


def wrap_angle(angle: FloatArray) -> FloatArray:
    """Angles (any shape), rad, wrapped to (-pi, pi]."""
    return np.pi - np.mod(np.pi - angle, 2.0 * np.pi)


@kernel
def roll_rate_1(theta: float, r: float) -> float:
    """Roll rate ``p = -r tan(theta)``, rad/s, that holds roll at zero (Notes of :func:`specific_force`)."""
    return -r * math.tan(theta)


@kernel
def specific_force(eta: FloatArray, nu: FloatArray, nu_dot: FloatArray) -> FloatArray:
    """What an ideal body-fixed accelerometer at the origin of the body frame reads.

    Parameters
    ----------
    eta : (N, 5) array
        ``[north, east, down, theta, psi]``, m and rad.
    nu : (N, 5) array
        ``[u, v, w, q, r]``, body velocity over ground (m/s) and pitch, yaw rates (rad/s).
    nu_dot : (N, 5) array
        Time derivative of ``nu`` (m/s^2, rad/s^2).

    Returns
    -------
    (N, 3) array
        ``f_b = a_b - R^T g_n`` in m/s^2, body frame; ``(0, 0, -9.81)`` for a vehicle at rest, level.
        ``a_b = nu_dot[:3] + omega x nu[:3]``: ``nu`` is resolved in the rotating body frame, so its
        derivative misses the transport term (the centripetal ``u r`` of a turn, for instance).

    Notes
    -----
    ``omega = (p, q, r)`` is the body angular velocity of the plant's attitude ``R = R_z(psi) R_y(theta)``.
    The ZYX Euler-rate relation with roll ``phi = 0`` and the plant's kinematics ``theta' = q``,
    ``psi' = r / cos(theta)`` (:func:`common.auv_model.kinematics`) give::

        omega = (phi' - psi' sin(theta),  theta',  psi' cos(theta)) = (-r tan(theta), q, r)

    So holding roll at zero while pitched and turning takes ``p = -r tan(theta)``
    (:func:`roll_rate_1`), nonzero although the 5-DOF state has no roll rate; then
    ``R^T R' = [omega]_x`` and ``R^T (R nu)' = nu' + omega x nu`` exactly.
    """
    out = np.empty((eta.shape[0], 3))
    for i in range(eta.shape[0]):
        u, v, w, q, r = nu[i, 0], nu[i, 1], nu[i, 2], nu[i, 3], nu[i, 4]
        p = roll_rate_1(eta[i, 3], r)
        cth, sth = math.cos(eta[i, 3]), math.sin(eta[i, 3])
        cps, sps = math.cos(eta[i, 4]), math.sin(eta[i, 4])
        gx, gy, gz = ned_to_body_1(cth, sth, cps, sps, GRAVITY_NED[0], GRAVITY_NED[1], GRAVITY_NED[2])
        out[i, 0] = nu_dot[i, 0] + q * w - r * v - gx
        out[i, 1] = nu_dot[i, 1] + r * u - p * w - gy
        out[i, 2] = nu_dot[i, 2] + p * v - q * u - gz
    return out


@kernel
def body_rates(eta: FloatArray, nu: FloatArray) -> FloatArray:
    """What an ideal gyro reads: ``(p, q, r)`` (N, 3), rad/s, ``p = -r tan(theta)`` (:func:`roll_rate_1`)."""
    out = np.empty((eta.shape[0], 3))
    for i in range(eta.shape[0]):
        out[i, 0] = roll_rate_1(eta[i, 3], nu[i, 4])
        out[i, 1] = nu[i, 3]
        out[i, 2] = nu[i, 4]
    return out


class _Channel:
    """One sensor of every vehicle: its rate grid, random streams, biases and the rows of this tick.

    Parameters
    ----------
    kind : Sample
        The record type; also the sensor's identity in the random streams.
    rate : float
        Hz; 0 disables the sensor.
    noise, bias : (d,) arrays
        White-noise and bias standard deviations of the ``d`` measured quantities.
    n_vehicles, seed : int
    """

    def __init__(
        self, kind: Sample, rate: float, noise: FloatArray, bias: FloatArray, *, n_vehicles: int, seed: int
    ) -> None:
        self.kind = kind
        self._rate = rate
        self._noise = noise
        self._rngs = [
            np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_STREAM_DOMAIN, int(kind), i)))
            for i in range(n_vehicles)
        ]
        # The bias is each stream's first draw, so it is fixed by the seed alone.
        self.bias: FloatArray = np.stack([g.standard_normal(self._noise.size) for g in self._rngs]) * bias
        self._tick = 0
        self._empty = empty_samples(kind)  # zero rows: safe to hand to every vehicle
        self._blocks: list[FloatArray] = []  # (k, N, width) fires not yet drained
        self._present: list[BoolArray | None] = []  # (1, N) vehicle masks, None = all present

    def fires(self, times: FloatArray) -> list[int]:
        """Indices of the physics-step times ``times`` (k,), s, ascending, at which the sensor fires.

        It fires, once, at the first time that reaches the next tick of its rate grid.
        """
        if self._rate <= 0.0 or math.floor(times[-1] * self._rate + _TICK_TOLERANCE) <= self._tick:
            return []
        out = []
        for s, t in enumerate(times.tolist()):
            tick = math.floor(t * self._rate + _TICK_TOLERANCE)
            if tick > self._tick:
                self._tick = tick
                out.append(s)
        return out

    def errors(self, k: int = 1) -> FloatArray:
        """Bias plus fresh white noise of ``k`` fires, (k, N, d): each stream draws fire after fire."""
        white = np.empty((len(self._rngs), k, self._noise.size))
        for g, buf in zip(self._rngs, white, strict=True):
            g.standard_normal(out=buf)
        return self.bias + white.transpose(1, 0, 2) * self._noise

    def error(self) -> FloatArray:
        """Bias plus fresh white noise of one fire, (N, d)."""
        return self.errors()[0]

    def uniform(self) -> FloatArray:
        """One U[0, 1) draw per vehicle, (N,)."""
        return np.array([g.random() for g in self._rngs])

    def push(self, t: FloatArray | float, values: FloatArray, present: BoolArray | None = None) -> None:
        """Buffer fires: ``values`` (k, N, width - 1) stamped ``t`` (k,), or one fire (N, width - 1) at
        ``t``; ``present`` (N,) masks vehicles out of a single fire."""
        if values.ndim == 2:
            values = values[None]
        k, n = values.shape[:2]
        block = np.empty((k, n, values.shape[2] + 1))
        block[:, :, 0] = np.reshape(t, (k, 1))
        block[:, :, 1:] = values
        self._blocks.append(block)
        self._present.append(None if present is None else present[None])

    def drain(self, n_vehicles: int) -> list[FloatArray]:
        """Each vehicle's rows since the last drain, (k_i, width), oldest first; clears the buffer."""
        if not self._blocks:
            return [self._empty] * n_vehicles
        blocks, masks = self._blocks, self._present
        self._blocks, self._present = [], []
        rows = blocks[0] if len(blocks) == 1 else np.concatenate(blocks)  # (k, N, width)
        if all(m is None for m in masks):
            return [rows[:, i] for i in range(n_vehicles)]
        present = np.concatenate([np.ones(b.shape[:2], dtype=bool) if m is None else m
                                  for b, m in zip(blocks, masks, strict=True)])
        return [rows[present[:, i], i] for i in range(n_vehicles)]


class NavigationSensors:
    """The navigation sensors of ``n_vehicles`` vehicles, sampled by the simulator's physics loop.

    Parameters
    ----------
    config : Sensors
        Datasheet values: rates (Hz), noise and bias (1 sigma), DVL range and dropout, GPS depth limit.
    world : World
        Geodetic origin of the NED frame (GPS) and seafloor depth (DVL altitude).
    n_vehicles : int
        Vehicle ``i`` of the returned lists is row ``i`` of the state arrays.
    seed : int
        Non-negative; the same seed gives identical readings for the same trajectories.

    Notes
    -----
    One IMU record holds both triads, so ``config.imu_accel.rate`` clocks accelerometer and gyro
    together; ``config.imu_gyro.rate`` is not used. The DVL datasheet has no altitude figure: the
    altitude carries the velocity noise sigma, read as metres, and no bias.
    """

    def __init__(self, config: Sensors, world: World, n_vehicles: int, seed: int) -> None:
        if n_vehicles < 1:
            raise ValueError(f"n_vehicles must be >= 1, got {n_vehicles}")
        self.n_vehicles = n_vehicles
        self._config = config
        self._world = world

        def channel(kind: Sample, rate: float, noise: list[float], bias: list[float]) -> _Channel:
            return _Channel(kind, rate, np.array(noise), np.array(bias), n_vehicles=n_vehicles, seed=seed)

        accel, gyro, dvl, c = config.imu_accel, config.imu_gyro, config.dvl, config
        self._imu = channel(Sample.IMU, accel.rate, [accel.noise] * 3 + [gyro.noise] * 3,
                            [accel.bias] * 3 + [gyro.bias] * 3)
        # u, v, w, altitude: no altitude figure on the datasheet, so the velocity sigma, read as metres.
        self._dvl = channel(Sample.DVL, dvl.rate, [dvl.noise] * 4, [dvl.bias] * 3 + [0.0])
        self._depth = channel(Sample.DEPTH, c.depth.rate, [c.depth.noise], [c.depth.bias])
        self._ahrs = channel(Sample.AHRS, c.ahrs.rate, [c.ahrs.noise] * 2, [c.ahrs.bias] * 2)
        self._gps = channel(Sample.GPS, c.gps.rate, [c.gps.noise] * 2, [c.gps.bias] * 2)  # north, east
        self._usbl = channel(Sample.USBL, c.usbl.rate, [c.usbl.noise] * 3, [c.usbl.bias] * 3)
        self._channels = (self._imu, self._dvl, self._depth, self._ahrs, self._gps, self._usbl)

    def sample(self, t: float, eta: FloatArray, nu: FloatArray, nu_dot: FloatArray) -> None:
        """Take every reading due at ``t`` (s, after a physics step) of the true state ``eta``, ``nu``
        and its acceleration ``nu_dot`` (N, 5) each, as in :mod:`common.auv_model`."""
        shape = (self.n_vehicles, 5)
        for name, arr in (("eta", eta), ("nu", nu), ("nu_dot", nu_dot)):
            if arr.shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
        self.sample_steps(np.array([t]), eta[None], nu[None], nu_dot[None])

    def sample_steps(self, times: FloatArray, eta: FloatArray, nu: FloatArray, nu_dot: FloatArray) -> None:
        """Take every reading due over consecutive physics steps: the simulator's call, once a tick.

        Parameters
        ----------
        times : (k,) array
            Sim time of each step's state, s, ascending.
        eta, nu, nu_dot : (k, N, 5) arrays
            True state after each step and its acceleration.
        """
        fires = self._imu.fires(times)
        if fires:
            # The IMU fires at (nearly) every step: read all its fires at once.
            self._imu.push(times[fires], self._read_imu(eta[fires], nu[fires], nu_dot[fires]))
        for s in self._dvl.fires(times):
            self._dvl.push(times[s], self._read_dvl(eta[s], nu[s]))
        for s in self._depth.fires(times):
            self._depth.push(times[s], eta[s, :, 2:3] + self._depth.error())
        for s in self._ahrs.fires(times):
            self._ahrs.push(times[s], self._read_ahrs(eta[s]))
        for s in self._gps.fires(times):
            surfaced = eta[s, :, 2] <= self._config.gps_max_depth
            self._gps.push(times[s], self._read_gps(eta[s]), present=surfaced)
        for s in self._usbl.fires(times):
            self._usbl.push(times[s], self._read_usbl(eta[s]))

    def drain(self) -> list[SensorRows]:
        """Every reading since the last drain, one dict per vehicle; call once per control tick.

        Returns
        -------
        list of SensorRows
            Vehicle ``i``'s (k, width) arrays laid out as in :class:`common.wire.SensorBundle`, oldest
            row first, zero rows if none: ``SensorBundle(i + 1, step, t, **rows[i])``.
        """
        imu, dvl, depth, ahrs, gps, usbl = (ch.drain(self.n_vehicles) for ch in self._channels)
        return [
            SensorRows(imu=imu[i], dvl=dvl[i], depth=depth[i], ahrs=ahrs[i], gps=gps[i], usbl=usbl[i])
            for i in range(self.n_vehicles)
        ]

    # ------------------------------------------------------------------------------ measurements

    def _read_imu(self, eta: FloatArray, nu: FloatArray, nu_dot: FloatArray) -> FloatArray:
        """(k, N, 6) for k fires of states (k, N, 5): fx, fy, fz m/s^2, p, q, r rad/s."""
        k, n = eta.shape[:2]
        out = np.empty((k, n, 6))
        eta_rows, nu_rows = eta.reshape(-1, 5), nu.reshape(-1, 5)
        out[:, :, :3] = specific_force(eta_rows, nu_rows, nu_dot.reshape(-1, 5)).reshape(k, n, 3)
        out[:, :, 3:] = body_rates(eta_rows, nu_rows).reshape(k, n, 3)
        return out + self._imu.errors(k)

    def _read_dvl(self, eta: FloatArray, nu: FloatArray) -> FloatArray:
        """(N, 5): valid, u, v, w m/s, altitude m; NaN but for ``valid`` when there is no bottom lock."""
        err = self._dvl.error()
        lost = self._dvl.uniform() < self._config.dvl_dropout
        altitude = self._world.seafloor_depth - eta[:, 2]
        valid = (altitude <= self._config.dvl_max_altitude) & ~lost
        out = np.column_stack([valid.astype(float), nu[:, :3] + err[:, :3], altitude + err[:, 3]])
        out[~valid, 1:] = np.nan
        return out

    def _read_ahrs(self, eta: FloatArray) -> FloatArray:
        """(N, 2): pitch, yaw rad."""
        att = eta[:, 3:5] + self._ahrs.error()
        att[:, 1] = wrap_angle(att[:, 1])
        return att

    def _read_gps(self, eta: FloatArray) -> FloatArray:
        """(N, 3): lat, lon deg, horizontal sigma m, for every vehicle; the caller masks the submerged."""
        err = self._gps.error()
        w = self._world
        # The antenna is at the surface: convert at zero down, whatever the vehicle's depth.
        lat, lon, _ = pymap3d.ned2geodetic(
            eta[:, 0] + err[:, 0], eta[:, 1] + err[:, 1], np.zeros(self.n_vehicles),
            w.origin_lat, w.origin_lon, 0.0,
        )
        return np.column_stack([lat, lon, np.full(self.n_vehicles, self._config.gps.noise)])

    def _read_usbl(self, eta: FloatArray) -> FloatArray:
        """(N, 4): north, east, down m, sigma m."""
        fix = eta[:, :3] + self._usbl.error()
        return np.column_stack([fix, np.full(self.n_vehicles, self._config.usbl.noise)])
