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

    a t^2 - 2 b t + c = 0,    b = u . w',    c = |w'|^2 - r^2,    a = |u|^2 - sigma (u . k)^2

with ``w' = w, sigma = 0`` for a sphere and ``w' = P w, sigma = 1`` for a cylinder (``u . P w = u . w'``
because ``P`` is symmetric and idempotent); for a cylinder ``a = u_n^2 + u_e^2``, computed as such
(no cancellation for a steep beam). The near root, multiplied through by its conjugate, is::

    t = (b - sqrt(b^2 - a c)) / a = c / (b + sqrt(b^2 - a c))

which never divides by ``a`` (zero for a vertical beam in a cylinder problem) and does not cancel.
For a sonar outside the obstacle (``c > 0``) the beam hits ahead iff ``b > 0`` and ``b^2 >= a c``;
otherwise both roots are negative or complex (and a vertical beam, ``a = b = 0``, never meets a
cylinder's wall). The beam's obstacle range is the smallest such ``t`` over the obstacles, found as
the largest inverse range ``1 / t = (b + sqrt(b^2 - a c)) / c`` (``c > 0``; 0 stands for no hit).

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
Only obstacles that a beam could reach enter the per-beam computation; both tests are ``O(N M)`` for
``M`` obstacles:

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
  and a vehicle whose fan spans ``alpha >= pi/2`` (steep pitch) gets no sector cull at all. When every
  beam points forward (``h > 0``) the bearing is ``atan(y / h)``, monotone in ``y / h``, so the extreme
  beams are found from that ratio and only those two take an ``atan2``.

Both tests are widened by a micro-slack so rounding can only keep an obstacle, never drop one. The
sector test costs about as much as casting the fan against a dozen obstacles, so it runs only for a
vehicle that the range test leaves with at least ``_SECTOR_CULL_MIN_KEPT`` of them.

Computation
-----------
:func:`_cast` is a compiled loop (:func:`common.kernel.kernel`) over vehicles, then the obstacles
that survive the cull, then the beams, in scalar arithmetic: the control loop scans 4 vehicles among
a few obstacles, where numpy's per-call overhead would dominate. The rotated fan is held by component
so that the innermost loop, over beams, is branch-free and vectorises.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.auv_model import FloatArray
from common.kernel import kernel

#: rad added to the fan half-width and m to the range bound: culling errs on the side of keeping.
_CULL_SLACK_ANGLE = 1e-6
_CULL_SLACK_RANGE = 1e-6
#: Obstacles the range cull must keep before the sector cull (a pass over the fan and a few
#: trigonometric calls per vehicle) is worth running; measured break-even with the default fan.
_SECTOR_CULL_MIN_KEPT = 12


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
    p = np.ascontiguousarray(position, dtype=np.float64).reshape(-1, 3)
    dirs = np.asarray(directions, dtype=np.float64)
    n_layers, n_beams = dirs.shape[:2]
    ranges = np.empty((p.shape[0], n_layers, n_beams))
    _cast(
        p,
        np.ascontiguousarray(theta, dtype=np.float64).reshape(-1),
        np.ascontiguousarray(psi, dtype=np.float64).reshape(-1),
        np.ascontiguousarray(dirs).reshape(-1, 3),
        np.ascontiguousarray(spheres, dtype=np.float64).reshape(-1, 4),
        np.ascontiguousarray(cylinders, dtype=np.float64).reshape(-1, 3),
        float(seafloor_depth),
        float(max_range),
        bool(cull),
        ranges.reshape(p.shape[0], n_layers * n_beams),
    )
    return ranges


@kernel
def _cast(
    position: FloatArray,
    theta: FloatArray,
    psi: FloatArray,
    u_body: FloatArray,
    spheres: FloatArray,
    cylinders: FloatArray,
    seafloor_depth: float,
    max_range: float,
    cull: bool,
    out: FloatArray,
) -> None:
    """Ray-cast every beam of every vehicle into ``out``: the body of :func:`true_ranges`.

    Parameters
    ----------
    position : (N, 3) array
        Sonar positions, NED, m.
    theta, psi : (N,) arrays
        Pitch and yaw, rad.
    u_body : (K, 3) array
        Beam directions in the body frame, ``K = L B``.
    spheres : (S, 4) array
        Rows ``[north, east, down, radius]``, m.
    cylinders : (C, 3) array
        Rows ``[north, east, radius]``, m.
    seafloor_depth, max_range : float
        m.
    cull : bool
        Apply the range and sector culls.
    out : (N, K) float64 array
        Written with the ranges, m, as :func:`true_ranges` returns them (the fan flattened).
    """
    n, k = position.shape[0], u_body.shape[0]
    n_sph = spheres.shape[0]
    m = n_sph + cylinders.shape[0]
    # Obstacles as one list, spheres first: rows [north, east, down, radius] (cylinders: down unused).
    obstacle = np.zeros((m, 4))
    obstacle[:n_sph] = spheres
    obstacle[n_sph:, :2] = cylinders[:, :2]
    obstacle[n_sph:, 3] = cylinders[:, 2]
    # Per vehicle, the obstacles kept: index, and rows [w'_n, w'_e, w'_d, c, 1 / c] (w'_d = 0 for
    # cylinders).
    kept = np.empty(m, dtype=np.int64)
    pair = np.empty((m, 5))
    # The fan by component, in contiguous rows: body x, y, z; per vehicle the forward-horizontal
    # heading-frame component h (starboard is the body y), NED u_n, u_e, u_d, a = |u|^2 (sphere) and
    # a = u_n^2 + u_e^2 (cylinder), and the largest inverse range 1 / t = (b + sqrt(b^2 - a c)) / c of
    # a hit so far, 0 for none (no division in the pair loop).
    fan = np.empty((10, k))
    x_b, y_b, z_b, h, u_n, u_e, u_d, a_sph, a_cyl, inv_obs = fan
    x_b[:], y_b[:], z_b[:] = u_body[:, 0], u_body[:, 1], u_body[:, 2]
    range_bound = max_range + _CULL_SLACK_RANGE

    for i in range(n):
        pn, pe, pd = position[i, 0], position[i, 1], position[i, 2]
        # R = Rz(psi) Ry(theta): pitch about body y, then yaw about NED down.
        #   h = cos(theta) x + sin(theta) z,   d = -sin(theta) x + cos(theta) z,
        #   n = cos(psi) h - sin(psi) y,       e = sin(psi) h + cos(psi) y.
        cth, sth = math.cos(theta[i]), math.sin(theta[i])
        cps, sps = math.cos(psi[i]), math.sin(psi[i])
        for q in range(k):
            x, y, z = x_b[q], y_b[q], z_b[q]
            hq = cth * x + sth * z
            un, ue, ud = cps * hq - sps * y, sps * hq + cps * y, -sth * x + cth * z
            h[q], u_n[q], u_e[q], u_d[q] = hq, un, ue, ud
            a_cyl[q] = un * un + ue * ue
            a_sph[q] = un * un + ue * ue + ud * ud

        # Blinding and range cull; c <= 0 pairs are settled by `inside`.
        inside = False
        n_kept = 0
        for j in range(m):
            wn, we = obstacle[j, 0] - pn, obstacle[j, 1] - pe
            wd = obstacle[j, 2] - pd if j < n_sph else 0.0
            dist2 = wn * wn + we * we + wd * wd
            r = obstacle[j, 3]
            c = dist2 - r * r
            if c <= 0.0:
                inside = True
                break
            if cull and not dist2 <= (range_bound + r) ** 2:
                continue
            kept[n_kept] = j
            pair[n_kept, 0], pair[n_kept, 1], pair[n_kept, 2] = wn, we, wd
            pair[n_kept, 3], pair[n_kept, 4] = c, 1.0 / c
            n_kept += 1
        if inside:
            out[i, :] = 0.0
            continue
        if cull and n_kept >= _SECTOR_CULL_MIN_KEPT:
            n_kept = _sector_cull(h, y_b, psi[i], kept, pair, obstacle[:, 3], n_kept)

        # Nearest obstacle hit per beam: a hit iff b > 0 and b^2 >= a c (c > 0 for every kept pair).
        inv_obs[:] = 0.0
        for jj in range(n_kept):
            a = a_sph if kept[jj] < n_sph else a_cyl
            wn, we, wd, c, inv_c = pair[jj, 0], pair[jj, 1], pair[jj, 2], pair[jj, 3], pair[jj, 4]
            for q in range(k):
                b = u_n[q] * wn + u_e[q] * we + u_d[q] * wd
                disc = b * b - a[q] * c
                inv = (b + math.sqrt(max(disc, 0.0))) * inv_c
                inv_obs[q] = max(inv_obs[q], inv if b > 0.0 and disc >= 0.0 else 0.0)

        # Water column: nothing beyond the surface crossing; the seafloor returns within range.
        for q in range(k):
            t_obs = 1.0 / inv_obs[q] if inv_obs[q] > 0.0 else np.inf
            limit = max_range
            t_floor = np.inf
            if u_d[q] < 0.0:
                limit = min(-pd / u_d[q], max_range)
            elif u_d[q] > 0.0:
                t_floor = (seafloor_depth - pd) / u_d[q]
            best = t_obs if t_obs <= limit else np.inf
            if t_floor <= max_range and t_floor < best:
                best = t_floor
            out[i, q] = best


@kernel
def _sector_cull(
    h: FloatArray,
    y: FloatArray,
    psi: float,
    kept: NDArray[np.int64],
    pair: FloatArray,
    radius: FloatArray,
    n_kept: int,
) -> int:
    """Drop, in place, the kept obstacles whose footprint disk misses one vehicle's fan wedge.

    Parameters
    ----------
    h, y : (K,) arrays
        Beam directions in the vehicle's heading frame: forward-horizontal and starboard components.
    psi : float
        Yaw, rad.
    kept : (M,) int array
        Obstacle indices; the first ``n_kept`` are live. Compacted in place, order kept.
    pair : (M, 5) array
        Rows ``[w'_n, w'_e, w'_d, c, 1 / c]`` (m, m^2, 1/m^2) of the live obstacles, compacted alongside
        ``kept``.
    radius : (M,) array
        Radii of all obstacles, m, indexed by ``kept``.
    n_kept : int
        Live obstacles on entry.

    Returns
    -------
    int
        Live obstacles after the cull; see the module docstring for the test.
    """
    k = h.shape[0]
    if k == 0:  # no beams: nothing to hit
        return 0
    forward = True
    for q in range(k):
        if not h[q] > 0.0:
            forward = False
            break
    if forward:  # bearing = atan(y / h), monotone in y / h (compared as y h' < y' h): two atan2
        q_lo = q_hi = 0
        for q in range(1, k):
            if y[q] * h[q_lo] < y[q_lo] * h[q]:
                q_lo = q
            if y[q] * h[q_hi] > y[q_hi] * h[q]:
                q_hi = q
        lo, hi = math.atan2(y[q_lo], h[q_lo]), math.atan2(y[q_hi], h[q_hi])
    else:
        lo, hi = np.inf, -np.inf
        for q in range(k):
            bearing = math.atan2(y[q], h[q])
            lo, hi = min(lo, bearing), max(hi, bearing)
    alpha = 0.5 * (hi - lo) + _CULL_SLACK_ANGLE
    if alpha >= 0.5 * np.pi:  # the cos test no longer equals the angle test: keep everything
        return n_kept
    axis = psi + 0.5 * (hi + lo)
    m_n, m_e = math.cos(axis), math.sin(axis)
    cos_a, sin_a = math.cos(alpha), math.sin(alpha)
    live = 0
    for jj in range(n_kept):
        wn, we = pair[jj, 0], pair[jj, 1]
        r = radius[kept[jj]]
        rho2 = wn * wn + we * we
        bound = cos_a * math.sqrt(max(rho2 - r * r, 0.0)) - r * sin_a
        if wn * m_n + we * m_e >= bound or rho2 <= r * r:
            kept[live] = kept[jj]
            pair[live] = pair[jj]
            live += 1
    return live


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
    noise = rng.standard_normal(t.shape)
    draw = rng.random(t.shape)
    return _corrupt(t.reshape(-1), noise.reshape(-1), draw.reshape(-1), float(range_noise),
                    float(miss_probability), float(max_range)).reshape(t.shape)


@kernel
def _corrupt(true: FloatArray, noise: FloatArray, draw: FloatArray, range_noise: float,
             miss_probability: float, max_range: float) -> NDArray[np.float32]:
    """``true + range_noise * noise`` clipped to ``[0, max_range]``; NaN where ``true`` is inf or
    ``draw < miss_probability``. All arrays (K,); returns float32 (K,)."""
    out = np.empty(true.shape[0], dtype=np.float32)
    for q in range(true.shape[0]):
        if np.isinf(true[q]) or draw[q] < miss_probability:
            out[q] = np.nan
        else:
            noisy = true[q] + range_noise * noise[q]
            if noisy < 0.0:  # written out (not min/max) so a NaN passes through as np.clip does
                noisy = 0.0
            elif noisy > max_range:
                noisy = max_range
            out[q] = noisy
    return out
