"""Forward-looking multibeam sonar: ray casting against spheres, vertical cylinders and a flat seafloor.

Each vehicle carries a fan of ``L x B`` beams (``common.scenario.Sonar.directions``, body frame: x
forward, y starboard, z down). A beam is the ray ``p + t u``, ``t >= 0``, with ``u = R u_body`` and
``R = Rz(psi) Ry(theta)`` (zero roll, :func:`common.auv_model.body_to_ned`). Its true range is the
nearest ``t`` at which it meets an obstacle or the seafloor, or ``inf`` if that is beyond ``max_range``.

One quadratic for both obstacle kinds
-------------------------------------
With ``w = c - p`` the vector from the sonar to a sphere centre, a hit solves
``|t u - w|^2 = r^2``. A vertical cylinder is the same circle problem in the horizontal plane: with
``k`` the NED down axis and ``P = I - k k^T`` removing the vertical part, ``|t P u - P w|^2 = r^2``.
Both read::

    a t^2 - 2 b t + c = 0,    b = u . w',    c = |w'|^2 - r^2,    a = 1 - sigma (u . k)^2

with ``w' = w, sigma = 0`` for a sphere and ``w' = P w, sigma = 1`` for a cylinder (``u . P w = u . w'``
because ``P`` is symmetric and idempotent). The near root, multiplied through by its conjugate, is::

    t = (b - sqrt(b^2 - a c)) / a = c / (b + sqrt(b^2 - a c))

which never divides by ``a`` (zero for a vertical beam in a cylinder problem) and does not cancel.
For a sonar outside the obstacle (``c > 0``) the beam hits ahead iff ``b > 0`` and ``b^2 >= a c``;
otherwise both roots are negative or complex. So the inverse range
``1 / t = (b + sqrt(b^2 - a c)) / c`` is positive exactly for hits, non-positive for obstacles behind
and NaN for misses, and the nearest hit is the largest inverse range over the obstacles (``np.fmax``
skips the NaNs).

Vectorisation: for a unit ``u`` the discriminant is a quadratic form and ``b`` a linear one,
``b^2 - a c = u^T Q u`` with ``Q = w' w'^T + sigma c k k^T - c I``. Scaled by the per-pair ``1 / c``,
the inverse range is ``u . (w' / c) + sqrt(u^T (Q / c^2) u)``. Rotated into the body frame, the pair
terms become a (P, 3) and a (P, 6) matrix (padded per vehicle with zero rows, whose inverse range is
0), and two matrix products with the fan's monomials (``u`` and ``u_i u_j``, fixed) give both terms
for every beam of every (vehicle, obstacle) pair; what is left per element is one square root, one
addition and the maximum.

Water column
------------
The seafloor ``z = D`` returns at ``t = (D - p_z) / u_z`` for a beam pointing down (``u_z > 0``). The
sea surface gives no return: a beam pointing up leaves the water at ``t = -p_z / u_z``, and nothing
beyond is seen. Clipping every ray to the water column enforces "a cylinder hit lies within
``0 <= z <= D``": a hit above the surface is beyond the surface crossing, one below the seafloor is
beyond the seafloor return. The nearest obstacle hit is beyond that limit iff every other one is, so
the limit is applied once per beam after the nearest hit is found. Positions are assumed inside the
water column ``0 <= p_z <= D``.

A vehicle inside or touching an obstacle (``c <= 0``: inside a sphere, or inside a cylinder's
horizontal footprint) is blinded: every beam of that vehicle returns 0 m, the range to the wall.

Culling (lossless)
------------------
Only obstacles that a beam could reach enter the per-beam computation; both tests are ``O(N S)``:

* range: the nearest point of an obstacle is ``|w'| - r`` away (3-D for a sphere, horizontal for a
  cylinder, both lower bounds on any hit distance), so ``|w'| > max_range + r`` cannot be hit;
* sector: a hit point projects horizontally into the obstacle's footprint disk (radius ``r`` about its
  north, east), and onto the horizontal projection of its beam, a ray from the sonar within the fan's
  bearing interval ``mu +- alpha`` (the beams' heading-frame bearings ``atan2(y, h)``, min to max).
  The disk at horizontal distance ``rho > r`` and bearing ``phi`` subtends ``phi +- delta``,
  ``sin delta = r / rho``, and misses the wedge iff ``|phi - mu| > alpha + delta``. For
  ``alpha < pi/2`` this is ``cos(phi - mu) < cos(alpha + delta)``, i.e. with ``m`` the unit fan axis::

      w_h . m < cos(alpha) sqrt(rho^2 - r^2) - r sin(alpha)

  which needs no trigonometry per obstacle. A disk containing the sonar (``rho <= r``) is never culled,
  and a vehicle whose fan spans ``alpha >= pi/2`` (steep pitch) gets no sector cull at all.

Both tests are widened by a micro-slack so rounding can only keep an obstacle, never drop one.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.auv_model import FloatArray, body_to_ned, ned_to_body

#: rad added to the fan half-width and m to the range bound: culling errs on the side of keeping.
_CULL_SLACK_ANGLE = 1e-6
_CULL_SLACK_RANGE = 1e-6

#: The six unique entries (i, j) of a symmetric 3 x 3 matrix and their weights in u^T Q u.
_QI = np.array([0, 1, 2, 0, 0, 1])
_QJ = np.array([0, 1, 2, 1, 2, 2])
_QW = np.array([1.0, 1.0, 1.0, 2.0, 2.0, 2.0])


def true_ranges(
    position: ArrayLike,
    theta: ArrayLike,
    psi: ArrayLike,
    directions: ArrayLike,
    spheres: ArrayLike,
    cylinders: ArrayLike,
    seafloor_depth: float,
    max_range: float,
    *,
    cull: bool = True,
) -> FloatArray:
    """Noise-free range of every beam of every vehicle.

    Parameters
    ----------
    position : (N, 3) array
        Sonar positions, NED, m, inside the water column ``0 <= down <= seafloor_depth``.
    theta, psi : (N,) arrays
        Pitch and yaw, rad (roll is zero).
    directions : (L, B, 3) array
        Unit beam vectors in the body frame (x forward, y starboard, z down), e.g.
        ``Sonar().directions()``.
    spheres : (S, 4) array
        Rows ``[north, east, down, radius]``, m.
    cylinders : (C, 3) array
        Rows ``[north, east, radius]``, m; vertical, from the surface to the seafloor.
    seafloor_depth : float
        Depth of the flat seafloor, m, > 0.
    max_range : float
        Sonar range, m; returns beyond it are reported as ``inf``.
    cull : bool, optional
        Discard obstacles that provably cannot be hit before ray casting (default). ``False`` casts
        every beam against every obstacle; the result is identical, only slower.

    Returns
    -------
    (N, L, B) float64 array
        Range to the nearest return, m; ``inf`` where nothing lies within ``max_range``; ``0`` on every
        beam of a vehicle inside or touching an obstacle.
    """
    p = np.asarray(position, dtype=float).reshape(-1, 3)
    th = np.asarray(theta, dtype=float).reshape(-1)
    ps = np.asarray(psi, dtype=float).reshape(-1)
    dirs = np.asarray(directions, dtype=float)
    n_layers, n_beams = dirs.shape[:2]
    u_body = dirs.reshape(-1, 3)  # (K, 3), K = L B beams
    n, k = p.shape[0], u_body.shape[0]
    sph = np.asarray(spheres, dtype=float).reshape(-1, 4)
    cyl = np.asarray(cylinders, dtype=float).reshape(-1, 3)
    n_sph = sph.shape[0]

    # Beams in the heading frame (NED turned by psi): forward-horizontal h, starboard y, down z.
    hyz = body_to_ned(np.repeat(th, k), np.zeros(n * k), np.tile(u_body, (n, 1))).reshape(n, k, 3)
    u_down = hyz[..., 2]

    # Obstacles as one list, spheres first: w' = c - p, horizontal only for cylinders (N, M, 3).
    radius = np.concatenate([sph[:, 3], cyl[:, 2]])
    w = np.zeros((n, radius.size, 3))
    w[:, :n_sph] = sph[:, :3] - p[:, None, :]
    w[:, n_sph:, :2] = cyl[:, :2] - p[:, None, :2]
    dist2 = np.einsum("nmi,nmi->nm", w, w)
    c = dist2 - radius**2
    inside = (c <= 0.0).any(axis=1)

    keep = c > 0.0  # inside pairs are settled by `inside`
    if cull:
        keep &= dist2 <= (max_range + radius + _CULL_SLACK_RANGE) ** 2
        keep &= _in_sector(hyz, ps, w, radius)

    inv = np.zeros((n, k))  # largest inverse range per beam; 0 = no hit
    v_idx, o_idx = np.nonzero(keep)  # row-major: pairs grouped by vehicle
    if v_idx.size:
        inv_c = 1.0 / c[v_idx, o_idx]  # (P,), c > 0 for kept pairs
        th_p = th[v_idx]
        w_body = ned_to_body(th_p, ps[v_idx], w[v_idx, o_idx]) * inv_c[:, None]  # w' / c
        # Q / c^2 = (w'/c)(w'/c)^T + sigma (k/sqrt(c))(k/sqrt(c))^T - I/c, k_body = (-sin, 0, cos) theta.
        g = np.zeros_like(w_body)
        g_scale = np.where(o_idx >= n_sph, np.sqrt(inv_c), 0.0)
        g[:, 0] = -np.sin(th_p) * g_scale
        g[:, 2] = np.cos(th_p) * g_scale
        # Pad to (N, P_max, .) so one reduction serves all vehicles: a zero row has inverse range 0.
        counts = keep.sum(axis=1)
        rank = np.arange(v_idx.size) - (np.cumsum(counts) - counts)[v_idx]
        coef = np.zeros((n, counts.max(), 9))
        coef[v_idx, rank, :6] = w_body[:, _QI] * w_body[:, _QJ] + g[:, _QI] * g[:, _QJ]
        coef[v_idx, rank, :3] -= inv_c[:, None]
        coef[v_idx, rank, 6:] = w_body
        inv_pair = coef[..., :6] @ (_QW[:, None] * u_body[:, _QI].T * u_body[:, _QJ].T)  # disc / c^2
        with np.errstate(invalid="ignore"):  # disc < 0 is a miss: NaN, skipped by fmax
            np.sqrt(inv_pair, out=inv_pair)
        inv_pair += coef[..., 6:] @ u_body.T  # + b / c: the inverse range of each (pair, beam)
        inv = np.fmax(np.fmax.reduce(inv_pair, axis=1), 0.0)

    # 1/0 = inf: no hit. Level beams divide by u_down = 0 (0/0 at the surface); np.where drops those.
    with np.errstate(divide="ignore", invalid="ignore"):
        t_obs = 1.0 / inv
        t_surface = np.where(u_down < 0.0, -p[:, 2:3] / u_down, np.inf)
        t_floor = np.where(u_down > 0.0, (seafloor_depth - p[:, 2:3]) / u_down, np.inf)
    limit = np.minimum(t_surface, max_range)
    ranges = np.minimum(np.where(t_obs <= limit, t_obs, np.inf),
                        np.where(t_floor <= max_range, t_floor, np.inf))
    ranges[inside] = 0.0
    return ranges.reshape(n, n_layers, n_beams)


def _in_sector(hyz: FloatArray, psi: FloatArray, w: FloatArray, radius: FloatArray) -> NDArray[np.bool_]:
    """Which obstacles' footprint disks meet the horizontal wedge swept by each vehicle's fan.

    Parameters
    ----------
    hyz : (N, K, 3) array
        Beam directions in each vehicle's heading frame (forward-horizontal, starboard, down).
    psi : (N,) array
        Yaw, rad.
    w : (N, M, 3) array
        NED vectors from each sonar to each obstacle centre, m (only north, east are used).
    radius : (M,) array
        Obstacle radii, m.

    Returns
    -------
    (N, M) bool array
        ``False`` only where no beam of the vehicle can reach the obstacle; see the module docstring.
    """
    bearing = np.arctan2(hyz[..., 1], hyz[..., 0])  # (N, K), rad, relative to the heading
    lo, hi = bearing.min(axis=1), bearing.max(axis=1)
    alpha = 0.5 * (hi - lo) + _CULL_SLACK_ANGLE
    axis = psi + 0.5 * (hi + lo)
    along = w[..., 0] * np.cos(axis)[:, None] + w[..., 1] * np.sin(axis)[:, None]  # w_h . m
    rho2 = w[..., 0] ** 2 + w[..., 1] ** 2
    r = radius[None, :]
    bound = np.cos(alpha)[:, None] * np.sqrt(np.maximum(rho2 - r**2, 0.0)) - r * np.sin(alpha)[:, None]
    # alpha >= pi/2: the cos test no longer equals the angle test, so keep everything.
    return (along >= bound) | (rho2 <= r**2) | (alpha >= 0.5 * np.pi)[:, None]


def measured_ranges(
    true: ArrayLike,
    range_noise: float,
    miss_probability: float,
    rng: np.random.Generator,
    *,
    max_range: float = np.inf,
) -> NDArray[np.float32]:
    """What the sonar reports: true ranges with Gaussian noise and random dropouts.

    Parameters
    ----------
    true : (N, L, B) array
        True ranges, m, ``inf`` = no return (from :func:`true_ranges`).
    range_noise : float
        1-sigma range noise, m.
    miss_probability : float
        Probability that a beam's return is lost, independently per beam.
    rng : numpy.random.Generator
        Random source; one normal and one uniform draw per beam, in that order.
    max_range : float, optional
        Noisy ranges are clipped to ``[0, max_range]`` m; the default clips only at 0.

    Returns
    -------
    (N, L, B) float32 array
        Measured ranges, m; NaN where the return was lost or nothing lay within range.
    """
    t = np.asarray(true, dtype=float)
    noisy = np.clip(t + range_noise * rng.standard_normal(t.shape), 0.0, max_range)
    lost = np.isinf(t) | (rng.random(t.shape) < miss_probability)
    return np.where(lost, np.nan, noisy).astype(np.float32)
